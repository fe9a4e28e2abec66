"""The driver against the bundled SITL (a separate process, real loopback MAVLink)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tvpomdp_hil.errors import CommandRefused
from tvpomdp_hil.mav import TRUE_T_NAME, Fix, NamedValue, Setpoint, Vehicle, connect
from tvpomdp_hil.mav.vehicle import EventKind, StreamResult

pytest.importorskip("sitl")
pytestmark = pytest.mark.slow


def start_sitl(port: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sitl", "--vehicle", "usv", "--scenario", "usv-s2", "--seed", "3",
         "--link", f"udpout:127.0.0.1:{port}", "--max-wall-s", "60", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


def arm_when_ready(v: Vehicle, attempts: int = 40) -> None:
    v.set_mode("GUIDED")
    for _ in range(attempts):  # pre-arm checks pass once the EKF uses GPS
        try:
            v.arm()
            return
        except CommandRefused as exc:
            assert exc.result_name == "FAILED" and exc.statustext.startswith("PreArm")
            if v.lockstep:
                v.step()
            else:
                v.pump(0.2)
    raise AssertionError("never armed")


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "speedup"])
def test_mission_start_against_bundled_sitl(lockstep):
    link = connect("udpin:127.0.0.1:0")
    proc = start_sitl(link.local_address[1], *(["--lockstep"] if lockstep else ["--speedup", "4"]))
    try:
        # at speed-up 4 a wall clock would stretch the guided timeout 4x; re-send 4x faster
        v = Vehicle(link, lockstep=lockstep, setpoint_period_s=0.2 if lockstep else 0.05)
        state = v.wait_heartbeat(10)
        assert (state.kind.value, state.autopilot.value) == ("boat", "ardupilot")
        assert v.wait_gps_fix(3, 20).fix_type >= 3
        assert v.wait_home(10).lat_deg < 0
        assert set(v.request_streams({24: 10, 33: 10}).values()) == {StreamResult.ACCEPTED}
        arm_when_ready(v)
        v.start_guided(Setpoint(0.5, 1.0))
        fixes, true_t = [], []
        end = time.monotonic() + 2.0
        for _ in range(50):
            if lockstep:
                v.step()
            elif time.monotonic() > end:
                break
            for r in v.pump(0.0 if lockstep else 0.04):
                if isinstance(r.item, Fix):
                    fixes.append(r.item)
                elif isinstance(r.item, NamedValue) and r.item.name == TRUE_T_NAME:
                    true_t.append(r.item.value)
        # usv-s2 is T = 1 - t/20 over a 900 s mission: a few seconds after arming T is still ~1 and falling
        assert len(fixes) >= 20 and len(true_t) >= 2
        assert all(0.98 <= t <= 1.0 for t in true_t), true_t
        assert true_t == sorted(true_t, reverse=True), true_t
        assert v.can_command and not v.pilot_took_over
        assert "target not received last 3secs, stopping" not in [s.text for s in v.recent_statustexts()]
        assert v.hold().mode == "HOLD" and not v.disarm().armed
        kinds = [e.kind for e in v.drain_events()]
        assert EventKind.COMMANDING_STARTED in kinds and EventKind.LINK_LOST not in kinds
        assert link.stats.bad_frames == 0
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
        link.close()
