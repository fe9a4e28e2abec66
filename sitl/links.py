"""Network endpoints in mavutil's notation, non-blocking, many clients, never fatal.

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
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.transport import pipe

from .mavlink import mavlink, new_codec
from .streams import StreamTable

MAX_TX_BUFFER = 4 << 20  # a TCP client this far behind loses frames instead of blocking the SITL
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
    sock: socket.socket | None = None
    txbuf: bytearray = field(default_factory=bytearray)  # TCP bytes the kernel did not take yet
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

    def new_channel(self, name: str, sock: socket.socket | None = None) -> Channel:
        ch = Channel(name, self, StreamTable.rover_defaults(self.gps_interval_us), sock=sock)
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

    def on_writable(self, key: selectors.SelectorKey) -> None:
        pass

    def close(self) -> None:
        pass


class TcpInEndpoint(Endpoint):
    def __init__(self, spec: LinkSpec, sel: selectors.BaseSelector, gps_interval_us: int,
                 on_channel: Callable[[Channel], None] | None = None) -> None:
        super().__init__(spec, sel, gps_interval_us, on_channel)
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((spec.host, spec.port))
        except OSError as e:
            s.close()
            raise LinkError(f"cannot listen on {spec}: {e}") from None
        s.listen(8)
        s.setblocking(False)
        self.listener = s
        self.bound = s.getsockname()[:2]
        sel.register(s, selectors.EVENT_READ, (self, None))
        self._n = 0

    def on_readable(self, key: selectors.SelectorKey) -> Iterator[tuple[Channel, bytes]]:
        ch: Channel | None = key.data[1]
        if ch is None:
            try:
                conn, addr = self.listener.accept()
            except OSError:
                return
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._n += 1
            ch = self.new_channel(f"{self.spec.kind}:{self.bound[1]}#{self._n}", conn)
            ch.last_peer = addr[:2]
            self.sel.register(conn, selectors.EVENT_READ, (self, ch))
            return
        try:
            data = ch.sock.recv(65536) if ch.sock else b""
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self.drop(ch)
            return
        yield ch, data

    def drop(self, ch: Channel) -> None:
        if not ch.alive:
            return
        ch.alive = False
        if ch.sock is not None:
            try:
                self.sel.unregister(ch.sock)
            except (KeyError, ValueError):
                pass
            ch.sock.close()
        if ch in self.channels:
            self.channels.remove(ch)

    def flush(self, ch: Channel) -> None:
        if not ch.pending:
            return
        data = b"".join(ch.pending)
        ch.pending.clear()
        if not ch.alive or ch.sock is None:
            return
        if ch.txbuf:
            if len(ch.txbuf) + len(data) > MAX_TX_BUFFER:
                ch.tx_dropped += 1
                return
            ch.txbuf += data
            return
        try:
            n = ch.sock.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            self.drop(ch)
            return
        if n < len(data):
            ch.txbuf += data[n:]
            self.sel.modify(ch.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, (self, ch))

    def on_writable(self, key: selectors.SelectorKey) -> None:
        ch: Channel | None = key.data[1]
        if ch is None or not ch.alive or ch.sock is None:
            return
        try:
            n = ch.sock.send(ch.txbuf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.drop(ch)
            return
        del ch.txbuf[:n]
        if not ch.txbuf:
            self.sel.modify(ch.sock, selectors.EVENT_READ, (self, ch))

    def close(self) -> None:
        for ch in list(self.channels):
            self.drop(ch)
        try:
            self.sel.unregister(self.listener)
        except (KeyError, ValueError):
            pass
        self.listener.close()


class UdpEndpoint(Endpoint):
    """``udpin`` (bind, answer peers) or ``udpout`` (send to a fixed peer)."""

    def __init__(self, spec: LinkSpec, sel: selectors.BaseSelector, gps_interval_us: int,
                 on_channel: Callable[[Channel], None] | None = None) -> None:
        super().__init__(spec, sel, gps_interval_us, on_channel)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        self.peers: list[tuple[str, int]] = []
        try:
            if spec.kind == "udpin":  # no SO_REUSEADDR: on Linux two UDP sockets could share the port
                s.bind((spec.host, spec.port))
                self.bound = s.getsockname()[:2]
            else:
                s.bind(("127.0.0.1" if spec.host in ("127.0.0.1", "localhost") else "0.0.0.0", 0))
                self.peers.append((spec.host, spec.port))
                self.bound = (spec.host, spec.port)
        except OSError as e:
            s.close()
            raise LinkError(f"cannot open {spec}: {e}") from None
        self.sock = s
        self.channel = self.new_channel(str(spec))
        sel.register(s, selectors.EVENT_READ, (self, self.channel))

    def on_readable(self, key: selectors.SelectorKey) -> Iterator[tuple[Channel, bytes]]:
        for _ in range(64):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable on udpout: the peer is not up yet
                return
            if self.spec.kind == "udpin":
                peer = addr[:2]
                if peer in self.peers:
                    self.peers.remove(peer)
                self.peers.append(peer)
                del self.peers[:-MAX_UDP_PEERS]
            self.channel.last_peer = addr[:2]
            yield self.channel, data

    def flush(self, ch: Channel) -> None:
        if not ch.pending:
            return
        datagrams: list[bytes] = []
        cur: list[bytes] = []
        size = 0
        for frame in ch.pending:
            if cur and size + len(frame) > MAX_DATAGRAM:
                datagrams.append(b"".join(cur))
                cur, size = [], 0
            cur.append(frame)
            size += len(frame)
        if cur:
            datagrams.append(b"".join(cur))
        ch.pending.clear()
        for peer in self.peers:
            for d in datagrams:
                try:
                    self.sock.sendto(d, peer)
                except (BlockingIOError, InterruptedError):
                    ch.tx_dropped += 1
                except OSError:
                    break

    def close(self) -> None:
        try:
            self.sel.unregister(self.sock)
        except (KeyError, ValueError):
            pass
        self.sock.close()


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
    if spec.kind == "tcpin":
        return TcpInEndpoint(spec, sel, gps_interval_us, on_channel)
    return UdpEndpoint(spec, sel, gps_interval_us, on_channel)
