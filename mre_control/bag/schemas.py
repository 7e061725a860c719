"""Message definitions, type hashes and QoS profiles as rosbag2 stores them.

* :func:`message_definition` builds the ``ros2msg`` schema text of a type the way
  rosbag2's MCAP storage plugin does (``MessageDefinitionCache::get_full_text``): the raw
  ``.msg`` file of the type (comments kept), then every dependency, depth first, in sorted
  order, each once, after a line of 80 ``=`` and ``MSG: pkg/Type``. The ``.msg`` files are
  looked up under ``<prefix>/share/<pkg>/msg/`` for every prefix of ``AMENT_PREFIX_PATH``
  and the running interpreter's prefix (the venv: its PyPI message packages install their
  ``.msg`` files there). A type with no ``.msg`` file falls back to rosbags' Jazzy
  typestore (comment-free text in the same layout).
* :func:`type_hash` is the ``RIHS01_...`` type description hash (rosbags computes the
  same value rclpy reports in ``TopicEndpointInfo.topic_type_hash``; checked in the tests).
* QoS profiles are plain dicts in the metadata version 9 layout (policy names as strings,
  durations as ``{sec, nsec}``); :func:`qos_from_rclpy` converts an rclpy ``QoSProfile``.

Nothing here imports rclpy at module level.
"""
from __future__ import annotations

import functools
import json
import os
from pathlib import Path
import re
import sys
from typing import Any, Iterable, Mapping

import yaml

SEPARATOR = '=' * 80 + '\n'
"""The line rosbag2 writes between concatenated message definitions."""

_TYPENAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$')
# A field's type at the start of a line ("foo_msgs/Bar[] bar"), as rosbag2 matches it.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset((
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string'))

INFINITE_DURATION = {'sec': 9223372036, 'nsec': 854775807}
"""RMW_DURATION_INFINITE as rosbag2 writes it."""

# rmw's policy names (rmw_qos_*_policy_to_str), indexed by the enum value.
HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
               4: 'best_available'}
DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
              4: 'best_available'}
LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
              4: 'unknown', 5: 'best_available'}


def split_type(msgtype: str) -> tuple[str, str, str]:
    """``'sensor_msgs/msg/Imu'`` or ``'sensor_msgs/Imu'`` -> ``('sensor_msgs', 'msg', 'Imu')``."""
    match = _TYPENAME.match(msgtype)
    if not match:
        raise ValueError(f'not a ROS message type name: {msgtype!r}')
    return match.group(1), match.group(2) or 'msg', match.group(3)


def full_type(msgtype: str) -> str:
    """Normalise to the ``pkg/msg/Type`` form rosbag2 uses for topic types."""
    pkg, kind, name = split_type(msgtype)
    return f'{pkg}/{kind}/{name}'


def share_prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>/msg/*.msg``."""
    prefixes = [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    for extra in (sys.prefix, sys.base_prefix):
        if Path(extra) not in prefixes:
            prefixes.append(Path(extra))
    return prefixes


@functools.lru_cache(maxsize=None)
def _msg_file_text(pkg: str, kind: str, name: str) -> str | None:
    for prefix in share_prefixes():
        path = prefix / 'share' / pkg / kind / f'{name}.msg'
        if path.is_file():
            return path.read_text(encoding='utf-8')
    return None


def _dependencies(text: str, pkg: str) -> list[str]:
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        kind = match.group(1)
        if kind in _PRIMITIVES:
            continue
        deps.add(kind if '/' in kind else f'{pkg}/{kind}')
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(msgtype: str) -> tuple[str, str]:
    """``(encoding, text)`` of the MCAP schema for ``msgtype``, as rosbag2 writes it.

    ``encoding`` is ``'ros2msg'``. Raises ``KeyError`` if the type is neither installed
    as a ``.msg`` file nor known to the Jazzy typestore.
    """
    pkg, kind, name = split_type(msgtype)
    if _msg_file_text(pkg, kind, name) is None:
        from rosbags.typesys.base import TypesysError
        try:
            text, _ = typestore().generate_msgdef(full_type(msgtype), ros_version=2)
        except TypesysError:
            raise KeyError(f'no message definition for {msgtype}') from None
        return 'ros2msg', text
    seen: set[str] = set()

    def append(pkg: str, kind: str, name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f'message definition of {msgtype} nests too deep')
        text = _msg_file_text(pkg, kind, name)
        if text is None:
            raise KeyError(f'{pkg}/{kind}/{name}')
        out = text
        for dep in _dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            dpkg, dkind, dname = split_type(dep)
            out += '\n' + SEPARATOR + f'MSG: {dep}\n' + append(dpkg, dkind, dname, depth - 1)
        return out

    return 'ros2msg', append(pkg, kind, name, 50)


@functools.lru_cache(maxsize=1)
def typestore():
    """rosbags' typestore for ROS 2 Jazzy (cached)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@functools.lru_cache(maxsize=None)
def type_hash(msgtype: str) -> str:
    """RIHS01 type description hash of ``msgtype`` ('' if the typestore does not know it)."""
    try:
        return typestore().hash_rihs01(full_type(msgtype))
    except Exception:  # noqa: BLE001 - an unknown type simply has no hash
        return ''


def _duration(value: Any) -> dict[str, int]:
    ns = int(getattr(value, 'nanoseconds', value))
    if ns >= 9223372036854775807 or ns < 0:
        return dict(INFINITE_DURATION)
    sec, nsec = divmod(ns, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def qos_dict(history: str = 'keep_last', depth: int = 10, reliability: str = 'reliable',
             durability: str = 'volatile', liveliness: str = 'automatic') -> dict[str, Any]:
    """A QoS profile in the metadata version 9 layout, infinite deadline/lifespan/lease."""
    return {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability, 'deadline': dict(INFINITE_DURATION),
        'lifespan': dict(INFINITE_DURATION), 'liveliness': liveliness,
        'liveliness_lease_duration': dict(INFINITE_DURATION),
        'avoid_ros_namespace_conventions': False,
    }


SENSOR_QOS = qos_dict(depth=5, reliability='best_effort')
"""rclpy's qos_profile_sensor_data, as recorded."""
RELIABLE_QOS = qos_dict(depth=10)
"""The default reliable profile, as recorded."""


def qos_from_rclpy(profile: Any) -> dict[str, Any]:
    """Convert an ``rclpy.qos.QoSProfile`` (e.g. from ``TopicEndpointInfo``) to a dict."""
    return {
        'history': HISTORY.get(int(profile.history), 'unknown'),
        'depth': int(profile.depth),
        'reliability': RELIABILITY.get(int(profile.reliability), 'unknown'),
        'durability': DURABILITY.get(int(profile.durability), 'unknown'),
        'deadline': _duration(profile.deadline),
        'lifespan': _duration(profile.lifespan),
        'liveliness': LIVELINESS.get(int(profile.liveliness), 'unknown'),
        'liveliness_lease_duration': _duration(profile.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(profile.avoid_ros_namespace_conventions),
    }


def qos_to_rclpy(profile: Mapping[str, Any], depth: int | None = None):
    """Build an ``rclpy.qos.QoSProfile`` that offers what a recorded profile offered.

    Unknown/system-default policies fall back to keep_last, reliable, volatile; ``depth``
    overrides the recorded depth (recorded endpoint depths are often 0).
    """
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    def pick(table: dict[int, str], value: Any, default: int) -> int:
        if isinstance(value, int):
            return value if value in table and table[value] not in ('unknown',) else default
        rev = {v: k for k, v in table.items()}
        code = rev.get(str(value), default)
        return default if table.get(code) in ('unknown', 'system_default') else code

    def dur(d: Mapping[str, int] | None) -> Duration:
        if not d or (d.get('sec'), d.get('nsec')) == tuple(INFINITE_DURATION.values()):
            return Duration(nanoseconds=0)
        return Duration(seconds=int(d['sec']), nanoseconds=int(d['nsec']))

    history = pick(HISTORY, profile.get('history'), 1)
    rec_depth = int(profile.get('depth') or 0)
    return QoSProfile(
        history=HistoryPolicy(history),
        depth=int(depth if depth is not None else (rec_depth or 10)),
        reliability=ReliabilityPolicy(pick(RELIABILITY, profile.get('reliability'), 1)),
        durability=DurabilityPolicy(pick(DURABILITY, profile.get('durability'), 2)),
        liveliness=LivelinessPolicy(pick(LIVELINESS, profile.get('liveliness'), 1)),
        deadline=dur(profile.get('deadline')),
        lifespan=dur(profile.get('lifespan')),
        liveliness_lease_duration=dur(profile.get('liveliness_lease_duration')),
    )


def qos_yaml(profiles: Iterable[Mapping[str, Any]]) -> str:
    """The YAML text rosbag2 stores in the MCAP channel metadata ``offered_qos_profiles``.

    Cached by value: PyYAML's emitter took about 1 ms a topic, on the loop's thread when
    the recorder shares the loop's process (``mre run --single-process``), for profiles
    that repeat from topic to topic and file to file."""
    profiles = [dict(p) for p in profiles]
    if not profiles:
        return ''
    try:
        key = json.dumps(profiles)
    except (TypeError, ValueError):           # not JSON-able: no cache
        return _qos_yaml(profiles)
    return _qos_yaml_of(key)


@functools.lru_cache(maxsize=256)
def _qos_yaml_of(key: str) -> str:
    return _qos_yaml(json.loads(key))


def _qos_yaml(profiles: list[dict[str, Any]]) -> str:
    return yaml.safe_dump(profiles, default_flow_style=False, sort_keys=False).rstrip('\n')


def parse_qos(value: Any) -> list[dict[str, Any]]:
    """Offered QoS profiles from metadata: a list (version 9) or a YAML string (<= 8)."""
    if not value:
        return []
    if isinstance(value, str):
        value = yaml.safe_load(value) or []
    return [dict(p) for p in value]
