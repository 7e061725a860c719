"""``bag_recorder``: record topics into a rosbag2 bag with MCAP storage.

Like ``ros2 bag record -a -s mcap`` (or with a topic list): raw subscriptions store the
exact CDR bytes; each topic is subscribed with a QoS compatible with all its publishers
(reliable only if every publisher is reliable, transient-local only if every one is, as
rosbag2's ``adapt_request_to_offers``), and the publishers' offered QoS profiles go into
metadata.yaml and the MCAP channel metadata. New topics are discovered every
``discovery_period``; the suite's own topics can be subscribed before their publishers
appear (``subscribe_early``), so a run's first samples are not lost to discovery; with
``state_after_nodes`` the state comes last, once those nodes' writers know the other
readers (docs/reliability.md, "Start-up").

Drops: ``received`` counts callbacks, ``stored`` messages written; a write error counts
as ``dropped``; on the suite's fixed-rate topics (``gap_topics``) a gap in the header
stamps counts as ``missing`` samples, which also catches what a full subscription queue
overwrote. All of them, per topic, go to /diagnostics at about 1 Hz. ``lost`` (DDS
message-lost events) stays 0: with those events registered, a starved recorder (the
loop under ``--rt-priority``) hung in the EventsExecutor's ``take_data`` of the event
handler (py-spy), ignored SIGINT and SIGTERM and was killed after 10 s, in 1 of 3 runs
(``mre bench --suite``: 3 of 3); without them, 0 of 6.

Transport: with ``MRE_TRANSPORT=native`` the topics are taken as CDR bytes in C and
written from the node's control-path thread (:mod:`mre_control.ros.control_path`),
not through rclpy's executor; the bytes are the same. Alone in its process it takes
them in batches (``batch_period``); each message's log time is the middleware's receive
time and its publish time the send time (as rosbag2 records them), and each round's
messages are written in log-time order. On rclpy, and with ``use_sim_time``, both are
the node clock's time when the message is handled.

Crash safety: closed chunks reach the OS at once and a chunk is closed at least every
``flush_interval`` seconds, so SIGKILL loses at most that much. Started again on the same
``bag_path``, the recorder repairs the bag (see ``mre bag repair``) and continues it in a
new split file. SIGINT/SIGTERM close the bag cleanly: they end the spin loop (they are
not raised inside a callback, which could stop a chunk half-written), then the bag is
closed; a second signal interrupts the closing.
"""
from __future__ import annotations

from collections import Counter
from datetime import datetime
import importlib
import re
import struct
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mre_control.bag import suite
from mre_control.bag.files import disk_full
from mre_control.bag.schemas import full_type, qos_from_rclpy
from mre_control.bag.writer import BagWriter
from mre_control.ros.control_path.path import ControlPathNode
from mre_control.ros.diagnostics import StatusMessage
from mre_control.ros.topics import command_qos

_STAMP = struct.Struct('<iI')
GAP_TOPICS = [t for t in suite.TOPICS if t != suite.DIAGNOSTICS]
"""Fixed-rate stamped topics whose stamp gaps count as missing samples by default."""
COMMAND_TOPICS = (suite.FORCE, suite.CURRENT, suite.CONTROLLER_STATE)
"""The suite's topics published with :func:`command_qos` (``MRE_COMMAND_RELIABILITY``)."""
MAX_BAG_DURATION = 300.0
"""Default split [s]: a file per 5 minutes of recording (about 200 MB at the suite's 1 kHz).
The MCAP writer keeps every closed chunk's index until its file closes, and that grew a
single-file recording by 3.5 MB/hour (docs/benchmarks.md, "Long runs")."""


def _descriptor(text: str, read_only: bool = True, lo: float | None = None,
                hi: float | None = None, integer: bool = False) -> ParameterDescriptor:
    d = ParameterDescriptor(description=text, read_only=read_only)
    if lo is not None and integer:
        d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    elif lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                     step=0.0)]
    return d


def message_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Type``."""
    pkg, kind, name = full_type(msgtype).split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def request_qos(offers: list[Any], depth: int) -> QoSProfile:
    """A subscription QoS that matches every offered profile (rosbag2's rule)."""
    reliable = bool(offers) and all(
        int(o.reliability) == int(ReliabilityPolicy.RELIABLE) for o in offers)
    transient = bool(offers) and all(
        int(o.durability) == int(DurabilityPolicy.TRANSIENT_LOCAL) for o in offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                                  else DurabilityPolicy.VOLATILE))


class _Topic:
    __slots__ = ('name', 'type', 'sub', 'received', 'stored', 'dropped', 'lost', 'offers',
                 'reliable', 'registered', 'track_gaps', 'last_stamp', 'min_delta', 'gaps',
                 'reordered', 'not_recorded')

    def __init__(self, name: str, msgtype: str):
        self.name = name
        self.type = msgtype
        self.sub = None
        self.received = self.stored = self.dropped = self.lost = self.not_recorded = 0
        self.offers: list[dict[str, Any]] = []
        self.reliable = False
        self.registered = False
        self.track_gaps = False
        self.last_stamp = -1
        self.min_delta = 0
        # stamp steps longer than 1.5 the shortest seen, by length [ns] -> how often: the
        # suite's stamps lie on a grid, so this stays a few entries (a list of every gap
        # grew 0.5 MB/min in a 10-minute soak with many missed periods)
        self.gaps: Counter[int] = Counter()
        self.reordered = 0

    def note_stamp(self, data: bytes) -> None:
        """Follow the header stamp (the first field: CDR bytes 4..12, little endian)."""
        if len(data) < 12 or data[1] != 1:
            return
        sec, nsec = _STAMP.unpack_from(data, 4)
        stamp = sec * 1_000_000_000 + nsec
        delta = stamp - self.last_stamp
        if self.last_stamp >= 0:
            if delta <= 0:
                self.reordered += 1
            else:
                if not self.min_delta or delta < self.min_delta:
                    self.min_delta = delta
                if 2 * delta > 3 * self.min_delta:
                    self.gaps[delta] += 1
        if delta > 0 or self.last_stamp < 0:
            self.last_stamp = stamp

    @property
    def missing(self) -> int:
        """Samples missing from a fixed-rate stamped stream (stamp gaps)."""
        if not self.min_delta:
            return 0
        return sum(n * max(0, round(d / self.min_delta) - 1) for d, n in self.gaps.items()
                   if 2 * d > 3 * self.min_delta)


class BagRecorder(ControlPathNode):
    """Records topics to a rosbag2/MCAP bag; see the module doc."""

    stops_last = True
    """Beside other nodes in one process, it stops after their ``on_shutdown`` (run_nodes),
    so the driver's fail-safe current is recorded."""

    def stop_control_path(self) -> None:
        """Record what the readers hold, then stop them."""
        if not self._closed:
            self.path.drain()
        super().stop_control_path()

    def __init__(self, **kwargs: Any):
        super().__init__('bag_recorder', **kwargs)
        p = self._declare()
        path = p['bag_path'] or datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        custom = {}
        for item in p['custom_data']:
            key, sep, value = item.partition('=')
            if not sep:
                raise ValueError(f'custom_data entry {item!r}: must be key=value')
            custom[key] = value
        self.writer = BagWriter(
            path, compression=p['compression'], chunk_size=p['chunk_size'],
            flush_interval=p['flush_interval'], max_bag_size=p['max_bag_size'],
            max_bag_duration=p['max_bag_duration'], fsync=p['fsync'], custom_data=custom,
            append=True)
        if self.writer.repaired is not None:
            self.get_logger().warn(
                f'continuing an existing bag: {self.writer.repaired.summary()}')
        self.params = p
        self.topics: dict[str, _Topic] = {}
        self._pending: list[tuple[int, int, _Topic, bytes]] = []
        self.path.after_round(self._write_pending)
        self._exclude = [re.compile(x) for x in p['exclude_regex'] if x]
        self._include = [re.compile(x) for x in p['regex'] if x]
        self._now: Callable[[], int] = (
            (lambda: self.get_clock().now().nanoseconds) if p['use_sim_time'] else time.time_ns)
        self._closed = False
        self.disk_full: str | None = None   # the line that says so, once the disk is full
        self.exit_code = 0
        self._first_state: int | None = None    # header stamps of the state stored [ns]
        self._last_state = 0
        self._diag_pub = self.create_publisher(DiagnosticArray, suite.DIAGNOSTICS, 10)
        self._diag_message = StatusMessage(self.get_fully_qualified_name())
        # Nodes to hear on /diagnostics before the state is subscribed (see the parameter)
        self.unheard = set(p['state_after_nodes']) if self._selected(suite.STATE) else set()
        self._hold_deadline = time.monotonic() + p['state_hold_timeout']
        if p['subscribe_early']:
            for name in p['topics']:
                if name in suite.ALL_TOPICS and not (name == suite.STATE and self.unheard):
                    self._subscribe(name, suite.ALL_TOPICS[name][0], [], early=True)
        self._heard_sub = None
        if self.unheard:       # announced after the readers above: see the parameter
            self._heard_sub = self.create_subscription(DiagnosticArray, suite.DIAGNOSTICS,
                                                       self._on_heard, 50)
            self._hold_timer = self.create_timer(0.1, self._hold_expired)
        self.discover()
        # (between samples: beside the loop in one process, they wait for its period)
        self.create_timer(p['discovery_period'], self.discover, between_samples=True)
        self.create_timer(0.1, self.writer.tick, between_samples=True)
        if p['diagnostics_period'] > 0:
            self.create_timer(p['diagnostics_period'], self.publish_diagnostics,
                              between_samples=True)
        self.path.take_in_batches(round(p['batch_period'] * 1e9))
        self.path.start()
        what = ', '.join(p['topics'] + [f're:{r}' for r in p['regex']]) or 'all'
        self.get_logger().info(f'recording into {self.writer.path} '
                               f'(compression {p["compression"]}, topics: {what})')

    # -- parameters ---------------------------------------------------------------------
    def _declare(self) -> dict[str, Any]:
        specs = [
            ('bag_path', '', 'Bag directory; empty: rosbag2_YYYY_MM_DD-HH_MM_SS in the '
             'working directory. An existing bag is repaired and continued.'),
            ('topics', Parameter.Type.STRING_ARRAY, 'Topics to record; empty: all (like '
             'ros2 bag record -a).'),
            ('regex', Parameter.Type.STRING_ARRAY, 'Also record topics matching any of '
             'these regular expressions.'),
            ('exclude_regex', Parameter.Type.STRING_ARRAY, 'Never record topics matching '
             'any of these regular expressions.'),
            ('include_hidden', False, 'Record hidden topics (a path element starting with '
             '_) as well.'),
            ('subscribe_early', True, 'Subscribe to listed suite topics at start, before '
             'their publishers are discovered (sensor topics best effort, commands '
             'reliable).'),
            ('subscribe_reliable', False, 'Make the early subscriptions reliable for '
             'every topic: a lockstep run offers reliable sensor topics, and a reliable '
             'reader then loses nothing on a loaded machine (a reliable reader does not '
             'match a best-effort writer: real-time runs leave it off).'),
            ('state_after_nodes', Parameter.Type.STRING_ARRAY, 'Subscribe to the state '
             f'({suite.STATE}) only once each of these nodes has been heard on /diagnostics '
             '(mre run: the loop nodes). The plant starts when its state subscribers have '
             'matched; a node heard here has processed this recorder\'s reader '
             'announcements (the /diagnostics reader is announced after the others), so '
             'its writers send to them from the first sample. Empty: at once.'),
            ('state_hold_timeout', 10.0, 'Subscribe to the state anyway after waiting this '
             'long for state_after_nodes [s].', (0.0, 3600.0)),
            ('discovery_period', 0.2, 'Look for new topics and publishers every ... [s].',
             (0.01, 60.0)),
            ('qos_depth', 1000, 'History depth of the recording subscriptions [messages].',
             (1, 100000)),
            ('batch_period', 0.005, 'Alone in its process on the native transport, take '
             'the messages in batches, waiting this long after each [s]: a wake-up per '
             'message cost a fifth of a core at the suite\'s 7000 messages/s. Log times '
             'stay the middleware\'s receive times (publish times its send times), so '
             'the bag does not show the batching. 0: each message at once.',
             (0.0, 1.0)),
            ('compression', 'none', 'MCAP chunk compression: none, zstd or lz4.'),
            ('chunk_size', 768 * 1024, 'MCAP chunk size [bytes].', (1024, 1 << 30)),
            ('flush_interval', 1.0, 'Close and write the open chunk at least this often '
             '[s]: the most a SIGKILL can lose (0: only by size).', (0.0, 3600.0)),
            ('max_bag_size', 0, 'Split the bag before a file exceeds this [bytes]; 0: '
             'never.', (0, 1 << 62)),
            ('max_bag_duration', MAX_BAG_DURATION, 'Split the bag when a file spans '
             'more than this [s]; 0: never. Each closed file frees its MCAP index (about '
             '1 kB a chunk, a chunk a second), which keeps the recorder\'s memory flat on '
             'long runs; shorter runs stay one file.', (0.0, 1e9)),
            ('fsync', False, 'fsync every written chunk (survives power loss).'),
            ('custom_data', Parameter.Type.STRING_ARRAY, 'key=value entries for '
             'metadata.yaml custom_data.'),
            ('diagnostics_period', 1.0, 'Publish /diagnostics every ... [s]; 0: never.',
             (0.0, 3600.0)),
            ('gap_topics', GAP_TOPICS, 'Fixed-rate stamped topics: a gap in their header '
             'stamps counts as missing samples in /diagnostics.'),
        ]
        out: dict[str, Any] = {}
        for spec in specs:
            name, default, text = spec[:3]
            rng = spec[3] if len(spec) > 3 else (None, None)
            integer = isinstance(default, int) and not isinstance(default, bool)
            self.declare_parameter(name, default,
                                   _descriptor(text, True, rng[0], rng[1], integer))
            try:
                value = self.get_parameter(name).value
            except ParameterUninitializedException:
                value = None
            out[name] = [] if value is None and isinstance(default, Parameter.Type) else value
        if out['compression'] not in ('none', 'zstd', 'lz4'):
            raise ValueError(f'compression={out["compression"]!r}: must be none, zstd or lz4')
        out['use_sim_time'] = bool(self.get_parameter('use_sim_time').value)
        return out

    # -- discovery ----------------------------------------------------------------------
    def _selected(self, name: str) -> bool:
        if any(r.search(name) for r in self._exclude):
            return False
        if not self.params['include_hidden'] and any(
                part.startswith('_') for part in name.split('/')):
            return False
        listed = self.params['topics']
        if not listed and not self._include:
            return True
        return name in listed or any(r.search(name) for r in self._include)

    def _on_heard(self, msg: DiagnosticArray) -> None:
        if self.unheard:
            self.unheard -= {st.name.lstrip('/') for st in msg.status}
            if not self.unheard:
                self._release_state('every node of state_after_nodes heard')

    def _hold_expired(self) -> None:
        if self.unheard and time.monotonic() >= self._hold_deadline:
            self.get_logger().warn(f'state_hold_timeout: {sorted(self.unheard)} not heard '
                                   'on /diagnostics')
            self.unheard = set()
            self._release_state('state_hold_timeout')
        if not self.unheard:   # done listening: each DiagnosticArray taken cost 0.3-2 ms
            self._hold_timer.cancel()
            if self._heard_sub is not None:
                self.destroy_subscription(self._heard_sub)
                self._heard_sub = None

    def _release_state(self, why: str) -> None:
        """Subscribe to the state now (early, if the others were; else discover() will)."""
        self.get_logger().info(f'{why}: subscribing to {suite.STATE}')
        if self.params['subscribe_early'] and suite.STATE in self.params['topics'] \
                and suite.STATE not in self.topics and not self._closed:
            self._subscribe(suite.STATE, suite.TOPICS[suite.STATE][0], [], early=True)

    def discover(self) -> None:
        """Subscribe to new matching topics that have publishers, and register the early
        subscriptions whose publishers have appeared (before their first message: the
        registration cost 1-10 ms a topic, on the loop's thread where the recorder
        shares the loop's process, and the suite's publishers exist before the loop
        starts)."""
        if self._closed:
            return
        for topic in self.topics.values():
            if not topic.registered and self.disk_full is None \
                    and self.count_publishers(topic.name):
                try:
                    self._register(topic)
                except OSError:        # no room: the first message says so (_store)
                    pass
        for name, types in self.get_topic_names_and_types():
            if name in self.topics or not types or not self._selected(name) or (
                    name == suite.STATE and self.unheard):
                continue
            infos = self.get_publishers_info_by_topic(name)
            if infos:
                self._subscribe(name, types[0], infos)

    def _register(self, topic: _Topic) -> None:
        """Add the topic to the bag with its publishers' offered QoS (as rosbag2, the
        profiles known when recording starts; metadata.yaml and the MCAP channel then
        agree, which rosbags checks)."""
        infos = self.get_publishers_info_by_topic(topic.name)
        topic.offers = [qos_from_rclpy(i.qos_profile) for i in infos]
        type_hash = None
        if infos and getattr(infos[0], 'topic_type_hash', None) is not None:
            type_hash = str(infos[0].topic_type_hash)
        self.writer.add_topic(topic.name, topic.type, offered_qos_profiles=topic.offers,
                              type_description_hash=type_hash)
        topic.registered = True

    def _subscribe(self, name: str, msgtype: str, infos: list[Any], early: bool = False
                   ) -> None:
        try:
            cls = message_class(msgtype)
        except (ImportError, AttributeError, ValueError) as exc:
            self.get_logger().warn(f'not recording {name}: type {msgtype} unknown ({exc})',
                                   once=True)
            return
        depth = self.params['qos_depth']
        if early:
            offered = suite.ALL_TOPICS[name][1]['reliability'] == 'reliable'
            if name in COMMAND_TOPICS:    # as the nodes publish them (command_qos)
                offered = command_qos().reliability == ReliabilityPolicy.RELIABLE
            reliable = offered or self.params['subscribe_reliable']
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                             reliability=(ReliabilityPolicy.RELIABLE if reliable
                                          else ReliabilityPolicy.BEST_EFFORT),
                             durability=DurabilityPolicy.VOLATILE)
        else:
            qos = request_qos([i.qos_profile for i in infos], depth)
        topic = _Topic(name, full_type(msgtype))
        topic.reliable = qos.reliability == ReliabilityPolicy.RELIABLE
        if not early:
            self._register(topic)
        now, pending = self._now, self._pending
        wall = not self.params['use_sim_time']
        topic.track_gaps = name in self.params['gap_topics']

        def on_message(item: tuple[bytes, int, int], topic: _Topic = topic) -> None:
            data, sent, received = item
            # as rosbag2: log time = receive time, publish time = send time (the
            # middleware's, on the system clock; else this node's clock now)
            stamp = received if received > 0 and wall else now()
            topic.received += 1
            if topic.track_gaps:
                topic.note_stamp(data)
            # written after the round (path.after_round), in log-time order
            pending.append((stamp, sent if sent > 0 and wall else stamp, topic, data))

        # (no message-lost event callbacks: see the module doc; not critical: beside the
        # loop in one process, the loop's messages are served first)
        topic.sub = self.path.subscription(cls, name, on_message, qos, raw=True,
                                          critical=False, timed=True)
        self.topics[name] = topic
        self.get_logger().info(
            f'recording {name} [{topic.type}] '
            f'{"reliable" if topic.reliable else "best effort"}, depth {depth}'
            f'{" (subscribed before its publishers)" if early else ""}')

    def _store(self, message: tuple[int, int, _Topic, bytes]) -> None:
        log_time, publish_time, topic, data = message
        if self.disk_full is not None:
            topic.not_recorded += 1
            return
        try:
            if not topic.registered:     # first message of an early subscription
                self._register(topic)
            self.writer.write(topic.name, data, log_time, publish_time=publish_time)
        except OSError as exc:
            if not disk_full(exc):
                topic.dropped += 1
                return
            topic.not_recorded += 1
            self._on_disk_full(exc)
            return
        except Exception:  # noqa: BLE001 - count it, keep recording the rest
            topic.dropped += 1
            return
        topic.stored += 1
        if topic.name == suite.STATE and len(data) >= 12:
            sec, nsec = _STAMP.unpack_from(data, 4)
            stamp = sec * 1_000_000_000 + nsec
            if self._first_state is None:
                self._first_state = stamp
            self._last_state = stamp

    def _on_disk_full(self, exc: OSError) -> None:
        """Stop recording for good: close the bag with everything written so far (the
        writer kept room for that), say so once, report it on /diagnostics, exit 1 at
        the end. The subscriptions stay, their messages are counted (not_recorded)."""
        stored = self.writer.message_count
        try:
            self.writer.close()
            closed = 'closed'
        except OSError as err:        # (a file system that cannot reserve room)
            closed = f'not closed ({err.strerror}: mre bag repair recovers it)'
        until = ''
        if self._first_state is not None:
            span = (self._last_state - self._first_state) / 1e9
            until = f'; the bag holds everything up to t={span:.3f} s of {suite.STATE}'

        self.disk_full = (f'disk full at {exc.filename or self.writer.path} after '
                          f'{stored} messages{until}; bag {closed}')
        self.exit_code = 1
        self.get_logger().error(self.disk_full)

    def _write_pending(self) -> None:
        """After a round (``path.after_round``): what the readers gave, in log-time
        order (a round takes each topic's messages in turn), so the file stays in
        log-time order."""
        if self._pending:
            pending = sorted(self._pending, key=lambda m: m[0])
            self._pending.clear()
            for message in pending:
                self._store(message)

    # -- diagnostics --------------------------------------------------------------------
    def stats(self) -> dict[str, dict[str, int]]:
        """Per topic: received, stored, dropped (write errors), lost (middleware
        message-lost events), missing (stamp gaps of a fixed-rate topic), reordered."""
        return {n: {'received': t.received, 'stored': t.stored, 'dropped': t.dropped,
                    'lost': t.lost, 'missing': t.missing, 'reordered': t.reordered}
                for n, t in self.topics.items()}

    def publish_diagnostics(self) -> None:
        if self._closed:
            return
        values = {'bag': str(self.writer.path), 'file': str(self.writer.current_file),
                  'topics': str(len(self.topics)),
                  'stored': str(self.writer.message_count)}
        totals = {'dropped': 0, 'lost': 0, 'missing': 0}
        for name, st in self.stats().items():
            values[f'{name} received'] = str(st['received'])
            values[f'{name} stored'] = str(st['stored'])
            for key in totals:
                if st[key]:
                    values[f'{name} {key}'] = str(st[key])
                totals[key] += st[key]
        values.update({k: str(v) for k, v in totals.items()})
        level, message = DiagnosticStatus.OK, 'recording'
        if any(totals.values()):
            level = DiagnosticStatus.WARN
            message = ', '.join(f'{k}={v}' for k, v in totals.items() if v)
        if self.disk_full is not None:
            level, message = DiagnosticStatus.ERROR, self.disk_full
            values['disk_full'] = 'true'
            values['not_recorded'] = str(sum(t.not_recorded for t in self.topics.values()))
        self._diag_pub.publish(self._diag_message.cdr(self, level, message, values))

    # -- shutdown -----------------------------------------------------------------------
    def close(self) -> dict[str, Any]:
        """Stop recording and close the bag (idempotent); return its metadata."""
        if not self._closed:
            self.path.drain()               # what the readers hold goes in the bag too
            self._closed = True
            self.path.stop()                # the native readers, if any, go with it
            for t in self.topics.values():
                if t.sub is not None:
                    self.destroy_subscription(t.sub)     # (False for a native reader)
                    t.sub = None
                if not t.registered and self.disk_full is None:   # early, no message
                    try:
                        self._register(t)
                    except Exception:  # noqa: BLE001 - the context may be gone already
                        self.writer.add_topic(t.name, t.type)
            if self.disk_full is None:
                self.writer.close()
            total = sum(t.stored for t in self.topics.values())
            self.get_logger().info(f'closed {self.writer.path}: {total} messages stored')
        return self.writer.metadata()

    on_shutdown = close

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``bag_recorder``."""
    from mre_control.ros.process import run_nodes
    # stop_hooks: a signal ends the spin loop and close() runs after it. With rclpy's
    # own handlers, SIGINT raised KeyboardInterrupt inside the chunk-flush timer's
    # os.write and left a bag whose index rosbags could not read (a fresh-clone test run).
    return run_nodes([BagRecorder], args=args, stop_hooks=True, background=True)


if __name__ == '__main__':
    raise SystemExit(main())
