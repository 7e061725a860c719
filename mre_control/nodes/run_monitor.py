"""mre_run_monitor: the node ``mre run`` keeps in its own process for the nodes'
/diagnostics and, when the run is not recorded, its time series (the columns of `mre
simulate`'s timeseries.csv).

With ``collect=False`` (a recorded run) it subscribes to /diagnostics only: the time
series is read from the bag after the run (:func:`mre_control.bag.samples.bag_samples`),
so the monitor adds no subscriber to the loop's topics (at 1 kHz it cost a third of a
core on the two the loop shares).

With ``collect=True`` it subscribes to every topic of the loop except the state first,
then to /diagnostics; once those inputs have publishers and every node of ``producers``
has been heard on /diagnostics, it subscribes to the state too, so the plant (which
waits for its state subscribers) starts only when the monitor can see every message of
sample 0. Both halves are needed: a matched publisher tells that this reader knows the
writer, not that the writer knows this reader (discovery is learnt on each side
separately, and a loaded lockstep run once lost the first 67 commands and currents that
way). A node's diagnostics reaching the monitor show that its participant has processed
the monitor's reader announcements up to the /diagnostics reader, which come in order
after the input readers, so its writers send to them too.
With ``rig`` (a run with rig sensors) the state is the plant's truth on
/mre/state_truth and /mre/state is read as the estimate (``estimate``: give it a sink
made with ``rig=True``, whose rows carry it).
Messages are taken as CDR bytes (raw readers of the node's control path: on the native
transport a thread in C takes them in batches, :data:`BATCH_PERIOD`, with no rclpy
message made), read with the nodes' fixed layouts
(:class:`~mre_control.bag.samples.FixedLayout`, any other layout deserialized) and go to
a :class:`~mre_control.bag.stream.RowAssembler`, which writes the rows out as they
complete (``mre run`` gives it the timeseries.csv writer): nothing of the run is kept
but the last few seconds. A repeated stamp (a lockstep re-send) keeps the first. Its
readers keep a deep history (``depth``, 10000 samples), so a burst the monitor cannot
follow at once (a lockstep run in one process steps at several kHz) waits in the reader
queue instead of being dropped.
"""
from __future__ import annotations

from typing import Any, Callable, Iterable

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, JointState

from mre_control.bag.samples import TOPIC_COLUMNS, suite_layouts
from mre_control.bag.stream import RowAssembler, TimeseriesWriter
from mre_control.nodes.specs import MONITOR_NODE
from mre_control.ros.control_path.path import ControlPathNode
from mre_control.ros.guard import read_state
from mre_control.ros.stamps import stamp_to_ns
from mre_control.ros.topics import TOPICS, command_qos, sensor_qos

BATCH_PERIOD = 0.005
"""Seconds the native readers let messages gather between takes (as the recorder's
``batch_period``): a wake-up per message is what made the monitor cost most."""


def _read_estimate(msg: Any) -> tuple | None:
    """``(xs, vs, xu, vu)`` of the estimator's /mre/state (rig sensors), or None."""
    state = read_state(msg)
    return None if state is None else state[:4]


def _decoders() -> dict[str, Callable[[Any], tuple | None]]:
    """Store key -> the values of a deserialized message (None: malformed, skipped)."""
    n_cs = len(TOPIC_COLUMNS['controller_state'])
    return {
        'state': read_state,
        'estimate': _read_estimate,
        'accel': lambda m: (m.linear_acceleration.z,),
        'truth': lambda m: (m.position[0], m.position[1]) if len(m.position) >= 2 else None,
        'hysteresis': lambda m: (m.wrench.force.z,),
        'force': lambda m: (m.wrench.force.z,),
        'current': lambda m: (m.effort[0],) if len(m.effort) else None,
        'controller_state': lambda m: (tuple(m.position) if len(m.position) == n_cs
                                       else None),
    }


class RunMonitorNode(ControlPathNode):
    """Collects the run's /diagnostics (and, with ``collect``, its samples into
    ``sink``, a :class:`~mre_control.bag.stream.TimeseriesWriter`; by default one that
    keeps the figures only); see the module doc."""

    def __init__(self, rate_hz: float = 1000.0, depth: int = 10000, lockstep: bool = False,
                 collect: bool = True, producers: Iterable[str] = (), sink: Any = None,
                 rig: bool = False,
                 **kwargs: Any):
        super().__init__(MONITOR_NODE, **kwargs)
        self.rig = rig     # the truth on /mre/state_truth, the estimate on /mre/state
        self.rate_hz = rate_hz
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.depth = depth
        self.lockstep = lockstep
        self.collect = collect
        self.producers = frozenset(producers)
        self.inputs: list[Any] = []
        self.state_sub = None
        self.received = {key: 0 for key in TOPIC_COLUMNS}
        self.assembler: RowAssembler | None = None
        self.sink: Any = None
        self._layouts = suite_layouts()
        self._decode = _decoders()
        self.path.take_in_batches(round(BATCH_PERIOD * 1e9))
        if collect:
            self._start(sink)
        self.diagnostics_sub = self.create_subscription(
            DiagnosticArray, TOPICS['diagnostics'], self._on_diagnostics, 50)

    def _start(self, sink: Any) -> None:
        self.sink = (sink if sink is not None
                     else TimeseriesWriter(None, self.rate_hz, rig=self.rig))
        self.assembler = RowAssembler(self.rate_hz, self.sink)
        self._subscribe_inputs()

    def start_collecting(self, sink: Any) -> None:
        """Collect into ``sink`` from now on (the recorder died: the rest of the run
        comes from here)."""
        if not self.collect:
            self.collect = True
            with self.path.lock:
                self._start(sink)
            self.subscribe_state()

    def _reader(self, key: str, cls: Any, qos: Any, topic: str | None = None) -> Any:
        """A raw reader of ``topic`` (the key's own by default) into the assembler."""
        layout, picks = self._layouts[key]
        decode = self._decode[key]
        received = self.received

        def on_message(data: bytes) -> None:
            received[key] += 1
            fast = layout.read(data)
            if fast is not None:
                stamp, slots = fast
                self.assembler.add(key, stamp, [slots[i] for i in picks])
                return
            msg = deserialize_message(data, cls)
            values = decode(msg)
            if values is not None:
                self.assembler.add(key, stamp_to_ns(msg.header.stamp), values)
        sub = self.path.subscription(cls, topic or TOPICS[key], on_message, qos, raw=True,
                                     critical=False)
        self.path.start()
        return sub

    def _subscribe_inputs(self) -> None:
        sq = sensor_qos(self.depth, reliable=self.lockstep)
        cq = command_qos(self.depth)
        self.inputs += [
            self._reader('accel', Imu, sq), self._reader('truth', JointState, sq),
            self._reader('hysteresis', WrenchStamped, sq),
            self._reader('force', WrenchStamped, cq), self._reader('current', JointState, cq),
            self._reader('controller_state', JointState, cq),
        ]
        if self.rig:
            self.inputs.append(self._reader('estimate', JointState, sq, TOPICS['state']))

    def inputs_matched(self) -> bool:
        """True when every loop topic but the state has a matched publisher and every
        producer has been heard on /diagnostics (always, without ``collect``: the
        recorder then waits for them)."""
        if not self.collect:
            return True
        return (all(s.get_publisher_count() > 0 for s in self.inputs)
                and self.producers <= self.diagnostics.keys())

    def subscribe_state(self) -> None:
        """Subscribe to the state (the last subscription the plant waits for)."""
        if self.state_sub is None and self.collect:
            self.state_sub = self._reader('state', JointState,
                                          sensor_qos(self.depth, reliable=self.lockstep),
                                          TOPICS['state_truth' if self.rig else 'state'])

    @property
    def waiting_for_inputs(self) -> bool:
        """True until the state subscription is made (never without ``collect``)."""
        return self.collect and self.state_sub is None

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diagnostics[status.name.lstrip('/')] = {
                'level': int.from_bytes(status.level, 'little') if isinstance(
                    status.level, bytes) else int(status.level),
                'message': status.message, **{kv.key: kv.value for kv in status.values}}

    # -- results ------------------------------------------------------------------------
    @property
    def samples(self) -> int:
        """State samples so far: received (``collect``), else the plant's last report."""
        if self.collect:
            return self.received['state']
        try:
            return int(self.diagnostics.get('plant_simulator', {}).get('sample', 0))
        except (TypeError, ValueError):
            return 0

    def finish(self) -> None:
        """Take what the readers still hold, stop them and hand on every row held (the
        run is over; call once, before the node is destroyed)."""
        self.path.drain()
        self.path.stop()
        with self.path.lock:
            if self.assembler is not None:
                self.assembler.finish()
