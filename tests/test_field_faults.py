"""Field habits and faults end to end: the bundled SITL (its own process) ⇄ ``tvpomdp-hil run``.

- a GPS that updates at 5 Hz streamed at 10 Hz repeats each reading (as ArduPilot does), and a
  PX4-style GPS_RAW_INT has ``time_usec = 0``: the mission still flies with 0 rejected fixes;
- a 30 s GPS loss (fix_type 0) mid-mission: rejected with the reason, speed 0 commanded while it
  lasts, mission setpoints again once fixes return;
- the autopilot reboots mid-mission: commanding stops, the end reason says so, the vehicle is left
  disarmed (never re-armed or put back in GUIDED), the log replays;
- a 57600 baud telemetry radio between them (``tvpomdp-hil proxy --bandwidth``).
"""

from __future__ import annotations

import json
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
        timeout_s: float = 240.0) -> dict:
    """``tvpomdp-hil run`` (lockstep) against ``sitl`` until it ends; its JSON summary."""
    p = subprocess.Popen(
        [CLI, "run", "--connect", connect or sitl.tcp_url, "--scenario", "usv-s2", "--lockstep", "--yes", "--json",
         "--log", str(log), "--duration", f"{duration_s:g}", *extra],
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
    assert s["decisions"] >= 5 and s["waypoints_reached"] >= 5
    r = replay(log)
    assert (r["fixes"], r["fixes_repeated"], r["fixes_rejected"]) == (s["fixes"], s["fixes_repeated"], 0)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_px4_style_fixes_without_time_usec_fly(tmp_path: Path) -> None:
    log = tmp_path / "time0.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--gps-time-zero"]) as sitl:
        s = fly(sitl, log, 60)
    assert s["fixes_rejected"] == 0 and s["fixes_repeated"] == 0
    assert s["fix_rate_hz"] == pytest.approx(10.0, abs=0.1)  # timed by the boot clock, 100 ms apart
    assert s["decisions"] >= 5 and s["waypoints_reached"] >= 5
