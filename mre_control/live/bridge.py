"""What the ``live_bridge`` node forwards, and how, without rclpy.

The bridge samples instead of following every message. A topic that a viewer watches
has a best-effort, keep-last reader of depth 1 (``/diagnostics``:
:data:`DIAGNOSTICS_DEPTH`) that nothing spins, and one timer at ``max_rate_hz`` takes
what is in each reader and forwards it. So the bridge's Python work is
``watched topics x max_rate_hz`` calls a second whatever the control rate, and the
suite pays one more best-effort reader per watched topic (its publisher writes one more
copy); a topic nobody watches has no reader at all. The middleware overwrites the
samples between two ticks (``decimated``, counted from the publisher's sequence
numbers). A viewer that cannot keep up costs nothing more: the Foxglove server keeps at
most ``message_backlog`` messages per client and drops the oldest (docs/live.md).
"""
from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Any, Callable, Mapping

from mre_control.bag import suite
from mre_control.bag.schemas import full_type, message_definition

DEFAULT_TOPICS: tuple[str, ...] = tuple(suite.TOPICS)
"""The suite's topics: state, acceleration, truth, hysteresis, force, current,
controller state and /diagnostics."""
SAMPLE_DEPTH = 1
"""Reader depth of the fixed-rate topics: only the newest sample is kept."""
DIAGNOSTICS_DEPTH = 10
"""Reader depth of /diagnostics (DiagnosticArray): each node publishes its own status
about once a second, every message is distinct, so a tick forwards all it finds."""
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'


@dataclass(frozen=True)
class ChannelSpec:
    """One forwarded topic: name, type, the schema the bags use, reader depth."""

    topic: str
    msgtype: str
    schema_name: str
    schema_encoding: str
    schema_text: str
    depth: int

    @property
    def fixed_rate(self) -> bool:
        """One publisher at a fixed rate: sequence-number gaps are decimated samples."""
        return self.msgtype != DIAGNOSTICS_TYPE


def channel_spec(topic: str, msgtype: str) -> ChannelSpec:
    """The channel of ``topic``: schema name ``pkg/msg/Type``, encoding ``ros2msg`` and
    the text with every dependency embedded, exactly what the bag writer stores
    (:func:`mre_control.bag.schemas.message_definition`)."""
    msgtype = full_type(msgtype)
    encoding, text = message_definition(msgtype)
    depth = DIAGNOSTICS_DEPTH if msgtype == DIAGNOSTICS_TYPE else SAMPLE_DEPTH
    return ChannelSpec(topic, msgtype, msgtype, encoding, text, depth)


def known_type(topic: str) -> str | None:
    """The type of a suite topic (None for others: the bridge looks them up in the
    graph)."""
    entry = suite.TOPICS.get(topic)
    return entry[0] if entry is not None else None


Take = Callable[[], 'tuple[bytes, Mapping[str, Any]] | None']
"""``() -> (cdr_bytes, info) | None``: the next sample of a reader."""
Log = Callable[[bytes, int], None]


class Forwarder:
    """Forward one topic: take up to ``depth`` samples from its reader, log each to the
    channel if a viewer is subscribed. Without a reader (``take`` None: nobody watches
    the channel) a tick does nothing.

    Parameters
    ----------
    spec : ChannelSpec
    take : callable or None
        ``() -> (cdr_bytes, info) | None``: the reader's next sample (rclpy's
        ``take_message`` with ``raw=True``; ``info`` has ``source_timestamp`` [ns] and
        ``publication_sequence_number``).
    log : callable
        ``(cdr_bytes, log_time_ns)``: the Foxglove channel's ``log``.
    has_sinks : callable
        True while at least one viewer is subscribed to the channel.
    """

    def __init__(self, spec: ChannelSpec, take: Take | None, log: Log,
                 has_sinks: Callable[[], bool]):
        self.spec = spec
        self.take = take
        self.log = log
        self.has_sinks = has_sinks
        self.taken = 0          # samples taken from the reader
        self.forwarded = 0      # samples logged to the channel (a viewer was there)
        self.decimated = 0      # samples published but overwritten between ticks
        self.bytes = 0
        self._last_seq: int | None = None

    def attach(self, take: Take | None) -> None:
        """Take from a new reader (None: no reader); sequence gaps restart."""
        self.take = take
        self._last_seq = None

    def tick(self) -> int:
        """Take and forward what the reader holds (at most ``depth`` samples); return
        how many were taken."""
        n = 0
        if self.take is None:
            return 0
        while n < self.spec.depth:
            got = self.take()
            if got is None:
                break
            data, info = got
            n += 1
            self.taken += 1
            seq = info.get('publication_sequence_number') if info else None
            if self.spec.fixed_rate and isinstance(seq, int):
                if self._last_seq is not None and seq > self._last_seq + 1:
                    self.decimated += seq - self._last_seq - 1
                self._last_seq = seq
            if self.has_sinks():
                stamp = (info.get('source_timestamp') if info else None) or time.time_ns()
                self.log(bytes(data), int(stamp))
                self.forwarded += 1
                self.bytes += len(data)
        return n

    def stats(self) -> dict[str, int]:
        return {'taken': self.taken, 'forwarded': self.forwarded,
                'decimated': self.decimated, 'bytes': self.bytes}
