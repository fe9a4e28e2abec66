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
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sitl.testing import Gcs, SitlProcess
from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader, decode_metadata_value
from tvpomdp_hil.metrics import mission_from_metadata
from tvpomdp_hil.profiles import load_profile

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).parent / "tvpomdp-hil")

USV_RUN = ("usv-s2", 200, 3)
"""The shared USV mission: scenario, duration (s), seed."""
ROVER_RUN = ("rover-s2", 450, 0)


def events(log: Path, kind: str | None = None) -> list[dict]:
    recs = LogReader(log, topics=[topics.EVENT]).read_all()
    return [r.data for r in recs if kind is None or r.data.get("kind") == kind]


def decision_truth(log: Path) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float] | None]]:
    """Per logged decision: ``T̂``, the latest ``/truth/T`` before it, and the latest true ENU position (m),
    read straight from the log's records (independently of the replayer)."""
    reader = LogReader(log, topics=[topics.DECISION, topics.TRUTH_T, topics.TRUTH_POSITION])
    records = reader.read_all()
    o = {k: decode_metadata_value(v) for k, v in reader.metadata["origin"].items()}
    origin = GeoOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_m"]))
    T = pos = None
    t_hat, truth, where = [], [], []
    for r in records:
        if r.topic == topics.TRUTH_T:
            T = float(r.data["T"])
        elif r.topic == topics.TRUTH_POSITION:
            e, n, _ = origin.to_enu(r.data["latitude"], r.data["longitude"])
            pos = (e, n)
        else:
            t_hat.append(float(r.data["T_hat"]))
            truth.append(np.nan if T is None else T)
            where.append(pos)
    return np.array(t_hat), np.array(truth), where


def corridor_distance_m(log: Path, points: np.ndarray) -> np.ndarray:
    """Distance (m) of each point to the logged mission's corridor centreline polyline."""
    reader = LogReader(log, topics=[])
    reader.read_all()
    meta = {k: decode_metadata_value(v) for k, v in reader.metadata["mission"].items()}
    c = np.asarray(mission_from_metadata(meta).corridor_centerline, dtype=float)
    a, b = c[:-1], c[1:]
    ab = b - a
    u = np.clip(np.einsum("pkj,kj->pk", points[:, None, :] - a, ab) / np.einsum("kj,kj->k", ab, ab), 0.0, 1.0)
    nearest = a + u[..., None] * ab
    return np.linalg.norm(points[:, None, :] - nearest, axis=2).min(axis=1)


@pytest.fixture(scope="module")
def usv_run(demo_run: Callable[..., tuple[dict, Path]]) -> tuple[dict, Path]:
    return demo_run(*USV_RUN)


def test_usv_mission_makes_real_progress(usv_run: tuple[dict, Path]) -> None:
    s, log = usv_run
    # lockstep: a decision every 10 s at t = 0..200 s, a fix every 0.1 s
    assert s["waypoints_total"] == 150
    assert s["decisions"] == 21 and s["fixes"] == 2001 and s["fixes_rejected"] == 0
    # 200 s at 2.5 m/s cover at most ~50 waypoints 10 m apart; measured 48, 48, 44 over seeds 3, 4, 5
    assert s["waypoints_reached"] >= 40, s
    # the estimate must beat one stuck at the prior (0.5) on the same run's truth by a wide margin
    t_hat, truth, _ = decision_truth(log)
    assert t_hat.size == s["decisions"] and not np.isnan(truth).any()
    assert s["mae"] == pytest.approx(float(np.mean(np.abs(t_hat - truth))), abs=1e-12)
    prior_mae = float(np.mean(np.abs(0.5 - truth)))  # 0.357 on this schedule
    assert s["scored_on"] == "truth" and s["mae"] <= 0.5 * prior_mae, (s["mae"], prior_mae)  # measured 0.11-0.16
    assert 0.0 < s["decision_latency_ms_p50"] <= s["decision_latency_ms_p99"]


def test_log_replays_to_the_same_metrics(usv_run: tuple[dict, Path], cli_json: Callable[..., dict]) -> None:
    s, log = usv_run
    r = cli_json("replay", str(log), "--json", "--estimator", "classical")
    for key in ("mae", "waypoints_reached", "waypoints_total", "cost", "decision_latency_ms_p50",
                "decision_latency_ms_p99", "fixes", "fixes_rejected", "duration_s"):
        assert r[key] == s[key], key
    assert r["truncated"] is False and r["matches_logged_summary"] is True
    assert r["reestimated"]["classical"]["decisions"] == s["decisions"]


def test_truncated_copy_still_replays(usv_run: tuple[dict, Path], tmp_path: Path,
                                      cli_json: Callable[..., dict]) -> None:
    s, log = usv_run
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    r = cli_json("replay", str(cut), "--json")
    assert r["truncated"] is True
    assert 0 < r["fixes"] < s["fixes"]


def test_same_seed_same_run(usv_run: tuple[dict, Path], tmp_path: Path, cli_json: Callable[..., dict]) -> None:
    s, _ = usv_run
    scenario, duration, seed = USV_RUN
    again = cli_json("demo", "--scenario", scenario, "--duration", str(duration), "--seed", str(seed),
                     "--log", str(tmp_path / "b.mcap"), "--json", "--no-progress")
    for key in ("mae", "waypoints_reached", "fixes", "decisions", "cost"):
        assert again[key] == s[key], key


def test_rover_mission_stays_in_the_corridor(demo_run: Callable[..., tuple[dict, Path]]) -> None:
    s, log = demo_run(*ROVER_RUN)
    assert s["decisions"] == 16  # t = 0, 30, ..., 450 s
    # 450 s at 0.22 m/s cover ~99 m of the 300 m corridor; measured 9 waypoints (10 m apart) on seeds 0, 1
    assert s["waypoints_reached"] >= 7, s
    _, _, where = decision_truth(log)
    assert len(where) == 16 and all(p is not None for p in where)
    pts = np.array(where, dtype=float)
    reward = load_profile("turtlebot").reward
    inside = corridor_distance_m(log, pts) <= 3.0  # H_safe: 6 m wide
    assert s["unsafe_steps"] == int((~inside).sum()) == 0, s  # the true track never leaves H_safe
    per_step = np.where(inside, reward.safe_step, reward.unsafe_step)
    assert s["cost"] == pytest.approx(float(per_step.sum()) + (reward.goal if s["goal_reached"] else 0.0))


@pytest.mark.slow
def test_sigkilled_run_leaves_a_readable_log(tmp_path: Path, cli_json: Callable[..., dict]) -> None:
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
    r = cli_json("replay", str(log), "--json")
    assert r["truncated"] is True and r["fixes"] > 100 and r["decisions"] > 3


def summary_of(p: subprocess.Popen[str], timeout: float = 120) -> dict:
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


def second_link(sitl: SitlProcess) -> str:
    return "tcp:" + sitl.links[1].split(":", 1)[1]


TWO_LINKS = ["--link", "tcpin:127.0.0.1:0", "--link", "tcpin:127.0.0.1:0"]


def test_link_cut_for_5_s_is_detected_and_commanding_resumes(tmp_path: Path, start_sitl, run_controller) -> None:
    log = tmp_path / "outage.mcap"
    sitl = start_sitl(["--scenario", "usv-s2", "--lockstep", "--outage", "40,5"])
    s = summary_of(run_controller(sitl, "--duration", "60", log=log))
    kinds = [e["kind"] for e in events(log)]
    assert "link_lost" in kinds and "commanding_suspended" in kinds
    assert kinds.index("link_restored") > kinds.index("link_lost")
    assert "commanding_resumed" in kinds[kinds.index("link_lost"):]
    assert s["end_reason"].startswith("time limit")
    # lockstep: every 10 s decision from 0 to 60 s is taken; exactly the 5 s of 10 Hz fixes are lost
    assert s["decisions"] == 7 and s["fixes"] == 10 * 60 + 1 - 10 * 5, s
    assert s["waypoints_reached"] >= 10, s  # measured 12: the boat kept going after the outage


def _pilot_takes_over(tmp_path: Path, start_sitl, run_controller, connect_gcs: Callable[..., Gcs],
                      custom_mode: int) -> tuple[dict, Path, Gcs]:
    """Fly usv-s2 under the controller, then a second GCS switches the mode (DO_SET_MODE ``custom_mode``)
    once the vehicle is armed in GUIDED; the run's summary, its log and the pilot's link."""
    log = tmp_path / f"takeover{custom_mode}.mcap"
    sitl = start_sitl(["--scenario", "usv-s2", "--lockstep", *TWO_LINKS])
    p = run_controller(sitl, "--duration", "120", log=log)
    pilot = connect_gcs(second_link(sitl), sysid=250)
    pilot.heartbeat(lambda m: m.custom_mode == 15 and m.base_mode & 128, timeout=60)
    time.sleep(0.5)
    pilot.m.mav.command_long_send(1, 1, 176, 0, 1, custom_mode, 0, 0, 0, 0, 0)
    return summary_of(p, timeout=60), log, pilot


def test_mode_changed_under_it_stops_commanding(tmp_path: Path, start_sitl, run_controller,
                                                connect_gcs: Callable[..., Gcs]) -> None:
    s, log, _ = _pilot_takes_over(tmp_path, start_sitl, run_controller, connect_gcs, 4)  # HOLD
    assert "pilot took over" in s["end_reason"], s["end_reason"]
    assert "pilot_took_over" in [e["kind"] for e in events(log)]


def test_takeover_to_manual_is_left_to_the_pilot(tmp_path: Path, start_sitl, run_controller,
                                                 connect_gcs: Callable[..., Gcs]) -> None:
    """A pilot who switches to MANUAL keeps MANUAL: the controller's end-of-mission HOLD is not sent."""
    s, log, pilot = _pilot_takes_over(tmp_path, start_sitl, run_controller, connect_gcs, 0)  # MANUAL
    assert "pilot took over" in s["end_reason"], s["end_reason"]
    kinds = [e["kind"] for e in events(log)]
    assert "pilot_took_over" in kinds and "hold" not in kinds and "hold_failed" not in kinds, kinds
    # the vehicle's heartbeats, read until 2 s after the controller exited: once MANUAL, never anything else
    modes: list[int] = []
    with pytest.raises(AssertionError, match="timed out"):
        pilot.heartbeat(lambda m: modes.append(m.custom_mode) and False, timeout=2.0)
    assert 0 in modes and set(modes[modes.index(0):]) == {0}, modes


@pytest.mark.parametrize(
    ("kind", "expected"),
    [(1, "coordinates"), (2, "fix_type 2"), (3, "backwards"), (4, "fix_type 0")],
)
def test_bad_fixes_from_the_sitl_are_rejected_and_counted(tmp_path: Path, start_sitl, run_controller, kind: int,
                                                          expected: str) -> None:
    log = tmp_path / "badfix.mcap"
    sitl = start_sitl(["--scenario", "usv-s2", "--lockstep", "--gps-bad", f"30,2,{kind}"])
    s = summary_of(run_controller(sitl, "--duration", "40", log=log))
    rejected = LogReader(log, topics=[topics.FIX_REJECTED]).read_all()
    reasons = {r.data["reason"] for r in rejected}
    assert s["fixes_rejected"] == len(rejected) == 20  # 2 s of bad fixes at 10 Hz, each one rejected
    assert any(expected in r for r in reasons), reasons
    assert s["fixes"] + s["fixes_rejected"] == 10 * 40 + 1  # every fix of the 40 s counted once


def test_sigterm_stops_cleanly_in_hold_with_a_closed_log(tmp_path: Path, start_sitl, run_controller,
                                                         connect_gcs: Callable[..., Gcs],
                                                         cli_json: Callable[..., dict]) -> None:
    log = tmp_path / "term.mcap"
    sitl = start_sitl(["--scenario", "usv-s2", "--lockstep", *TWO_LINKS])
    watcher = connect_gcs(second_link(sitl), sysid=250)
    p = run_controller(sitl, "--duration", "600", log=log)
    watcher.heartbeat(lambda m: m.custom_mode == 15 and m.base_mode & 128, timeout=60)
    time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    s = summary_of(p, timeout=60)
    hold = watcher.heartbeat(lambda m: m.custom_mode == 4, timeout=20)
    assert hold.custom_mode == 4  # left in HOLD
    assert "interrupted" in s["end_reason"]
    r = cli_json("replay", str(log), "--json")
    assert r["truncated"] is False and r["matches_logged_summary"] is True
