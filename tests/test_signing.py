"""MAVLink 2 signing, controller side: key files, SETUP_SIGNING, and rejection on real loopback links."""

from __future__ import annotations

import hashlib
import os
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.mav.dialect import mavlink, new_parser
from tvpomdp_hil.mav.link import Link, connect, offline_link
from tvpomdp_hil.signing import (
    disable_signing_message,
    harden_replay_window,
    load_signing_key,
    passphrase_key,
    resolve_signing_key,
    send_setup_signing,
    setup_signing_message,
    signing_counters,
    signing_timestamp,
    write_key_file,
)

KEY = hashlib.sha256(b"correct horse battery staple").digest()
OTHER = hashlib.sha256(b"wrong key").digest()


# ------------------------------------------------------------------ key files
def test_key_formats_and_precedence(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(200, 232)))  # 32 bytes, not text
    assert load_signing_key(raw) == bytes(range(200, 232)) and resolve_signing_key(str(raw)).origin == "file-raw"
    hexf = tmp_path / "hex.key"
    hexf.write_text("  " + KEY.hex().upper() + "\n")
    assert load_signing_key(hexf) == KEY and resolve_signing_key(hexf).origin == "file-hex"
    phrase = tmp_path / "phrase.txt"
    phrase.write_text("correct horse battery staple\n")
    assert load_signing_key(phrase) == KEY and resolve_signing_key(phrase).origin == "file-passphrase"
    text32 = tmp_path / "t32"
    text32.write_text("a" * 31 + "\n")  # 32 bytes of text: a passphrase, not a raw key
    assert load_signing_key(text32) == hashlib.sha256(b"a" * 31).digest()
    # a literal is a passphrase hashed as MAVProxy's `signing setup` does (never hex)
    assert load_signing_key("correct horse battery staple") == KEY == passphrase_key("correct horse battery staple")
    assert load_signing_key(KEY.hex()) == hashlib.sha256(KEY.hex().encode()).digest()
    assert load_signing_key("passphrase:./not/a/file") == hashlib.sha256(b"./not/a/file").digest()
    assert resolve_signing_key(hexf).fingerprint == hashlib.sha256(KEY).hexdigest()[:8]


def test_key_errors_name_the_file(tmp_path: Path) -> None:
    empty = tmp_path / "empty.key"
    empty.write_bytes(b"")
    blank = tmp_path / "blank.key"
    blank.write_text("\n \n")
    binary = tmp_path / "bin.key"
    binary.write_bytes(b"\xff\xfe" * 20)
    for path, words in [(empty, "empty"), (blank, "empty"), (binary, "neither"), (tmp_path, "directory"),
                        (tmp_path / "missing.key", "not found"), (tmp_path / "sub" / "k", "not found")]:
        with pytest.raises(ConfigError, match=words) as e:
            load_signing_key(path)
        assert str(path) in str(e.value)
    with pytest.raises(ConfigError, match="empty"):
        load_signing_key("")
    with pytest.raises(ConfigError, match="empty"):
        load_signing_key("passphrase:")
    if os.geteuid() != 0:
        locked = tmp_path / "locked.key"
        locked.write_text(KEY.hex())
        locked.chmod(0)
        with pytest.raises(ConfigError, match="cannot read") as e:
            load_signing_key(locked)
        assert str(locked) in str(e.value)


def test_write_key_file_is_private_and_round_trips(tmp_path: Path) -> None:
    p = write_key_file(tmp_path / "k.key", KEY)
    assert p.stat().st_mode & 0o777 == 0o600 and load_signing_key(p) == KEY
    q = write_key_file(tmp_path / "r.key", OTHER, hex_text=False)
    assert load_signing_key(q) == OTHER
    with pytest.raises(ConfigError):
        write_key_file(tmp_path / "short", b"x" * 31)


def test_setup_signing_messages() -> None:
    ts = signing_timestamp(1420070400 + 10.0)
    assert ts == 1_000_000
    link = offline_link()
    frame = send_setup_signing(link, KEY, target_system=1, target_component=1)
    msg = new_parser().parse_buffer(frame)[0]
    assert msg.get_type() == "SETUP_SIGNING" and bytes(msg.secret_key) == KEY and msg.target_system == 1
    assert abs(msg.initial_timestamp - signing_timestamp()) < 100_000 * 5
    off = disable_signing_message(target_system=1)
    assert bytes(off.secret_key) == bytes(32) and off.initial_timestamp == 0
    with pytest.raises(ConfigError, match="armed"):
        send_setup_signing(link, KEY, target_system=1, armed=True)
    with pytest.raises(ConfigError):
        setup_signing_message(b"short", target_system=1)


# ------------------------------------------------------------------ two endpoints on loopback
def numbered(i: int, name: bytes = b"seq") -> Any:
    return mavlink.MAVLink_named_value_int_message(i, name, i)


def drain(link: Link, seconds: float = 0.4) -> list[Any]:
    out: list[Any] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out += link.recv_all(0.02)
    return out


def values(msgs: list[Any], name: str) -> list[int]:
    return [m.value for m in msgs if m.get_type() == "NAMED_VALUE_INT" and m.name == name]


@pytest.fixture
def vehicle_side() -> Iterator[Link]:
    """The receiving end with a key (here playing the vehicle; the controller side is the same Link)."""
    link = connect("udpin:127.0.0.1:0", source_system=1, source_component=1, signing_key=KEY,
                   allow_unsigned=lambda mav, msg_id: msg_id in (mavlink.MAVLINK_MSG_ID_RADIO_STATUS,))
    try:
        yield link
    finally:
        link.close()


def send_raw(port: int, frames: list[bytes]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for f in frames:
            s.sendto(f, ("127.0.0.1", port))
            time.sleep(0.001)


def test_signed_accepted_unsigned_wrong_replayed_rejected(vehicle_side: Link) -> None:
    rx = vehicle_side
    port = rx.local_address[1]
    url = f"udpout:127.0.0.1:{port}"
    before = rx.stats.bad_frames

    good = connect(url, source_system=255, signing_key=KEY, signing_link_id=1)
    sent: list[bytes] = []
    good.add_tap(lambda f: sent.append(f.data))
    for i in range(20):
        good.send(numbered(i, b"good"))
    assert values(drain(rx), "good") == list(range(20))
    c0 = signing_counters(rx)
    assert c0.good == 20 and c0.bad == 0 and rx.stats.bad_frames == before
    assert all(f[2] & 0x01 for f in sent)  # every frame we sent is signed

    unsigned = connect(url, source_system=250)
    for i in range(10):
        unsigned.send(numbered(i, b"unsig"))
    unsigned.send(mavlink.MAVLink_radio_status_message(200, 190, 50, 10, 5, 0, 0))  # allowed unsigned
    got = drain(rx)
    assert values(got, "unsig") == [] and [m.get_type() for m in got] == ["RADIO_STATUS"]
    c1 = signing_counters(rx)
    assert c1.rejected_by_callback == 10 and c1.unsigned_accepted == 1

    wrong = connect(url, source_system=251, signing_key=OTHER, signing_link_id=1)
    for i in range(10):
        wrong.send(numbered(i, b"wrong"))
    assert values(drain(rx), "wrong") == []
    c2 = signing_counters(rx)
    assert c2.bad - c1.bad == 10

    send_raw(port, sent[:10])  # a recorded stream played back verbatim
    assert values(drain(rx), "good") == []
    c3 = signing_counters(rx)
    assert c3.bad - c2.bad == 10 and c3.good == 20

    mav1 = new_parser(252, 1)
    v1_frames = [bytes(numbered(i, b"v1").pack(mav1, force_mavlink1=True)) for i in range(5)]
    send_raw(port, v1_frames)  # MAVLink 1 cannot be signed
    assert values(drain(rx), "v1") == []

    assert rx.stats.bad_frames - before == 10 + 10 + 10 + 5
    # and the genuine sender still gets through afterwards
    good.send(numbered(99, b"good"))
    assert values(drain(rx), "good") == [99]
    for link in (good, unsigned, wrong):
        link.close()


def _signed_frame(key: bytes, timestamp: int, *, sysid: int = 255, link_id: int = 1, value: int = 0) -> bytes:
    mav = new_parser(sysid, 190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    return bytes(numbered(value, b"ts").pack(mav))


def test_new_stream_older_than_a_minute_is_rejected(vehicle_side: Link) -> None:
    port = vehicle_side.local_address[1]
    now = signing_timestamp()
    send_raw(port, [_signed_frame(KEY, now - 100 * 100_000, link_id=7, value=1),  # 100 s old: rejected
                    _signed_frame(KEY, now + 1000, link_id=8, value=2)])
    assert values(drain(vehicle_side), "ts") == [2]


def test_timestamps_must_increase_per_stream(vehicle_side: Link) -> None:
    port = vehicle_side.local_address[1]
    t = signing_timestamp() + 10_000
    send_raw(port, [_signed_frame(KEY, t, value=1), _signed_frame(KEY, t, value=2), _signed_frame(KEY, t - 5, value=3),
                    _signed_frame(KEY, t + 1, value=4), _signed_frame(KEY, t + 1, sysid=254, value=5)])
    assert values(drain(vehicle_side), "ts") == [1, 4, 5]  # equal/older rejected; another stream is separate


def test_forged_frame_cannot_poison_the_replay_window(vehicle_side: Link) -> None:
    port = vehicle_side.local_address[1]
    t = signing_timestamp()
    send_raw(port, [_signed_frame(OTHER, t + 10**9, value=1), _signed_frame(KEY, t + 10, value=2)])
    assert values(drain(vehicle_side), "ts") == [2]


def test_hardened_parser_keeps_the_genuine_stream(vehicle_side: Link) -> None:
    harden_replay_window(vehicle_side)
    port = vehicle_side.local_address[1]
    t = signing_timestamp()
    send_raw(port, [_signed_frame(OTHER, t + 10**9, value=1), _signed_frame(KEY, t + 10, value=2),
                    _signed_frame(KEY, t + 10, value=3), _signed_frame(KEY, t - 100 * 100_000, link_id=9, value=4),
                    _signed_frame(KEY, t + 11, value=5)])
    assert values(drain(vehicle_side), "ts") == [2, 5]  # forged, replayed and stale-new-stream rejected
    assert signing_counters(vehicle_side).bad == 3


def test_signature_trailer_layout() -> None:
    frame = _signed_frame(KEY, 123456789, link_id=5)
    link_id, = struct.unpack("<B", frame[-13:-12])
    ts = int.from_bytes(frame[-12:-6], "little")
    assert (link_id, ts) == (5, 123456789)
    assert frame[-6:] == hashlib.sha256(KEY + frame[:-6]).digest()[:6]


# ------------------------------------------------------------------ the SITL with a key (black box)
def _sitl_signing_flag() -> bool:
    import subprocess
    import sys

    try:
        r = subprocess.run([sys.executable, "-m", "sitl", "--help"], capture_output=True, text=True, timeout=60,
                           cwd=Path(__file__).resolve().parent.parent)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return "--signing-key" in r.stdout


needs_sitl_signing = pytest.mark.skipif(not _sitl_signing_flag(), reason="python -m sitl has no --signing-key yet")


class RawGcs:
    """A GCS on a raw UDP socket (fixed address = one SITL channel) with its own signing packer."""

    def __init__(self, port: int, key: bytes | None, *, sysid: int = 255, link_id: int = 0) -> None:
        self.sysid = sysid
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.packer = new_parser(sysid, 190)
        if key is not None:
            s = self.packer.signing
            s.secret_key, s.sign_outgoing, s.link_id, s.timestamp = key, True, link_id, signing_timestamp()
        self.rx = offline_link()
        self.frames_in: list[bytes] = []
        self.rx.add_tap(lambda f: self.frames_in.append(f.data))

    def send(self, msg: Any) -> bytes:
        frame = bytes(msg.pack(self.packer))
        self.packer.seq = (self.packer.seq + 1) % 256
        self.send_raw(frame)
        return frame

    def send_raw(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.addr)

    def request(self, token: int) -> bytes:
        """REQUEST_MESSAGE(AUTOPILOT_VERSION) with param7 = token: each accepted one gets an ACK."""
        return self.send(mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, token))

    def acks(self, seconds: float = 1.5) -> int:
        """ACKs of REQUEST_MESSAGE addressed to our sysid (a UDP link answers every client it knows)."""
        n = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            n += sum(1 for m in self.rx.feed(data)
                     if m.get_type() == "COMMAND_ACK" and m.command == 512 and m.target_system == self.sysid)
        return n

    def hello(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def close(self) -> None:
        self.sock.close()


@pytest.fixture(scope="module")
def signed_sitl(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from sitl.testing import SitlProcess

    key_file = write_key_file(tmp_path_factory.mktemp("key") / "sitl.key", KEY)
    with SitlProcess(["--vehicle", "usv", "--speedup", "1", "--max-wall-s", "150", "--signing-key", str(key_file),
                      "--link", "tcpin:127.0.0.1:0", "--link", "udpin:127.0.0.1:0", "--link", "udpin:127.0.0.1:0"]) as s:
        yield s


def _udp_port(sitl: Any, n: int = 0) -> int:
    """Port of the n-th udpin link (links 2 and 3 of the SITL: ArduPilot's SERIAL1/SERIAL2)."""
    return int([u for u in sitl.links if u.startswith("udpin:")][n].rsplit(":", 1)[1])


@needs_sitl_signing
@pytest.mark.timeout(120)
def test_sitl_signed_accepted_unsigned_wrong_v1_replayed_rejected(signed_sitl: Any) -> None:
    port = _udp_port(signed_sitl)
    good, unsigned, wrong = RawGcs(port, KEY), RawGcs(port, None, sysid=254), RawGcs(port, OTHER, sysid=253)
    try:
        for g in (good, unsigned, wrong):
            g.hello()
        first = good.request(1)
        assert good.acks() == 1  # signed: accepted
        assert good.frames_in and all(f[0] == 0xFD and f[2] & 0x01 for f in good.frames_in)  # and it signs
        unsigned.request(2)
        assert unsigned.acks() == 0  # unsigned on a non-zero channel: dropped
        wrong.request(3)
        assert wrong.acks() == 0  # wrong key: dropped
        v1 = bytes(mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 4)
                   .pack(new_parser(252, 190), force_mavlink1=True))
        unsigned.send_raw(v1)
        assert unsigned.acks() == 0  # MAVLink 1 cannot be signed
        good.send_raw(first)
        assert good.acks() == 0  # replayed on the same channel: dropped
        good.request(5)
        assert good.acks() == 1  # and the genuine sender carries on
    finally:
        for g in (good, unsigned, wrong):
            g.close()


@needs_sitl_signing
@pytest.mark.timeout(60)
def test_sitl_channel_zero_accepts_unsigned_like_ardupilot_usb(signed_sitl: Any) -> None:
    from tvpomdp_hil.mav import codec

    link = connect(signed_sitl.tcp_url, source_system=250)  # the first --link = SERIAL0, no key
    try:
        link.send(codec.gcs_heartbeat())
        link.send(mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 6))
        end = time.monotonic() + 3.0
        acks = 0
        while time.monotonic() < end and not acks:
            acks += sum(1 for m in link.recv_all(0.05) if m.get_type() == "COMMAND_ACK" and m.command == 512)
        assert acks == 1
    finally:
        link.close()


@needs_sitl_signing
@pytest.mark.timeout(60)
def test_sitl_refuses_replay_from_another_link(signed_sitl: Any) -> None:
    good, other = RawGcs(_udp_port(signed_sitl, 0), KEY), RawGcs(_udp_port(signed_sitl, 1), None)
    try:
        good.hello()
        other.hello()
        frame = good.request(7)
        assert good.acks() == 1
        other.acks(0.3)  # nothing stale in the socket
        other.send_raw(frame)  # the same signed bytes into another link (ArduPilot: one replay table)
        assert other.acks() == 0
    finally:
        good.close()
        other.close()


@needs_sitl_signing
@pytest.mark.timeout(60)
def test_sitl_forged_frame_does_not_block_the_genuine_gcs(signed_sitl: Any) -> None:
    port = _udp_port(signed_sitl)
    good = RawGcs(port, KEY, link_id=9)
    try:
        good.hello()
        assert good.acks(0.3) == 0
        forged = _signed_frame(OTHER, signing_timestamp() + 10**10, sysid=255, link_id=9, value=1)
        good.send_raw(forged)  # a stranger's frame claiming our stream, far in the future
        good.request(8)
        assert good.acks() == 1
    finally:
        good.close()


@needs_sitl_signing
@pytest.mark.timeout(120)
def test_signed_controller_flies_the_signed_sitl(signed_sitl: Any) -> None:
    from tvpomdp_hil.errors import CommandRefused
    from tvpomdp_hil.mav import Fix, Setpoint, Vehicle

    link = connect(signed_sitl.url("udpin"), signing_key=KEY, signing_link_id=2)
    unsigned_in: list[int] = []
    link.add_tap(lambda f: unsigned_in.append(f.msg_id) if f.direction == "in" and not f.data[2] & 0x01 else None)
    v = Vehicle(link)
    try:
        v.wait_heartbeat(10)
        v.wait_gps_fix(3, 30)
        v.set_mode("GUIDED")
        for _ in range(60):
            try:
                v.arm()
                break
            except CommandRefused:
                v.pump(0.25)
        assert v.armed
        v.start_guided(Setpoint(0.0, 1.5))
        speeds: list[float] = []
        end = time.monotonic() + 4.0
        while time.monotonic() < end:
            speeds += [r.item.ground_speed_mps or 0.0 for r in v.pump(0.05) if isinstance(r.item, Fix)]
        assert v.can_command and max(speeds) > 0.5
        assert v.hold().mode == "HOLD"
        v.disarm(force=True)
        assert unsigned_in == [] and link.stats.bad_frames == 0
        assert signing_counters(link).good > 20
    finally:
        link.close()


def _key_cases(tmp: Path) -> dict[str, str]:
    raw = tmp / "raw.key"
    raw.write_bytes(bytes(range(100, 132)))
    hexf = tmp / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    phrase = tmp / "phrase.txt"
    phrase.write_text("correct horse battery staple\n")
    text32 = tmp / "text32.txt"
    text32.write_text("b" * 31 + "\n")
    empty = tmp / "empty.key"
    empty.write_bytes(b"")
    return {"raw": str(raw), "hex": str(hexf), "phrase": str(phrase), "literal": "correct horse battery staple",
            "prefix": "passphrase:./x", "text32": str(text32), "empty": str(empty)}


@pytest.mark.parametrize("case", [
    "raw", "hex", "phrase", "literal", "prefix",
    "text32",
    "empty",
])
def test_sitl_and_controller_read_a_key_alike(tmp_path: Path, case: str) -> None:
    sitl_signing = pytest.importorskip("sitl.signing")
    arg = _key_cases(tmp_path)[case]
    try:
        mine: bytes | None = load_signing_key(arg)
    except ConfigError:
        mine = None
    try:
        theirs: bytes | None = sitl_signing.load_key(arg)
    except ConfigError:
        theirs = None
    assert mine == theirs
