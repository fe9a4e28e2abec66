"""MAVLink 2 signing keys for the controller: load them, store them, push them to an autopilot.

A key is 32 bytes. :func:`load_signing_key` takes a path or a passphrase and returns the key
(:func:`resolve_signing_key` also says where it came from); it decides in this order:

1. ``passphrase:TEXT`` — always a passphrase (for text that looks like a path);
2. an existing file — its contents are the key:
   exactly 32 bytes that are not printable text → the raw key (a random key is printable text
   with probability ~1e-14; a 32-byte *text* file is a passphrase); otherwise, stripped of surrounding whitespace, 64 hex digits →
   the key in hex; otherwise the text (UTF-8, trailing newline removed) is a passphrase;
3. an argument that looks like a path (contains ``/`` or ``\\``, starts with ``~`` or ``.``, or
   ends in ``.key``) but names no file → :class:`~tvpomdp_hil.errors.ConfigError` (a mistyped
   key path must not silently become a passphrase and a different key);
4. anything else — a passphrase.

A passphrase becomes ``sha256(passphrase as UTF-8)``, the rule MAVProxy's ``signing setup``
uses, so the same words give the same key in MAVProxy, QGroundControl-by-key and here. A literal
argument is never read as hex (MAVProxy would hash it), only file contents are.

Pushing a key (:func:`setup_signing_message` / :func:`send_setup_signing`) sends SETUP_SIGNING
(msg 256). ArduPilot refuses it while armed ("Won't setup signing when armed") and gives no
COMMAND_ACK for it either way; once accepted, the vehicle signs everything and drops unsigned input
on every link except channel 0 (USB; tcp:5760 in ArduPilot SITL), RADIO and RADIO_STATUS excepted.
An all-zero key with timestamp 0 disables signing. Send it over a link you trust (USB), once.
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tvpomdp_hil.errors import ConfigError

KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1420070400
"""2015-01-01 00:00 UTC: MAVLink signing timestamps count 10 µs units from here."""
PASSPHRASE_PREFIX = "passphrase:"
_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


@dataclass(frozen=True, slots=True)
class SigningKey:
    """A 32-byte key and where it came from (``file-raw``, ``file-hex``, ``file-passphrase``, ``passphrase``)."""

    key: bytes
    origin: str
    source: str = ""

    @property
    def fingerprint(self) -> str:
        """First 8 hex digits of sha256(key): safe to log, identifies the key."""
        return key_fingerprint(self.key)


def passphrase_key(passphrase: str) -> bytes:
    """MAVProxy's rule: the key is sha256 of the passphrase text."""
    if not passphrase:
        raise ConfigError("signing passphrase is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def key_fingerprint(key: bytes) -> str:
    return hashlib.sha256(key).hexdigest()[:8]


def _looks_like_path(text: str) -> bool:
    return "/" in text or "\\" in text or text.startswith(("~", ".")) or text.endswith(".key")


def _is_text(data: bytes) -> bool:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(c.isprintable() or c in "\t\r\n" for c in text)


def key_from_bytes(data: bytes, source: str) -> SigningKey:
    """Interpret the contents of a key file (see the module docstring)."""
    if not data.strip():
        raise ConfigError("signing key file is empty", source=source)
    if len(data) == KEY_LEN and not _is_text(data):
        return SigningKey(bytes(data), "file-raw", source)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"signing key file holds {len(data)} bytes that are neither a 32-byte key, "
                          "64 hex digits nor UTF-8 passphrase text", source=source) from None
    stripped = text.strip()
    if _HEX_KEY.match(stripped):
        return SigningKey(bytes.fromhex(stripped), "file-hex", source)
    passphrase = text.rstrip("\r\n")
    return SigningKey(passphrase_key(passphrase), "file-passphrase", source)


def load_signing_key(path_or_passphrase: str | os.PathLike[str]) -> bytes:
    """The 32-byte key for ``--signing-key`` (rules: module docstring); ConfigError names the file."""
    return resolve_signing_key(path_or_passphrase).key


def resolve_signing_key(path_or_passphrase: str | os.PathLike[str]) -> SigningKey:
    """Like :func:`load_signing_key`, with where the key came from and its fingerprint (for logs)."""
    arg = os.fspath(path_or_passphrase)
    if not isinstance(arg, str) or not arg:
        raise ConfigError("--signing-key: empty (give a key file or a passphrase)")
    if arg.startswith(PASSPHRASE_PREFIX):
        return SigningKey(passphrase_key(arg[len(PASSPHRASE_PREFIX):]), "passphrase")
    p = Path(arg).expanduser()
    if p.exists():
        if p.is_dir():
            raise ConfigError("signing key path is a directory, not a key file", source=str(p))
        try:
            data = p.read_bytes()
        except OSError as e:
            raise ConfigError(f"cannot read signing key file ({e.strerror or e})", source=str(p)) from None
        return key_from_bytes(data, str(p))
    if _looks_like_path(arg):
        raise ConfigError(f"signing key file not found (to use this text as a passphrase, write "
                          f"{PASSPHRASE_PREFIX}{arg})", source=str(p))
    return SigningKey(passphrase_key(arg), "passphrase")


def write_key_file(path: str | os.PathLike[str], key: bytes, *, hex_text: bool = True) -> Path:
    """Write a key file readable only by its owner (mode 0600): 64 hex digits + newline, or raw bytes."""
    if len(key) != KEY_LEN:
        raise ConfigError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    p = Path(path)
    data = (key.hex() + "\n").encode() if hex_text else bytes(key)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(p, 0o600)
    return p


def new_key() -> bytes:
    return os.urandom(KEY_LEN)


def signing_timestamp(unix_s: float | None = None) -> int:
    """Signing timestamp (10 µs units since 2015-01-01) for ``unix_s`` (default: now)."""
    t = time.time() if unix_s is None else unix_s
    return int(max(t - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


def setup_signing_message(key: bytes, *, target_system: int, target_component: int = 1,
                          timestamp: int | None = None) -> Any:
    """SETUP_SIGNING carrying ``key`` (all-zero key + timestamp 0 disables signing on ArduPilot)."""
    from tvpomdp_hil.mav.dialect import mavlink

    if len(key) != KEY_LEN:
        raise ConfigError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    ts = signing_timestamp() if timestamp is None else timestamp
    return mavlink.MAVLink_setup_signing_message(target_system, target_component, list(key), ts)


def disable_signing_message(*, target_system: int, target_component: int = 1) -> Any:
    return setup_signing_message(bytes(KEY_LEN), target_system=target_system, target_component=target_component,
                                 timestamp=0)


def send_setup_signing(link: Any, key: bytes, *, target_system: int, target_component: int = 1,
                       armed: bool | None = None) -> bytes:
    """Send SETUP_SIGNING on ``link`` (a :class:`~tvpomdp_hil.mav.link.Link`); return the frame.

    ``armed=True`` (e.g. ``vehicle.armed``) raises instead of sending: ArduPilot refuses the key
    while armed and says so only in a STATUSTEXT. After sending, set the same key on the link
    (``link.setup_signing(key)``) or reconnect with ``connect(..., signing_key=key)``.
    """
    if armed:
        raise ConfigError("SETUP_SIGNING: the vehicle is armed; ArduPilot refuses a new key while armed")
    return link.send(setup_signing_message(key, target_system=target_system, target_component=target_component))


NEW_STREAM_WINDOW = 6000 * 1000
"""A new (link_id, sysid, compid) stream may start at most 60 s (in 10 µs units) behind our clock."""


def harden_replay_window(link_or_parser: Any) -> None:
    """Make a parser verify a signature *before* recording the stream's timestamp.

    pymavlink 2.4.50 records the timestamp of a new or known stream first and checks the signature
    after, so one forged frame carrying a far-future timestamp for the vehicle's stream makes every
    genuine frame after it look like a replay (and forged frames can grow the stream table without
    bound). This replaces ``check_signature`` on that one parser instance (a Link's or a mavutil
    connection's ``mav``) with the same rules in the safe order. Idempotent.
    """
    mav = getattr(link_or_parser, "_mav", None) or getattr(link_or_parser, "mav", None) or link_or_parser
    signing = mav.signing

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        if signing.secret_key is None:
            return False
        if hashlib.sha256(bytes(signing.secret_key) + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = low | (high << 32)
        stream = (msgbuf[-13], src_system, src_component)
        last = signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # replay (or reordered)
        if last is None and timestamp + NEW_STREAM_WINDOW < signing.timestamp:
            return False  # a new stream more than a minute old
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True

    mav.check_signature = check_signature


@dataclass(frozen=True, slots=True)
class SigningCounters:
    """Signature outcomes seen by one parser (pymavlink's counters)."""

    signed_frames: int
    good: int
    bad: int
    """Bad signature, replayed or too old timestamp (pymavlink counts them together)."""
    unsigned_accepted: int
    rejected_by_callback: int


def signing_counters(link: Any) -> SigningCounters:
    """Read pymavlink's signing counters from a Link (or a mavutil connection)."""
    mav = getattr(link, "_mav", None) or getattr(link, "mav", None)
    s = getattr(mav, "signing", None)

    def get(name: str) -> int:
        return int(getattr(s, name, 0) or 0)

    return SigningCounters(get("sig_count"), get("goodsig_count"), get("badsig_count"), get("unsigned_count"),
                           get("reject_count"))
