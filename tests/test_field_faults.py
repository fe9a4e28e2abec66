"""Field habits and faults end to end: the bundled SITL (its own process) ⇄ ``tvpomdp-hil run``.

- a GPS that updates at 5 Hz streamed at 10 Hz repeats each reading (as ArduPilot does), and a
  PX4-style GPS_RAW_INT has ``time_usec = 0``: the mission still flies with 0 rejected fixes;
- a 30 s GPS loss (fix_type 0) mid-mission: rejected with the reason, speed 0 commanded while it
  lasts, mission setpoints again once fixes return;
- the autopilot reboots mid-mission: commanding stops, the end reason says so, the vehicle is left
  disarmed (never re-armed or put back in GUIDED), the log replays;
- a 57600 baud telemetry radio between them (``tvpomdp-hil proxy --bandwidth``): the requested
  telemetry fits, nothing is dropped and the mission is flown.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sitl.testing import SitlProcess
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).parent / "tvpomdp-hil")


def fly(sitl: SitlProcess, log: Path, duration_s: float, *extra: str, connect: str | None = None,
        lockstep: bool = True, timeout_s: float = 240.0) -> dict:
    """``tvpomdp-hil run`` (lockstep unless told) against ``sitl`` until it ends; its JSON summary."""
    p = subprocess.Popen(
        [CLI, "run", "--connect", connect or sitl.tcp_url, "--scenario", "usv-s2", *(["--lockstep"] if lockstep else []),
         "--yes", "--json", "--log", str(log), "--duration", f"{duration_s:g}", *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    try:
        out, err = p.communicate(timeout=timeout_s)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)
    assert p.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def events(log: Path) -> list[dict]:
    return [r.data for r in LogReader(log, topics=[topics.EVENT]).read_all()]


def replay(log: Path) -> dict:
    out = subprocess.run([CLI, "replay", str(log), "--json"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_5hz_gps_streamed_at_10hz_flies_with_repeats_and_no_rejects(tmp_path: Path) -> None:
    log = tmp_path / "repeat.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--gps-hz", "5", "--gps-repeat"]) as sitl:
        s = fly(sitl, log, 60)
    assert s["fixes_rejected"] == 0
    assert s["fix_rate_hz"] == pytest.approx(5.0, abs=0.05)
    assert abs(s["fixes_repeated"] - s["fixes"]) <= 2  # each reading came twice
    # it flies as a 10 Hz run does: the same seed at 10 Hz makes 7 decisions and reaches 13 waypoints in 60 s
    # (measured 6 and 14 here); a run that fed repeats as evidence or stalled would fall well short
    assert s["decisions"] >= 6 and s["waypoints_reached"] >= 10
    r = replay(log)
    assert (r["fixes"], r["fixes_repeated"], r["fixes_rejected"]) == (s["fixes"], s["fixes_repeated"], 0)
    # the evidence works from the 5 Hz fix times: the steps stay usable (about half the fixes of 10 Hz)
    est = [r.data for r in LogReader(log, topics=[topics.ESTIMATE]).read_all()]
    usable = [e for e in est if e.get("usable")]
    assert len(usable) >= len(est) - 2 and all(e["n_fixes"] <= 51 for e in usable)  # 10 s x 5 Hz + 1: no repeat fed
    assert max(e["n_fixes"] for e in usable) >= 40


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_px4_style_fixes_without_time_usec_fly(tmp_path: Path) -> None:
    log = tmp_path / "time0.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--gps-time-zero"]) as sitl:
        s = fly(sitl, log, 60)
    assert s["fixes_rejected"] == 0 and s["fixes_repeated"] == 0
    assert s["fix_rate_hz"] == pytest.approx(10.0, abs=0.1)  # timed by the boot clock, 100 ms apart
    assert s["fixes"] >= 590  # every one of the ~600 fixes in 60 s is used
    assert s["decisions"] >= 6 and s["waypoints_reached"] >= 10  # as a timestamped run (7 and 13; measured 6 and 14)


def out_frames(log: Path) -> list[tuple[int, object]]:
    """(log time ns, parsed message) of every frame the controller sent."""
    from tvpomdp_hil.mav.link import offline_link

    link = offline_link()
    out = []
    for r in LogReader(log, topics=[topics.MAVLINK_OUT]).read_all():
        out += [(r.log_time_ns, m) for m in link.feed(r.data)]
    return out


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_30s_gps_loss_is_rejected_held_at_speed_0_and_the_mission_goes_on(tmp_path: Path) -> None:
    log = tmp_path / "gpsloss.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--gps-bad", "30,30,4"]) as sitl:
        s = fly(sitl, log, 100)
    assert s["end_reason"].startswith("time limit"), s["end_reason"]
    reasons = [r.data["reason"] for r in LogReader(log, topics=[topics.FIX_REJECTED]).read_all()]
    assert len(reasons) == s["fixes_rejected"] and 280 <= len(reasons) <= 310  # 30 s at 10 Hz
    assert set(reasons) == {"no 3D fix (fix_type 0)"}
    evs = events(log)
    kinds = [e["kind"] for e in evs]
    assert kinds.count("gps_lost") == 1 and kinds.count("gps_restored") == 1
    lost_ns = next(e["timestamp"] for e in evs if e["kind"] == "gps_lost")
    back_ns = next(e["timestamp"] for e in evs if e["kind"] == "gps_restored")
    lost_s, back_s = (lost_ns["sec"] + lost_ns["nsec"] / 1e9), (back_ns["sec"] + back_ns["nsec"] / 1e9)
    assert 26.5 <= back_s - lost_s <= 27.5  # declared lost 3 s into the 30 s outage
    # while lost every setpoint sent was speed 0; afterwards the mission's again
    sp = [(t / 1e9, math.hypot(m.vx, m.vy)) for t, m in out_frames(log) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    during = [v for t, v in sp if lost_s + 0.05 < t < back_s - 0.05]
    after = [v for t, v in sp if t > back_s + 0.5]
    assert len(during) > 100 and max(during) == 0.0
    assert after and max(after) > 0.5
    # and the vehicle truly slowed down: from 5 s after the loss to the fixes' return (~22 s) it drifts
    # (7.6 m measured at seed 0) instead of running on at ~2.5 m/s (~55 m)
    truth = [(r.log_time_ns / 1e9, r.data["latitude"], r.data["longitude"])
             for r in LogReader(log, topics=[topics.TRUTH_POSITION]).read_all()]
    p0 = min(truth, key=lambda p: abs(p[0] - (lost_s + 5.0)))
    p1 = min(truth, key=lambda p: abs(p[0] - back_s))
    moved = math.hypot((p1[1] - p0[1]) * 111_320.0, (p1[2] - p0[2]) * 111_320.0 * math.cos(math.radians(p0[1])))
    assert moved < 15.0, moved
    # it kept making decisions after the loss and kept reaching waypoints
    decided = [r.log_time_ns / 1e9 for r in LogReader(log, topics=[topics.DECISION]).read_all()]
    assert sum(1 for t in decided if t > back_s) >= 3  # 40 s after the loss, 10 s steps
    assert s["waypoints_reached"] >= 5
    assert replay(log)["matches_logged_summary"] is True


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_autopilot_reboot_mid_mission_stops_commanding_and_ends_the_mission(tmp_path: Path) -> None:
    log = tmp_path / "reboot.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--reboot", "40,5"]) as sitl:
        s = fly(sitl, log, 120)
    assert "autopilot rebooted" in s["end_reason"], s["end_reason"]
    evs = events(log)
    kinds = [e["kind"] for e in evs]
    assert "vehicle_rebooted" in kinds and "link_lost" in kinds and "pilot_took_over" not in kinds
    assert "hold" not in kinds  # disarmed: nothing to hold, and it is not re-armed to do so
    ts = next(e["timestamp"] for e in evs if e["kind"] == "vehicle_rebooted")
    reboot_ns = ts["sec"] * 10**9 + ts["nsec"]
    after = [m for t, m in out_frames(log) if t >= reboot_ns]
    assert not [m for m in after if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert not [m for m in after if m.get_type() == "COMMAND_LONG" and m.command in (176, 400)]  # no mode, no arm
    r = replay(log)
    assert r["matches_logged_summary"] is True and r["end_reason"] == s["end_reason"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_57600_baud_radio(tmp_path: Path) -> None:
    """Real time (a radio's rate is per wall second): SITL ⇄ proxy --bandwidth 57600 ⇄ controller."""
    from tvpomdp_hil.proxy.testing import ProxyProcess

    log = tmp_path / "radio.mcap"
    with (SitlProcess(["--scenario", "usv-s2", "--speedup", "1", "--max-wall-s", "200",
                       "--link", "udpin:127.0.0.1:0"]) as sitl,
          ProxyProcess(sitl.url("udpin"), ["--bandwidth", "57600"]) as px):
        s = fly(sitl, log, 45, connect=f"udpout:127.0.0.1:{px.port}", lockstep=False)
        stats = px.stop()
    down, up = stats["down"], stats["up"]
    # it fits: the telemetry the controller asks for (GPS 10 Hz, SIMSTATE 10 Hz, GLOBAL_POSITION_INT
    # 5 Hz, the 1 Hz default set) is ~2.2 kB/s of the radio's 5.76 kB/s (measured: 106.8 kB in ~49 s,
    # largest queue 1035 B, the 1 Hz burst), so nothing is dropped and the mission flies
    assert down["radio_dropped"] == 0 and up["radio_dropped"] == 0
    assert down["bytes_in"] / stats["elapsed_s"] < 0.6 * 57600 / 10
    assert down["radio_delay_ms_total"] > 0 and down["radio_queue_max_bytes"] > 500  # the radio did queue
    assert s["end_reason"].startswith("time limit"), s["end_reason"]
    assert s["fixes_rejected"] == 0 and s["decisions"] >= 4 and s["waypoints_reached"] >= 5


def test_summary_says_how_the_mission_ended_and_where_the_truth_was_in_one_voice() -> None:
    from tvpomdp_hil.commands._common import format_summary

    base = {"mae": 0.1, "waypoints_reached": 5, "waypoints_total": 5, "cost": 50.0, "decisions": 5, "fixes": 209,
            "fixes_rejected": 0, "fixes_repeated": 207, "fix_rate_hz": 5.0, "duration_s": 41.6, "goal_radius_m": 3.0,
            "scored_on": "truth"}
    outside = format_summary({**base, "goal_reached": False, "goal_distance_m": 3.1})
    assert "true position 3.1 m from the goal at the end, outside the 3 m radius" in outside
    assert "goal reached" not in outside and " no" not in outside
    inside = format_summary({**base, "goal_reached": True, "goal_distance_m": 1.7})
    assert "true position 1.7 m from the goal at the end, inside the 3 m radius" in inside
    assert "209 accepted at 5.0 Hz, 207 repeated, 0 rejected" in inside
    est = format_summary({**base, "scored_on": "estimate", "goal_reached": False, "goal_distance_m": 4.0})
    assert "estimated position 4.0 m from the goal at the end, outside the 3 m radius" in est


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_arming_is_retried_until_an_ardupilot_like_boot_allows_it(tmp_path: Path) -> None:
    """``--boot ardupilot``: arming is refused until ~42 s after boot, as on the real SITL (~30 s)."""
    log = tmp_path / "slowboot.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--boot", "ardupilot"]) as sitl:
        s = fly(sitl, log, 30)
    evs = events(log)
    kinds = [e["kind"] for e in evs]
    retries = [e["message"] for e in evs if e["kind"] == "arm_retry"]
    assert retries and all("arming refused" in m for m in retries), kinds
    assert kinds.index("mission_start") > kinds.index("arm_retry")
    assert s["end_reason"].startswith("time limit") and s["decisions"] >= 2
