"""Postmortem of a run log: recompute the metrics, re-run estimators offline, plot.

The log carries everything (see :mod:`tvpomdp_hil.session`): the profile's TOML text, the mission,
the origin, and per decision step the evidence the estimator saw (``/estimate``: likelihood pair,
score ``z``, usable or not). :func:`replay_log` feeds the records, in file order, to the same
:class:`~tvpomdp_hil.metrics.RunMetrics` the live loop used, so a complete log reproduces the run's
figures exactly; a truncated log (a killed run) gives the figures of what it holds and says so.
Offline re-estimation runs any estimator on the logged evidence and scores it against the logged
ground truth ``T_t`` at the same decision times.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .controller import build_estimator
from .errors import ConfigError, LogError
from .geodesy import GeoOrigin
from .mcaplog import topics
from .mcaplog.reader import LogReader, decode_metadata_value
from .metrics import AUTO_STEP, TRACK, RunMetrics, mission_from_metadata
from .missions import Mission
from .profiles import VehicleProfile, profile_from_dict

REPLAY_TOPICS = [
    topics.FIX, topics.FIX_REJECTED, topics.TRUTH_POSITION, topics.TRUTH_T, topics.ESTIMATE, topics.DECISION, TRACK,
    AUTO_STEP,
]


@dataclass
class ReplaySeries:
    """Time series for plots: decision times, estimates and truth; trajectories in ENU metres."""

    t: list[float] = field(default_factory=list)
    T_hat: list[float] = field(default_factory=list)
    T_true: list[float | None] = field(default_factory=list)
    reestimated: dict[str, list[float]] = field(default_factory=dict)
    truth_xy: list[tuple[float, float]] = field(default_factory=list)
    track_xy: list[tuple[float, float]] = field(default_factory=list)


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
    for rec in records:
        metrics.on_record(rec.topic, rec.data, rec.log_time_ns)
        d = rec.data
        if rec.topic == topics.ESTIMATE and d.get("usable"):
            for name, est in offline.items():
                offline_T[name] = float(est.update(float(d["step_start_s"]), np.asarray(d["likelihood"]), float(d["z"]))[0])
        elif rec.topic == topics.DECISION:
            series.t.append(float(d["t_s"]))
            series.T_hat.append(float(d["T_hat"]))
            series.T_true.append(metrics.truth_T)
            for name in offline:
                series.reestimated[name].append(offline_T[name])
                if metrics.truth_T is not None:
                    offline_err[name].append(abs(offline_T[name] - metrics.truth_T))
        elif rec.topic == topics.TRUTH_POSITION and metrics.truth_position is not None:
            series.truth_xy.append(metrics.truth_position)
        elif rec.topic == TRACK:
            series.track_xy.append((float(d["east_m"]), float(d["north_m"])))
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


def draw_mission(ax: Any, mission: Mission) -> None:
    """Waypoints, the goal, and the edges of ``H_safe`` for corridor missions, on a matplotlib axis."""
    wp = mission.waypoints
    ax.plot(wp[:, 0], wp[:, 1], "k.-", lw=0.6, ms=3, label="waypoints")
    ax.plot(*wp[-1], "b*", ms=12, label="goal")
    if mission.corridor_centerline is not None:
        c = mission.corridor_centerline
        d = np.gradient(c, axis=0)
        nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1, keepdims=True)
        for sgn in (-1, 1):
            edge = c + sgn * mission.corridor_half_width_m * nrm
            ax.plot(edge[:, 0], edge[:, 1], "c-", lw=1.2)


def plot_replay(series: ReplaySeries, mission: Mission | None, out: str | Path, title: str = "") -> Path:
    """Trajectory (true and estimated, waypoints) and ``T̂_t`` against ``T_t`` (the paper's Fig. 5 kind)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_xy, ax_t) = plt.subplots(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [1.3, 1]})
    if mission is not None:
        draw_mission(ax_xy, mission)
    if series.truth_xy:
        tx = np.array(series.truth_xy)
        ax_xy.plot(tx[:, 0], tx[:, 1], "r-", lw=1.2, label="true track")
    if series.track_xy:
        kx = np.array(series.track_xy)
        ax_xy.plot(kx[:, 0], kx[:, 1], "-", color="tab:purple", lw=0.8, alpha=0.7, label="estimated track")
    ax_xy.set_xlabel("east (m)")
    ax_xy.set_ylabel("north (m)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.legend(loc="best", fontsize=8)
    ax_xy.set_title("trajectory")
    if series.t:
        t = np.array(series.t)
        truth = np.array([np.nan if v is None else v for v in series.T_true], dtype=float)
        ax_t.plot(t, truth, "k-", lw=2, label="true $T_t$")
        ax_t.plot(t, series.T_hat, "-", color="tab:red", label=r"$\hat T_t$ (run)")
        for name, vals in series.reestimated.items():
            ax_t.plot(t, vals, "--", lw=1, label=rf"$\hat T_t$ ({name}, offline)")
    ax_t.set_ylim(-0.05, 1.05)
    ax_t.set_xlabel("mission time (s)")
    ax_t.set_ylabel("transition probability")
    ax_t.legend(loc="best", fontsize=8)
    ax_t.set_title("estimate against truth")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def mission_of_log(path: str | Path) -> Mission | None:
    reader = LogReader(path, topics=[])
    reader.read_all()
    meta = _meta(reader)
    return mission_from_metadata(meta["mission"]) if "mission" in meta else None
