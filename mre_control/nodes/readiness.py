"""Which of a topic's expected readers have not subscribed yet, by node name.

The plant starts its clock once its state topic has its readers. A count of matched
subscriptions alone is fooled by any other reader on a shared domain (``ros2 topic echo
/mre/state``, a viewer): the run then starts before one of the suite's nodes listens.
Naming the readers (``wait_for_nodes``) closes that gap. No rclpy here: the node passes
the graph's ``(namespace, name)`` of each subscription.
"""
from __future__ import annotations

import re
from typing import Iterable, Sequence

from mre_control.core.errors import ParameterError

_TOKEN = r'[A-Za-z_][A-Za-z0-9_]*'
NODE_NAME = re.compile(rf'^(/({_TOKEN}/)*)?{_TOKEN}$')
"""A ROS node name, bare (``current_driver``: any namespace) or fully qualified
(``/car1/current_driver``; ``/current_driver``: the root namespace)."""


def parse_node_names(text: str, parameter: str = 'wait_for_nodes') -> tuple[str, ...]:
    """The comma-separated node names of ``text`` (blanks ignored; empty: none).

    Raises :class:`ParameterError` naming ``parameter`` for a name ROS would refuse.
    """
    names = tuple(part.strip() for part in text.split(',') if part.strip())
    for name in names:
        if not NODE_NAME.match(name):
            raise ParameterError(parameter, text,
                                 'comma-separated ROS node names (letters, digits, _; '
                                 f'optionally /namespace/name), not {name!r}')
    return names


def _matches(expected: str, namespace: str, name: str) -> bool:
    if not expected.startswith('/'):
        return expected == name
    ns, _, bare = expected.rpartition('/')
    return bare == name and (ns or '/') == (namespace.rstrip('/') or '/')


def missing_nodes(expected: Sequence[str], readers: Iterable[tuple[str, str]]) -> list[str]:
    """The names of ``expected`` that no ``(namespace, name)`` of ``readers`` matches."""
    seen = list(readers)
    return [e for e in expected if not any(_matches(e, ns, n) for ns, n in seen)]
