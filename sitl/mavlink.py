"""The one place the SITL binds pymavlink: MAVLink 2 with the ardupilotmega dialect.

The dialect module is imported directly (not through ``mavutil``), so the SITL never touches
pymavlink's process-global dialect selection. :func:`encode` packs a message into the frame
pymavlink's ``pack`` would give, with less Python per frame.
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["encode", "mavlink", "new_codec"]

_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, payload length, incompat, compat, seq, system, component, id
_CRC = struct.Struct("<H")


def new_codec(src_system: int = 1, src_component: int = 1) -> mavlink.MAVLink:
    """An encoder/decoder with its own sequence counter; robust parsing never raises on bad bytes."""
    mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    return mav


def _payload_of(mav: Any, crc_extra: int, payload: bytes, force_mavlink1: bool = False) -> tuple[int, bytes]:
    return crc_extra, payload


def encode(msg: mavlink.MAVLink_message, codec: mavlink.MAVLink) -> bytes:
    """``msg.pack(codec)``, byte for byte, for an unsigned MAVLink 2 frame (a signed one is pymavlink's own).

    Hand-written because pymavlink's ``_pack`` builds a header object, a bytearray and a CRC object
    and strips the payload's trailing zeros one byte at a time: ~5.6 µs of a frame's ~2 µs here, and
    the SITL packs ~60 frames per simulated second. The message's own ``pack`` still lays out the
    payload (its field order and formats); only the framing is done here: the header, trailing zeros
    stripped to at least one byte, the CRC-16/MCRF4XX over header and payload plus the message's CRC
    extra (pymavlink's C ``mcrf4xx``). ``tests/test_sitl_units.py`` compares both on every message the
    SITL sends.
    """
    if codec.signing.sign_outgoing or mavlink.mcrf4xx is None:
        return msg.pack(codec)
    msg._pack = _payload_of  # the message's pack hands its payload to us instead of framing it
    try:
        crc_extra, payload = msg.pack(codec)
    finally:
        del msg._pack
    body = payload.rstrip(b"\0") or payload[:1]
    mid = msg._header.msgId
    head = _V2_HEADER.pack(253, len(body), 0, 0, codec.seq, codec.srcSystem, codec.srcComponent, mid & 0xFFFF,
                           mid >> 16)
    crc = mavlink.mcrf4xx(head[1:] + body + bytes((crc_extra,)), 0xFFFF)
    return head + body + _CRC.pack(crc)
