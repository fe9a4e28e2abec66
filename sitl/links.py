"""The SITL's endpoints in mavutil's notation, non-blocking, many clients, never fatal: channels and
stream tables on top of the shared byte transports (:mod:`tvpomdp_hil.transport`).

- ``tcpin:HOST:PORT`` listens; every accepted client is its own channel (own sequence numbers and
  stream rates, like a separate ArduPilot serial port). A client that goes away is dropped quietly.
- ``udpin:HOST:PORT`` (also ``udp:``) binds; one channel answering every peer that has written to it.
- ``udpout:HOST:PORT`` sends to a fixed address; replies to its socket are read too.
- ``inproc:NAME`` listens for clients in this process (:mod:`tvpomdp_hil.transport.pipe`); each
  client is its own channel, as on ``tcpin``. The SITL runs when a client waits for input
  (:meth:`sitl.server.SitlServer.pump`), so it needs no loop or thread of its own.

Port 0 binds an ephemeral port; :attr:`Endpoint.bound` gives the real address. Bytes that do not
parse are counted per channel (:attr:`Channel.bad_bytes`), never raised.
"""

from __future__ import annotations

import selectors
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.transport import pipe
from tvpomdp_hil.transport.sockets import Stream, TcpServer
from tvpomdp_hil.transport.sockets import open_endpoint as open_socket

from .mavlink import mavlink, new_codec
from .streams import StreamTable

MAX_UDP_PEERS = 8
MAX_DATAGRAM = 1400  # frames are batched per tick; a datagram carries whole frames up to this size


@dataclass(frozen=True)
class LinkSpec:
    kind: str  # tcpin | udpin | udpout | inproc (host is then the pipe's name)
    host: str
    port: int

    def __str__(self) -> str:
        return f"inproc:{self.host}" if self.kind == "inproc" else f"{self.kind}:{self.host}:{self.port}"


def parse_link(text: str) -> LinkSpec:
    """Parse ``tcpin:HOST:PORT`` / ``udpin:`` / ``udp:`` / ``udpout:`` / ``inproc:NAME``; errors name the value."""
    if text.strip().startswith("inproc:"):
        from tvpomdp_hil.transport import parse_url

        return LinkSpec("inproc", parse_url(text.strip()).device, 0)
    parts = text.strip().split(":")
    if len(parts) != 3:
        raise LinkError(f"--link {text!r}: expected KIND:HOST:PORT, e.g. tcpin:127.0.0.1:5760")
    kind, host, port_s = parts
    kind = {"udp": "udpin"}.get(kind.lower(), kind.lower())
    if kind not in ("tcpin", "udpin", "udpout"):
        raise LinkError(f"--link {text!r}: kind must be tcpin, udpin, udp or udpout, got {kind!r}")
    try:
        port = int(port_s)
    except ValueError:
        raise LinkError(f"--link {text!r}: port must be an integer, got {port_s!r}") from None
    if not 0 <= port <= 65535 or (kind == "udpout" and port == 0):
        raise LinkError(f"--link {text!r}: port out of range: {port}")
    return LinkSpec(kind, host or "127.0.0.1", port)


@dataclass(eq=False)
class Channel:
    """One MAVLink conversation: its own codec (sequence numbers), parser and stream table."""

    name: str
    endpoint: Endpoint
    streams: StreamTable
    codec: mavlink.MAVLink = field(default_factory=new_codec)
    parser: mavlink.MAVLink = field(default_factory=new_codec)
    conn: Stream | None = None  # the TCP client's stream (None: UDP or a pipe)
    pending: list[bytes] = field(default_factory=list)  # frames queued this tick, flushed together
    alive: bool = True
    rx_msgs: int = 0
    bad_bytes: int = 0
    tx_frames: int = 0
    tx_dropped: int = 0
    unsigned_rejected: int = 0  # frames dropped by the signing check
    link_id: int = 0
    channel0: bool = False
    last_peer: tuple[str, int] | None = None

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) & 0xFF
        return buf

    def parse(self, data: bytes) -> Iterator[mavlink.MAVLink_message]:
        """Decode what arrived, one message at a time: the caller handles each before the next is
        decoded, so a SETUP_SIGNING takes effect for the very next frame. Bad bytes are counted."""
        chunk: bytes = data
        while True:
            try:
                m = self.parser.parse_char(chunk)
            except Exception:  # pymavlink raises on some malformed input even when robust
                self.bad_bytes += len(chunk)
                self.parser.buf = bytearray()
                self.parser.buf_index = 0
                return
            chunk = b""
            if m is None:
                return
            if m.get_type() == "BAD_DATA":
                if getattr(m, "reason", "") == "Invalid signature":
                    self.unsigned_rejected += 1
                else:
                    self.bad_bytes += len(m.get_msgbuf() or b"")
                continue
            self.rx_msgs += 1
            yield m


class Endpoint:
    """Base class; subclasses own sockets and create channels."""

    spec: LinkSpec
    bound: tuple[str, int]

    def __init__(self, spec: LinkSpec, sel: selectors.BaseSelector, gps_interval_us: int,
                 on_channel: Callable[[Channel], None] | None = None) -> None:
        self.spec = spec
        self.sel = sel
        self.gps_interval_us = gps_interval_us
        self.on_channel = on_channel
        self.channels: list[Channel] = []

    def new_channel(self, name: str, conn: Stream | None = None) -> Channel:
        ch = Channel(name, self, StreamTable.rover_defaults(self.gps_interval_us), conn=conn)
        self.channels.append(ch)
        if self.on_channel is not None:
            self.on_channel(ch)
        return ch

    @property
    def url(self) -> str:
        return f"{self.spec.kind}:{self.bound[0]}:{self.bound[1]}"

    def on_readable(self, key: selectors.SelectorKey) -> Iterator[tuple[Channel, bytes]]:
        raise NotImplementedError

    def send(self, ch: Channel, data: bytes) -> None:
        """Queue one frame; :meth:`flush` puts the tick's frames on the wire in one go."""
        if ch.alive:
            ch.pending.append(data)

    def flush(self, ch: Channel) -> None:
        raise NotImplementedError

    def service(self) -> None:
        """Housekeeping each poll (push buffered bytes)."""

    def close(self) -> None:
        pass


class SocketEndpoint(Endpoint):
    """``tcpin``, ``udpin`` or ``udpout`` on the shared byte endpoints (:mod:`tvpomdp_hil.transport.sockets`).

    TCP: every accepted client is a channel of its own (no limit on clients). UDP: one channel
    answering up to :data:`MAX_UDP_PEERS` peers, each tick's frames batched into datagrams of whole
    frames up to :data:`MAX_DATAGRAM` bytes.
    """

    def __init__(self, spec: LinkSpec, sel: selectors.BaseSelector, gps_interval_us: int,
                 on_channel: Callable[[Channel], None] | None = None) -> None:
        super().__init__(spec, sel, gps_interval_us, on_channel)
        try:
            self.port = open_socket(str(spec), max_peers=MAX_UDP_PEERS, max_clients=None)
        except LinkError as e:
            raise LinkError(f"cannot {'listen on' if spec.kind == 'tcpin' else 'open'} {spec}: {e}") from None
        self.bound = self.port.address
        self._by_stream: dict[int, Channel] = {}  # id(Stream) -> its channel (TCP)
        self._registered: set[int] = set()
        self._n = 0
        self.udp_channel = None if spec.kind == "tcpin" else self.new_channel(str(spec))
        self._sync()

    def _sync(self) -> None:
        """Register the endpoint's descriptors with the server's selector (TCP: they change on accept)."""
        fds = set(self.port.fds())
        for fd in self._registered - fds:
            try:
                self.sel.unregister(fd)
            except (KeyError, ValueError, OSError):
                pass
        for fd in fds - self._registered:
            self.sel.register(fd, selectors.EVENT_READ, (self, None))
        self._registered = fds

    def on_readable(self, key: selectors.SelectorKey) -> Iterator[tuple[Channel, bytes]]:
        chunks = self.port.read(key.fd)
        if isinstance(self.port, TcpServer):
            for stream in self.port.accepted:
                self._n += 1
                ch = self.new_channel(f"{self.spec.kind}:{self.bound[1]}#{self._n}", stream)
                ch.last_peer = stream.peer
                self._by_stream[id(stream)] = ch
            self.port.accepted.clear()
            self._drop_lost()
        self._sync()
        for chunk in chunks:
            ch = self.udp_channel if self.udp_channel is not None else self._by_stream.get(id(chunk.source))
            if ch is None or not ch.alive:
                continue
            if self.udp_channel is not None and isinstance(chunk.source, tuple):
                ch.last_peer = chunk.source
            yield ch, chunk.data

    def _drop_lost(self) -> None:
        """Channels whose TCP client went away are dropped quietly."""
        for ch in list(self.channels):
            if ch.conn is not None and not ch.conn.alive:
                self.drop(ch)

    def drop(self, ch: Channel) -> None:
        ch.alive = False
        self._by_stream.pop(id(ch.conn), None)
        if ch.conn is not None and ch.conn.alive:
            ch.conn.close()
        if ch in self.channels:
            self.channels.remove(ch)

    def flush(self, ch: Channel) -> None:
        if not ch.pending:
            return
        frames, ch.pending = ch.pending, []
        if not ch.alive:
            return
        if ch.conn is not None:  # TCP: one write; what the kernel does not take waits in the stream
            if not ch.conn.send(b"".join(frames)):
                if ch.conn.alive:
                    ch.tx_dropped += 1
                else:
                    self.drop(ch)
                    self._sync()
            return
        for datagram in _datagrams(frames):
            self.port.write(datagram)
        ch.tx_dropped = getattr(self.port, "tx_dropped", 0)

    def service(self) -> None:
        """Push TCP bytes the kernel did not take at the last flush."""
        self.port.service(0.0)
        if isinstance(self.port, TcpServer):
            self._drop_lost()
            self._sync()

    def close(self) -> None:
        for ch in list(self.channels):
            self.drop(ch)
        for fd in self._registered:
            try:
                self.sel.unregister(fd)
            except (KeyError, ValueError, OSError):
                pass
        self._registered = set()
        self.port.close()


def _datagrams(frames: list[bytes]) -> list[bytes]:
    """Whole frames joined into datagrams of at most :data:`MAX_DATAGRAM` bytes (one frame may exceed it)."""
    out: list[bytes] = []
    cur: list[bytes] = []
    size = 0
    for frame in frames:
        if cur and size + len(frame) > MAX_DATAGRAM:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(frame)
        size += len(frame)
    if cur:
        out.append(b"".join(cur))
    return out


class InprocEndpoint(Endpoint):
    """``inproc:NAME``: clients in this process over in-memory pipes; :meth:`read_all` instead of a selector."""

    def __init__(self, spec: LinkSpec, sel: selectors.BaseSelector, gps_interval_us: int,
                 on_channel: Callable[[Channel], None] | None = None) -> None:
        super().__init__(spec, sel, gps_interval_us, on_channel)
        self.listener = pipe.listen(spec.host)
        self.bound = (spec.host, 0)
        self._ends: dict[int, pipe.PipeEnd] = {}  # id(channel) -> its server end
        self._n = 0

    @property
    def url(self) -> str:
        return self.listener.url

    def set_pump(self, pump: Callable[[], None]) -> None:
        """What a waiting client runs: the server's :meth:`~sitl.server.SitlServer.pump`."""
        self.listener.pump = pump

    def read_all(self) -> Iterator[tuple[Channel, bytes]]:
        """Accept new clients, then every channel's bytes received since the last call."""
        for end in self.listener.accept():
            self._n += 1
            ch = self.new_channel(f"inproc:{self.spec.host}#{self._n}")
            ch.last_peer = ("inproc", self._n)
            self._ends[id(ch)] = end
        for ch in list(self.channels):
            end = self._ends[id(ch)]
            if end.eof:
                self.drop(ch)
                continue
            data = end.recv()
            if data:
                yield ch, data

    def drop(self, ch: Channel) -> None:
        ch.alive = False
        end = self._ends.pop(id(ch), None)
        if end is not None:
            end.close()
        if ch in self.channels:
            self.channels.remove(ch)

    def flush(self, ch: Channel) -> None:
        if not ch.pending:
            return
        data = b"".join(ch.pending)
        ch.pending.clear()
        end = self._ends.get(id(ch))
        if ch.alive and end is not None:
            end.write(data)

    def close(self) -> None:
        for ch in list(self.channels):
            self.drop(ch)
        self.listener.close()


def open_endpoint(spec: LinkSpec, sel: selectors.BaseSelector, gps_interval_us: int,
                  on_channel: Callable[[Channel], None] | None = None) -> Endpoint:
    if spec.kind == "inproc":
        return InprocEndpoint(spec, sel, gps_interval_us, on_channel)
    return SocketEndpoint(spec, sel, gps_interval_us, on_channel)
