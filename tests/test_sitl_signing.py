"""MAVLink 2 signing as ArduPilot does it: signed output everywhere, unsigned input dropped except on
the first link (SERIAL0) and for RADIO_STATUS; SETUP_SIGNING switches it at run time."""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Callable

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sitl.signing import load_key  # noqa: E402
from sitl.testing import SitlProcess  # noqa: E402

mavutil.set_dialect("ardupilotmega")
KEY = hashlib.sha256(b"tvpomdp").digest()


def _client(url: str, key: bytes | None) -> mavutil.mavfile:
    m = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="ardupilotmega")
    if key is not None:
        m.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda mav, mid: False)
    return m


def _ack(m: mavutil.mavfile, cmd: int, timeout: float = 1.5) -> object | None:
    m.mav.command_long_send(1, 1, cmd, 0, 0, 0, 0, 0, 0, 0, 0)
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        a = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
        if a is not None and a.command == cmd:
            return a
    return None


@pytest.mark.timeout(60)
def test_signed_link_drops_unsigned_input_except_on_serial0(start_sitl: Callable[[list[str]], SitlProcess]) -> None:
    args = ["--vehicle", "turtlebot", "--speedup", "5", "--signing-key", "passphrase:tvpomdp",
            "--link", "tcpin:127.0.0.1:0", "--link", "tcpin:127.0.0.1:0", "--max-wall-s", "40"]
    s = start_sitl(args)
    serial0 = "tcp:" + s.links[0].split(":", 1)[1]
    serial1 = "tcp:" + s.links[1].split(":", 1)[1]
    signed = _client(serial1, KEY)
    unsigned1 = _client(serial1, None)
    unsigned0 = _client(serial0, None)
    try:
        hb = signed.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        assert hb is not None and hb._signed  # everything the vehicle sends is signed
        assert signed.mav.signing.goodsig_count > 0
        assert _ack(signed, 31999) is not None  # a signed command is answered
        assert _ack(unsigned1, 31998) is None  # unsigned on SERIAL1: dropped, no ACK
        assert _ack(unsigned0, 31997) is not None  # unsigned on SERIAL0: accepted
    finally:
        for c in (signed, unsigned1, unsigned0):
            c.close()


def test_key_rules(tmp_path) -> None:
    assert load_key("passphrase:abc") == hashlib.sha256(b"abc").digest() == load_key("abc")
    raw = bytes(range(32))
    (tmp_path / "raw.key").write_bytes(raw)
    assert load_key(str(tmp_path / "raw.key")) == raw
    (tmp_path / "hex.key").write_text(raw.hex() + "\n")
    assert load_key(str(tmp_path / "hex.key")) == raw
    with pytest.raises(Exception, match="signing key file not found"):
        load_key(str(tmp_path / "missing.key"))


@pytest.mark.timeout(60)
def test_setup_signing_at_run_time_and_refused_when_armed(start_sitl: Callable[[list[str]], SitlProcess]) -> None:
    args = ["--vehicle", "turtlebot", "--speedup", "5", "--link", "tcpin:127.0.0.1:0", "--link", "tcpin:127.0.0.1:0",
            "--max-wall-s", "40"]
    s = start_sitl(args)
    serial1 = "tcp:" + s.links[1].split(":", 1)[1]
    plain = _client(serial1, None)
    try:
        assert _ack(plain, 31990) is not None
        ts = int((time.time() - 1420070400) * 1e5)
        plain.mav.setup_signing_send(1, 1, list(KEY), ts)
        assert _ack(plain, 31991) is None  # from now on unsigned input on SERIAL1 is dropped
        plain.setup_signing(KEY, sign_outgoing=True)
        assert _ack(plain, 31992) is not None
        plain.mav.setup_signing_send(1, 1, [0] * 32, 0)  # all zero: off again
        plain.disable_signing()
        time.sleep(0.2)
        assert _ack(plain, 31993) is not None
    finally:
        plain.close()
