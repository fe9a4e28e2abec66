"""MAVLink 2 message signing as ArduPilot does it (``--signing-key`` or SETUP_SIGNING at run time).

With a key, every link signs what it sends (``link_id`` = channel number) and drops unsigned or badly
signed input — except on "channel 0" (every client of the *first* ``--link``, ArduPilot's SERIAL0 /
USB) and RADIO / RADIO_STATUS anywhere. Dropped frames never reach the handlers: no ACK, no failsafe
refresh. SETUP_SIGNING is refused while armed; an all-zero key with timestamp 0 switches signing off.

Key rules (the same as MAVProxy's and the controller's): ``passphrase:TEXT`` is a passphrase; an
existing file holds 32 raw bytes or 64 hex digits, or else a passphrase; anything else is a
passphrase; a passphrase's key is ``sha256(passphrase)``.
"""

from __future__ import annotations

import time

from tvpomdp_hil.signing import harden_replay_window, load_signing_key

from .links import Channel
from .mavlink import mavlink

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00 UTC; timestamps count 10 µs from here
ALWAYS_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})


def load_key(value: str) -> bytes:
    """The 32-byte key of ``--signing-key``, read by exactly the controller's rules (a pure helper)."""
    return load_signing_key(value)


def now_timestamp() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)


class Signing:
    """The vehicle's signing state, applied to every channel."""

    def __init__(self, key: bytes | None) -> None:
        self.key = key
        self.timestamp = now_timestamp() if key else 0
        # one replay table for every channel, as ArduPilot keeps: a frame replayed into another link
        # is refused too
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}

    def apply(self, ch: Channel, link_id: int, channel0: bool) -> None:
        """Configure ``ch``'s encoder and parser for the current key (or turn signing off)."""
        enc, dec = ch.codec.signing, ch.parser.signing
        if self.key is None:
            enc.secret_key = dec.secret_key = None
            enc.sign_outgoing = False
            dec.allow_unsigned_callback = None
            return
        enc.secret_key = dec.secret_key = self.key
        dec.stream_timestamps = self.stream_timestamps
        harden_replay_window(ch.parser)
        enc.sign_outgoing = True
        enc.link_id = link_id & 0xFF
        enc.timestamp = max(enc.timestamp, self.timestamp)
        dec.timestamp = max(dec.timestamp, self.timestamp)
        dec.allow_unsigned_callback = (lambda _mav, _mid: True) if channel0 else (lambda _mav, mid: mid in ALWAYS_ACCEPTED)

    def setup(self, key: bytes, timestamp: int) -> None:
        """SETUP_SIGNING: a new key and timestamp; all zero turns signing off."""
        if not any(key) and timestamp == 0:
            self.key = None
            self.timestamp = 0
            return
        self.key = bytes(key)
        self.timestamp = max(int(timestamp), now_timestamp())
