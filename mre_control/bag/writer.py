"""rosbag2 bag writer: a directory with ``metadata.yaml`` and ``<name>_<i>.mcap`` files.

Each MCAP file follows rosbag2's MCAP storage plugin (``rosbag2_storage_mcap``): profile
``ros2``; one schema per type, encoding ``ros2msg``, named ``pkg/msg/Type``, with every
dependent definition embedded (:func:`schemas.message_definition`); one channel per
topic with message encoding ``cdr`` and channel metadata ``offered_qos_profiles`` (YAML
text) and ``topic_type_hash``; message log time = receive time, publish time = send
time; a ``rosbag2`` metadata record with ``serialized_metadata`` at the end of each file.

Writing goes through the ``mcap`` library (chunked, message indexes, summary, chunk
CRCs). Why not ``rosbags.rosbag2.Writer``: it names the file ``<dir>.mcap`` instead of
``<dir>_0.mcap``, writes ``ros_distro: rosbags``, has no split, no lz4, a fixed 1 MiB
chunk and no flush control (see bags/README.md for the comparison).

Flush policy: a chunk is closed when it reaches ``chunk_size`` bytes or is
``flush_interval`` seconds old (checked on every write and by :meth:`BagWriter.tick`),
and a closed chunk goes straight to the operating system (the file is unbuffered), so a
SIGKILL loses at most the open chunk; ``fsync=True`` also survives power loss. After a
crash, :func:`mre_control.bag.repair.repair_bag` rebuilds the files' summaries and
``metadata.yaml``.

Split: like ``ros2 bag record --max-bag-size/--max-bag-duration``, a new file is started
before a message that would take the current file past the limit.

Full disk: the file's blocks are reserved ahead of its end (``fallocate``, a step at a
time), always enough to close the open chunk and write the summary, footer and
metadata. A message the disk has no room for raises :class:`~.files.DiskFull` before
anything of it is written (:attr:`BagWriter.disk_full`); :meth:`BagWriter.close` then
finishes the file with everything before it (it opens without repair) and gives the
unused reserve back. Where the file system cannot reserve, a full disk is an OSError
from the write, and the file needs ``mre bag repair``.
"""
from __future__ import annotations

from array import array
import os
from pathlib import Path
import struct
import sys
import time
from typing import Any, Iterable, Mapping

from mcap._chunk_builder import ChunkBuilder
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Message, MessageIndex
from mcap.writer import Writer as _McapWriter

from . import schemas
from .files import COMPRESSION, LIBRARY, DiskFull, _Sink, file_index
from .metadata import ROS_DISTRO, FileInfo, TopicInfo, build_metadata, dump_yaml, write_metadata

DEFAULT_CHUNK_SIZE = 768 * 1024
"""Chunk size [bytes], the C++ mcap writer's (and so rosbag2's) default."""
RESERVE_STEP = 1 << 20
"""Bytes reserved on disk ahead of what is written, at least (one call per step)."""
MESSAGE_OVERHEAD = 31
"""Bytes an MCAP message record adds to its payload (opcode, length, header fields)."""
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')     # opcode, length, channel, sequence, times
_INDEX_HEAD = struct.Struct('<BQHI')         # opcode, length, channel, records' length


class _MessageIndex(MessageIndex):
    """mcap's MessageIndex with its (log time, offset) pairs in a flat ``array('Q')``,
    written in one call: mcap's list of tuples took two calls per message to write (a
    768 KiB chunk of the suite's messages, ~3500, closed in 1.9 ms, all but 0.1 ms of
    it here) and 3500 tuples a chunk for the garbage collector to look at."""

    def __init__(self, channel_id: int) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.flat = array('Q')

    def write(self, stream: RecordBuilder) -> None:
        n = len(self.flat) // 2
        stream.write(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + 16 * n, self.channel_id,
                                      16 * n))
        if sys.byteorder == 'little':
            stream.write(self.flat.tobytes())
        else:                                               # pragma: no cover
            swapped = array('Q', self.flat)
            swapped.byteswap()
            stream.write(swapped.tobytes())


class _ChunkBuilder(ChunkBuilder):
    """mcap's ChunkBuilder with a message record packed in one call and the faster
    message index: the same bytes (test/bags/test_writer.py compares them)."""

    def add_message(self, message: Message) -> None:
        if self.num_messages == 0:
            self.message_start_time = message.log_time
        else:
            self.message_start_time = min(self.message_start_time, message.log_time)
        self.message_end_time = max(self.message_end_time, message.log_time)
        index = self.message_indices.get(message.channel_id)
        if index is None:
            index = self.message_indices[message.channel_id] = _MessageIndex(
                message.channel_id)
        writer = self.record_writer
        index.flat.append(message.log_time)
        index.flat.append(writer.count)
        self.num_messages += 1
        writer.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, 22 + len(message.data),
                                        message.channel_id, message.sequence,
                                        message.log_time, message.publish_time))
        writer.write(message.data)


def _fast_chunks(writer: _McapWriter) -> _McapWriter:
    """Give ``writer`` (not started) the faster chunk builder, where this mcap version
    has the one it replaces; else leave it as it is."""
    if type(getattr(writer, '_Writer__chunk_builder', None)) is ChunkBuilder:
        writer._Writer__chunk_builder = _ChunkBuilder()  # type: ignore[attr-defined]
    return writer


def _entry_bound(topic: TopicInfo) -> int:
    """An upper bound of the bytes ``topic`` adds to metadata.yaml [bytes]: its fields,
    its offered QoS profiles as YAML with up to 16 more spaces of indentation a line, and
    room for the keys and a 20-digit message count."""
    qos = schemas.qos_yaml(topic.offered_qos_profiles)
    return (len(topic.name) + len(topic.type) + len(topic.serialization_format)
            + len(topic.type_description_hash or '') + len(qos)
            + 16 * (qos.count('\n') + 2) + 512)


class _File:
    """The MCAP file being written."""

    def __init__(self, path: Path, topics: Iterable[TopicInfo], compression: str,
                 chunk_size: int, do_fsync: bool):
        self.path = path
        self.sink = _Sink(path, do_fsync)
        self.mcap = _fast_chunks(_McapWriter(self.sink, chunk_size=chunk_size,
                                             compression=COMPRESSION[compression],
                                             enable_crcs=True))
        self.mcap.start(profile='ros2', library=LIBRARY)
        self.info = FileInfo(path.name)
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.pending = 0           # bytes in the open chunk (approximate)
        self.pending_messages = 0
        self.chunk_opened = 0.0    # monotonic time of the open chunk's first message
        self.chunks = 0            # chunks written
        self.record_bytes = 0      # schema and channel records (the summary repeats them)
        self.extra_reserve = 0     # the closing metadata record and metadata.yaml [bytes]
        for topic in topics:
            self.add_topic(topic)

    def room_needed(self, more: int = 0) -> int:
        """The file offset up to which room must be there to take a message of ``more``
        bytes and still close the file: the open chunk and its message indexes (with
        compression's worst case), then the summary (the schema and channel records
        again, a chunk index per chunk, statistics, offsets, footer) and
        :attr:`extra_reserve` [bytes]. An upper bound."""
        nch = len(self.channel_ids) + 1
        chunk = (self.pending + more + MESSAGE_OVERHEAD + 16 * (self.pending_messages + 1)
                 + 15 * nch + 128)
        chunk += chunk // 64 + 1024
        summary = (self.record_bytes + (self.chunks + 1) * (96 + 10 * nch) + 1024
                   + 20 * nch + self.extra_reserve)
        return self.sink.tell() + chunk + summary

    def make_room(self, more: int = 0, step: int = 0) -> None:
        """Reserve the room :meth:`room_needed` names (``step`` bytes beyond it where
        the disk has them, so a reservation is made once per ``step``); DiskFull if the
        disk has not even that."""
        need = self.room_needed(more)
        sink = self.sink
        if need <= sink.allocated:
            return
        if not ((step and sink.reserve(need + step)) or sink.reserve(need)):
            raise DiskFull(self.path)

    def add_topic(self, topic: TopicInfo) -> None:
        qos = schemas.qos_yaml(topic.offered_qos_profiles)
        record = len(topic.name) + len(topic.type) + len(topic.schema_text) + len(qos) + 256
        self.make_room(2 * record)
        self.record_bytes += record
        if topic.type not in self.schema_ids:
            self.schema_ids[topic.type] = self.mcap.register_schema(
                topic.type, topic.schema_encoding, topic.schema_text.encode('utf-8'))
        self.channel_ids[topic.name] = self.mcap.register_channel(
            topic.name, topic.serialization_format, self.schema_ids[topic.type],
            {'offered_qos_profiles': qos,
             'topic_type_hash': topic.type_description_hash})

    @property
    def size(self) -> int:
        return self.sink.tell() + self.pending

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int,
              sequence: int, step: int = 0) -> None:
        """Add one message; DiskFull (nothing written) if there would be no room left
        to close the file after it (reserved ``step`` bytes at a time)."""
        if self.sink.reserving:
            self.make_room(len(data), step)
        if not self.pending:
            self.chunk_opened = time.monotonic()
        before = self.sink.tell()
        self.mcap.add_message(self.channel_ids[topic], log_time, data, publish_time, sequence)
        if self.sink.tell() != before:       # the chunk was closed and written
            self.pending = self.pending_messages = 0
            self.chunks += 1
        else:
            self.pending += len(data) + MESSAGE_OVERHEAD
            self.pending_messages += 1
        info = self.info
        if info.message_count == 0:
            info.start_ns = info.end_ns = log_time
        else:
            info.start_ns = min(info.start_ns, log_time)
            info.end_ns = max(info.end_ns, log_time)
        info.message_count += 1

    def flush(self) -> None:
        if self.pending:
            self.chunks += 1
        self.mcap.flush()
        self.sink.flush()
        self.pending = self.pending_messages = 0

    def close(self, serialized_metadata: str) -> None:
        self.mcap.add_metadata('rosbag2', {'serialized_metadata': serialized_metadata})
        self.mcap.finish()
        self.sink.close()


class BagWriter:
    """Write a rosbag2 bag (MCAP storage) into ``path``.

    Parameters
    ----------
    path : path-like
        Bag directory. It must not exist (or be empty) unless ``append`` is set.
    compression : str
        MCAP chunk compression: ``'none'``, ``'zstd'`` or ``'lz4'``.
    chunk_size : int
        Close a chunk when it holds this many bytes [bytes].
    flush_interval : float
        Close a chunk at the latest this long after its first message [s]; 0 disables.
    max_bag_size : int
        Split to a new file before the current one would exceed this [bytes]; 0: never.
    max_bag_duration : float
        Split when a file would span more than this [s]; 0: never.
    fsync : bool
        fsync every closed chunk (power-loss safety; costs a disk flush per chunk).
    custom_data : mapping
        ``custom_data`` of metadata.yaml (string keys and values).
    append : bool
        Continue an existing bag (after repairing it if a recording was killed): new
        files get the next split index; topics and counts carry over.
    """

    def __init__(self, path: os.PathLike | str, *, compression: str = 'none',
                 chunk_size: int = DEFAULT_CHUNK_SIZE, flush_interval: float = 1.0,
                 max_bag_size: int = 0, max_bag_duration: float = 0.0, fsync: bool = False,
                 custom_data: Mapping[str, str] | None = None, ros_distro: str = ROS_DISTRO,
                 append: bool = False):
        if compression not in COMPRESSION:
            raise ValueError(f'compression={compression!r}: must be one of none, zstd, lz4')
        if chunk_size < 1024:
            raise ValueError(f'chunk_size={chunk_size}: must be >= 1024 bytes')
        if max_bag_size and max_bag_size < 1024:
            raise ValueError(f'max_bag_size={max_bag_size}: must be 0 or >= 1024 bytes')
        if max_bag_duration < 0 or flush_interval < 0:
            raise ValueError('max_bag_duration and flush_interval must be >= 0')
        self.path = Path(path)
        self.compression = 'none' if compression == '' else compression
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self.max_bag_size = int(max_bag_size)
        self.max_bag_duration_ns = int(max_bag_duration * 1e9)
        self.fsync = bool(fsync)
        self.custom_data = dict(custom_data or {})
        self.ros_distro = ros_distro
        self.topics: dict[str, TopicInfo] = {}
        self.files: list[FileInfo] = []
        self.repaired = None
        self.disk_full = False
        """True once a message was refused for want of room (:class:`DiskFull`): the
        file can still be closed, with everything written before it."""
        self._next_index = 0
        if self.path.exists() and any(self.path.iterdir()):
            if not append:
                raise FileExistsError(f'{self.path} exists and is not empty')
            self._resume()
        self.path.mkdir(parents=True, exist_ok=True)
        self._file: _File | None = None
        self._open_file()

    # -- set-up -------------------------------------------------------------------------
    def _resume(self) -> None:
        from .metadata import topics_from_metadata
        from .repair import repair_bag
        report = repair_bag(self.path)
        self.repaired = report
        info = report.metadata
        for topic in topics_from_metadata(info):
            found = report.schemas.get(topic.type)
            topic.schema_encoding, topic.schema_text = (
                found if found is not None else schemas.message_definition(topic.type))
            self.topics[topic.name] = topic
        for entry in info.get('files') or []:
            start = int(entry['starting_time']['nanoseconds_since_epoch'])
            self.files.append(FileInfo(entry['path'], start,
                                       start + int(entry['duration']['nanoseconds']),
                                       int(entry['message_count'])))
        merged = dict(info.get('custom_data') or {})
        merged.update(self.custom_data)
        self.custom_data = merged
        self._next_index = 1 + max((file_index(f.path) for f in self.files), default=-1)

    def _open_file(self) -> None:
        name = f'{self.path.name}_{self._next_index}.mcap'
        self._next_index += 1
        self._file = _File(self.path / name, self.topics.values(), self.compression,
                           self.chunk_size, self.fsync)
        self.files.append(self._file.info)
        self._file.extra_reserve = self._closing_bytes()
        if self._file.sink.reserving:
            self._file.make_room()
        self.write_metadata()

    def add_topic(self, name: str, msgtype: str, *,
                  offered_qos_profiles: Iterable[Mapping[str, Any]] = (),
                  type_description_hash: str | None = None,
                  message_definition: tuple[str, str] | None = None,
                  serialization_format: str = 'cdr') -> TopicInfo:
        """Register a topic (idempotent for the same name and type)."""
        msgtype = schemas.full_type(msgtype)
        if name in self.topics:
            topic = self.topics[name]
            if topic.type != msgtype:
                raise ValueError(f'topic {name} is already recorded with type {topic.type}')
            return topic
        encoding, text = message_definition or schemas.message_definition(msgtype)
        topic = TopicInfo(
            name=name, type=msgtype, serialization_format=serialization_format,
            offered_qos_profiles=[dict(p) for p in offered_qos_profiles],
            type_description_hash=(schemas.type_hash(msgtype) if type_description_hash is None
                                   else type_description_hash),
            schema_encoding=encoding, schema_text=text)
        self.topics[name] = topic
        assert self._file is not None
        # what the topic adds to the closing metadata, bounded without dumping it all
        # again (PyYAML took 2-7 ms, in the loop's thread with --single-process)
        self._file.extra_reserve += 2 * _entry_bound(topic)
        self._file.add_topic(topic)
        return topic

    def _closing_bytes(self) -> int:
        """Room the closing of a file takes beyond its summary [bytes]: the rosbag2
        metadata record in it and metadata.yaml beside it (each the YAML of the
        metadata, which grows a little as the counts do)."""
        return 2 * len(dump_yaml(self.metadata())) + 4096

    # -- writing ------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time: int, publish_time: int | None = None,
              sequence: int = 0) -> None:
        """Store one serialized (CDR) message received at ``log_time`` [ns since epoch]."""
        f = self._file
        if f is None:
            raise ValueError('bag writer is closed')
        if self._must_split(f, len(data), log_time):
            self.split()
            f = self._file
        try:
            f.write(topic, data, log_time,
                    log_time if publish_time is None else publish_time, sequence,
                    step=max(self.chunk_size, RESERVE_STEP))
        except DiskFull:
            self.disk_full = True
            raise
        self.topics[topic].message_count += 1
        if self.flush_interval and f.pending and \
                time.monotonic() - f.chunk_opened >= self.flush_interval:
            f.flush()

    def _must_split(self, f: _File, size: int, log_time: int) -> bool:
        if not f.info.message_count:
            return False
        if self.max_bag_size and f.size + size + MESSAGE_OVERHEAD > self.max_bag_size:
            return True
        return bool(self.max_bag_duration_ns and
                    log_time - f.info.start_ns > self.max_bag_duration_ns)

    def tick(self) -> None:
        """Close the open chunk if it is older than ``flush_interval`` (call periodically)."""
        f = self._file
        if f is not None and f.pending and self.flush_interval and \
                time.monotonic() - f.chunk_opened >= self.flush_interval:
            f.flush()

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS now."""
        if self._file is not None:
            self._file.flush()

    def split(self) -> None:
        """Finish the current file and continue in a new one."""
        self._close_file()
        self._open_file()

    # -- metadata -----------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        """The current ``rosbag2_bagfile_information`` mapping."""
        return build_metadata(list(self.topics.values()), self.files, self.custom_data,
                              self.ros_distro)

    def write_metadata(self) -> None:
        """(Re)write metadata.yaml with the counts so far."""
        write_metadata(self.path, self.metadata())

    @property
    def message_count(self) -> int:
        """Messages written so far (all files)."""
        return sum(f.message_count for f in self.files)

    @property
    def current_file(self) -> Path | None:
        """The MCAP file being written."""
        return None if self._file is None else self._file.path

    # -- closing ------------------------------------------------------------------------
    def _close_file(self) -> None:
        f, self._file = self._file, None
        if f is None:
            return
        f.close(dump_yaml(self.metadata()))
        self.write_metadata()

    def close(self) -> dict[str, Any]:
        """Finish the open file and write the final metadata.yaml; return the metadata."""
        self._close_file()
        return self.metadata()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._file is None

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
