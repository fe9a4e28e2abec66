"""Figures of a sweep, from the series each run carries (see :mod:`.worker`).

Per scenario: ``<scenario>-estimate.png`` (the paper's Fig. 5 kind: ``T̂_t`` against ``T_t``, per
planner the mean over seeds with a ±1 s.d. band) and ``<scenario>-trajectories.png`` (Fig. 3/4
kind: each planner's true track for the first seed that completed, in the desired track's frame and
in plan view, with the waypoints it missed). Per
(scenario, planner), that seed's run is also drawn by :func:`~tvpomdp_hil.replay.plot_replay`
as ``runs/<run_id>.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..missions import Mission
from ..replay import ReplaySeries, draw_mission, draw_track_frame, mission_path, plot_replay
from ..scenarios import load_scenario
from .spec import PLANNER_LABELS

COLORS = {"mpse": "tab:red", "dt-pomdp": "tab:blue", "ta-despot": "tab:green", "ta-pbvi": "tab:orange"}


def _series(row: dict[str, Any]) -> ReplaySeries:
    s = dict(row["series"])
    s["truth_xy"] = [tuple(p) for p in s.get("truth_xy", [])]
    s["track_xy"] = [tuple(p) for p in s.get("track_xy", [])]
    return ReplaySeries(**s)


def _on_grid(runs: list[ReplaySeries]) -> tuple[np.ndarray, np.ndarray]:
    """Every run's ``T̂_t`` on the first run's decision times (held past a run's end: NaN)."""
    grid = np.asarray(runs[0].t, dtype=float)
    vals = []
    for s in runs:
        t = np.asarray(s.t, dtype=float)
        y = np.interp(grid, t, np.asarray(s.T_hat, dtype=float)) if t.size else np.full(grid.shape, np.nan)
        y[grid > (t[-1] if t.size else -np.inf) + 1e-9] = np.nan
        vals.append(y)
    return grid, np.array(vals)


def trajectories_figure(mission: Mission, scenario: str, ok: dict[str, list[dict[str, Any]]]) -> Any:
    """Each planner's true track (its first completed seed): top, in the desired track's along/cross-track
    frame with that planner's missed waypoints as crosses in its colour; bottom, the plan view at equal
    scale. Axes ``gid``: ``track-frame``, ``plan``; per planner the track's ``gid`` is ``track:<planner>``
    and its missed marks' ``missed:<planner>``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 9), dpi=110, layout="constrained")
    ax_frame, ax_plan = fig.subplots(2, 1, height_ratios=[1.0, 1.0])
    ax_frame.set_gid("track-frame")
    ax_plan.set_gid("plan")
    draw_mission(ax_plan, mission)
    path = mission_path(mission)
    tracks = []
    for p, rs in ok.items():
        s = _series(rs[0])
        xy = np.array(s.truth_xy or s.track_xy, dtype=float).reshape(-1, 2)
        label = (f"{PLANNER_LABELS.get(p, p)} (seed {rs[0]['seed']}: {rs[0].get('waypoints_reached')} wp, "
                 f"{len([i for i in s.missed if i < len(path) - 2])} missed, cost {rs[0].get('cost')})")
        style = {"color": COLORS.get(p), "lw": 1.2, "gid": f"track:{p}", "label": label}
        tracks.append((xy, style))
        if xy.size:
            ax_plan.plot(xy[:, 0], xy[:, 1], **style)
    draw_track_frame(ax_frame, mission, tracks)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])[1:]
    for p, rs in ok.items():
        missed = [i for i in _series(rs[0]).missed if i < len(path) - 2]
        ax_frame.plot(along[missed], np.zeros(len(missed)), "x", color=COLORS.get(p), ms=8, mew=2, zorder=4,
                      gid=f"missed:{p}")
        ax_plan.plot(path[1:][missed, 0], path[1:][missed, 1], "x", color=COLORS.get(p), ms=8, mew=2, zorder=4,
                     gid=f"missed:{p}")
    ax_frame.legend(loc="upper left", fontsize=8)
    ax_plan.set_xlabel("east (m)")
    ax_plan.set_ylabel("north (m)")
    ax_plan.set_aspect("equal", adjustable="datalim")
    ax_plan.grid(True, lw=0.3, alpha=0.6)
    ax_plan.set_title("plan view (equal scale)", fontsize=10)
    fig.suptitle(f"{scenario}: true tracks (crosses: waypoints missed)")
    return fig


def plot_scenario(rows: list[dict[str, Any]], scenario: str, source: str, planners: list[str], out_dir: Path) -> list[Path]:
    """The two comparison figures of one scenario and the per-planner run figures; the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mission = load_scenario(source).mission
    ok = {p: sorted((r for r in rows if r["scenario"] == scenario and r["planner"] == p and r["status"] == "ok"
                     and r.get("series")), key=lambda r: r["seed"]) for p in planners}
    ok = {p: rs for p, rs in ok.items() if rs}
    if not ok:
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    fig, ax = plt.subplots(figsize=(8, 4.5))
    first = _series(next(iter(ok.values()))[0])
    truth = np.array([np.nan if v is None else v for v in first.T_true], dtype=float)
    ax.plot(first.t, truth, "k-", lw=2.2, label="true $T_t$")
    for p, rs in ok.items():
        grid, vals = _on_grid([_series(r) for r in rs])
        with np.errstate(invalid="ignore"):
            mean = np.nanmean(vals, axis=0)
            sd = np.nanstd(vals, axis=0) if len(rs) > 1 else np.zeros_like(mean)
        c = COLORS.get(p)
        ax.plot(grid, mean, "-", color=c, lw=1.4, label=rf"$\hat T_t$ {PLANNER_LABELS.get(p, p)} (n={len(rs)})")
        ax.fill_between(grid, mean - sd, mean + sd, color=c, alpha=0.18, lw=0)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("transition probability")
    ax.set_title(f"{scenario}: estimate against truth (mean over seeds, ±1 s.d.)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    written.append(out_dir / f"{scenario}-estimate.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    fig = trajectories_figure(mission, scenario, ok)
    written.append(out_dir / f"{scenario}-trajectories.png")
    fig.savefig(written[-1])

    for rs in ok.values():
        r = rs[0]
        written.append(plot_replay(_series(r), mission, out_dir / "runs" / f"{r['run_id']}.png",
                                   title=f"{r['run_id']}: {r['end_reason']}"))
    return written
