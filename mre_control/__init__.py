"""mre_control: semiactive MRE vibration control for ROS 2 (core, nodes, CLI)."""
from mre_control.ros import early

early.install()     # first: a node stopped while it imports exits cleanly (see ros.early)
