"""mre_control: semiactive MRE vibration control for ROS 2 (core, nodes, CLI)."""
