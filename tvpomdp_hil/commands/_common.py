"""Shared CLI pieces: choosing the vehicle/scenario/mission and the brain settings, printing summaries.

Imported by every verb's ``--help``, so it imports no heavy module at its top (see :mod:`tvpomdp_hil.cli`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError

if TYPE_CHECKING:
    from ..controller import BrainSettings
    from ..live import LiveView
    from ..missions import Mission
    from ..profiles import VehicleProfile
    from ..scenarios import Scenario

#: the planners and estimators as --help names them; restated so that --help imports neither
#: registry (tests/test_cli.py checks they equal tvpomdp_hil.planning.PLANNERS and
#: tvpomdp_hil.estimation.ESTIMATORS); a name is checked against the registry itself in run
PLANNER_NAMES = ("mpse", "dt-pomdp", "ta-pbvi", "ta-despot", "oracle", "nominal")
ESTIMATOR_NAMES = ("mpse", "rb-path", "classical", "window", "discounted", "bocpd", "adwin", "oracle", "nominal")
DEFAULT_SCENARIO = {"usv": "usv-s2", "rover": "rover-s2"}


def add_brain_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("planning and estimation")
    g.add_argument("--planner", default="mpse", metavar="NAME",
                   help=f"planner: {', '.join(PLANNER_NAMES)} (default mpse)")
    g.add_argument("--estimator", default=None, metavar="NAME",
                   help=f"estimator of T_t: {', '.join(ESTIMATOR_NAMES)} (default: the planner's own)")
    g.add_argument("--prior-t", type=float, default=0.5, metavar="T", help="prior transition probability (0.5)")
    g.add_argument("--seed", type=int, default=0, help="seed of the planner's random stream and of the SITL")


def brain_settings(args: argparse.Namespace) -> BrainSettings:
    """The brain's settings from the flags; ConfigError naming a flag whose value is unknown or out of range."""
    from ..controller import ESTIMATOR_FOR_PLANNER, BrainSettings
    from ..estimation import ESTIMATORS

    if args.planner not in ESTIMATOR_FOR_PLANNER:
        raise ConfigError(f"--planner {args.planner!r}: unknown (known: {', '.join(ESTIMATOR_FOR_PLANNER)})")
    if args.estimator is not None and args.estimator not in ESTIMATORS:
        raise ConfigError(f"--estimator {args.estimator!r}: unknown (known: {', '.join(ESTIMATORS)})")
    if not 0.0 <= args.prior_t <= 1.0:
        raise ConfigError(f"--prior-t must be in [0, 1], got {args.prior_t}")
    return BrainSettings(planner=args.planner, estimator=args.estimator, prior_T=args.prior_t, seed=args.seed)


def add_live_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the log's topics live to Foxglove on ws://127.0.0.1:PORT "
                        "(default port 8765; 0: any free port)")


@contextlib.contextmanager
def live_view(port: int | None) -> Iterator[LiveView | None]:
    """The live view on ``port`` for the mission's lifetime (None: no ``--live``); its URL goes to stderr."""
    if port is None:
        yield None
        return
    from ..live import LiveView

    with LiveView(port) as view:
        print(f"live view: {view.url} (Foxglove: Open connection, Foxglove WebSocket)", file=sys.stderr, flush=True)
        yield view


def resolve_vehicle_and_scenario(vehicle: str | None, scenario: str | None) -> tuple[VehicleProfile, Scenario]:
    """The profile and scenario a run uses: either may imply the other (a scenario names its vehicle)."""
    from ..profiles import load_profile
    from ..scenarios import load_scenario

    if scenario is None:
        if vehicle is None:
            vehicle = "usv"
        profile = load_profile(vehicle)
        return profile, load_scenario(DEFAULT_SCENARIO[profile.kind])
    sc = load_scenario(scenario)
    profile = load_profile(vehicle or sc.vehicle)
    return profile, sc


def add_duration_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="the mission's time limit in s (default: the scenario's)")


def mission_duration(args: argparse.Namespace, scenario: Scenario) -> float:
    """``--duration`` or the scenario's time limit (s); ConfigError unless it is finite and > 0."""
    if args.duration is None:
        return scenario.duration_s
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration must be a finite number of seconds > 0, got {args.duration}")
    return float(args.duration)


def mission_for(args: argparse.Namespace, scenario: Scenario, origin: Any = None) -> Mission:
    if getattr(args, "mission", None):
        if origin is None:
            raise ConfigError("--mission needs the vehicle's home, known only after connecting")
        from ..missionfiles import load_mission_file

        return load_mission_file(args.mission, origin)
    return scenario.mission


def _goal_row(summary: dict[str, Any]) -> str:
    """Where the scored position (truth in simulation) ended against the goal radius: one statement
    that cannot read as "goal reached" beside the end reason's judgement on the estimate."""
    reached, dist, radius = summary.get("goal_reached"), summary.get("goal_distance_m"), summary.get("goal_radius_m")
    if reached is None:
        return "n/a"
    where = "true position" if summary.get("scored_on") == "truth" else "estimated position"
    if dist is None:
        return f"{where} never scored"
    inside = "inside" if reached else "outside"
    within = f" the {radius:g} m radius" if radius is not None else " the goal radius"
    return f"{where} {dist:.1f} m from the goal at the end, {inside}{within}"


def _fixes_row(summary: dict[str, Any]) -> str:
    rate = summary.get("fix_rate_hz")
    text = (f"{summary.get('fixes')} accepted at {'n/a' if rate is None else format(rate, '.1f')} Hz, "
            f"{summary.get('fixes_repeated', 0)} repeated, {summary.get('fixes_rejected')} rejected")
    return text


def format_summary(summary: dict[str, Any]) -> str:
    def f(v: Any, spec: str = "") -> str:
        if v is None:
            return "n/a"
        return format(v, spec) if spec else str(v)

    rows = [
        ("MAE |T_hat - T|", f(summary.get("mae"), ".3f")),
        ("waypoints reached", f"{summary.get('waypoints_reached')} / {summary.get('waypoints_total')}"),
        ("goal", _goal_row(summary)),
        ("cost incurred", f(summary.get("cost"), ".0f")),
        ("decisions", f(summary.get("decisions"))),
        ("decision latency p50 (ms)", f(summary.get("decision_latency_ms_p50"), ".2f")),
        ("decision latency p99 (ms)", f(summary.get("decision_latency_ms_p99"), ".2f")),
        ("fixes", _fixes_row(summary)),
        ("mission time (s)", f(summary.get("duration_s"), ".1f")),
        ("scored on", f(summary.get("scored_on"))),
    ]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k.ljust(w)}  {v}" for k, v in rows)
