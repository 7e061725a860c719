"""ROS 2 nodes of mre_sim: the plant simulator (a thin wrapper around mre_sim.quarter_car)."""
