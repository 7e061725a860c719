"""All nodes of the suite in one process on one executor (``mre run --single-process``).

The same node classes as the separate executables, built from the table in
:mod:`mre_control.suite`, spun by one executor; the process ends when the plant's run
ends, or on SIGINT/SIGTERM. As the separate current_driver does, it stops with
``stop_hooks``: on a signal the driver still publishes the fail-safe current on a live
context before the process exits.
"""
from __future__ import annotations

from typing import Sequence

from mre_control.nodes.common import run_nodes
from mre_control.suite import NODES, node_class


def main(args: Sequence[str] | None = None) -> int:
    """Entry point: ``python -m mre_control.nodes.suite_process --ros-args ...``."""
    return run_nodes([node_class(entry) for entry in NODES], args, stop_hooks=True,
                     control_path=True)


if __name__ == '__main__':
    raise SystemExit(main())
