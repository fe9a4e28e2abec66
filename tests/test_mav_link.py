"""connect() over real loopback links with a real pymavlink peer; corrupt input; signing; serial."""

from __future__ import annotations

import os
import random
import shutil
import socket
import subprocess
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tvpomdp_hil.errors import LinkError
from tvpomdp_hil.mav import codec
from tvpomdp_hil.mav.dialect import mavlink, mavutil
from tvpomdp_hil.mav.link import connect, offline_link, parse_url


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def peer(url):
    """A plain pymavlink endpoint playing the vehicle (sysid 1, compid 1)."""
    conn = mavutil().mavlink_connection(url, source_system=1, source_component=1, retries=20, reconnect_delay=0.1)
    conn.mav.robust_parsing = True
    return conn


def recv_type(link, kind, timeout_s=3.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = link.recv(0.05)
        if msg is not None and msg.get_type() == kind:
            return msg
    raise AssertionError(f"no {kind} within {timeout_s} s")


def peer_recv_type(conn, kind, timeout_s=3.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = conn.recv_match(type=kind, blocking=True, timeout=0.05)
        if msg is not None:
            return msg
    raise AssertionError(f"peer got no {kind} within {timeout_s} s")


def exchange(link, conn, *, link_first: bool):
    """Both directions work, frames are tapped, MAVLink 2 goes out."""
    taps = []
    link.add_tap(taps.append)
    if link_first:
        link.send(codec.gcs_heartbeat())
        got = peer_recv_type(conn, "HEARTBEAT")
        assert got.get_srcSystem() == 255 and got.get_srcComponent() == 190
        conn.mav.send(codec.vehicle_heartbeat(custom_mode=15, base_mode=9))
        hb = recv_type(link, "HEARTBEAT")
    else:
        deadline = time.monotonic() + 3
        hb = None
        while hb is None and time.monotonic() < deadline:
            conn.mav.send(codec.vehicle_heartbeat(custom_mode=15, base_mode=9))
            hb = link.recv(0.1)
        assert hb is not None
        link.send(codec.gcs_heartbeat())
        peer_recv_type(conn, "HEARTBEAT")
    assert codec.decode(hb).mode == "GUIDED"
    assert {t.direction for t in taps} == {"in", "out"}
    out = next(t for t in taps if t.direction == "out")
    assert out.data[0] == 0xFD and out.sysid == 255 and out.msg_id == 0  # MAVLink 2 frame
    inn = next(t for t in taps if t.direction == "in")
    assert inn.sysid == 1 and inn.monotonic_ns > 0 and inn.data == bytes(hb.get_msgbuf())
    assert link.stats.frames_in >= 1 and link.stats.frames_out >= 1 and link.stats.bad_frames == 0


def test_udpin_with_udpout_peer():
    with connect("udpin:127.0.0.1:0") as link:
        port = link.local_address[1]
        conn = peer(f"udpout:127.0.0.1:{port}")
        try:
            exchange(link, conn, link_first=False)
        finally:
            conn.close()


def test_udpout_with_udpin_peer():
    port = free_port()
    conn = peer(f"udpin:127.0.0.1:{port}")
    try:
        with connect(f"udpout:127.0.0.1:{port}") as link:
            exchange(link, conn, link_first=True)
    finally:
        conn.close()


def test_tcp_with_tcpin_peer():
    port = free_port(socket.SOCK_STREAM)
    conn = peer(f"tcpin:127.0.0.1:{port}")
    try:
        with connect(f"tcp:127.0.0.1:{port}") as link:
            link.send(codec.gcs_heartbeat())
            exchange(link, conn, link_first=True)
    finally:
        conn.close()


def test_tcpin_with_tcp_peer_and_peer_close():
    port = free_port(socket.SOCK_STREAM)
    with connect(f"tcpin:127.0.0.1:{port}") as link:
        conn = peer(f"tcp:127.0.0.1:{port}")
        try:
            exchange(link, conn, link_first=False)
        finally:
            conn.close()
        end = time.monotonic() + 2
        while not link.eof and time.monotonic() < end:
            link.recv(0.05)
        assert link.eof  # peer closed: noticed, no busy loop, no exception
        assert link.recv(0.05) is None


def test_tcp_peer_goes_away_is_eof_not_crash():
    port = free_port(socket.SOCK_STREAM)
    conn = peer(f"tcpin:127.0.0.1:{port}")
    link = connect(f"tcp:127.0.0.1:{port}")
    link.send(codec.gcs_heartbeat())
    peer_recv_type(conn, "HEARTBEAT")
    conn.close()
    end = time.monotonic() + 2
    while not link.eof and time.monotonic() < end:
        link.recv(0.05)
    assert link.eof
    link.send(codec.gcs_heartbeat())  # writing to a dead link is counted or ignored, not raised
    link.close()


@pytest.mark.parametrize("url,needle", [
    ("", "empty"),
    ("bogus", "unknown form"),
    ("udpin:127.0.0.1", "HOST:PORT"),
    ("udpout:127.0.0.1:99999", "out of range"),
    ("tcp:127.0.0.1:0", "out of range"),
    ("tcp::5760", "missing host"),
    ("/dev/ttyUSB0,fast", "baud"),
    ("/dev/does-not-exist-tvpomdp,57600", "does not exist"),
])
def test_bad_urls_raise_link_error_naming_them(url, needle):
    with pytest.raises(LinkError) as err:
        connect(url)
    assert needle in str(err.value) and repr(url) in str(err.value)


def test_unreachable_tcp_names_url():
    port = free_port(socket.SOCK_STREAM)
    with pytest.raises(LinkError, match=f"tcp:127.0.0.1:{port}"):
        connect(f"tcp:127.0.0.1:{port}")


def test_port_in_use_names_url():
    with connect("tcpin:127.0.0.1:0") as a:
        port = a.local_address[1]
        with pytest.raises(LinkError, match=f"tcpin:127.0.0.1:{port}"):
            connect(f"tcpin:127.0.0.1:{port}")


def test_parse_url_forms():
    assert parse_url("udpin::14550").device == "0.0.0.0:14550"
    assert parse_url("udp:0.0.0.0:14550").kind == "udp"
    assert parse_url("/dev/ttyUSB0,57600") .baud == 57600
    assert parse_url("/dev/ttyUSB0", baud=921600).baud == 921600
    with pytest.raises(LinkError, match="disagrees"):
        parse_url("/dev/ttyUSB0,57600", baud=115200)
    with pytest.raises(LinkError, match="source_system"):
        connect("udpin:127.0.0.1:0", source_system=0)


def good_frames(n=5):
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return [bytes(codec.vehicle_heartbeat().pack(sender)) for _ in range(n)]


def test_corrupt_frames_are_counted_and_skipped():
    link = offline_link()
    hb = good_frames(3)
    bad_crc = bytearray(hb[1])
    bad_crc[-1] ^= 0xFF
    unknown_id = bytearray(hb[2])
    unknown_id[7:10] = b"\xff\xff\x00"  # msg id 65535, CRC no longer matches either
    stream = hb[0] + b"\x00garbage\x01" + bytes(bad_crc) + bytes(unknown_id) + hb[0]
    msgs = link.feed(stream)
    # unknown ids are not corrupt (a newer dialect): passed on and counted, but CRC errors are dropped
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "UNKNOWN_65535", "HEARTBEAT"]
    assert link.stats.bad_frames == 2 and link.stats.unknown_frames == 1


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600), st.integers(0, 5))
def test_random_garbage_never_raises(noise, n_good):
    link = offline_link()
    frames = good_frames(n_good)
    rng = random.Random(len(noise))
    blob = bytearray(noise)
    for f in frames:
        blob[rng.randint(0, len(blob)) if blob else 0:0] = f
    msgs = link.feed(bytes(blob))
    link.feed(b"")
    # whatever the garbage, every message handed on is a parsed MAVLink message, never more than the
    # bytes could hold, and the parser resynchronises: after a frame's worth of zeros a good frame parses
    assert all(m.get_type() for m in msgs)
    assert len(msgs) <= n_good + len(noise) // 8  # a MAVLink 1 frame is at least 8 bytes
    after = link.feed(b"\x00" * 300 + good_frames(1)[0])
    assert [m.get_type() for m in after][-1:] == ["HEARTBEAT"]


def test_garbage_over_udp_is_counted_and_link_keeps_working():
    with connect("udpin:127.0.0.1:0") as link:
        port = link.local_address[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            rng = random.Random(7)
            for _ in range(50):
                s.sendto(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))), ("127.0.0.1", port))
            s.sendto(b"\xfd\x09\x00\x00" + b"\x00" * 30, ("127.0.0.1", port))  # truncated-ish frame
            for frame in good_frames(1):
                s.sendto(frame, ("127.0.0.1", port))
            hb = None
            end = time.monotonic() + 3
            while hb is None and time.monotonic() < end:
                s.sendto(good_frames(1)[0], ("127.0.0.1", port))
                for msg in link.recv_all(0.05):
                    if msg.get_type() == "HEARTBEAT":
                        hb = msg
        assert hb is not None
        assert link.stats.bad_frames > 0


def test_signing_roundtrip_and_unsigned_rejected():
    key = bytes(range(32))
    with connect("udpin:127.0.0.1:0", signing_key=key) as a:
        port = a.local_address[1]
        with connect(f"udpout:127.0.0.1:{port}", signing_key=key, source_system=1, source_component=1) as b:
            b.send(codec.vehicle_heartbeat())
            msg = recv_type(a, "HEARTBEAT")
            assert msg.get_signed() and msg.get_msgbuf()[2] & 0x01  # signed flag
            a.send(codec.gcs_heartbeat())
            assert recv_type(b, "HEARTBEAT").get_signed()
        with connect(f"udpout:127.0.0.1:{port}", source_system=2, source_component=1) as unsigned:
            unsigned.send(codec.vehicle_heartbeat())
            end = time.monotonic() + 1.0
            while a.stats.bad_frames == 0 and time.monotonic() < end:
                assert a.recv(0.05) is None
            assert a.stats.bad_frames >= 1
    with pytest.raises(LinkError, match="32 bytes"):
        connect("udpin:127.0.0.1:0", signing_key=b"short")


@pytest.mark.skipif(shutil.which("socat") is None, reason="socat not installed (apt-get install socat)")
def test_serial_url_over_socat_pty_pair(tmp_path):
    a, b = tmp_path / "ttyA", tmp_path / "ttyB"
    proc = subprocess.Popen(["socat", f"pty,raw,echo=0,link={a}", f"pty,raw,echo=0,link={b}"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 5
        while not (a.exists() and b.exists()) and time.monotonic() < end:
            time.sleep(0.05)
        assert a.exists() and b.exists(), "socat did not create the pty pair"
        with connect(f"{os.fspath(a)},57600") as link, connect(os.fspath(b), baud=57600, source_system=1,
                                                                 source_component=1) as vehicle_side:
            vehicle_side.send(codec.vehicle_heartbeat(custom_mode=4))
            assert codec.decode(recv_type(link, "HEARTBEAT")).mode == "HOLD"
            link.send(codec.gcs_heartbeat())
            assert recv_type(vehicle_side, "HEARTBEAT").get_srcSystem() == 255
    finally:
        proc.terminate()
        proc.wait(timeout=5)


def test_tap_errors_do_not_break_receive():
    link = offline_link()

    def bad_tap(frame):
        raise RuntimeError("disk full")

    link.add_tap(bad_tap)
    assert len(link.feed(good_frames(1)[0])) == 1
    assert link.stats.tap_errors == 1
    link.remove_tap(bad_tap)


def test_batch_writes_its_frames_in_one_datagram_that_parses_whole():
    """Link.batch(): frames are packed and tapped at send time, written together at the end."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    try:
        with connect(f"udpout:127.0.0.1:{rx.getsockname()[1]}") as link:
            tapped = []
            link.add_tap(lambda f: tapped.append(f.msg_id))
            with link.batch():
                link.send(codec.gcs_heartbeat())
                with link.batch():  # nested: still one write, by the outer batch
                    link.send(codec.timesync_request(7))
                assert len(tapped) == 2  # tapped already, not written yet
                rx.setblocking(False)
                with pytest.raises(BlockingIOError):
                    rx.recv(4096)
                rx.setblocking(True)
            data = rx.recv(4096)
            assert link.stats.frames_out == 2
        msgs = mavlink.MAVLink(None).parse_buffer(data)
        assert [m.get_type() for m in msgs] == ["HEARTBEAT", "TIMESYNC"]
        assert msgs[1].ts1 == 7
    finally:
        rx.close()
