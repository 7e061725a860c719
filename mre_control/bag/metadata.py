"""rosbag2 ``metadata.yaml`` (version 9, ROS 2 Jazzy): building, writing and reading it.

Layout (``rosbag2_storage::BagMetadata`` as rosbag2 Jazzy's yaml encoder writes it)::

    rosbag2_bagfile_information:
      version: 9
      storage_identifier: mcap
      duration: {nanoseconds: N}
      starting_time: {nanoseconds_since_epoch: N}
      message_count: N
      topics_with_message_count:
        - topic_metadata:
            name: /mre/state
            type: sensor_msgs/msg/JointState
            serialization_format: cdr
            offered_qos_profiles: [{history: keep_last, depth: 5, ...}]   # a list in v9
            type_description_hash: RIHS01_...
          message_count: N
      compression_format: ''
      compression_mode: ''
      relative_file_paths: [name_0.mcap, ...]
      files: [{path, starting_time, duration, message_count}, ...]
      custom_data: {key: value} or ~
      ros_distro: jazzy

``compression_format``/``compression_mode`` describe rosbag2_compression's file or message
compression; MCAP chunk compression (what we use) is internal to the storage file and
leaves both empty, as rosbag2 does with a storage config ``compression: Zstd``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from pathlib import Path
from typing import Any, Mapping

import yaml

from .schemas import parse_qos

VERSION = 9
STORAGE_ID = 'mcap'
ROS_DISTRO = 'jazzy'
METADATA_FILE = 'metadata.yaml'


@dataclass
class TopicInfo:
    """One topic of a bag: what metadata.yaml says about it, plus its MCAP schema."""

    name: str
    type: str
    serialization_format: str = 'cdr'
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    type_description_hash: str = ''
    message_count: int = 0
    schema_encoding: str = 'ros2msg'
    schema_text: str = ''

    def as_metadata(self) -> dict[str, Any]:
        """The ``topics_with_message_count`` entry."""
        return {
            'topic_metadata': {
                'name': self.name, 'type': self.type,
                'serialization_format': self.serialization_format,
                'offered_qos_profiles': [dict(p) for p in self.offered_qos_profiles],
                'type_description_hash': self.type_description_hash,
            },
            'message_count': int(self.message_count),
        }


@dataclass
class FileInfo:
    """One storage file of a bag."""

    path: str
    start_ns: int = 0
    end_ns: int = 0
    message_count: int = 0

    def as_metadata(self) -> dict[str, Any]:
        """The ``files`` entry."""
        return {
            'path': self.path,
            'starting_time': {'nanoseconds_since_epoch': int(self.start_ns)},
            'duration': {'nanoseconds': int(max(0, self.end_ns - self.start_ns))},
            'message_count': int(self.message_count),
        }


def build_metadata(topics: list[TopicInfo], files: list[FileInfo],
                   custom_data: Mapping[str, str] | None = None,
                   ros_distro: str = ROS_DISTRO, compression_format: str = '',
                   compression_mode: str = '') -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (without the outer key)."""
    counted = [f for f in files if f.message_count]
    start = min((f.start_ns for f in counted), default=0)
    end = max((f.end_ns for f in counted), default=0)
    return {
        'version': VERSION,
        'storage_identifier': STORAGE_ID,
        'duration': {'nanoseconds': int(max(0, end - start))},
        'starting_time': {'nanoseconds_since_epoch': int(start)},
        'message_count': int(sum(f.message_count for f in files)),
        'topics_with_message_count': [t.as_metadata() for t in topics],
        'compression_format': compression_format,
        'compression_mode': compression_mode,
        'relative_file_paths': [f.path for f in files],
        'files': [f.as_metadata() for f in files],
        'custom_data': {str(k): str(v) for k, v in custom_data.items()} if custom_data else None,
        'ros_distro': ros_distro,
    }


class _Dumper(yaml.SafeDumper):
    """Block style, rosbag2-like: ``~`` for null, sequences indented under their key."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):  # noqa: D102
        return super().increase_indent(flow, False)


_Dumper.add_representer(type(None),
                        lambda d, _: d.represent_scalar('tag:yaml.org,2002:null', '~'))


def dump_yaml(data: Any) -> str:
    """YAML text in the block layout rosbag2 writes."""
    return yaml.dump(data, Dumper=_Dumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=1 << 16)


def write_metadata(bag_dir: Path, info: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temp file + rename); return its path."""
    bag_dir = Path(bag_dir)
    path = bag_dir / METADATA_FILE
    tmp = bag_dir / (METADATA_FILE + '.tmp')
    text = dump_yaml({'rosbag2_bagfile_information': dict(info)})
    with open(tmp, 'w', encoding='utf-8') as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def read_metadata(bag_dir: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag directory."""
    text = (Path(bag_dir) / METADATA_FILE).read_text(encoding='utf-8')
    doc = yaml.safe_load(text) or {}
    if 'rosbag2_bagfile_information' not in doc:
        raise ValueError(f'{bag_dir}/{METADATA_FILE}: no rosbag2_bagfile_information')
    return doc['rosbag2_bagfile_information']


def topics_from_metadata(info: Mapping[str, Any]) -> list[TopicInfo]:
    """TopicInfo entries (without schemas) from a metadata mapping of any version >= 4."""
    out = []
    for entry in info.get('topics_with_message_count') or []:
        meta = entry['topic_metadata']
        out.append(TopicInfo(
            name=meta['name'], type=meta['type'],
            serialization_format=meta.get('serialization_format', 'cdr'),
            offered_qos_profiles=parse_qos(meta.get('offered_qos_profiles')),
            type_description_hash=meta.get('type_description_hash', '') or '',
            message_count=int(entry.get('message_count', 0))))
    return out
