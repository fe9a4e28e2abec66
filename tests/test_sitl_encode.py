"""The SITL's own MAVLink 2 framing (sitl.mavlink.encode) gives pymavlink's frames, byte for byte."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import pytest

import sitl.links
from sitl.cli import InprocSitl
from sitl.mavlink import encode, mavlink, new_codec
from tvpomdp_hil.mav.link import connect
from tvpomdp_hil.mav.vehicle import Vehicle

EPOCH = "1767225600"


def _fly_checking(monkeypatch: pytest.MonkeyPatch, args: list[str], name: str, frames: int,
                  key: bytes | None = None) -> dict[str, int]:
    """Step an in-process SITL ``frames`` times; every frame it sends is also packed by pymavlink and compared."""
    seen: dict[str, int] = {}

    def checked(msg: Any, codec: Any) -> bytes:
        stamp = codec.signing.timestamp  # a signed pack moves it on: pymavlink packs from the same state
        ours = encode(msg, codec)
        after, codec.signing.timestamp = codec.signing.timestamp, stamp
        assert ours == msg.pack(codec), msg.get_type()
        assert codec.signing.timestamp == after
        seen[msg.get_type()] = seen.get(msg.get_type(), 0) + 1
        return ours

    monkeypatch.setattr(sitl.links, "encode", checked)
    with InprocSitl(args, name=name) as s:
        link = connect(s.url, signing_key=key, signing_link_id=1) if key else connect(s.url)
        v = Vehicle(link, lockstep=True)
        link.send(link._mav.heartbeat_encode(6, 8, 0, 0, 4))
        link.recv_all(0.0)
        for _ in range(frames):
            v.step()
        assert link.stats.bad_frames == 0 and link.stats.frames_in > 0
        link.close()
    return seen


def test_every_frame_the_sitl_sends_is_pymavlinks(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = _fly_checking(monkeypatch, ["--vehicle", "usv", "--scenario", "usv-s2", "--lockstep", "--epoch", EPOCH],
                         "test-encode-plain", 100)
    assert sum(seen.values()) > 256  # the sequence number wrapped at least once
    assert {"HEARTBEAT", "GPS_RAW_INT", "SIMSTATE", "SYS_STATUS", "NAMED_VALUE_FLOAT", "TIMESYNC"} <= set(seen)
    assert len(seen) >= 20


def test_signed_frames_are_pymavlinks_own(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    key = hashlib.sha256(b"encode test").digest()
    (tmp_path / "key").write_bytes(key)
    args = ["--vehicle", "usv", "--lockstep", "--epoch", EPOCH, "--signing-key", str(tmp_path / "key")]
    seen = _fly_checking(monkeypatch, args, "test-encode-signed", 5, key=key)
    assert seen["TIMESYNC"] >= 5


@pytest.mark.parametrize("msg", [
    mavlink.MAVLink_meminfo_message(0, 0),  # an all-zero payload keeps one byte
    mavlink.MAVLink_named_value_float_message(0, b"", 0.0),
    mavlink.MAVLink_gps_raw_int_message(2**63, 6, -353632610, 1491652300, 584000, 65535, 65535, 65535, 35999, 255),
    mavlink.MAVLink_statustext_message(6, b"x" * 50, 7, 2),
])
def test_edge_payloads_frame_as_pymavlink_does(msg: Any) -> None:
    codec = new_codec(7, 9)
    for seq in (0, 1, 254, 255):
        codec.seq = seq
        assert encode(msg, codec) == msg.pack(codec)
    assert "_pack" not in vars(msg)  # the message is left as pymavlink made it
    with pytest.raises(Exception):  # noqa: B017 - a value out of its field's range fails as in pymavlink
        encode(mavlink.MAVLink_meminfo_message(-1, 0), codec)
