"""Read telemetry logs (``.tlog``): each frame is an 8-byte big-endian UNIX time in µs + one raw frame.

Used to replay recordings of a real autopilot through the codec (tests) and for postmortems.
Corrupt or truncated tails are skipped and counted, never raised.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.mav.dialect import new_parser

_STAMP = struct.Struct(">Q")
_MAGIC_V1, _MAGIC_V2 = 0xFE, 0xFD


@dataclass(frozen=True, slots=True)
class TlogFrame:
    t_unix_us: int
    msg: Any


@dataclass(slots=True)
class TlogStats:
    frames: int = 0
    bad: int = 0


def _frame_length(buf: bytes, i: int) -> int | None:
    magic = buf[i]
    if magic == _MAGIC_V2 and i + 3 <= len(buf):
        return 12 + buf[i + 1] + (13 if buf[i + 2] & 0x01 else 0)
    if magic == _MAGIC_V1 and i + 2 <= len(buf):
        return 8 + buf[i + 1]
    return None


def iter_tlog(path: str | os.PathLike[str], stats: TlogStats | None = None) -> Iterator[TlogFrame]:
    """Yield every decodable frame of a tlog with its recorded UNIX time (µs)."""
    p = Path(path)
    try:
        buf = p.read_bytes()
    except OSError as exc:
        raise LinkError(f"tlog {p}: cannot read: {exc.strerror or exc}") from exc
    stats = stats if stats is not None else TlogStats()
    mav = new_parser()
    i = 0
    while i + 8 < len(buf):
        (t_us,) = _STAMP.unpack_from(buf, i)
        length = _frame_length(buf, i + 8)
        if length is None or i + 8 + length > len(buf):
            stats.bad += 1
            i += 1  # resynchronise byte by byte
            continue
        frame = buf[i + 8 : i + 8 + length]
        try:
            msg = mav.decode(bytearray(frame))
        except Exception:
            stats.bad += 1
            i += 1
            continue
        stats.frames += 1
        yield TlogFrame(t_us, msg)
        i += 8 + length


class TlogWriter:
    """Write frames as a tlog (for MAVProxy / Mission Planner); use :meth:`tap` with ``Link.add_tap``.

    Frames carry monotonic times; the tlog wants UNIX µs, so ``unix_offset_ns`` (UNIX − monotonic,
    taken at construction by default) is added.
    """

    def __init__(self, path: str | os.PathLike[str], *, unix_offset_ns: int | None = None) -> None:
        import time

        self.path = Path(path)
        try:
            self._f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise LinkError(f"tlog {self.path}: cannot create: {exc.strerror or exc}") from exc
        self.unix_offset_ns = (time.time_ns() - time.monotonic_ns()) if unix_offset_ns is None else unix_offset_ns
        self.frames = 0

    def write(self, frame: bytes, unix_us: int) -> None:
        self._f.write(_STAMP.pack(unix_us) + bytes(frame))
        self.frames += 1

    def tap(self, frame: Any) -> None:
        self.write(frame.data, (frame.monotonic_ns + self.unix_offset_ns) // 1000)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
