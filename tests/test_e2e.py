"""End to end: the installed ``tvpomdp-hil`` against the bundled SITL as separate processes over loopback.

Every run is lockstep (the SITL's clock moves only when the controller asks), so the figures are the
same on a loaded CI machine; missions are shortened with ``--duration`` to keep the suite quick.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl.testing import Gcs, SitlProcess
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).parent / "tvpomdp-hil")


def cli(*args: str, timeout: float = 300) -> dict:
    out = subprocess.run([CLI, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert out.returncode == 0, f"{args}: exit {out.returncode}\n{out.stderr[-3000:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


def events(log: Path, kind: str | None = None) -> list[dict]:
    recs = LogReader(log, topics=[topics.EVENT]).read_all()
    return [r.data for r in recs if kind is None or r.data.get("kind") == kind]


@pytest.fixture(scope="module")
def usv_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    log = tmp_path_factory.mktemp("usv") / "usv.mcap"
    return cli("demo", "--scenario", "usv-s2", "--duration", "200", "--seed", "3", "--log", str(log), "--json",
               "--no-progress"), log


def test_usv_mission_makes_real_progress(usv_run: tuple[dict, Path]) -> None:
    s, _ = usv_run
    # 200 s at up to 2.5 m/s cover ~50 waypoints 10 m apart; the MPSE planner reaches most of them
    assert s["waypoints_total"] == 150
    assert s["waypoints_reached"] >= 30, s
    assert s["decisions"] >= 19 and s["fixes"] >= 1900 and s["fixes_rejected"] == 0
    assert s["scored_on"] == "truth" and s["mae"] is not None and 0.0 <= s["mae"] <= 0.5
    assert s["decision_latency_ms_p50"] is not None


def test_log_replays_to_the_same_metrics(usv_run: tuple[dict, Path]) -> None:
    s, log = usv_run
    r = cli("replay", str(log), "--json", "--estimator", "classical")
    for key in ("mae", "waypoints_reached", "waypoints_total", "cost", "decision_latency_ms_p50",
                "decision_latency_ms_p99", "fixes", "fixes_rejected", "duration_s"):
        assert r[key] == s[key], key
    assert r["truncated"] is False and r["matches_logged_summary"] is True
    assert r["reestimated"]["classical"]["decisions"] == s["decisions"]


def test_truncated_copy_still_replays(usv_run: tuple[dict, Path], tmp_path: Path) -> None:
    s, log = usv_run
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    r = cli("replay", str(cut), "--json")
    assert r["truncated"] is True
    assert 0 < r["fixes"] < s["fixes"]


def test_same_seed_same_run(usv_run: tuple[dict, Path], tmp_path: Path) -> None:
    s, _ = usv_run
    again = cli("demo", "--scenario", "usv-s2", "--duration", "200", "--seed", "3", "--log", str(tmp_path / "b.mcap"),
                "--json", "--no-progress")
    for key in ("mae", "waypoints_reached", "fixes", "decisions", "cost"):
        assert again[key] == s[key], key


def test_rover_mission_stays_in_the_corridor(tmp_path: Path) -> None:
    s = cli("demo", "--scenario", "rover-s2", "--duration", "450", "--log", str(tmp_path / "r.mcap"), "--json",
            "--no-progress")
    assert s["decisions"] == 16  # t = 0, 30, ..., 450 s
    assert s["unsafe_steps"] <= 2, s
    assert s["cost"] <= -13  # -1 per step in H_safe, -10 outside


@pytest.mark.slow
def test_sigkilled_run_leaves_a_readable_log(tmp_path: Path) -> None:
    log = tmp_path / "killed.mcap"
    p = subprocess.Popen([CLI, "demo", "--scenario", "usv-s2", "--log", str(log), "--no-progress", "--json"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 200_000):
            time.sleep(0.2)
        time.sleep(1.5)
        killed_at = time.monotonic()
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
    assert killed_at - deadline < 0, "the run never got going"
    r = cli("replay", str(log), "--json")
    assert r["truncated"] is True and r["fixes"] > 100 and r["decisions"] > 3


def _run_cli_against(sitl: SitlProcess, *extra: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [CLI, "run", "--connect", sitl.tcp_url, "--scenario", "usv-s2", "--lockstep", "--yes", "--json",
         "--log", str(log), *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def test_link_cut_for_5_s_is_detected_and_commanding_resumes(tmp_path: Path) -> None:
    log = tmp_path / "outage.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--outage", "40,5"]) as sitl:
        p = _run_cli_against(sitl, "--duration", "60", log=log)
        out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err[-2000:]
    kinds = [e["kind"] for e in events(log)]
    assert "link_lost" in kinds and "commanding_suspended" in kinds
    assert kinds.index("link_restored") > kinds.index("link_lost")
    assert "commanding_resumed" in kinds[kinds.index("link_lost"):]
    s = json.loads(out.strip().splitlines()[-1])
    assert s["end_reason"].startswith("time limit")
    assert s["decisions"] >= 5


def test_mode_changed_under_it_stops_commanding(tmp_path: Path) -> None:
    log = tmp_path / "takeover.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--link", "tcpin:127.0.0.1:0",
                      "--link", "tcpin:127.0.0.1:0"]) as sitl:
        pilot_url = "tcp:" + sitl.links[1].split(":", 1)[1]
        p = _run_cli_against(sitl, "--duration", "120", log=log)
        pilot = Gcs(pilot_url, sysid=250)
        try:
            pilot.heartbeat(lambda m: m.custom_mode == 15 and m.base_mode & 128, timeout=60)
            time.sleep(0.5)
            pilot.m.mav.command_long_send(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0)  # DO_SET_MODE HOLD
            out, err = p.communicate(timeout=60)
        finally:
            pilot.close()
            if p.poll() is None:
                p.kill()
    assert p.returncode == 0, err[-2000:]
    s = json.loads(out.strip().splitlines()[-1])
    assert "pilot took over" in s["end_reason"], s["end_reason"]
    assert "pilot_took_over" in [e["kind"] for e in events(log)]


@pytest.mark.parametrize(
    ("kind", "expected"),
    [(1, "coordinates"), (2, "fix_type 2"), (3, "backwards"), (4, "fix_type 0")],
)
def test_bad_fixes_from_the_sitl_are_rejected_and_counted(tmp_path: Path, kind: int, expected: str) -> None:
    log = tmp_path / "badfix.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--gps-bad", f"30,2,{kind}"]) as sitl:
        p = _run_cli_against(sitl, "--duration", "40", log=log)
        out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err[-2000:]
    s = json.loads(out.strip().splitlines()[-1])
    rejected = LogReader(log, topics=[topics.FIX_REJECTED]).read_all()
    reasons = {r.data["reason"] for r in rejected}
    assert s["fixes_rejected"] == len(rejected) > 0
    assert any(expected in r for r in reasons), reasons
    assert s["fixes"] + s["fixes_rejected"] >= 400


def test_sigterm_stops_cleanly_in_hold_with_a_closed_log(tmp_path: Path) -> None:
    log = tmp_path / "term.mcap"
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--link", "tcpin:127.0.0.1:0",
                      "--link", "tcpin:127.0.0.1:0"]) as sitl:
        watcher = Gcs("tcp:" + sitl.links[1].split(":", 1)[1], sysid=250)
        p = _run_cli_against(sitl, "--duration", "600", log=log)
        try:
            watcher.heartbeat(lambda m: m.custom_mode == 15 and m.base_mode & 128, timeout=60)
            time.sleep(1.0)
            p.send_signal(signal.SIGTERM)
            out, err = p.communicate(timeout=60)
            hold = watcher.heartbeat(lambda m: m.custom_mode == 4, timeout=20)
        finally:
            watcher.close()
            if p.poll() is None:
                p.kill()
    assert p.returncode == 0, err[-2000:]
    assert hold.custom_mode == 4  # left in HOLD
    s = json.loads(out.strip().splitlines()[-1])
    assert "interrupted" in s["end_reason"]
    r = cli("replay", str(log), "--json")
    assert r["truncated"] is False and r["matches_logged_summary"] is True
