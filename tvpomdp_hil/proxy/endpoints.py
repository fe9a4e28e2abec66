"""Byte-level socket endpoints of the proxy (UDP and TCP, client and server).

Why not :func:`tvpomdp_hil.mav.link.connect`: a :class:`~tvpomdp_hil.mav.link.Link` hands out
*parsed messages* and writes only by re-packing a message with its own sequence number and its own
signature, and it silently drops frames that fail to parse. A proxy must pass the bytes it received
unchanged (re-encoding would break MAVLink 2 signatures and sequence numbers) and must be able to
pass on a frame it cannot decode (unknown id, corrupted on purpose). So the proxy accepts exactly
the URL grammar of :func:`~tvpomdp_hil.mav.link.parse_url` (and validates with it) but opens plain
non-blocking sockets, the lowest layer that gives raw bytes both ways. Serial ports are not
supported by the proxy.

TCP: the proxy keeps one connection per side; a new client of ``tcpin`` replaces the old one,
and ``tcp`` reconnects every 0.2 s while the server is away. An incomplete frame left at the end
of a closed connection is dropped (counted in ``junk_bytes_dropped``), since it can never
complete and would corrupt the first frame of the next connection at the receiver.

A host left empty (``udpin::14550``) binds 127.0.0.1, not every interface; give ``0.0.0.0``
explicitly to listen on all interfaces.
"""

from __future__ import annotations

import errno
import socket
import time
from dataclasses import dataclass

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.mav.link import parse_url

UDP_MAX = 65535
TCP_READ = 65536
RECONNECT_S = 0.2


@dataclass(frozen=True, slots=True)
class Chunk:
    data: bytes
    datagram: bool
    """True for UDP: the chunk ends at a datagram boundary (a frame never spans two)."""


class Endpoint:
    """One side of the proxy. ``fds()`` for select, ``read()`` when readable, ``write()`` raw bytes."""

    url: str

    def fds(self) -> list[int]:
        raise NotImplementedError

    def read(self, fd: int) -> list[Chunk]:
        raise NotImplementedError

    def write(self, data: bytes) -> bool:
        """Send ``data``; False if there is no peer to send to."""
        raise NotImplementedError

    def service(self, now_s: float) -> None:
        """Periodic housekeeping (TCP reconnect)."""

    @property
    def bound(self) -> str:
        """The URL with the real bound port (for port 0)."""
        return self.url

    def close(self) -> None:
        raise NotImplementedError


def _split(device: str) -> tuple[str, int]:
    host, _, port = device.rpartition(":")
    return host, int(port)


class UdpServer(Endpoint):
    """``udpin:H:P``: bind and answer the most recent sender (as a GCS talking to a vehicle)."""

    def __init__(self, url: str, host: str, port: int) -> None:
        self.url = url
        self.kind = "udpin"
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))  # no SO_REUSEADDR: on UDP it would let two processes share the port
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = None

    @property
    def bound(self) -> str:
        host, port = self.sock.getsockname()[:2]
        return f"{self.kind}:{host}:{port}"

    def fds(self) -> list[int]:
        return [self.sock.fileno()]

    def read(self, fd: int) -> list[Chunk]:
        out = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(UDP_MAX)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:  # ICMP from an earlier send to a closed port
                continue
            self.peer = addr[:2]
            out.append(Chunk(data, True))
        return out

    def write(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(data, self.peer)
        except (BlockingIOError, ConnectionRefusedError):
            return True  # lost like any UDP datagram
        return True

    def close(self) -> None:
        self.sock.close()


class UdpClient(UdpServer):
    """``udpout:H:P``: send to a fixed address, accept replies from it."""

    def __init__(self, url: str, host: str, port: int) -> None:
        self.url = url
        self.kind = "udpout"
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
        self.sock.setblocking(False)
        self.peer = (host, port)

    @property
    def bound(self) -> str:
        return self.url

    def read(self, fd: int) -> list[Chunk]:
        peer = self.peer
        chunks = super().read(fd)
        self.peer = peer
        return chunks


class _Stream(Endpoint):
    conn: socket.socket | None = None
    epoch = 0
    """Counts connects and disconnects: each change ends one byte stream (the framer is reset)."""

    def _read_conn(self) -> list[Chunk]:
        assert self.conn is not None
        try:
            data = self.conn.recv(TCP_READ)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            data = b""
        if not data:
            self._drop_conn()
            return []
        return [Chunk(data, False)]

    def _drop_conn(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.epoch += 1
        self.conn = None

    def write(self, data: bytes) -> bool:
        if self.conn is None:
            return False
        try:
            self.conn.sendall(data)
        except (BlockingIOError, TimeoutError):
            return True  # peer not reading: this copy is lost (counted as written)
        except OSError:
            self._drop_conn()
            return False
        return True


class TcpServer(_Stream):
    """``tcpin:H:P``: accept one client at a time (a newer one replaces the older)."""

    def __init__(self, url: str, host: str, port: int) -> None:
        self.url = url
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((host, port))
        self.listener.listen(4)
        self.listener.setblocking(False)
        self.conn = None

    @property
    def bound(self) -> str:
        host, port = self.listener.getsockname()[:2]
        return f"tcpin:{host}:{port}"

    def fds(self) -> list[int]:
        return [self.listener.fileno()] + ([self.conn.fileno()] if self.conn is not None else [])

    def read(self, fd: int) -> list[Chunk]:
        if fd == self.listener.fileno():
            try:
                conn, _ = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return []
            self._drop_conn()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(1.0)
            self.conn = conn
            self.epoch += 1
            return []
        if self.conn is not None and fd == self.conn.fileno():
            return self._read_conn()
        return []

    def close(self) -> None:
        self._drop_conn()
        self.listener.close()


class TcpClient(_Stream):
    """``tcp:H:P``: connect, and reconnect every 0.2 s while the server is not there."""

    def __init__(self, url: str, host: str, port: int) -> None:
        self.url = url
        self.addr = (host, port)
        self.conn = None
        self._next_try_s = 0.0
        self.service(time.monotonic())

    def fds(self) -> list[int]:
        return [self.conn.fileno()] if self.conn is not None else []

    def read(self, fd: int) -> list[Chunk]:
        if self.conn is not None and fd == self.conn.fileno():
            return self._read_conn()
        return []

    def service(self, now_s: float) -> None:
        if self.conn is not None or now_s < self._next_try_s:
            return
        self._next_try_s = now_s + RECONNECT_S
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(0.5)
        try:
            sock.connect(self.addr)
        except OSError as exc:
            sock.close()
            if exc.errno not in (errno.ECONNREFUSED, errno.ETIMEDOUT, None, errno.EHOSTUNREACH):
                raise LinkError(f"{self.url}: cannot connect: {exc}") from exc
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(1.0)
        self.conn = sock
        self.epoch += 1

    def close(self) -> None:
        self._drop_conn()


def open_endpoint(url: str) -> Endpoint:
    """Open ``udpin:``/``udp:``/``udpout:``/``tcpin:``/``tcp:`` for raw bytes; LinkError names the URL."""
    text = url.strip()
    scheme, sep, rest = text.partition(":")
    if sep and rest.startswith(":"):  # empty host: loopback, not every interface
        text = f"{scheme}:127.0.0.1{rest}"
    address = parse_url(text)
    if address.kind == "serial":
        raise LinkError(f"proxy endpoint {url!r}: serial ports are not supported by the proxy (use udp/tcp)")
    host, port = _split(address.device)
    try:
        if address.kind in ("udpin", "udp"):
            return UdpServer(text, host, port)
        if address.kind == "udpout":
            return UdpClient(text, host, port)
        if address.kind == "tcpin":
            return TcpServer(text, host, port)
        return TcpClient(text, host, port)
    except OSError as exc:
        raise LinkError(f"proxy endpoint {url!r}: {exc.strerror or exc}") from exc
