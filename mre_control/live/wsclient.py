"""A small Foxglove WebSocket client on the standard library (RFC 6455, no extensions).

Enough of the protocol to check a live server from tests, benchmarks and scripts
without the Foxglove app: the handshake with a Foxglove subprotocol, the server's JSON
messages (``serverInfo``, ``advertise``, ``unadvertise``, ``status``), ``subscribe`` /
``unsubscribe``, and binary Message Data frames (opcode 0x01: uint32 subscription id,
uint64 log time [ns], payload; little endian). Pings are answered. No TLS, no
compression; one thread.

Example::

    with FoxgloveClient('127.0.0.1', 8765) as client:
        client.wait_for_channels(['/mre/state'])
        client.subscribe('/mre/state')
        for msg in client.messages(duration=1.0):
            print(msg.topic, msg.log_time, len(msg.data))
"""
from __future__ import annotations

import base64
from dataclasses import dataclass
import hashlib
import json
import os
import socket
import struct
import time
from typing import Any, Iterable, Iterator

SUBPROTOCOLS = ('foxglove.sdk.v1', 'foxglove.websocket.v1')
"""Offered in this order; the Foxglove SDK 0.30 server accepts ``foxglove.sdk.v1``."""
_GUID = '258EAFA5-E914-47DA-95CA-C5AB0DC85B11'
_OP_CONT, _OP_TEXT, _OP_BIN, _OP_CLOSE, _OP_PING, _OP_PONG = 0x0, 0x1, 0x2, 0x8, 0x9, 0xA
_MESSAGE_DATA = 0x01
_HEAD = struct.Struct('<BIQ')


class ProtocolError(RuntimeError):
    """The server broke the WebSocket or the Foxglove protocol."""


@dataclass(frozen=True)
class Message:
    """One Message Data frame: the channel's topic, the log time [ns] and the payload."""

    topic: str
    channel_id: int
    subscription_id: int
    log_time: int
    data: bytes


class FoxgloveClient:
    """Connect to a Foxglove WebSocket server; see the module doc.

    Parameters
    ----------
    host, port : str, int
        The server.
    timeout : float
        Connect and handshake timeout [s].
    rcvbuf : int or None
        Socket receive buffer [bytes] (small values make a slow client cheaply).
    subprotocols : iterable of str
        Offered subprotocols, in order of preference.
    """

    def __init__(self, host: str = '127.0.0.1', port: int = 8765, timeout: float = 5.0,
                 rcvbuf: int | None = None, subprotocols: Iterable[str] = SUBPROTOCOLS):
        self.host, self.port = host, int(port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf))
        self.sock.settimeout(timeout)
        self.sock.connect((host, self.port))
        self._buf = bytearray()
        self.subprotocol = self._handshake(list(subprotocols))
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.status: list[dict[str, Any]] = []
        self._subs: dict[int, int] = {}        # subscription id -> channel id
        self._next_sub = 1
        self.closed = False

    # -- WebSocket layer ----------------------------------------------------------------
    def _handshake(self, subprotocols: list[str]) -> str:
        key = base64.b64encode(os.urandom(16)).decode()
        request = (f'GET / HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n'
                   'Upgrade: websocket\r\nConnection: Upgrade\r\n'
                   f'Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n'
                   f'Sec-WebSocket-Protocol: {", ".join(subprotocols)}\r\n\r\n')
        self.sock.sendall(request.encode())
        while b'\r\n\r\n' not in self._buf:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ProtocolError('connection closed during the handshake')
            self._buf += chunk
        head, _, rest = bytes(self._buf).partition(b'\r\n\r\n')
        self._buf = bytearray(rest)
        lines = head.decode('latin-1').split('\r\n')
        if len(lines[0].split()) < 2 or lines[0].split()[1] != '101':
            raise ProtocolError(f'handshake refused: {lines[0]!r}')
        headers = {k.strip().lower(): v.strip() for k, _, v in
                   (line.partition(':') for line in lines[1:])}
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        if headers.get('sec-websocket-accept') != accept:
            raise ProtocolError('bad Sec-WebSocket-Accept')
        chosen = headers.get('sec-websocket-protocol', '')
        if chosen not in subprotocols:
            raise ProtocolError(f'server chose subprotocol {chosen!r}, offered {subprotocols}')
        return chosen

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(max(65536, n - len(self._buf)))
            if not chunk:
                raise ConnectionError('connection closed by the server')
            self._buf += chunk
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _send_frame(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        if n < 126:
            head = struct.pack('!BB', 0x80 | opcode, 0x80 | n)
        elif n < 1 << 16:
            head = struct.pack('!BBH', 0x80 | opcode, 0x80 | 126, n)
        else:
            head = struct.pack('!BBQ', 0x80 | opcode, 0x80 | 127, n)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + masked)

    def _frame(self) -> tuple[int, bytes]:
        """One complete (defragmented) data message: (opcode, payload)."""
        parts: list[bytes] = []
        first_op = None
        while True:
            b0, b1 = self._read(2)
            opcode, fin = b0 & 0x0F, bool(b0 & 0x80)
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack('!H', self._read(2))
            elif n == 127:
                (n,) = struct.unpack('!Q', self._read(8))
            mask = self._read(4) if b1 & 0x80 else None
            payload = self._read(n)
            if mask is not None:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            if opcode == _OP_PING:
                self._send_frame(_OP_PONG, payload)
                continue
            if opcode == _OP_PONG:
                continue
            if opcode == _OP_CLOSE:
                self.closed = True
                raise ConnectionError('server closed the connection')
            if opcode != _OP_CONT:
                first_op = opcode
            parts.append(payload)
            if fin:
                if first_op is None:
                    raise ProtocolError('continuation frame without a start')
                return first_op, b''.join(parts)

    # -- Foxglove layer -----------------------------------------------------------------
    def send_json(self, doc: dict[str, Any]) -> None:
        """Send one JSON (text) message."""
        self._send_frame(_OP_TEXT, json.dumps(doc).encode())

    def recv(self, timeout: float | None = None) -> dict[str, Any] | Message | None:
        """The next server message: a JSON dict (already applied to ``channels`` etc.) or
        a :class:`Message`; None if nothing arrived within ``timeout`` [s]."""
        self.sock.settimeout(timeout)
        try:
            opcode, payload = self._frame()
        except (socket.timeout, BlockingIOError):
            return None
        if opcode == _OP_TEXT:
            doc = json.loads(payload)
            self._apply(doc)
            return doc
        if payload and payload[0] == _MESSAGE_DATA:
            _, sub_id, log_time = _HEAD.unpack_from(payload, 0)
            cid = self._subs.get(sub_id, -1)
            topic = self.channels.get(cid, {}).get('topic', '')
            return Message(topic, cid, sub_id, log_time, payload[_HEAD.size:])
        return {'op': f'binary-0x{payload[0]:02x}' if payload else 'binary-empty'}

    def _apply(self, doc: dict[str, Any]) -> None:
        op = doc.get('op')
        if op == 'serverInfo':
            self.server_info = doc
        elif op == 'advertise':
            for ch in doc.get('channels', []):
                self.channels[int(ch['id'])] = ch
        elif op == 'unadvertise':
            for cid in doc.get('channelIds', []):
                self.channels.pop(int(cid), None)
        elif op == 'status':
            self.status.append(doc)

    def channel(self, topic: str) -> dict[str, Any] | None:
        """The advertised channel of ``topic`` (None if not advertised)."""
        return next((c for c in self.channels.values() if c['topic'] == topic), None)

    def wait_for_channels(self, topics: Iterable[str], timeout: float = 10.0) -> bool:
        """Read until every topic is advertised (True) or ``timeout`` passes (False)."""
        topics = set(topics)
        deadline = time.monotonic() + timeout
        while not topics <= {c['topic'] for c in self.channels.values()}:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.recv(timeout=min(left, 0.5))
        return True

    def subscribe(self, topic: str) -> int:
        """Subscribe to an advertised topic; return the subscription id."""
        ch = self.channel(topic)
        if ch is None:
            raise KeyError(f'{topic} is not advertised (have: '
                           f'{sorted(c["topic"] for c in self.channels.values())})')
        sub_id = self._next_sub
        self._next_sub += 1
        self._subs[sub_id] = int(ch['id'])
        self.send_json({'op': 'subscribe',
                        'subscriptions': [{'id': sub_id, 'channelId': int(ch['id'])}]})
        return sub_id

    def unsubscribe(self, sub_id: int) -> None:
        self._subs.pop(sub_id, None)
        self.send_json({'op': 'unsubscribe', 'subscriptionIds': [sub_id]})

    def messages(self, duration: float | None = None, count: int | None = None
                 ) -> Iterator[Message]:
        """Message Data frames for ``duration`` [s] or until ``count`` arrived."""
        deadline = None if duration is None else time.monotonic() + duration
        n = 0
        while count is None or n < count:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return
            got = self.recv(timeout=left if left is not None else 1.0)
            if isinstance(got, Message):
                n += 1
                yield got

    def decoder(self, topic: str):
        """A function ``cdr_bytes -> message`` for ``topic``, built from the schema the
        server advertised (ros2msg text, as Foxglove decodes it; ``mcap_ros2``)."""
        ch = self.channel(topic)
        if ch is None:
            raise KeyError(f'{topic} is not advertised')
        return channel_decoder(ch)

    def close(self) -> None:
        if not self.closed:
            try:
                self._send_frame(_OP_CLOSE, struct.pack('!H', 1000))
            except OSError:
                pass
            self.closed = True
        self.sock.close()

    def __enter__(self) -> 'FoxgloveClient':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def channel_decoder(channel: dict[str, Any]):
    """``cdr_bytes -> message`` from an advertised channel (``encoding`` ``cdr``,
    ``schemaEncoding`` ``ros2msg``), decoded by ``mcap_ros2`` from the schema text alone."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    if channel.get('encoding') != 'cdr' or channel.get('schemaEncoding') != 'ros2msg':
        raise ValueError(f'{channel.get("topic")}: not a cdr/ros2msg channel')
    schema = Schema(id=int(channel['id']), name=channel['schemaName'], encoding='ros2msg',
                    data=channel['schema'].encode())
    decode = DecoderFactory().decoder_for('cdr', schema)
    if decode is None:
        raise ValueError(f'{channel.get("topic")}: no decoder for {channel["schemaName"]}')
    return decode
