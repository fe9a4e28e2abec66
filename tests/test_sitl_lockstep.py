"""Black-box lockstep: time moves only on TIMESYNC requests, and the same seed gives the same run."""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sitl.testing import SitlProcess  # noqa: E402

mavutil.set_dialect("ardupilotmega")
mavlink = mavutil.mavlink
RECORDED = ("SIMSTATE", "LOCAL_POSITION_NED", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "NAMED_VALUE_FLOAT", "ATTITUDE", "HEARTBEAT", "STATUSTEXT")


class LockstepClient:
    def __init__(self, url: str) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=255, source_component=190, dialect="ardupilotmega")
        self.frame = 0

    def step(self, record: list[tuple], types: tuple[str, ...] = RECORDED) -> int:
        """One frame: TIMESYNC request, then everything until its reply; returns the reply's tc1 (ns)."""
        self.frame += 1
        self.m.mav.timesync_send(0, self.frame)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5:
            msg = self.m.recv_match(blocking=True, timeout=1.0)
            if msg is None or msg.get_srcSystem() != 1:
                continue
            typ = msg.get_type()
            if typ == "TIMESYNC" and msg.tc1 != 0:
                assert msg.ts1 == self.frame
                return int(msg.tc1)
            if typ in types:
                d = msg.to_dict()
                record.append((self.frame, typ, tuple(sorted(d.items()))))
        raise AssertionError("no TIMESYNC reply")


def _run(seed: int, frames: int) -> list[tuple]:
    args = ["--vehicle", "usv", "--scenario", "usv-s2", "--seed", str(seed), "--lockstep", "--epoch", "1767225600",
            "--max-wall-s", "60", "--param", "SIM_DIST_PERIOD=2"]
    rec: list[tuple] = []
    with SitlProcess(args) as s:
        c = LockstepClient(s.tcp_url)
        try:
            c.m.mav.heartbeat_send(6, 8, 0, 0, 4)
            hello = c.m.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert hello is not None and hello.custom_mode == 16  # time frozen at boot
            assert c.m.recv_match(type="SYSTEM_TIME", blocking=True, timeout=0.5) is None  # nothing moves by itself
            c.m.mav.command_long_send(1, 1, 511, 0, 32, 100_000, 0, 0, 0, 0, 0)  # LOCAL_POSITION_NED at 10 Hz
            c.m.mav.command_long_send(1, 1, 511, 0, 164, 100_000, 0, 0, 0, 0, 0)  # SIMSTATE at 10 Hz
            for i in range(frames):
                if i % 10 == 0:
                    c.m.mav.heartbeat_send(6, 8, 0, 0, 4)
                if i == 60:
                    c.m.mav.command_long_send(1, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)
                    c.m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                if i > 60:
                    c.m.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0DE7, 0, 0, 0, 1.2, 1.2, 0, 0, 0, 0, 0, 0)
                tc1 = c.step(rec)
                assert tc1 == (i + 1) * 100_000_000  # simulated ns at the end of the frame
        finally:
            c.m.close()
    return rec


@pytest.mark.timeout(120)
@pytest.mark.slow
def test_lockstep_same_seed_identical_run() -> None:
    a = _run(21, 300)
    b = _run(21, 300)
    assert len(a) > 1000
    assert a == b
    sims = [r for r in a if r[1] == "SIMSTATE"]
    assert len(sims) >= 290  # every frame once streaming started
    moved = dict(sims[-1][2])["lat"] != dict(sims[0][2])["lat"] or dict(sims[-1][2])["lng"] != dict(sims[0][2])["lng"]
    assert moved
    texts = [dict(r[2])["text"] for r in a if r[1] == "STATUSTEXT"]
    assert "Throttle armed" in texts
    c = _run(22, 120)
    gps_a = [r for r in a if r[1] == "GPS_RAW_INT" and r[0] <= 120]
    gps_c = [r for r in c if r[1] == "GPS_RAW_INT"]
    assert gps_a != gps_c  # another seed, another noise draw


@pytest.mark.timeout(60)
def test_lockstep_clock_survives_total_link_loss(start_sitl: Callable[[list[str]], SitlProcess]) -> None:
    """The lockstep TIMESYNC pair bypasses fault injection: with 100 % loss both ways the clock still
    steps, and nothing else gets through."""
    args = ["--vehicle", "turtlebot", "--lockstep", "--loss-out", "100", "--loss-in", "100", "--max-wall-s", "30"]
    s = start_sitl(args)
    c = LockstepClient(s.tcp_url)
    try:
        rec: list[tuple] = []
        for i in range(30):
            assert c.step(rec) == (i + 1) * 100_000_000
        assert [r[1] for r in rec] == ["HEARTBEAT"]  # only the hello on the first packet
    finally:
        c.m.close()


@pytest.mark.timeout(60)
def test_lockstep_latency_and_duplication_are_in_simulated_time(
        start_sitl: Callable[[list[str]], SitlProcess]) -> None:
    """--latency-ms 300 delays a command 3 frames on its way in and its ACK 3 frames on its way out;
    --dup 100 sends every frame twice (pymavlink shows both: it does not drop repeated sequence numbers)."""
    s = start_sitl(["--vehicle", "turtlebot", "--lockstep", "--latency-ms", "300", "--dup", "100",
                    "--max-wall-s", "30"])
    c = LockstepClient(s.tcp_url)
    try:
        rec: list[tuple] = []
        for _ in range(30):
            c.step(rec)
        c.m.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        acks_at = []
        for _ in range(10):
            got: list[tuple] = []
            c.step(got, types=("COMMAND_ACK",))
            acks_at += [c.frame for _ in got]
        hb = [r for r in rec if r[1] == "HEARTBEAT"]
        assert len(hb) >= 4 and len(hb) % 2 == 1  # the hello, then every heartbeat twice
        assert acks_at == [36, 36], acks_at
    finally:
        c.m.close()
