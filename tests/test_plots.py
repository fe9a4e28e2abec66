"""Postmortem plots from real run logs: structure (axes, artists and their data), not pixels.

The USV (usv-s2, 200 s) and rover (rover-s2, 450 s) missions are the session's shared demo runs (the
same ones test_e2e reads); a lawnmower mission file with 90° turns flown against its own SITL gives
missed waypoints.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tvpomdp_hil.estimation.mpse import MPSEParams
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader
from tvpomdp_hil.replay import (
    ReplaySeries,
    along_cross_track,
    mission_of_log,
    mission_path,
    replay_figure,
    replay_log,
)

DATA = Path(__file__).parent / "data"
USV_RUN = ("usv-s2", 200, 3)
ROVER_RUN = ("rover-s2", 450, 0)


def axis(fig: Any, gid: str) -> Any:
    found = [ax for ax in fig.axes if ax.get_gid() == gid]
    assert len(found) == 1, [ax.get_gid() for ax in fig.axes]
    return found[0]


def line(ax: Any, gid: str) -> np.ndarray:
    found = [ln for ln in ax.get_lines() if ln.get_gid() == gid]
    assert len(found) == 1, (gid, [ln.get_gid() for ln in ax.get_lines()])
    return np.asarray(found[0].get_xydata(), dtype=float).reshape(-1, 2)


def check_waypoint_marks(fig: Any, series: ReplaySeries, summary: dict, mission: Any) -> None:
    """Reached/missed markers, in both views, are exactly the scored waypoints, at their positions."""
    path = mission_path(mission)
    last = len(path) - 2  # the goal's waypoint index
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])[1:]
    reached = [i for i in series.reached if i < last]
    missed = [i for i in series.missed if i < last]
    assert len(reached) == summary["waypoints_reached"]
    frame, plan = axis(fig, "track-frame"), axis(fig, "plan")
    for gid, idx in (("reached", reached), ("missed", missed)):
        got = line(frame, gid)
        assert len(got) == len(idx), gid
        np.testing.assert_allclose(got[:, 0], along[idx])
        assert np.all(got[:, 1] == 0.0)
        np.testing.assert_allclose(line(plan, gid), path[1:][idx].reshape(-1, 2))
    pending = line(frame, "waypoints-pending")
    assert len(reached) + len(missed) + len(pending) == summary["waypoints_total"]
    goal = line(plan, "goal")
    np.testing.assert_allclose(goal, path[-1:])


def check_truth_and_band(fig: Any, series: ReplaySeries, summary: dict, log: Path) -> None:
    """``T_t``, ``T̂_t`` per decision; the Δmax band at each decision after the first is the estimate of
    the last decision that updated on usable evidence (the log's ``/estimate`` flags) ± Δmax per step since."""
    ax = axis(fig, "estimate")
    n = summary["decisions"]
    np.testing.assert_allclose(line(ax, "estimate")[:, 1], series.T_hat)
    assert len(line(ax, "truth")) == n
    estimates = LogReader(log, topics=[topics.ESTIMATE]).read_all()
    usable_at = {float(r.data["t_s"]): bool(r.data["usable"]) for r in estimates}
    assert series.updated == [usable_at.get(t, False) for t in series.t]
    bands = [c for c in ax.collections if c.get_gid() == "delta-band"]
    assert len(bands) == 1
    segs = bands[0].get_segments()
    assert len(segs) == n - 1
    t, t_hat, want_lo, want_hi, last = np.asarray(series.t), np.asarray(series.T_hat), [], [], 0
    for k in range(1, n):
        steps = round((t[k] - t[last]) / 10.0 if summary["vehicle"] == "usv" else (t[k] - t[last]) / 30.0)
        want_lo.append(max(0.0, t_hat[last] - 0.02 * steps))  # Δmax 0.02 per step in both profiles
        want_hi.append(min(1.0, t_hat[last] + 0.02 * steps))
        last = k if series.updated[k] else last
    np.testing.assert_allclose([min(sg[:, 1]) for sg in segs], want_lo, atol=1e-12)
    np.testing.assert_allclose([max(sg[:, 1]) for sg in segs], want_hi, atol=1e-12)
    outside = (t_hat[1:] < np.array(want_lo) - 1e-9) | (t_hat[1:] > np.array(want_hi) + 1e-9)
    circled = [ln for ln in ax.get_lines() if ln.get_gid() == "outside-band"]
    assert (len(line(ax, "outside-band")) if circled else 0) == int(outside.sum())


def readable_track_frame(fig: Any, series: ReplaySeries, mission: Any) -> None:
    """The frame's x-range covers the flown part, not the whole mission, and y the cross-track spread."""
    ax = axis(fig, "track-frame")
    _, cross = along_cross_track(mission_path(mission), np.asarray(series.truth_xy))
    y_lo, y_hi = ax.get_ylim()
    assert y_hi >= np.abs(cross).max() * 0.99 and y_hi <= max(5.0, 1.3 * np.abs(cross).max())
    true = line(ax, "true-track")
    x_lo, x_hi = ax.get_xlim()
    assert x_lo <= true[:, 0].min() and true[:, 0].max() <= x_hi <= true[:, 0].max() + 5 * 10.0 + 1e-6
    assert "exaggeration" in ax.get_title()


def test_along_cross_track_of_an_l_shaped_path() -> None:
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pts = np.array([[5.0, 2.0], [5.0, -1.0], [12.0, 5.0], [9.0, 7.0], [-3.0, 0.0]])
    along, cross = along_cross_track(path, pts, chunk=2)
    np.testing.assert_allclose(along, [5.0, 5.0, 15.0, 17.0, 0.0])
    np.testing.assert_allclose(cross, [2.0, -1.0, -2.0, 1.0, 0.0])  # + left of the direction of travel


def test_usv_plot_structure(demo_run: Callable[..., tuple[dict, Path]]) -> None:
    s, log = demo_run(*USV_RUN)
    summary, series = replay_log(log)
    mission = mission_of_log(log)
    fig = replay_figure(series, mission)
    assert {ax.get_gid() for ax in fig.axes} == {"track-frame", "plan", "estimate"}
    check_waypoint_marks(fig, series, summary, mission)
    check_truth_and_band(fig, series, summary, log)
    readable_track_frame(fig, series, mission)
    assert summary["waypoints_reached"] == s["waypoints_reached"] >= 40
    # MPSE keeps to the rate box once its warm-up updates are over: only those may be circled
    est = axis(fig, "estimate")
    circled = [ln for ln in est.get_lines() if ln.get_gid() == "outside-band"]
    warmup_end = [t for t, u in zip(series.t, series.updated, strict=True) if u][MPSEParams().warmup - 1]
    assert all(t <= warmup_end for t in (line(est, "outside-band")[:, 0] if circled else [])), warmup_end
    # the frame shows ~500 m of the 1.5 km mission, so the cross-track is stretched many times
    frame = axis(fig, "track-frame")
    assert frame.get_xlim()[1] < 600 and float(frame.get_title().split("\u00d7")[1].split()[0]) >= 5


def test_rover_plot_draws_the_corridor(demo_run: Callable[..., tuple[dict, Path]]) -> None:
    _, log = demo_run(*ROVER_RUN)
    summary, series = replay_log(log)
    mission = mission_of_log(log)
    fig = replay_figure(series, mission)
    check_waypoint_marks(fig, series, summary, mission)
    check_truth_and_band(fig, series, summary, log)
    frame = axis(fig, "track-frame")
    edges = [ln for ln in frame.get_lines() if ln.get_gid() == "corridor"]
    assert len(edges) == 2
    offsets = sorted(float(np.median(np.asarray(e.get_xydata())[:, 1])) for e in edges)
    np.testing.assert_allclose(offsets, [-3.0, 3.0], atol=0.05)  # ±half width of the 6 m corridor


def test_replay_cli_writes_the_png(demo_run: Callable[..., tuple[dict, Path]], cli: Callable[..., Any],
                                   tmp_path: Path) -> None:
    _, log = demo_run(*ROVER_RUN)
    out = tmp_path / "plots" / "rover.png"
    p = cli("replay", str(log), "--plot", str(out), "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["plot"] == str(out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_mission_with_turns_plots_its_waypoint_marks(start_sitl, run_controller, tmp_path: Path) -> None:
    """A lawnmower of three 120 m legs joined by 90° turns (tests/data/usv-lawnmower.waypoints) flown against
    its own SITL: every waypoint is drawn once, as reached, missed or pending, where the scorer put it."""
    log = tmp_path / "turns.mcap"
    sitl = start_sitl(["--vehicle", "usv", "--scenario", "usv-s2", "--lockstep", "--seed", "2", "--max-wall-s", "240"])
    p = run_controller(sitl, "--vehicle", "usv", "--mission", str(DATA / "usv-lawnmower.waypoints"),
                       "--duration", "300", "--seed", "2", log=log)
    out, err = p.communicate(timeout=240)
    assert p.returncode == 0, err[-2000:]
    summary, series = replay_log(log)
    mission = mission_of_log(log)
    assert summary["waypoints_total"] == 27 and summary["decisions"] >= 24
    fig = replay_figure(series, mission)
    check_waypoint_marks(fig, series, summary, mission)
    check_truth_and_band(fig, series, summary, log)
    plan = axis(fig, "plan")
    assert plan.get_aspect() == 1.0  # the plan view keeps the true shape of the turns
    # the plan view's desired track bends through the file's corners, (120, 0), (120, 30), (0, 30), (0, 60) m
    # from where the file was drawn; the mission is relative to the SITL's home, so compare to waypoint 1 (15, 0)
    desired = line(plan, "desired")
    np.testing.assert_allclose(desired[[8, 10, 18, 20]] - desired[1], [[105, 0], [105, 30], [-15, 30], [-15, 60]],
                               atol=0.05)
