"""Stop requests (Ctrl-C, SIGTERM) that never tear a record in half.

Python raises ``KeyboardInterrupt`` between any two bytecodes of the main thread. Raised inside an
MCAP write it leaves half a record on disk that the footer written by ``close()`` then follows, so
the whole log reads as corrupt; raised between logging a record and scoring it, the run's summary
no longer matches what its log replays to. :func:`install` replaces the SIGINT/SIGTERM handlers
with one that defers the interrupt while the main thread is inside :data:`critical` and raises it
as ``KeyboardInterrupt`` when the outermost critical section ends, so every stop still arrives, at
most one record later.

``critical`` is reentrant and cheap (no generator, ~0.3 µs); other threads pass through it
untouched because signal handlers only ever run in the main thread.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType
from typing import Any

_MAIN = threading.main_thread()
_depth = 0
_pending = False


def _request_stop(signum: int, frame: FrameType | None) -> None:
    global _pending
    if _depth > 0:
        _pending = True
        return
    raise KeyboardInterrupt


class _Critical:
    """``with critical:`` — an interrupt arriving inside is raised at the end of the outermost block."""

    __slots__ = ()

    def __enter__(self) -> None:
        global _depth
        if threading.current_thread() is _MAIN:
            _depth += 1

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        global _depth, _pending
        if threading.current_thread() is not _MAIN:
            return False
        _depth -= 1
        if _depth == 0 and _pending and exc_type is None:
            # an exception already in flight goes first; the stop is raised at the next block's end
            _pending = False
            raise KeyboardInterrupt
        return False


critical = _Critical()


def stop_pending() -> bool:
    """True while a deferred stop waits for the current critical section to end."""
    return _pending


def install() -> dict[int, Any]:
    """Route SIGINT and SIGTERM through the deferring handler (main thread only).

    Only handlers still at their defaults are replaced, so an embedding application keeps its own.
    Returns the previous handlers by signal number, for :func:`restore`.
    """
    if threading.current_thread() is not _MAIN:
        return {}
    previous: dict[int, Any] = {}
    defaults = {signal.SIGINT: (signal.default_int_handler, signal.SIG_DFL), signal.SIGTERM: (signal.SIG_DFL,)}
    for sig, default in defaults.items():
        if signal.getsignal(sig) in default:
            previous[sig] = signal.signal(sig, _request_stop)
    return previous


def restore(previous: dict[int, Any]) -> None:
    """Put back the handlers :func:`install` replaced."""
    global _pending
    for sig, handler in previous.items():
        signal.signal(sig, handler)
    _pending = False


__all__ = ["critical", "install", "restore", "stop_pending"]
