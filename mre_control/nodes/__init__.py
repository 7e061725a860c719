"""ROS 2 nodes of mre_control: thin wrappers around mre_control.core.

``hysteresis_observer``, ``switching_controller`` and ``current_driver`` (one module and
one node class each), the shared pieces in :mod:`.common`, the parameter tables in
:mod:`.specs`, ``mre run``'s monitor in :mod:`.run_monitor` and the single-process suite
in :mod:`.suite_process`; the plant simulator lives in :mod:`mre_sim.nodes`.
"""
