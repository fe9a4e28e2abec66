"""The fault-injecting proxy, black-box: real processes over loopback, pymavlink/Link endpoints.

sender (pymavlink, udpout) → proxy (``python -m tvpomdp_hil proxy``) → receiver (our Link, udpin).
Every frame carries its index (NAMED_VALUE_INT.value), so what arrived can be matched to what was
sent; every fault is seeded, so the figures are deterministic given an undisturbed loopback.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tvpomdp_hil.errors import ConfigError, LinkError
from tvpomdp_hil.mav.dialect import mavlink, mavutil
from tvpomdp_hil.mav.link import Link, connect, offline_link
from tvpomdp_hil.proxy import Framer, build_config, new_channels
from tvpomdp_hil.proxy.endpoints import open_endpoint
from tvpomdp_hil.proxy.faults import parse_latency, parse_per_direction, parse_probability
from tvpomdp_hil.proxy.testing import ProxyProcess

ROOT = Path(__file__).resolve().parent.parent
NVI = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_INT
PROXY = [sys.executable, "-m", "tvpomdp_hil.proxy"]
"""The verb alone (the full CLI imports every verb; test_cli_... runs the console script too)."""
CONSOLE = Path(sys.executable).parent / "tvpomdp-hil"


# ------------------------------------------------------------------ harness
def proxy_process(tmp_path: Path, forward: str, *args: str, listen: str = "udpin:127.0.0.1:0",
                  name: str = "stats.json") -> ProxyProcess:
    return ProxyProcess(forward, args, listen=listen, stats_json=tmp_path / name, max_duration_s=120)


def sender(port: int, sysid: int = 1) -> Any:
    conn = mavutil().mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=1)
    conn.mav.robust_parsing = True
    return conn


def numbered(i: int) -> Any:
    return mavlink.MAVLink_named_value_int_message(i, b"seq", i)


@dataclass
class Traffic:
    sent_t: dict[int, float] = field(default_factory=dict)
    got: list[int] = field(default_factory=list)
    got_t: list[float] = field(default_factory=list)
    other: int = 0


def run_traffic(send: Any, receiver: Link, n: int, period_s: float, tail_s: float = 0.8) -> Traffic:
    """Send frames 0..n-1 every ``period_s`` and collect what arrives until ``tail_s`` after the last."""
    tr = Traffic()
    next_t = time.monotonic()
    i = 0
    end = math.inf
    while time.monotonic() < end:
        now = time.monotonic()
        if i < n and now >= next_t:
            send.mav.send(numbered(i))
            tr.sent_t[i] = now
            i += 1
            next_t += period_s
            if i == n:
                end = now + tail_s
        wait = max(0.0, min(next_t - time.monotonic(), 0.01)) if i < n else 0.01
        for m in receiver.recv_all(wait):
            if m.get_type() == "NAMED_VALUE_INT" and m.name == "seq":
                assert m.time_boot_ms == m.value  # an accepted frame is never a corrupted one
                tr.got.append(m.value)
                tr.got_t.append(time.monotonic())
            else:
                tr.other += 1
    return tr


@pytest.fixture
def receiver() -> Iterator[Link]:
    link = connect("udpin:127.0.0.1:0", source_system=2)
    try:
        yield link
    finally:
        link.close()


def fwd(link: Link) -> str:
    return f"udpout:127.0.0.1:{link.local_address[1]}"


def binomial_ok(k: int, n: int, p: float, z: float = 5.0) -> bool:
    return abs(k - n * p) <= z * math.sqrt(n * p * (1 - p)) + 1


def check_identity(d: dict[str, Any]) -> None:
    assert d["frames_in"] == d["dropped"] + d["outage_dropped"] + d["passed"]
    assert d["passed"] + d["duplicated"] == d["frames_out"] + d["no_peer_dropped"] + d["send_errors"] + d["pending"]


# ------------------------------------------------------------------ unit level (pure, fast)
def test_framer_splits_frames_and_junk_without_touching_bytes() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [bytes(numbered(i).pack(mav)) for i in range(5)]
    hb1 = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav, force_mavlink1=True))
    assert hb1[0] == 0xFE
    stream = b"\x00junk" + frames[0] + frames[1] + b"\xfd\x05" + hb1 + frames[2]
    f = Framer()
    units = []
    for k in range(0, len(stream), 7):  # arbitrary chunking of a TCP-like stream
        units += f.push(stream[k:k + 7])
    units += f.push(frames[3] + frames[4]) + f.flush()
    assert b"".join(u.data for u in units) == stream + frames[3] + frames[4]
    assert [u.data for u in units if u.is_frame] == [frames[0], frames[1], hb1, frames[2], frames[3], frames[4]]
    assert f.junk_bytes == 7


def test_framer_rejects_bad_crc_as_junk_and_keeps_unknown_ids() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytes(numbered(1).pack(mav))
    bad = bytearray(good)
    bad[12] ^= 0x40
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")
    units = Framer().push(bytes(bad) + bytes(unknown) + good, final=True)
    frames = [u for u in units if u.is_frame]
    assert [u.msg_id for u in frames] == [60000, NVI]
    assert b"".join(u.data for u in units) == bytes(bad) + bytes(unknown) + good


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=10), st.booleans())
def test_framer_preserves_every_byte(chunks: list[bytes], datagrams: bool) -> None:
    """Whatever arrives, and however it is split, the framer gives back exactly those bytes in order."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    chunks = [c + bytes(numbered(k).pack(mav)) if k % 2 else c for k, c in enumerate(chunks)]
    f = Framer()
    units = [u for c in chunks for u in f.push(c, final=datagrams)] + f.flush()
    assert b"".join(u.data for u in units) == b"".join(chunks)
    assert f.pending == 0
    assert sum(len(u.data) for u in units if not u.is_frame) == f.junk_bytes
    if datagrams:  # a datagram never hides a good frame behind junk
        assert sum(u.is_frame and u.msg_id == NVI for u in units) >= len(chunks) // 2


def test_flag_syntax() -> None:
    assert parse_per_direction("--loss", "0.3", parse_probability) == {"up": 0.3, "down": 0.3}
    assert parse_per_direction("--loss", "up=0.3,down=0.1", parse_probability) == {"up": 0.3, "down": 0.1}
    assert parse_latency("--latency", "500±50") == (500.0, 50.0) == parse_latency("--latency", "500+-50")
    cfg = build_config(loss="down=0.2", latency="up=100±10", outages=["10+5", "up=30+1"])
    assert (cfg.up.loss, cfg.down.loss, cfg.up.latency_ms, cfg.up.jitter_ms, cfg.down.latency_ms) == (0, .2, 100, 10, 0)
    assert [(o.start_s, o.duration_s) for o in cfg.up.outages] == [(10, 5), (30, 1)]
    assert len(cfg.down.outages) == 1
    for bad in [dict(loss="1.5"), dict(loss="sideways=0.1"), dict(latency="-5"), dict(outages=["10"]),
                dict(outages=["5+0"]), dict(corrupt="nan"), dict(loss="up=0.1,up=0.2")]:
        with pytest.raises(ConfigError):
            build_config(**bad)
    with pytest.raises(LinkError, match="serial"):
        open_endpoint("/dev/ttyUSB0,57600")


def _pattern(seed: int, n: int = 3000) -> list[tuple[int, bytes, float]]:
    cfg = build_config(loss="0.2", duplicate="0.1", reorder="0.05", corrupt="1e-3", latency="50±20")
    ch = new_channels(cfg, seed)["up"]
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = Framer().push(b"".join(bytes(numbered(i).pack(mav)) for i in range(n)))
    out = []
    for k, u in enumerate(frames):
        out += [(r.frame_no, r.data, round(r.time_s, 9)) for r in ch.on_unit(u, k * 0.01, k * 0.01)]
    out += [(r.frame_no, r.data, r.time_s) for r in ch.expire_held(1e9)]
    st = ch.stats
    assert st.frames_in == n and binomial_ok(st.dropped, n, 0.2) and binomial_ok(st.duplicated, st.passed, 0.1)
    assert st.reordered > 0 and st.corrupted > 0
    return out


def test_same_seed_same_fault_pattern_pure() -> None:
    a, b, c = _pattern(7), _pattern(7), _pattern(8)
    assert a == b
    assert a != c


def test_radio_serialises_at_the_baud_rate_and_drops_what_does_not_fit() -> None:
    cfg = build_config(bandwidth="57600", radio_buffer="2048")
    assert cfg.up.bandwidth_bps == cfg.down.bandwidth_bps == 57600
    ch = new_channels(cfg, 0)["down"]
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = Framer().push(b"".join(bytes(numbered(i).pack(mav)) for i in range(200)))
    size = len(frames[0].data)
    out = [r for u in frames for r in ch.on_unit(u, 0.0, 0.0)]  # a burst at t = 0
    fit = 2048 // size
    assert len(out) == fit and ch.stats.radio_dropped == 200 - fit  # the buffer holds `fit` frames
    byte_s = 10 / 57600  # 8N1: 10 bits on the wire per byte
    assert [r.time_s for r in out] == pytest.approx([(k + 1) * size * byte_s for k in range(fit)])
    st = ch.stats
    assert st.frames_in == st.dropped + st.outage_dropped + st.radio_dropped + st.passed
    # once the air has carried the burst, frames fit again and leave after their own air time
    t = out[-1].time_s + 0.001
    later = ch.on_unit(frames[0], t, t)
    assert len(later) == 1 and later[0].time_s == pytest.approx(t + size * byte_s)
    for bad in ("100", "-1", "fast"):
        with pytest.raises(ConfigError, match="--bandwidth"):
            build_config(bandwidth=bad)
    with pytest.raises(ConfigError, match="--radio-buffer"):
        build_config(bandwidth="57600", radio_buffer="10")


# ------------------------------------------------------------------ real processes over loopback
def test_loss_per_direction_within_binomial_bound(tmp_path: Path, receiver: Link) -> None:
    n = 2000
    with proxy_process(tmp_path, fwd(receiver), "--loss", "up=0.3", "--seed", "1") as px:
        send = sender(px.port)
        try:
            tr = run_traffic(send, receiver, n, 0.0005)
            live = json.loads(px.stats_path.read_text())  # rewritten every second while running
            assert live["running"] is True and live["up"]["frames_in"] > 0
            # the other direction: receiver → proxy → sender, no loss configured there
            back = 0
            for i in range(200):
                receiver.send(numbered(i))
                m = send.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=0.0005)
                back += m is not None
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                m = send.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=0.05)
                back += m is not None
        finally:
            send.close()
        stats = px.stop()
    up, down = stats["up"], stats["down"]
    assert up["frames_in"] == n
    assert binomial_ok(up["dropped"], n, 0.3), up["dropped"]
    assert len(tr.got) == up["frames_out"] == n - up["dropped"]
    assert len(set(tr.got)) == len(tr.got) and tr.got == sorted(tr.got)
    assert up["intact_out_by_msgid"][str(NVI)] == len(tr.got)
    assert down["dropped"] == 0 and back == 200 and down["intact_out_by_msgid"][str(NVI)] == 200
    check_identity(up)
    check_identity(down)


def test_latency_added_within_tolerance(tmp_path: Path, receiver: Link) -> None:
    with proxy_process(tmp_path, fwd(receiver), "--latency", "up=150±20") as px:
        send = sender(px.port)
        try:
            tr = run_traffic(send, receiver, 120, 0.025)
        finally:
            send.close()
        stats = px.stop()
    lat_ms = np.array([(t - tr.sent_t[i]) * 1000 for i, t in zip(tr.got, tr.got_t, strict=True)])
    assert len(lat_ms) == 120
    # uniform on [130, 170] ms: never early; late only by scheduling (generous for a loaded CI box)
    assert lat_ms.min() >= 129, lat_ms.min()
    assert np.percentile(lat_ms, 90) <= 170 + 30 and lat_ms.max() <= 170 + 80, lat_ms.max()
    assert abs(np.median(lat_ms) - 150) < 20, np.median(lat_ms)
    assert stats["up"]["delayed"] == 120 and 140 < stats["up"]["mean_delay_ms"] < 160
    assert stats["down"]["delayed"] == 0


def test_duplicates_counted_and_observed(tmp_path: Path, receiver: Link) -> None:
    n = 1000
    with proxy_process(tmp_path, fwd(receiver), "--duplicate", "0.2", "--seed", "3") as px:
        send = sender(px.port)
        try:
            tr = run_traffic(send, receiver, n, 0.0005)
        finally:
            send.close()
        stats = px.stop()
    up = stats["up"]
    repeats = sum(c - 1 for c in Counter(tr.got).values())
    assert repeats == up["duplicated"] and binomial_ok(repeats, n, 0.2)
    assert len(tr.got) == n + repeats == up["frames_out"]
    assert up["unique_intact_out_by_msgid"][str(NVI)] == n
    check_identity(up)


def test_reorder_counted_and_observed(tmp_path: Path, receiver: Link) -> None:
    n = 1000
    with proxy_process(tmp_path, fwd(receiver), "--reorder", "0.1", "--seed", "4") as px:
        send = sender(px.port)
        try:
            tr = run_traffic(send, receiver, n, 0.0005)
        finally:
            send.close()
        stats = px.stop()
    up = stats["up"]
    descents = sum(1 for a, b in zip(tr.got, tr.got[1:], strict=False) if b < a)
    assert sorted(tr.got) == list(range(n))
    assert descents == up["reordered"] and binomial_ok(up["reordered"] + up["reorder_expired"], n, 0.1, z=6)
    assert all(abs(a - b) == 1 for a, b in zip(tr.got, tr.got[1:], strict=False) if b < a)  # swapped neighbours


def test_corruption_counted_and_rejected_by_receiver_crc(tmp_path: Path, receiver: Link) -> None:
    n = 2000
    with proxy_process(tmp_path, fwd(receiver), "--corrupt", "up=1e-3", "--seed", "5") as px:
        send = sender(px.port)
        try:
            tr = run_traffic(send, receiver, n, 0.0005)
        finally:
            send.close()
        stats = px.stop()
    up = stats["up"]
    bits = 8 * 23  # NAMED_VALUE_INT v2 frame: 23 bytes
    assert binomial_ok(up["corrupted"], n, 1 - (1 - 1e-3) ** bits), up["corrupted"]
    intact = up["intact_out_by_msgid"][str(NVI)]
    assert intact + up["corrupted"] == up["frames_out"] == n
    # every accepted frame was an intact one (run_traffic checks contents); a corrupted length
    # field may make the parser skip a few intact frames after it, never accept a bad one
    assert intact - up["corrupted"] <= len(tr.got) <= intact
    assert receiver.stats.bad_frames > 0
    assert receiver.stats.bad_frames + receiver.stats.unknown_frames >= up["corrupted"] * 0.5


def test_outage_drops_everything_in_window(tmp_path: Path, receiver: Link) -> None:
    n = 1500  # 1.5 s of traffic; the outage is 0.5 s starting 0.5 s after the first frame
    with proxy_process(tmp_path, fwd(receiver), "--outage", "0.5+0.5", "--outage-from", "first-frame") as px:
        send = sender(px.port)
        try:
            tr = run_traffic(send, receiver, n, 0.001)
        finally:
            send.close()
        stats = px.stop()
    up = stats["up"]
    missing = sorted(set(range(n)) - set(tr.got))
    assert missing and missing == list(range(missing[0], missing[-1] + 1))  # one contiguous run
    assert len(missing) == up["outage_dropped"] > 100
    sent_missing = [tr.sent_t[i] for i in missing]
    assert 0.4 < sent_missing[-1] - sent_missing[0] < 0.6
    assert up["frames_out"] == n - len(missing)


def test_same_seed_same_pattern_over_real_sockets(tmp_path: Path) -> None:
    def one(seed: int, name: str) -> list[int]:
        link = connect("udpin:127.0.0.1:0", source_system=2)
        try:
            with proxy_process(tmp_path, fwd(link), "--loss", "0.3", "--duplicate", "0.1", "--reorder", "0.05",
                               "--seed", str(seed), name=name) as px:
                send = sender(px.port)
                try:
                    tr = run_traffic(send, link, 500, 0.001, tail_s=0.6)
                finally:
                    send.close()
                px.stop()
        finally:
            link.close()
        return tr.got

    a, b, c = one(11, "a.json"), one(11, "b.json"), one(12, "c.json")
    assert a == b
    assert a != c


def test_signed_frames_pass_unchanged(tmp_path: Path) -> None:
    key = bytes(range(32))
    rx = connect("udpin:127.0.0.1:0", source_system=2, signing_key=key)
    try:
        with proxy_process(tmp_path, fwd(rx), "--latency", "5", "--duplicate", "0") as px:
            tx = connect(f"udpout:127.0.0.1:{px.port}", source_system=1, signing_key=key, signing_link_id=3)
            try:
                got = []
                for i in range(300):  # read while sending: a socket buffer holds only ~250 datagrams
                    tx.send(numbered(i))
                    got += [m.value for m in rx.recv_all(0.0005) if m.get_type() == "NAMED_VALUE_INT"]
                end = time.monotonic() + 1.0
                while time.monotonic() < end:
                    got += [m.value for m in rx.recv_all(0.05) if m.get_type() == "NAMED_VALUE_INT"]
            finally:
                tx.close()
            stats = px.stop()
    finally:
        rx.close()
    assert got == list(range(300))
    assert rx.stats.bad_frames == 0 and rx._mav.signing.goodsig_count == 300
    assert stats["up"]["frames_out"] == 300


def test_cli_errors_are_one_line_and_duration_stops_it(tmp_path: Path) -> None:
    cli = [str(CONSOLE), "proxy"] if CONSOLE.exists() else [sys.executable, "-m", "tvpomdp_hil", "proxy"]
    for exe, bad in ((cli, ["--loss", "1.5"]), (PROXY, ["--latency", "fast"]), (PROXY, ["--outage", "3"])):
        r = subprocess.run([*exe, "--listen", "udpin:127.0.0.1:0", "--forward", "udpout:127.0.0.1:9", *bad],
                           capture_output=True, text=True, cwd=ROOT, timeout=30)
        assert r.returncode == 2 and bad[0] in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run([*PROXY, "--listen", "bogus", "--forward", "udpout:127.0.0.1:9"], capture_output=True,
                       text=True, cwd=ROOT, timeout=30)
    assert r.returncode == 2 and "bogus" in r.stderr
    t0 = time.monotonic()
    stats = tmp_path / "s.json"
    r = subprocess.run([*cli, "--listen", "udpin::0", "--forward", "udpout:127.0.0.1:9", "--duration", "0.5",
                        "--stats-json", str(stats)], capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert r.returncode == 0 and time.monotonic() - t0 < 10
    assert "proxy: listen udpin:127.0.0.1:" in r.stdout  # empty host binds loopback
    assert "frames_in" in r.stdout
    assert json.loads(stats.read_text())["running"] is False


def test_fuzz_corpus_through_faulty_proxy(tmp_path: Path, receiver: Link) -> None:
    """Garbage and mutated frames through the proxy: it survives, preserves bytes, counts consistently."""
    import importlib.util
    import socket

    spec = importlib.util.spec_from_file_location("fuzz_mavlink", ROOT / "bench" / "fuzz_mavlink.py")
    assert spec is not None and spec.loader is not None
    fz = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("fuzz_mavlink", fz)
    spec.loader.exec_module(fz)
    frames = [d for _, d in fz.Corpus(np.random.default_rng(5)).frames(3000)]
    with proxy_process(tmp_path, fwd(receiver), "--loss", "0.1", "--duplicate", "0.05", "--reorder", "0.05",
                       "--corrupt", "1e-4", "--seed", "2") as px:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for k, d in enumerate(frames):
                sock.sendto(d, ("127.0.0.1", px.port))
                if k % 8 == 7:
                    receiver.recv_all(0.001)
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                receiver.recv_all(0.05)
        finally:
            sock.close()
        stats = px.stop()
    up = stats["up"]
    assert up["bytes_in"] == sum(map(len, frames))
    check_identity(up)
    assert up["frames_in"] > 1000 and up["junk_bytes_in"] > 0
    assert up["junk_bytes_out"] == up["junk_bytes_in"]  # junk is forwarded untouched
    assert receiver.stats.frames_in > 0 and receiver.stats.bad_frames > 0


def test_tcp_both_sides_reconnect(tmp_path: Path) -> None:
    """tcpin ← GCS reconnects; tcp → autopilot restarts: the proxy carries on with whole frames."""
    import socket

    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(5)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)

    def frames(lo: int, hi: int) -> bytes:
        return b"".join(bytes(numbered(i).pack(mav)) for i in range(lo, hi))

    def read_values(conn: socket.socket, want: int) -> list[int]:
        parser = offline_link()
        got: list[int] = []
        conn.settimeout(0.2)
        end = time.monotonic() + 5
        while len(got) < want and time.monotonic() < end:
            try:
                data = conn.recv(65536)
            except TimeoutError:
                continue
            got += [m.value for m in parser.feed(data) if m.get_type() == "NAMED_VALUE_INT"]
        return got

    with proxy_process(tmp_path, f"tcp:127.0.0.1:{server.getsockname()[1]}", listen="tcpin:127.0.0.1:0") as px:
        upstream, _ = server.accept()
        gcs = socket.create_connection(("127.0.0.1", px.port))
        data = frames(0, 10)
        gcs.sendall(data[:17])  # a frame split across writes, then the GCS goes away mid-frame
        gcs.sendall(data[17:-5])
        time.sleep(0.1)
        gcs.close()
        gcs = socket.create_connection(("127.0.0.1", px.port))
        gcs.sendall(frames(10, 20))
        assert read_values(upstream, 19) == [*range(9), *range(10, 20)]
        upstream.close()  # the autopilot restarts
        upstream, _ = server.accept()
        time.sleep(0.1)
        gcs.sendall(frames(20, 30))
        assert read_values(upstream, 10) == list(range(20, 30))
        gcs.close()
        upstream.close()
        stats = px.stop()
    server.close()
    up = stats["up"]
    assert up["frames_in"] == 29
    assert up["junk_bytes_in"] == up["junk_bytes_dropped"] == len(data) // 10 - 5  # the torn frame 9


# ------------------------------------------------------------------ against the bundled SITL
def _sitl(*extra: str) -> Any:
    from sitl.testing import SitlProcess

    return SitlProcess(["--vehicle", "usv", "--speedup", "1", "--max-wall-s", "90", "--link", "tcpin:127.0.0.1:0",
                        "--link", "udpin:127.0.0.1:0", *extra])


@pytest.mark.timeout(120)
def test_tcp_gcs_through_lossy_proxy_to_sitl_counts_match(tmp_path: Path) -> None:
    """Raw TCP GCS → proxy (tcpin → tcp) → SITL: what the GCS parsed equals what the proxy let through."""
    import select
    import socket

    from tvpomdp_hil.mav import codec
    from tvpomdp_hil.mav.dialect import new_parser
    from tvpomdp_hil.mav.link import offline_link

    with _sitl() as sitl, proxy_process(tmp_path, f"tcp:127.0.0.1:{sitl.port}", "--loss", "down=0.3", "--latency",
                                        "up=50", "--seed", "9", listen="tcpin:127.0.0.1:0") as px:
        gcs = socket.create_connection(("127.0.0.1", px.port), timeout=5)
        packer = new_parser(255, 190)
        parser = offline_link()
        counts: Counter[str] = Counter()
        acks = 0

        def send(msg: Any) -> None:
            gcs.sendall(bytes(msg.pack(packer)))
            packer.seq = (packer.seq + 1) % 256

        def read(timeout_s: float) -> bool:
            nonlocal acks
            if not select.select([gcs], [], [], timeout_s)[0]:
                return True
            data = gcs.recv(65536)
            for m in parser.feed(data):
                counts[m.get_type()] += 1
                acks += m.get_type() == "COMMAND_ACK"
            return bool(data)

        try:
            end = time.monotonic() + 4.0
            next_hb = 0.0
            while time.monotonic() < end:
                if time.monotonic() >= next_hb:
                    send(codec.gcs_heartbeat())
                    send(codec.cmd_set_message_interval(24, 10.0, target_system=1))  # GPS_RAW_INT at 10 Hz
                    next_hb = time.monotonic() + 1.0
                read(0.05)
            stats = px.stop()
            while read(1.0):  # the proxy closed its side: drain what it wrote, up to EOF
                pass
        finally:
            gcs.close()
    down, up = stats["down"], stats["up"]
    by_id = {int(k): v for k, v in down["intact_out_by_msgid"].items()}
    assert counts["GPS_RAW_INT"] == by_id[24] > 10
    assert counts["HEARTBEAT"] == by_id[0] >= 1
    assert parser.stats.frames_in == down["frames_out"] and parser.stats.bad_frames == 0
    assert binomial_ok(down["dropped"], down["frames_in"], 0.3)
    assert up["dropped"] == 0 and up["delayed"] == up["passed"] and acks >= 1
    check_identity(down)


@pytest.mark.timeout(120)
def test_vehicle_through_lossy_slow_proxy_to_sitl(tmp_path: Path) -> None:
    """Our Vehicle (udpout) → proxy (30% loss, 200±50 ms each way) → SITL (udpin).

    The controller's raw-frame tap (what an MCAP log records) sees exactly the GPS_RAW_INT frames
    the proxy let through; the Vehicle turns those after the first heartbeat into fixes.
    """
    from tvpomdp_hil.errors import TvpomdpError
    from tvpomdp_hil.mav import Fix, Vehicle

    with _sitl() as sitl, proxy_process(tmp_path, sitl.url("udpin"), "--loss", "0.3", "--latency", "200±50",
                                        "--seed", "21") as px:
        link = connect(f"udpout:127.0.0.1:{px.port}")
        tapped: Counter[int] = Counter()
        link.add_tap(lambda f: tapped.update([f.msg_id]) if f.direction == "in" else None)
        v = Vehicle(link, link_timeout_s=5.0)
        fixes = 0
        try:
            v.wait_heartbeat(15)
            try:
                v.request_streams({24: 5.0}, timeout_s=1.0)
            except TvpomdpError:
                pass  # a lost request or ACK is fine here: the 1 Hz default stream still carries fixes
            end = time.monotonic() + 4.0
            while time.monotonic() < end:
                fixes += sum(isinstance(r.item, Fix) for r in v.pump(0.05))
            stats = px.stop()
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                fixes += sum(isinstance(r.item, Fix) for r in v.pump(0.05))
        finally:
            link.close()
    down, up = stats["down"], stats["up"]
    assert tapped[24] == down["intact_out_by_msgid"].get("24", 0) > 5
    assert tapped[0] == down["intact_out_by_msgid"]["0"]
    assert 0 < fixes <= tapped[24]
    assert binomial_ok(down["dropped"], down["frames_in"], 0.3) and binomial_ok(up["dropped"], up["frames_in"], 0.3)
    assert 180 < down["mean_delay_ms"] < 260 and 180 < up["mean_delay_ms"] < 260


def test_sigint_exits_cleanly_with_stats(tmp_path: Path) -> None:
    with proxy_process(tmp_path, "udpout:127.0.0.1:9") as px:
        assert px.proc is not None
        time.sleep(0.3)
        px.proc.send_signal(signal.SIGINT)
        assert px.proc.wait(10) == 0
        stats = px.stats()
    assert stats["running"] is False and stats["up"]["frames_in"] == 0
    end = time.monotonic() + 3.0  # the reader thread may still be draining the pipe
    while time.monotonic() < end and not any(ln.strip().startswith("frames_in") for ln in px.lines):
        time.sleep(0.05)
    assert any(ln.strip().startswith("frames_in") for ln in px.lines)  # the table on exit
