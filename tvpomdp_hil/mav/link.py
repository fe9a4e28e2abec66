"""The one place in the project that opens MAVLink links.

:func:`connect` takes mavutil-style strings (``udpin:H:P``, ``udpout:H:P``, ``udp:H:P``,
``tcp:H:P``, ``tcpin:H:P``, ``/dev/ttyUSB0,57600`` or ``/dev/ttyUSB0`` with ``baud=``), or
``inproc:NAME`` for a server in this process (:mod:`tvpomdp_hil.transport.pipe`: bytes handed over in
memory, the server run whenever the Link waits), and returns a :class:`Link`. The bytes travel over the shared transports of :mod:`tvpomdp_hil.transport`
(sockets, serial ports, in-process pipes, the same the SITL and the proxy use); framing, parsing and
packing are done by the Link's own MAVLink 2 ``ardupilotmega`` parser, so that:

* every frame in and out passes through :meth:`Link.add_tap` callbacks as raw bytes with a
  monotonic arrival time (pymavlink's own tlog stays empty on UDP links);
* corrupt input (bad CRC, bad prefix, unknown ids, bad signatures) is counted in
  :attr:`Link.stats` and skipped, never raised;
* pymavlink's ``mavutil`` (and its process-global dialect switch, see
  :mod:`tvpomdp_hil.mav.dialect`) is never used.

UDP servers answer the most recent sender; a ``tcpin`` link serves one client at a time (a newer one
replaces it) and sets :attr:`Link.eof` while none is connected after one left; ``tcp`` retries the
connect ``tcp_retries`` times 0.2 s apart and, with ``autoreconnect``, reconnects every 0.2 s.

A Link never spawns threads: :meth:`Link.recv` waits with ``select`` up to the given timeout (on a
pipe: runs the in-process server, then sleeps briefly if it had nothing to say).
"""

from __future__ import annotations

import os
import select
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.mav.dialect import mavlink, new_parser
from tvpomdp_hil.signing import harden_replay_window
from tvpomdp_hil.transport import LinkAddress, parse_url

Direction = Literal["in", "out"]
Tap = Callable[["RawFrame"], None]

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01, the MAVLink signing timestamp epoch


class RawFrame(NamedTuple):
    """One MAVLink frame as it went over the wire; ``monotonic_ns`` is the arrival/send time.

    A NamedTuple (immutable, built ~4x faster than a frozen dataclass): one is made per frame tapped.
    """

    direction: Direction
    data: bytes
    monotonic_ns: int
    msg_id: int
    sysid: int
    compid: int


@dataclass(slots=True)
class LinkStats:
    frames_in: int = 0
    frames_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    bad_frames: int = 0
    """Frames or byte runs that did not decode (bad CRC, bad prefix, unknown id, bad signature)."""
    bad_bytes: int = 0
    unknown_frames: int = 0
    """Well-formed frames with a message id outside the dialect (passed on; CRC cannot be checked)."""
    parser_errors: int = 0
    """Exceptions raised by pymavlink's parser that we caught."""
    read_errors: int = 0
    send_errors: int = 0
    tap_errors: int = 0
    last_error: str = ""


class Link:
    """An open MAVLink 2 link: non-blocking receive, send, raw-frame taps, error counters."""

    def __init__(
        self,
        transport: Any,
        address: LinkAddress,
        *,
        source_system: int = 255,
        source_component: int = 190,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.address = address
        self.stats = LinkStats()
        self.eof = False
        """True once a stream peer (TCP) closed the connection."""
        self._conn = transport
        self._clock_ns = clock_ns
        self._mav = new_parser(source_system, source_component)
        self._pending: deque[Any] = deque()
        self._taps: list[Tap] = []
        self._closed = False
        self._batch: list[bytes] | None = None  # frames held by batch(), written together at its end

    # ---------------------------------------------------------------- identity and taps
    @property
    def url(self) -> str:
        return self.address.url

    @property
    def source_system(self) -> int:
        return self._mav.srcSystem

    @property
    def source_component(self) -> int:
        return self._mav.srcComponent

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Bound (host, port) of a socket link, e.g. to learn the port of ``udpin:127.0.0.1:0``."""
        return getattr(self._conn, "local_address", None)

    @property
    def closed(self) -> bool:
        return self._closed

    def add_tap(self, tap: Tap) -> None:
        """Call ``tap(RawFrame)`` for every good frame received and every frame sent."""
        self._taps.append(tap)

    def remove_tap(self, tap: Tap) -> None:
        if tap in self._taps:
            self._taps.remove(tap)

    def setup_signing(
        self,
        key: bytes,
        *,
        link_id: int = 0,
        allow_unsigned: Callable[[Any, int], bool] | None = None,
        initial_timestamp: int | None = None,
    ) -> None:
        """Sign outgoing frames and check incoming signatures with a 32-byte key."""
        if not isinstance(key, bytes | bytearray) or len(key) != 32:
            raise LinkError(f"signing_key: must be 32 bytes (e.g. sha256 of a passphrase), got {len(key)} bytes")
        if not 0 <= link_id <= 255:
            raise LinkError(f"signing link_id: must be 0..255, got {link_id}")
        signing = self._mav.signing
        signing.secret_key = bytes(key)
        signing.sign_outgoing = True
        signing.allow_unsigned_callback = allow_unsigned
        signing.link_id = link_id
        if initial_timestamp is None:
            initial_timestamp = int(max(time.time() - SIGNING_EPOCH_UNIX_S, 0) * 100_000)
        signing.timestamp = initial_timestamp
        # pymavlink records a stream's timestamp before it checks the signature, so one forged frame
        # with a far-future timestamp would block the genuine stream: check first, then record
        harden_replay_window(self._mav)

    # ---------------------------------------------------------------- receive
    def recv(self, timeout_s: float | None = 0.0) -> Any | None:
        """Next parsed message, waiting up to ``timeout_s`` (0 = poll, None = forever); None if none."""
        if self._pending:
            return self._pending.popleft()
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        while not self._closed:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            self._read_once(remaining)
            if self._pending:
                return self._pending.popleft()
            if deadline is not None and time.monotonic() >= deadline:
                return None
        return None

    def recv_all(self, timeout_s: float = 0.0) -> list[Any]:
        """All messages available now (waiting up to ``timeout_s`` for the first one)."""
        first = self.recv(timeout_s)
        if first is None:
            return []
        out = [first]
        self._drain_socket()
        while self._pending:
            out.append(self._pending.popleft())
        return out

    def feed(self, data: bytes, arrival_ns: int | None = None, *, queue: bool = False) -> list[Any]:
        """Parse ``data`` as if it had arrived on this link and return the good messages.

        With ``queue=True`` they also stay queued for :meth:`recv` (to drive a Vehicle from a
        recording); otherwise they are only returned.
        """
        before = len(self._pending)
        self._ingest(bytes(data), self._clock_ns() if arrival_ns is None else arrival_ns)
        if queue:
            return list(self._pending)[before:]
        out = [self._pending.pop() for _ in range(len(self._pending) - before)]
        out.reverse()
        return out

    def _drain_socket(self, max_reads: int = 64) -> None:
        for _ in range(max_reads):
            if not self._read_once(0.0):
                return

    def _wait_readable(self, timeout_s: float | None) -> list[int]:
        """The transport's descriptors with input (``[-1]`` for a pipe with bytes waiting)."""
        conn = self._conn
        wait = getattr(conn, "wait_readable", None)
        if wait is not None:  # an in-process pipe: runs its server, then waits briefly
            return [-1] if wait(timeout_s) else []
        fds = conn.fds()
        if not fds:  # e.g. a TCP client between reconnects
            if timeout_s:
                time.sleep(min(timeout_s, 0.05))
            return []
        try:
            readable, _, _ = select.select(fds, [], [], timeout_s)
        except (OSError, ValueError) as exc:
            self._note_read_error(exc)
            if timeout_s:
                time.sleep(min(timeout_s, 0.01))
            return []
        return readable

    def _read_once(self, timeout_s: float | None) -> bool:
        """One wait + read; True if bytes arrived."""
        conn = self._conn
        if conn is None or self._closed:
            return False
        conn.service(time.monotonic())  # buffered TCP bytes, a due reconnect
        got = False
        for fd in self._wait_readable(timeout_s):
            try:
                chunks = conn.read(fd)
            except OSError as exc:
                self._note_read_error(exc)
                continue
            for chunk in chunks:
                self._ingest(chunk.data, self._clock_ns())
                got = True
        self.eof = bool(conn.eof)
        return got

    def _note_read_error(self, exc: BaseException) -> None:
        self.stats.read_errors += 1
        self.stats.last_error = f"{type(exc).__name__}: {exc}"

    def _ingest(self, data: bytes, arrival_ns: int) -> None:
        self.stats.bytes_in += len(data)
        mav = self._mav
        chunk: bytes = data
        # Bounded: each parse_char call consumes >= 1 byte or returns None.
        for _ in range(len(data) + 8):
            try:
                msg = mav.parse_char(chunk)
            except Exception as exc:  # pymavlink raises MAVError, struct.error, ... on odd input
                self.stats.parser_errors += 1
                self.stats.bad_frames += 1
                self.stats.last_error = f"{type(exc).__name__}: {exc}"
                chunk = b""
                continue
            chunk = b""
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.stats.bad_frames += 1
                self.stats.bad_bytes += len(getattr(msg, "data", b"") or b"")
                continue
            self.stats.frames_in += 1
            if kind.startswith("UNKNOWN_"):
                self.stats.unknown_frames += 1
            self._pending.append(msg)
            if self._taps:
                self._tap(
                    RawFrame("in", bytes(msg.get_msgbuf()), arrival_ns, msg.get_msgId(), msg.get_srcSystem(),
                             msg.get_srcComponent())
                )

    def _tap(self, frame: RawFrame) -> None:
        for tap in self._taps:
            try:
                tap(frame)
            except Exception as exc:  # a logging failure must not stop the control loop
                self.stats.tap_errors += 1
                self.stats.last_error = f"tap {type(exc).__name__}: {exc}"

    # ---------------------------------------------------------------- send
    def send(self, msg: Any) -> bytes:
        """Pack ``msg`` as MAVLink 2 (signed if signing is set up), write it, tap it; return the frame."""
        if self._closed:
            raise LinkError(f"{self.url}: link is closed")
        try:
            buf = bytes(msg.pack(self._mav))
        except Exception as exc:
            raise LinkError(f"{self.url}: cannot encode {msg.get_type()}: {exc}") from exc
        self._mav.seq = (self._mav.seq + 1) % 256
        if self._batch is not None:
            self._batch.append(buf)
        else:
            self._write(buf)
        self.stats.frames_out += 1
        self.stats.bytes_out += len(buf)
        if self._taps:
            self._tap(RawFrame("out", buf, self._clock_ns(), msg.get_msgId(), self._mav.srcSystem,
                               self._mav.srcComponent))
        return buf

    def _write(self, data: bytes) -> None:
        conn = self._conn
        if conn is None:
            return
        try:
            ok = conn.write(data)
        except OSError as exc:
            self.stats.send_errors += 1
            self.stats.last_error = f"send {type(exc).__name__}: {exc}"
            return
        # a server that has not heard from a peer yet has nobody to send to: not an error
        if ok is False and getattr(conn, "kind", "") not in ("udpin", "tcpin"):
            self.stats.send_errors += 1
            self.stats.last_error = "send: link down"

    @contextmanager
    def batch(self) -> Iterator[None]:
        """Hold the frames sent inside and write them in one go (one syscall, one wake-up of the peer).

        Each frame is still packed, sequenced and tapped when :meth:`send` is called. MAVLink is a
        byte stream, so several frames in one TCP write, serial write or UDP datagram parse the same
        as one per write; the lockstep loop uses this for its per-frame setpoint + TIMESYNC pair.
        """
        if self._batch is not None:  # nested: the outer batch writes
            yield
            return
        self._batch = []
        try:
            yield
        finally:
            held, self._batch = self._batch, None
            if held and not self._closed:
                self._write(b"".join(held))

    # ---------------------------------------------------------------- lifetime
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:
                pass

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Link({self.url!r}, frames_in={self.stats.frames_in}, bad={self.stats.bad_frames})"


def connect(
    url: str,
    *,
    source_system: int = 255,
    source_component: int = 190,
    signing_key: bytes | None = None,
    signing_link_id: int = 0,
    allow_unsigned: Callable[[Any, int], bool] | None = None,
    baud: int | None = None,
    tcp_retries: int = 0,
    autoreconnect: bool = False,
    clock_ns: Callable[[], int] = time.monotonic_ns,
) -> Link:
    """Open a MAVLink 2 link from a mavutil-style string; :class:`LinkError` names the URL if it fails.

    ``source_system`` 255 is ArduPilot's default ``MAV_GCS_SYSID``, so our heartbeats feed its GCS
    failsafe. ``signing_key`` (32 bytes) signs everything we send and checks what we receive.
    """
    for name, value in (("source_system", source_system), ("source_component", source_component)):
        if not isinstance(value, int) or not 1 <= value <= 255:
            raise LinkError(f"{url!r}: {name} must be 1..255, got {value!r}")
    address = parse_url(url, baud=baud)
    try:
        conn = _open_transport(address, tcp_retries, autoreconnect)
    except LinkError:
        raise
    except Exception as exc:  # OSError, serial.SerialException, ValueError, socket.gaierror ...
        raise LinkError(f"cannot open MAVLink link {url!r}: {type(exc).__name__}: {exc}") from exc
    link = Link(conn, address, source_system=source_system, source_component=source_component,
                clock_ns=clock_ns)
    if signing_key is not None:
        try:
            link.setup_signing(signing_key, link_id=signing_link_id, allow_unsigned=allow_unsigned)
        except LinkError:
            link.close()
            raise
    return link


def _open_transport(address: LinkAddress, tcp_retries: int, autoreconnect: bool) -> Any:
    """The byte endpoint under a Link (:mod:`tvpomdp_hil.transport`)."""
    if address.kind == "inproc":
        from tvpomdp_hil.transport import pipe

        return pipe.connect(address.device)
    if address.kind == "serial":
        if not os.path.exists(address.device) and address.device.startswith("/"):
            raise LinkError(f"MAVLink URL {address.url!r}: serial device {address.device} does not exist")
        from tvpomdp_hil.transport.serialport import SerialPort

        return SerialPort(address.url, address.device, address.baud or 57600, autoreconnect=autoreconnect)
    from tvpomdp_hil.transport.sockets import RECONNECT_S, open_endpoint

    return open_endpoint(address.url, max_peers=1, max_clients=1,
                         reconnect_s=RECONNECT_S if autoreconnect else None, connect_retries=tcp_retries)


def offline_link(*, source_system: int = 255, source_component: int = 190,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> Link:
    """A Link with no transport: :meth:`Link.feed` parses bytes, :meth:`Link.send` only packs and taps."""
    return Link(None, LinkAddress("offline:", "udp", ""), source_system=source_system,
                source_component=source_component, clock_ns=clock_ns)


MAVLINK = mavlink
__all__ = ["Link", "LinkAddress", "LinkStats", "RawFrame", "connect", "offline_link", "parse_url"]
