"""ROS 2 nodes of mre_control: thin wrappers around mre_control.core."""
