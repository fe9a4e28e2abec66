"""Non-blocking byte endpoints on sockets, one class per transport, opened from a connection string.

* ``udpin:H:P`` / ``udp:H:P`` (:class:`UdpServer`): bind and answer the peers that wrote to it —
  the most recent one, or up to ``max_peers`` (every one is sent each write).
* ``udpout:H:P`` (:class:`UdpClient`): send to a fixed address, read its replies.
* ``tcpin:H:P`` (:class:`TcpServer`): listen; up to ``max_clients`` connections at once, a newer
  one replacing the oldest when full (``max_clients=None``: no limit). Each connection is a
  :class:`Stream`, and every :class:`Chunk` read names the stream it came from.
* ``tcp:H:P`` (:class:`TcpClient`): connect (``connect_retries`` more attempts 0.2 s apart at open),
  and reconnect every ``reconnect_s`` while the server is away (``None``: stay closed, :attr:`eof`).

Nothing here blocks: reads return what the kernel has, and a TCP write the kernel does not take at
once is kept in the stream's buffer (up to :data:`MAX_TX_BUFFER`; beyond it the write is dropped
and counted) and pushed on by the next write or :meth:`ByteEndpoint.service`. ``epoch`` counts the
connects and disconnects of a stream endpoint: each change ends one byte stream, so a framer above
must start over. Port 0 binds a free port; :attr:`ByteEndpoint.bound` is the URL with the real one.
"""

from __future__ import annotations

import errno
import socket
import time
from dataclasses import dataclass
from typing import Any

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.transport.url import parse_url, split_host_port

UDP_MAX = 65535
TCP_READ = 65536
RECONNECT_S = 0.2
MAX_TX_BUFFER = 4 << 20
"""Bytes a TCP peer may fall behind before writes to it are dropped instead of queued."""


@dataclass(frozen=True, slots=True)
class Chunk:
    data: bytes
    datagram: bool
    """True for UDP: the chunk ends at a datagram boundary (a frame never spans two)."""
    source: Any = None
    """The :class:`Stream` (TCP) or the ``(host, port)`` (UDP) it came from."""


class Stream:
    """One TCP connection: non-blocking reads, writes buffered when the kernel is full."""

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock: socket.socket | None = sock
        self.peer = peer
        self.txbuf = bytearray()
        self.tx_dropped = 0

    @property
    def alive(self) -> bool:
        return self.sock is not None

    def fileno(self) -> int:
        return -1 if self.sock is None else self.sock.fileno()

    def recv(self) -> bytes | None:
        """What arrived (``b""``: nothing yet); None once the peer closed or reset the connection."""
        if self.sock is None:
            return None
        try:
            data = self.sock.recv(TCP_READ)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            self.close()
            return None
        return data

    def send(self, data: bytes) -> bool:
        """Queue ``data`` behind what is still buffered and push as much as the kernel takes.

        False if the stream is closed (or closes now) or its buffer is full (the bytes are dropped).
        """
        if self.sock is None:
            return False
        if len(self.txbuf) + len(data) > MAX_TX_BUFFER:
            self.tx_dropped += 1
            return False
        self.txbuf += data
        return self.flush()

    def flush(self) -> bool:
        """Push buffered bytes; False if the connection turned out dead (it is then closed)."""
        if self.sock is None:
            return False
        if not self.txbuf:
            return True
        try:
            n = self.sock.send(self.txbuf)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            self.close()
            return False
        del self.txbuf[:n]
        return True

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            except OSError:
                pass
        self.sock = None
        self.txbuf.clear()


class ByteEndpoint:
    """One transport: ``fds()`` for select, ``read(fd)`` when readable, ``write()`` raw bytes."""

    url: str
    kind: str
    epoch = 0
    """Counts connects and disconnects (stream endpoints): each change ends one byte stream."""

    def fds(self) -> list[int]:
        raise NotImplementedError

    def read(self, fd: int) -> list[Chunk]:
        raise NotImplementedError

    def write(self, data: bytes, to: Any = None) -> bool:
        """Send ``data`` (to one source a chunk named, or to every peer); False if nobody to send to."""
        raise NotImplementedError

    def service(self, now_s: float) -> None:
        """Housekeeping: push buffered TCP bytes, reconnect a client whose server was away."""

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port) of a server, the peer's of a client."""
        raise NotImplementedError

    @property
    def bound(self) -> str:
        """The URL with the real bound port (for port 0)."""
        host, port = self.address
        return f"{self.kind}:{host}:{port}"

    @property
    def local_address(self) -> tuple[str, int] | None:
        """This end's own (host, port): what a peer sends to (a client's ephemeral port)."""
        return self.address

    @property
    def eof(self) -> bool:
        """A stream that ended (and, for a client, will not come back by itself)."""
        return False

    def close(self) -> None:
        raise NotImplementedError


class UdpServer(ByteEndpoint):
    """``udpin:H:P``: bind and answer the most recent ``max_peers`` senders."""

    def __init__(self, url: str, host: str, port: int, *, max_peers: int = 1) -> None:
        self.url = url
        self.kind = "udpin"
        self.max_peers = max(1, max_peers)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))  # no SO_REUSEADDR: on UDP it would let two processes share the port
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.peers: list[tuple[str, int]] = []
        self.tx_dropped = 0

    @property
    def peer(self) -> tuple[str, int] | None:
        """The most recent sender."""
        return self.peers[-1] if self.peers else None

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def fds(self) -> list[int]:
        return [self.sock.fileno()]

    def _note_peer(self, addr: tuple[str, int]) -> None:
        if self.peers and self.peers[-1] == addr:
            return
        if addr in self.peers:
            self.peers.remove(addr)
        self.peers.append(addr)
        del self.peers[:-self.max_peers]

    def read(self, fd: int = -1) -> list[Chunk]:
        out = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(UDP_MAX)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from an earlier send to a closed port
                continue
            except OSError:
                break
            peer = addr[:2]
            self._note_peer(peer)
            out.append(Chunk(data, True, peer))
        return out

    def write(self, data: bytes, to: Any = None) -> bool:
        peers = [to] if to is not None else self.peers
        if not peers:
            return False
        for peer in peers:
            try:
                self.sock.sendto(data, peer)
            except (BlockingIOError, InterruptedError):
                self.tx_dropped += 1  # lost like any UDP datagram
            except OSError:  # ICMP refusal of an earlier datagram, unreachable peer: lost too
                pass
        return True

    def close(self) -> None:
        self.sock.close()


class UdpClient(UdpServer):
    """``udpout:H:P``: send to a fixed address, accept replies from it."""

    def __init__(self, url: str, host: str, port: int) -> None:
        self.url = url
        self.kind = "udpout"
        self.max_peers = 1
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if host.startswith("127.") or host == "localhost" else "0.0.0.0", 0))
        self.sock.setblocking(False)
        self.peers = [(host, port)]
        self.tx_dropped = 0

    @property
    def address(self) -> tuple[str, int]:
        return self.peers[0]

    @property
    def local_address(self) -> tuple[str, int] | None:
        try:
            return self.sock.getsockname()[:2]
        except OSError:
            return None

    def _note_peer(self, addr: tuple[str, int]) -> None:
        pass  # replies never move the fixed peer


class _StreamEndpoint(ByteEndpoint):
    streams: list[Stream]

    def _read_stream(self, s: Stream) -> list[Chunk]:
        data = s.recv()
        if data is None:
            self._lost(s)
            return []
        return [Chunk(data, False, s)] if data else []

    def _lost(self, s: Stream) -> None:
        s.close()
        if s in self.streams:
            self.streams.remove(s)
            self.epoch += 1

    def write(self, data: bytes, to: Any = None) -> bool:
        targets = [to] if isinstance(to, Stream) else list(self.streams)
        if not targets:
            return False
        sent = False
        for s in targets:
            if s.send(data):
                sent = True
            elif not s.alive:
                self._lost(s)
        return sent

    def service(self, now_s: float) -> None:
        for s in list(self.streams):
            if s.txbuf and not s.flush():
                self._lost(s)


class TcpServer(_StreamEndpoint):
    """``tcpin:H:P``: accept up to ``max_clients`` connections (a newer one replaces the oldest)."""

    def __init__(self, url: str, host: str, port: int, *, max_clients: int | None = 1) -> None:
        self.url = url
        self.kind = "tcpin"
        self.max_clients = max_clients
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((host, port))
            self.listener.listen(8)
        except OSError:
            self.listener.close()
            raise
        self.listener.setblocking(False)
        self.streams = []
        self._had_client = False
        self.accepted: list[Stream] = []
        """Streams accepted by :meth:`read` since the caller last cleared this list."""

    @property
    def address(self) -> tuple[str, int]:
        return self.listener.getsockname()[:2]

    def fds(self) -> list[int]:
        return [self.listener.fileno(), *(s.fileno() for s in self.streams)]

    def read(self, fd: int) -> list[Chunk]:
        if fd == self.listener.fileno():
            try:
                conn, addr = self.listener.accept()
            except (BlockingIOError, InterruptedError, ConnectionAbortedError):
                return []
            if self.max_clients is not None:
                while len(self.streams) >= self.max_clients:
                    self._lost(self.streams[0])
            s = Stream(conn, addr[:2])
            self._had_client = True
            self.streams.append(s)
            self.accepted.append(s)
            self.epoch += 1
            return []
        for s in self.streams:
            if s.fileno() == fd:
                return self._read_stream(s)
        return []

    @property
    def eof(self) -> bool:
        """A client came and went and none is connected now (a new one may still come)."""
        return self._had_client and not self.streams

    def close(self) -> None:
        for s in list(self.streams):
            s.close()
        self.streams.clear()
        self.listener.close()


class TcpClient(_StreamEndpoint):
    """``tcp:H:P``: connect; reconnect every ``reconnect_s`` while the server is not there."""

    def __init__(self, url: str, host: str, port: int, *, reconnect_s: float | None = RECONNECT_S,
                 connect_retries: int = 0, connect_timeout_s: float = 0.5) -> None:
        self.url = url
        self.kind = "tcp"
        self.addr = (host, port)
        self.streams = []
        self.reconnect_s = reconnect_s
        self.connect_timeout_s = connect_timeout_s
        self._next_try_s = 0.0
        self._ended = False
        attempts = max(0, connect_retries) + 1
        for attempt in range(attempts):
            if self._try_connect(strict=reconnect_s is None and attempt == attempts - 1):
                break
            if attempt < attempts - 1:
                time.sleep(RECONNECT_S)
        self._next_try_s = time.monotonic() + (reconnect_s or 0.0)

    @property
    def address(self) -> tuple[str, int]:
        return self.addr

    @property
    def bound(self) -> str:
        return self.url

    @property
    def conn(self) -> Stream | None:
        return self.streams[0] if self.streams else None

    @property
    def local_address(self) -> tuple[str, int] | None:
        s = self.conn
        try:
            return None if s is None or s.sock is None else s.sock.getsockname()[:2]
        except OSError:
            return None

    @property
    def eof(self) -> bool:
        """The connection was lost: for good without ``reconnect_s``, else until the next reconnect."""
        return self._ended or (self.epoch > 0 and not self.streams)

    def fds(self) -> list[int]:
        return [s.fileno() for s in self.streams]

    def read(self, fd: int) -> list[Chunk]:
        for s in self.streams:
            if s.fileno() == fd:
                return self._read_stream(s)
        return []

    def _lost(self, s: Stream) -> None:
        super()._lost(s)
        if self.reconnect_s is None:
            self._ended = True

    def _try_connect(self, *, strict: bool) -> bool:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(self.connect_timeout_s)
        try:
            sock.connect(self.addr)
        except OSError as exc:
            sock.close()
            transient = exc.errno in (errno.ECONNREFUSED, errno.ETIMEDOUT, None, errno.EHOSTUNREACH)
            if strict or not transient:
                raise LinkError(f"{self.url}: cannot connect: {exc}") from exc
            return False
        self.streams.append(Stream(sock, self.addr))
        self.epoch += 1
        return True

    def service(self, now_s: float) -> None:
        super().service(now_s)
        if self.streams or self.reconnect_s is None or now_s < self._next_try_s:
            return
        self._next_try_s = now_s + self.reconnect_s
        self._try_connect(strict=False)

    def close(self) -> None:
        for s in list(self.streams):
            s.close()
        self.streams.clear()


def open_endpoint(url: str, *, empty_host: str | None = None, max_peers: int = 1, max_clients: int | None = 1,
                  reconnect_s: float | None = RECONNECT_S, connect_retries: int = 0) -> ByteEndpoint:
    """Open ``udpin:``/``udp:``/``udpout:``/``tcpin:``/``tcp:``; LinkError names the URL if it fails.

    ``empty_host`` replaces a host left empty (``udpin::14550``); None keeps the grammar's default
    (every interface for servers).
    """
    text = url.strip()
    scheme, sep, rest = text.partition(":")
    if empty_host is not None and sep and rest.startswith(":"):
        text = f"{scheme}:{empty_host}{rest}"
    address = parse_url(text)
    if address.kind not in ("udpin", "udp", "udpout", "tcpin", "tcp"):
        raise LinkError(f"{url!r}: not a socket URL (udpin:, udp:, udpout:, tcpin:, tcp:)")
    host, port = split_host_port(address.device)
    try:
        if address.kind in ("udpin", "udp"):
            return UdpServer(text, host, port, max_peers=max_peers)
        if address.kind == "udpout":
            return UdpClient(text, host, port)
        if address.kind == "tcpin":
            return TcpServer(text, host, port, max_clients=max_clients)
        return TcpClient(text, host, port, reconnect_s=reconnect_s, connect_retries=connect_retries)
    except OSError as exc:
        raise LinkError(f"{url!r}: {exc.strerror or exc}") from exc
