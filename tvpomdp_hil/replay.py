"""Postmortem of a run log: recompute the metrics, re-run estimators offline, plot.

The log carries everything (see :mod:`tvpomdp_hil.session`): the profile's TOML text, the mission,
the origin, and per decision step the evidence the estimator saw (``/estimate``: likelihood pair,
score ``z``, usable or not). :func:`replay_log` parses each logged object once into its record type
(:func:`log_records`: the type's ``from_log``, :mod:`tvpomdp_hil.records`) and feeds the records, in
file order, to the same :class:`~tvpomdp_hil.metrics.RunMetrics` the live loop fed the same types, so
a complete log reproduces the run's figures exactly; a truncated log (a killed run) gives the
figures of what it holds and says so.
Offline re-estimation runs any estimator on the logged evidence and scores it against the logged
ground truth ``T_t`` at the same decision times.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .brain import build_estimator
from .errors import ConfigError, LogError
from .geodesy import GeoOrigin
from .mcaplog import topics
from .mcaplog.reader import LogReader, LogRecord, decode_metadata_value
from .metrics import RunMetrics, mission_from_metadata
from .missions import Mission
from .profiles import VehicleProfile, profile_from_dict
from .records import DecisionRecord, EstimateRecord, Record, RecordError, TrackPoint, TruthPosition

REPLAY_TOPICS = [
    topics.FIX, topics.FIX_REJECTED, topics.TRUTH_POSITION, topics.TRUTH_T, topics.ESTIMATE, topics.DECISION,
    topics.TRACK, topics.FIX_REPEATED, topics.AUTO_STEP,
]


def log_records(logged: list[LogRecord], source: str) -> Iterator[Record]:
    """Each logged JSON object of a record topic, in order, parsed once into its record type; other
    topics are skipped. An object its type cannot parse is a :class:`LogError` naming
    the log, the topic and the message's index."""
    for i, rec in enumerate(logged):
        rtype = topics.RECORD_TYPE.get(rec.topic)
        if rtype is None:
            continue
        try:
            yield rtype.from_log(rec.data)
        except (RecordError, TypeError, ValueError, KeyError) as exc:
            raise LogError(f"{source}: {rec.topic} message {i} is not a {rtype.__name__}: {exc}") from exc


@dataclass
class ReplaySeries:
    """Time series for plots: decision times, estimates and truth; trajectories in ENU metres."""

    t: list[float] = field(default_factory=list)
    T_hat: list[float] = field(default_factory=list)
    T_true: list[float | None] = field(default_factory=list)
    reestimated: dict[str, list[float]] = field(default_factory=dict)
    truth_xy: list[tuple[float, float]] = field(default_factory=list)
    track_xy: list[tuple[float, float]] = field(default_factory=list)
    reached: list[int] = field(default_factory=list)
    """Mission waypoint indices reached, in order (the goal, the last index, included when reached)."""
    missed: list[int] = field(default_factory=list)
    """Waypoint indices the scored position passed without reaching them."""
    delta_max: float | None = None
    """The estimator's known bound on ``|T_t − T_{t−1}|`` per decision step (the vehicle profile's)."""
    step_dt_s: float | None = None
    """The decision step (s): how many steps a gap between two decisions counts for."""
    updated: list[bool] = field(default_factory=list)
    """Per decision: whether the step before it gave usable evidence (the estimator updated on it)."""


def _meta(reader: LogReader) -> dict[str, dict[str, Any]]:
    return {name: {k: decode_metadata_value(v) for k, v in rec.items()} for name, rec in reader.metadata.items()}


def _profile_from_log(meta: dict[str, dict[str, Any]], source: str) -> VehicleProfile:
    run = meta.get("run", {})
    text = run.get("profile_toml")
    if not text:
        raise LogError(f"{source}: no vehicle profile in the log's metadata (not a tvpomdp-hil run log?)")
    try:
        return profile_from_dict(tomllib.loads(text), f"{source} (profile_toml)")
    except (tomllib.TOMLDecodeError, ConfigError) as exc:
        raise LogError(f"{source}: the logged vehicle profile does not load: {exc}") from exc


def replay_log(path: str | Path, *, estimators: list[str] | None = None) -> tuple[dict[str, Any], ReplaySeries]:
    """Recompute a run's figures from its log; optionally re-run ``estimators`` on its evidence."""
    source = str(path)
    reader = LogReader(path, topics=REPLAY_TOPICS)
    records = reader.read_all()
    meta = _meta(reader)
    profile = _profile_from_log(meta, source)
    if "mission" not in meta:
        return _before_setup(source, reader, meta, profile), ReplaySeries()
    mission: Mission = mission_from_metadata(meta["mission"])
    origin = None
    if "origin" in meta:
        o = meta["origin"]
        origin = GeoOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_m"]))
    metrics = RunMetrics(mission, profile.reward, origin)
    metrics.truncated = reader.truncated
    run = meta.get("run", {})
    prior_T = 0.5
    if isinstance(run.get("settings"), dict):
        prior_T = float(run["settings"].get("prior_T", 0.5))
    elif isinstance(run.get("settings"), str):
        prior_T = float(json.loads(run["settings"]).get("prior_T", 0.5))
    offline = {name: build_estimator(name, profile, prior_T) for name in (estimators or [])}
    offline_T = {name: prior_T for name in offline}
    offline_err: dict[str, list[float]] = {name: [] for name in offline}
    series = ReplaySeries(reestimated={name: [] for name in offline})
    usable = False
    for record in log_records(records, source):
        metrics.on(record)
        if isinstance(record, EstimateRecord):
            ev = record.evidence
            usable = ev.usable
            if usable and ev.step_start_s is not None and ev.likelihood is not None and ev.z is not None:
                for name, est in offline.items():
                    offline_T[name] = float(est.update(ev.step_start_s, np.asarray(ev.likelihood), ev.z)[0])
        elif isinstance(record, DecisionRecord):
            series.t.append(record.t_s)
            series.T_hat.append(record.T_hat)
            series.T_true.append(metrics.truth_T)
            series.updated.append(usable)
            usable = False
            for name in offline:
                series.reestimated[name].append(offline_T[name])
                if metrics.truth_T is not None:
                    offline_err[name].append(abs(offline_T[name] - metrics.truth_T))
        elif isinstance(record, TruthPosition) and metrics.truth_position is not None:
            series.truth_xy.append(metrics.truth_position)
        elif isinstance(record, TrackPoint):
            series.track_xy.append((record.east_m, record.north_m))
    progress = metrics.scorer.progress
    series.reached, series.missed = list(progress.reached), list(progress.missed)
    series.delta_max, series.step_dt_s = profile.planner.delta_max, profile.decision_step_s
    summary = metrics.summary()
    summary["log"] = source
    summary["messages_read"] = reader.messages_read
    if reader.truncated:
        summary["truncation"] = reader.error
    summary["vehicle"] = profile.name
    summary["scenario"] = run.get("scenario", "")
    summary["planner"] = run.get("planner", "")
    summary["estimator"] = run.get("estimator", "")
    if "summary" in meta:
        logged = meta["summary"]
        summary["end_reason"] = logged.get("end_reason", "")
        keys = ("mae", "waypoints_reached", "cost", "fixes", "fixes_rejected", "decisions")
        summary["matches_logged_summary"] = all(_same(logged.get(k), summary.get(k)) for k in keys)
    if offline:
        summary["reestimated"] = {
            name: {"mae": float(np.mean(err)) if err else None, "decisions": len(err)} for name, err in offline_err.items()
        }
    return summary, series


def _before_setup(source: str, reader: LogReader, meta: dict[str, dict[str, Any]], profile: VehicleProfile) -> dict[str, Any]:
    """The figures of a log that ends before the mission was known (killed, or set-up failed)."""
    run = meta.get("run", {})
    summary: dict[str, Any] = {
        "mae": None, "waypoints_reached": 0, "waypoints_total": 0, "goal_reached": False, "goal_distance_m": None,
        "cost": 0.0, "reward": 0.0, "unsafe_steps": 0, "scored_on": "estimate", "decisions": 0,
        "decision_latency_ms_p50": None, "decision_latency_ms_p99": None, "fixes": 0, "fixes_rejected": 0,
        "duration_s": 0.0, "truncated": True, "log": source, "messages_read": reader.messages_read,
        "vehicle": profile.name, "scenario": run.get("scenario", ""), "planner": run.get("planner", ""),
        "estimator": run.get("estimator", ""), "note": "the log ends before the mission was set up",
    }
    if "summary" in meta:
        summary["end_reason"] = meta["summary"].get("end_reason", "")
        summary["truncated"] = reader.truncated
    return summary


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, int | float) and isinstance(b, int | float):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def mission_path(mission: Mission) -> np.ndarray:
    """The desired track as a polyline (ENU m): the mission's start, then its waypoints in order."""
    return np.vstack([np.asarray(mission.start, dtype=float).reshape(1, 2), np.asarray(mission.waypoints, dtype=float)])


def along_cross_track(path: np.ndarray, points: np.ndarray, chunk: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """Each point in the frame of a polyline: distance along it to the nearest point on it (m), and the
    signed distance from it (m, positive to the left of the direction of travel).

    Hand-written (a nearest-segment projection, as shapely's ``LineString.project`` does) to keep the
    plots free of a geometry dependency; points are processed in chunks to bound memory.
    """
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    a, ab = path[:-1], np.diff(path, axis=0)
    length = np.hypot(ab[:, 0], ab[:, 1])
    keep = length > 0.0
    start = np.concatenate([[0.0], np.cumsum(length)])[:-1][keep]
    a, ab, length = a[keep], ab[keep], length[keep]
    if len(a) == 0 or len(pts) == 0:
        return np.zeros(len(pts)), np.zeros(len(pts))
    along, cross = np.empty(len(pts)), np.empty(len(pts))
    for lo in range(0, len(pts), chunk):
        p = pts[lo:lo + chunk, None, :] - a[None, :, :]
        u = np.clip(np.einsum("pkj,kj->pk", p, ab) / length**2, 0.0, 1.0)
        off = p - u[..., None] * ab
        k = np.argmin(np.einsum("pkj,pkj->pk", off, off), axis=1)
        rows = np.arange(len(k))
        along[lo:lo + chunk] = start[k] + u[rows, k] * length[k]
        cross[lo:lo + chunk] = (ab[k, 0] * p[rows, k, 1] - ab[k, 1] * p[rows, k, 0]) / length[k]
    return along, cross


def corridor_edges(mission: Mission) -> list[np.ndarray]:
    """The edges of ``H_safe`` (ENU m polylines) of a corridor mission; none otherwise: its two edges,
    or with per-segment half-widths (a fork's channel beside its detour) each segment's own two sides,
    since ``H_safe`` is then the union of the segments' bands."""
    if mission.corridor_centerline is None:
        return []
    c = np.asarray(mission.corridor_centerline, dtype=float)
    if mission.corridor_half_widths_m is not None:
        d = np.diff(c, axis=0)
        nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1, keepdims=True)
        hw = np.asarray(mission.corridor_half_widths_m, dtype=float)[:, None]
        return [np.stack([c[i] + sgn * hw[i] * nrm[i], c[i + 1] + sgn * hw[i] * nrm[i]])
                for i in range(len(d)) for sgn in (-1, 1)]
    d = np.gradient(c, axis=0)
    nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1, keepdims=True)
    return [c + sgn * mission.corridor_half_width_m * nrm for sgn in (-1, 1)]


def _waypoint_markers(ax: Any, xy: np.ndarray, series: ReplaySeries) -> None:
    """Fig. 3 of the paper: reached waypoints as green dots, missed ones as red crosses, the goal a star
    (filled when reached); the rest of the plan as small grey dots. One artist per kind, ``gid`` named."""
    last = len(xy) - 1
    reached = [i for i in series.reached if i < last]
    missed = [i for i in series.missed if i < last]
    rest = sorted(set(range(last)) - set(reached) - set(missed))
    ax.plot(xy[rest, 0], xy[rest, 1], ".", color="0.65", ms=3, gid="waypoints-pending",
            label=f"waypoints not reached yet ({len(rest)})")
    ax.plot(xy[reached, 0], xy[reached, 1], "o", color="tab:green", ms=4.5, mec="k", mew=0.4, zorder=4, gid="reached",
            label=f"reached ({len(reached)})")
    ax.plot(xy[missed, 0], xy[missed, 1], "x", color="red", ms=7, mew=1.8, zorder=4, gid="missed",
            label=f"missed ({len(missed)})")
    goal_hit = last in series.reached
    ax.plot(xy[last, 0], xy[last, 1], "*", ms=14, mec="b", mfc="gold" if goal_hit else "none", zorder=4, gid="goal",
            label="goal (reached)" if goal_hit else "goal (not reached)")


def draw_mission(ax: Any, mission: Mission) -> None:
    """The desired track (black), the goal, and the edges of ``H_safe`` for corridor missions, in ENU m."""
    path = mission_path(mission)
    ax.plot(path[:, 0], path[:, 1], "k-", lw=0.9, gid="desired", label="desired track")
    ax.plot(*path[-1], "b*", ms=12, label="goal")
    for n, edge in enumerate(corridor_edges(mission)):
        ax.plot(edge[:, 0], edge[:, 1], "c-", lw=1.2, gid="corridor", label=r"$H_{safe}$ edge" if n == 0 else None)


def draw_track_frame(ax: Any, mission: Mission, tracks: list[tuple[np.ndarray, dict[str, Any]]],
                     series: ReplaySeries | None = None) -> None:
    """Tracks in the desired track's own frame: along-track distance (m) against cross-track offset (m).

    A 1.5 km track with ±20 m of cross-track error is a line at equal scale; unrolled along the desired
    track, with the cross-track axis stretched (its exaggeration written on the axis), the offset a
    navigator judges reads directly and turns stay readable (a point near a corner projects onto the
    nearer leg, so cutting a corner shows as a vertical step at the corner's distance). The x-range is
    the part of the mission the tracks cover; the goal's distance is written when it lies beyond.
    """
    path = mission_path(mission)
    seg = np.hypot(*np.diff(path, axis=0).T)
    total = float(seg.sum())
    wp_along = np.concatenate([[0.0], np.cumsum(seg)])[1:]
    ax.axhline(0.0, color="k", lw=1.0, gid="desired", label="desired track")
    extent, spread = 0.0, 0.0
    for edge in corridor_edges(mission):
        ea, ec = along_cross_track(path, edge)
        ax.plot(ea, ec, "c-", lw=1.2, gid="corridor")
        spread = max(spread, float(np.max(np.abs(ec))))
    for xy, style in tracks:
        if len(xy):
            along, cross = along_cross_track(path, xy)
            ax.plot(along, cross, **style)
            extent = max(extent, float(along.max()))
            spread = max(spread, float(np.percentile(np.abs(cross), 99.5)))
    if series is not None:
        _waypoint_markers(ax, np.column_stack([wp_along, np.zeros(len(wp_along))]), series)
        attempted = series.reached + series.missed
        if attempted:
            extent = max(extent, float(wp_along[max(attempted)]))
    spacing = float(np.median(seg)) if len(seg) else 1.0
    x_hi = min(total, extent + 3 * spacing) if extent > 0 else total
    x_lo = -spacing
    y_hi = max(5.0, 1.25 * spread)
    ax.set_xlim(x_lo, x_hi + spacing)
    ax.set_ylim(-y_hi, y_hi)
    ax.grid(True, lw=0.3, alpha=0.6)
    ax.set_xlabel("along the desired track (m)")
    ax.set_ylabel("cross-track (m, + left)")
    if x_hi < total:
        ax.annotate(f"goal at {total:,.0f} m →", xy=(1.0, 0.02), xycoords="axes fraction", ha="right",
                    fontsize=8, color="b")
    ax.figure.canvas.draw()  # the axes box is laid out: its size in inches gives the exaggeration
    box = ax.get_window_extent()
    w_in, h_in = box.width / ax.figure.dpi, box.height / ax.figure.dpi
    exaggeration = ((x_hi + spacing - x_lo) / w_in) / ((2 * y_hi) / h_in)
    ax.set_title(f"track frame (cross-track ×{exaggeration:.0f} vertical exaggeration)", fontsize=10)


def draw_estimate(ax: Any, series: ReplaySeries) -> None:
    """``T̂_t`` against ``T_t`` per decision, with the ``Δmax`` band: at each decision after the first,
    the estimate of the last decision that updated on usable evidence (the first decision: the prior)
    ± ``Δmax`` × the decision steps since, clipped to [0, 1] — as far as ``T_t`` itself can move in
    that time, and the box a rate-bounded estimator (MPSE after its warm-up) keeps to. Estimates
    outside it (circled) moved further than the truth could: a warm-up, or an estimator without the
    rate bound."""
    t = np.asarray(series.t, dtype=float)
    if not t.size:
        return
    t_hat = np.asarray(series.T_hat, dtype=float)
    truth = np.array([np.nan if v is None else v for v in series.T_true], dtype=float)
    if series.delta_max is not None and t.size > 1:
        dt = series.step_dt_s or float(np.median(np.diff(t)))
        anchor = _last_update_index(series.updated, t.size)
        steps = np.maximum(1.0, np.round((t[1:] - t[anchor]) / dt))
        half = series.delta_max * steps
        lo, hi = np.clip(t_hat[anchor] - half, 0.0, 1.0), np.clip(t_hat[anchor] + half, 0.0, 1.0)
        ax.vlines(t[1:], lo, hi, color="0.55", lw=5, alpha=0.45, gid="delta-band",
                  label=rf"last updated $\hat T$ $\pm$ $\Delta_{{max}}$ per step since ({series.delta_max:g})")
        outside = (t_hat[1:] < lo - 1e-9) | (t_hat[1:] > hi + 1e-9)
        if outside.any():
            ax.plot(t[1:][outside], t_hat[1:][outside], "o", mfc="none", mec="tab:red", ms=8, gid="outside-band",
                    label=f"moved more than the band ({int(outside.sum())})")
    ax.plot(t, truth, "k-", lw=2, gid="truth", label="true $T_t$")
    ax.plot(t, t_hat, ".-", color="tab:red", ms=4, gid="estimate", label=r"$\hat T_t$ (run)")
    for name, vals in series.reestimated.items():
        ax.plot(t, vals, "--", lw=1, label=rf"$\hat T_t$ ({name}, offline)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("transition probability")
    ax.grid(True, lw=0.3, alpha=0.6)


def _last_update_index(updated: list[bool], n: int) -> np.ndarray:
    """For decisions 1..n-1: the index of the latest earlier decision whose own step updated the
    estimate, or 0 (the prior's decision); without flags (older logs) every decision counts."""
    flags = list(updated) if len(updated) == n else [True] * n
    out, last = np.zeros(max(n - 1, 0), dtype=int), 0
    for k in range(1, n):
        out[k - 1] = last
        if flags[k]:
            last = k
    return out


def replay_figure(series: ReplaySeries, mission: Mission | None, title: str = "") -> Any:
    """The postmortem figure of one run (a matplotlib Figure; the caller saves or inspects it).

    Top: the tracks in the desired track's frame with waypoints reached (green) and missed (red x), the
    paper's Fig. 3 marks. Bottom left: the plan view at equal scale (east/north), for the mission's shape.
    Bottom right: ``T̂_t`` against ``T_t`` with the ``Δmax`` band (the paper's Fig. 5 kind). Axes carry
    ``gid`` ``track-frame``, ``plan`` and ``estimate``.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(14, 9.5), dpi=110, layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=[1.0, 1.15], width_ratios=[1.0, 1.2])
    ax_frame = fig.add_subplot(grid[0, :], gid="track-frame")
    ax_plan = fig.add_subplot(grid[1, 0], gid="plan")
    ax_t = fig.add_subplot(grid[1, 1], gid="estimate")
    truth = np.array(series.truth_xy, dtype=float).reshape(-1, 2)
    track = np.array(series.track_xy, dtype=float).reshape(-1, 2)
    true_style = {"color": "tab:blue", "lw": 1.5, "zorder": 3, "gid": "true-track", "label": "true track"}
    est_style = {"color": "tab:orange", "lw": 0.6, "alpha": 0.6, "zorder": 2, "gid": "estimated-track",
                 "label": "estimated track (filter)"}
    if mission is not None:
        draw_mission(ax_plan, mission)
        path = mission_path(mission)
        _waypoint_markers(ax_plan, path[1:], series)
        draw_track_frame(ax_frame, mission, [(track, est_style), (truth, true_style)], series)
    for xy, style in ((track, est_style), (truth, true_style)):
        if len(xy):
            ax_plan.plot(xy[:, 0], xy[:, 1], **style)
    ax_plan.set_xlabel("east (m)")
    ax_plan.set_ylabel("north (m)")
    ax_plan.set_aspect("equal", adjustable="datalim")
    ax_plan.grid(True, lw=0.3, alpha=0.6)
    ax_plan.set_title("plan view (equal scale)", fontsize=10)
    draw_estimate(ax_t, series)
    ax_t.set_title("estimate against truth", fontsize=10)
    handles, labels = ax_frame.get_legend_handles_labels()
    if handles:
        ax_frame.legend(handles, labels, loc="upper left", fontsize=8, ncol=4, framealpha=0.85)
    if ax_t.get_legend_handles_labels()[0]:  # an AUTO run has no estimate, and its truth may be absent
        ax_t.legend(loc="best", fontsize=8, framealpha=0.85)
    if title:
        fig.suptitle(title)
    return fig


def plot_replay(series: ReplaySeries, mission: Mission | None, out: str | Path, title: str = "") -> Path:
    """Write :func:`replay_figure` as a PNG at ``out`` (folders created); returns the path."""
    fig = replay_figure(series, mission, title)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


def mission_of_log(path: str | Path) -> Mission | None:
    reader = LogReader(path, topics=[])
    reader.read_all()
    meta = _meta(reader)
    return mission_from_metadata(meta["mission"]) if "mission" in meta else None
