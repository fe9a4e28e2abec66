"""Split a MAVLink byte stream into whole frames without decoding or re-encoding them.

A :class:`Framer` finds frames by their start byte (0xFE MAVLink 1, 0xFD MAVLink 2) and length
field, and checks the CRC of every message id the ``ardupilotmega`` dialect knows (with its
``crc_extra``). A frame whose CRC fails, or bytes that are not a frame, come out as *junk* runs:
still forwarded byte for byte by the proxy, but not subject to frame faults. Unknown message ids
cannot be checked and are passed as frames on their length alone. Signed frames keep their
13-byte signature trailer untouched, so signatures stay valid through the proxy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tvpomdp_hil.mav.dialect import mavlink

STX_V1 = 0xFE
STX_V2 = 0xFD
V1_OVERHEAD = 8  # stx len seq sys comp msgid + crc16
V2_OVERHEAD = 12  # stx len incompat compat seq sys comp msgid[3] + crc16
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_FRAME = V2_OVERHEAD + 255 + SIGNATURE_LEN

Kind = Literal["frame", "junk"]


@dataclass(frozen=True, slots=True)
class Unit:
    """A whole frame or a run of junk bytes, exactly as it was on the wire."""

    kind: Kind
    data: bytes
    msg_id: int = -1

    @property
    def is_frame(self) -> bool:
        return self.kind == "frame"


def frame_length(buf: bytes | bytearray, start: int = 0) -> int | None:
    """Total length of the frame starting at ``buf[start]`` (None if the header is incomplete)."""
    stx = buf[start]
    if len(buf) - start < 3:
        return None
    if stx == STX_V1:
        return V1_OVERHEAD + buf[start + 1]
    signed = buf[start + 2] & IFLAG_SIGNED
    return V2_OVERHEAD + buf[start + 1] + (SIGNATURE_LEN if signed else 0)


def frame_msg_id(frame: bytes | bytearray) -> int:
    if frame[0] == STX_V1:
        return frame[5]
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


def crc_ok(frame: bytes | bytearray) -> bool | None:
    """True/False for a known message id, None if the id is unknown (CRC cannot be checked)."""
    msg_id = frame_msg_id(frame)
    spec = mavlink.mavlink_map.get(msg_id)
    if spec is None:
        return None
    header = 6 if frame[0] == STX_V1 else 10
    payload_end = header + frame[1]
    crc = mavlink.x25crc(bytes(frame[1:payload_end]) + bytes([spec.crc_extra])).crc
    return crc == (frame[payload_end] | (frame[payload_end + 1] << 8))


class Framer:
    """Incremental framer: :meth:`push` bytes, get back frames and junk in wire order."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.junk_bytes = 0
        self.crc_failures = 0

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def push(self, data: bytes, *, final: bool = False) -> list[Unit]:
        """Frames and junk completed by ``data``; ``final`` (end of a datagram) holds nothing back."""
        self._buf.extend(data)
        out: list[Unit] = []
        junk = bytearray()
        buf = self._buf
        i = 0
        while i < len(buf):
            if buf[i] not in (STX_V1, STX_V2):
                junk.append(buf[i])
                i += 1
                continue
            n = frame_length(buf, i)
            if n is None or i + n > len(buf):
                if not final:
                    break  # wait for more bytes
                junk.append(buf[i])  # a start byte whose frame never completed
                i += 1
                continue
            frame = bytes(buf[i:i + n])
            ok = crc_ok(frame)
            if ok is False:
                self.crc_failures += 1
                junk.append(buf[i])  # resynchronise on the next start byte
                i += 1
                continue
            if junk:
                out.append(self._junk(junk))
                junk = bytearray()
            out.append(Unit("frame", frame, frame_msg_id(frame)))
            self.frames += 1
            i += n
        if junk:
            out.append(self._junk(junk))
        del buf[:i]
        return out

    def flush(self) -> list[Unit]:
        """Release what is held back (an incomplete frame): its start byte as junk, the rest re-framed."""
        return self.push(b"", final=True)

    def discard(self) -> int:
        """Forget what is held back (the tail of a closed TCP connection); return its length."""
        n = len(self._buf)
        self._buf = bytearray()
        self.junk_bytes += n
        return n

    def _junk(self, data: bytes | bytearray) -> Unit:
        self.junk_bytes += len(data)
        return Unit("junk", bytes(data))
