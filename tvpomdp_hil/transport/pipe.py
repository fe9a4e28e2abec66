"""In-process byte pipes: a server and its clients in one process, bytes handed over in memory.

A server calls :func:`listen` with a name and a ``pump`` callable; a client opens ``inproc:NAME``
(:func:`connect`) and gets a :class:`PipeEnd` whose peer end the server takes from
:meth:`PipeListener.accept`. Bytes written to one end are readable at the other; nothing is copied
through the kernel and no thread runs. When a client waits for input and has none, its end calls
the server's ``pump`` first, so a server that only answers (the lockstep SITL) runs exactly when
its client waits for it. The data are the same bytes a socket would carry (MAVLink frames,
signed where signing is on); only the carrier differs. A server that raises inside ``pump`` ends
like a crashed server process: its traceback goes to stderr, its end of the pipe is closed, and the
client sees end of stream (:attr:`PipeEnd.eof`, :attr:`PipeEnd.pump_error`) instead of the exception.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.transport.sockets import ByteEndpoint, Chunk

IDLE_SLEEP_S = 0.002
"""A client that waits and still has nothing after a pump sleeps this long per try (no busy spin)."""


class PipeEnd(ByteEndpoint):
    """One end of an in-memory byte stream: a byte endpoint with nothing for select()
    (:meth:`wait_readable` does the waiting)."""

    kind = "inproc"

    def __init__(self, url: str) -> None:
        self.url = url
        self.peer: PipeEnd | None = None
        self.pump: Callable[[], None] | None = None
        self.pump_error: BaseException | None = None
        """What the server raised inside :attr:`pump`, if it did (it is then gone)."""
        self._rx = bytearray()
        self.closed = False
        self.bytes_in = 0
        self.bytes_out = 0

    @property
    def eof(self) -> bool:
        """The other end was closed (and everything it wrote has been read)."""
        return not self._rx and (self.peer is None or self.peer.closed)

    @property
    def pending(self) -> int:
        return len(self._rx)

    def fds(self) -> list[int]:
        return []

    @property
    def address(self) -> tuple[str, int]:
        return (self.url, 0)

    @property
    def local_address(self) -> tuple[str, int] | None:
        return None

    @property
    def bound(self) -> str:
        return self.url

    def write(self, data: bytes, to: object = None) -> bool:
        """Hand ``data`` to the other end; False if the peer is closed (the bytes are dropped, as on a reset socket)."""
        if self.closed:
            raise LinkError(f"{self.url}: pipe is closed")
        peer = self.peer
        if peer is None or peer.closed:
            return False
        peer._rx += data
        self.bytes_out += len(data)
        return True

    def recv(self, max_bytes: int = 1 << 30) -> bytes:
        """Everything received so far (up to ``max_bytes``); ``b""`` if nothing."""
        if not self._rx:
            return b""
        if len(self._rx) <= max_bytes:
            data = bytes(self._rx)
            self._rx.clear()
        else:
            data = bytes(self._rx[:max_bytes])
            del self._rx[:max_bytes]
        self.bytes_in += len(data)
        return data

    def read(self, fd: int = -1) -> list[Chunk]:
        """What :meth:`recv` returns, as the byte endpoints' chunks (none if nothing arrived)."""
        data = self.recv()
        return [Chunk(data, False, self)] if data else []

    def wait_readable(self, timeout_s: float | None) -> bool:
        """True if bytes are there, after running the peer's pump once; sleeps briefly if still none."""
        if not self._rx and self.pump is not None and not self.closed:
            try:
                self.pump()
            except Exception as exc:  # the server crashed: end of stream for us, as with a dead process
                self.pump_error, self.pump = exc, None
                print(f"{self.url}: in-process server failed:", file=sys.stderr)
                traceback.print_exc(file=sys.stderr)
                if self.peer is not None:
                    self.peer.close()
        if self._rx:
            return True
        if timeout_s is None or timeout_s > 0:
            time.sleep(IDLE_SLEEP_S if timeout_s is None else min(timeout_s, IDLE_SLEEP_S))
        return bool(self._rx)

    def close(self) -> None:
        self.closed = True
        self._rx.clear()


class PipeListener:
    """A named in-process server: clients that connected, waiting to be accepted."""

    def __init__(self, name: str, pump: Callable[[], None] | None) -> None:
        self.name = name
        self.pump = pump
        self._backlog: list[PipeEnd] = []
        self.closed = False

    @property
    def url(self) -> str:
        return f"inproc:{self.name}"

    def accept(self) -> list[PipeEnd]:
        """Server ends of the clients that connected since the last call."""
        out, self._backlog = self._backlog, []
        return out

    def close(self) -> None:
        self.closed = True
        if _listeners.get(self.name) is self:
            del _listeners[self.name]
        for end in self._backlog:
            end.close()
        self._backlog.clear()


_listeners: dict[str, PipeListener] = {}


def listen(name: str, pump: Callable[[], None] | None = None) -> PipeListener:
    """Register ``inproc:NAME`` in this process; LinkError if the name is taken."""
    if name in _listeners:
        raise LinkError(f"inproc:{name}: already listening in this process")
    lst = PipeListener(name, pump)
    _listeners[name] = lst
    return lst


def connect(name: str) -> PipeEnd:
    """The client end of a new pipe to the server listening on ``inproc:NAME``; LinkError if none."""
    lst = _listeners.get(name)
    if lst is None:
        raise LinkError(f"inproc:{name}: no in-process server listens on that name "
                        f"(listening: {', '.join(sorted(_listeners)) or 'none'})")
    client, server = PipeEnd(f"inproc:{name}"), PipeEnd(f"inproc:{name}#server")
    client.peer, server.peer = server, client
    client.pump = lst.pump
    lst._backlog.append(server)
    return client
