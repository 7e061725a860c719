"""mre_sim: quarter-car + MRE absorber plant simulator and road profiles."""
from mre_control.ros import early

early.install()     # first: a node stopped while it imports exits cleanly (see ros.early)
