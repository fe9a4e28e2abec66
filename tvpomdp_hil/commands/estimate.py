"""``tvpomdp-hil estimate``: the offline estimation bench.

Rolls the pure model (:mod:`tvpomdp_hil.rollout`) forward under a ``T_t`` schedule for ``--seeds``
seeds, turns the simulated GPS fixes into per-step evidence (:mod:`tvpomdp_hil.evidence`), runs
every estimator on the same evidence, and prints the MAE (mean over decision steps of
``|T̂_t − T_t|``) per estimator as mean ± 95 % t-interval over seeds, or the same as JSON
(``estimators.<name>.mae_mean`` / ``.mae_ci95``). Steps without evidence do not update an
estimator; its last estimate stands for them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..config import load_toml
from ..errors import ConfigError, TvpomdpError
from ..missions import Mission, corridor_mission, track_mission
from ..profiles import VehicleProfile, load_profile
from ..scenarios import load_scenario, scenario_from_dict, scenario_names
from ..schedules import Schedule, schedule_from_dict

if TYPE_CHECKING:  # the evidence model and the rollout import filterpy/scipy: only inside bench (fast --help)
    from ..rollout import Rollout

NAME = "estimate"
HELP = "offline estimation bench: MAE of every estimator on the same simulated GPS evidence"

TIME_BASES = ("seconds", "steps", "schedule")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default=None, help="usv, turtlebot or a profile TOML (default: the scenario's)")
    parser.add_argument(
        "--schedule", required=True, metavar="FILE|NAME",
        help=f"scenario name ({', '.join(scenario_names())}) or a scenario/schedule TOML",
    )  # fmt: skip
    parser.add_argument("--seeds", type=int, default=20, help="number of seeds (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--estimators", default=None, help="comma-separated names (default: all)")
    parser.add_argument("--steps", type=int, default=None, help="decision steps (default: the schedule's span)")
    parser.add_argument("--step-s", type=float, default=None, help="decision step in s (default: the scenario's)")
    parser.add_argument("--speed", type=float, default=None, help="commanded speed m/s (default: fastest action)")
    parser.add_argument("--prior", type=float, default=0.5, help="prior T for every estimator (default 0.5)")
    parser.add_argument(
        "--time-base", choices=TIME_BASES, default="seconds",
        help="time handed to the estimators: mission seconds (default), step index, or schedule units",
    )  # fmt: skip
    parser.add_argument(
        "--set", action="append", default=[], metavar="NAME.PARAM=VALUE",
        help="override an estimator parameter, e.g. --set mpse.window=60 (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--oracle", action="store_true",
        help="also run every estimator on the true outcomes (one-hot evidence): what the GPS evidence costs",
    )  # fmt: skip
    parser.add_argument(
        "--no-anchor", action="store_true",
        help="fit each step's course independently (no continuity anchor at the previous step's end)",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


@dataclass(frozen=True)
class BenchSetup:
    profile: VehicleProfile
    schedule: Schedule
    mission: Mission
    schedule_name: str
    step_s: float
    gps_sigma_m: float
    gps_rate_hz: float
    delta_max: float  # per decision step of step_s (the schedule's, rescaled if --step-s changed the step)


def _default_mission(profile: VehicleProfile) -> Mission:
    if profile.kind == "usv":
        return track_mission(150, 10.0, 20.0, 400.0)
    return corridor_mission(300.0, 6.0, 15.0, 10.0)


def resolve_setup(vehicle: str | None, schedule: str, step_s: float | None) -> BenchSetup:
    """Profile, schedule and mission from the flags; ConfigError naming the file or name otherwise."""
    p = Path(schedule)
    scenario = None
    if p.suffix == ".toml" or p.exists():
        data = load_toml(p)
        if "scenario" in data:
            scenario = scenario_from_dict(data, str(p))
            sched = scenario.schedule
        elif "schedule" in data:
            sched = schedule_from_dict(data["schedule"], str(p))
        else:
            raise ConfigError("neither a [scenario] nor a [schedule] table", source=str(p))
        name = scenario.name if scenario else p.stem
    else:
        scenario = load_scenario(schedule)
        sched, name = scenario.schedule, scenario.name
    veh = vehicle or (scenario.vehicle if scenario else None)
    if veh is None:
        raise ConfigError("--vehicle is required when --schedule is a schedule-only file")
    profile = load_profile(veh)
    if step_s is not None and not (math.isfinite(step_s) and step_s > 0):
        raise ConfigError(f"--step-s must be > 0, got {step_s}")
    native = (scenario.disturbance_period_s if scenario else None) or profile.decision_step_s
    step = step_s or native
    sigma = scenario.gps_sigma_m if scenario and scenario.gps_sigma_m is not None else profile.gps.sigma_m
    rate = scenario.gps_rate_hz if scenario and scenario.gps_rate_hz else profile.gps.rate_hz
    mission = scenario.mission if scenario else _default_mission(profile)
    delta = min(1.0, sched.delta_max * step / native)
    return BenchSetup(profile, sched, mission, name, float(step), float(sigma), float(rate), delta)


def parse_overrides(items: list[str], known: list[str]) -> dict[str, dict[str, Any]]:
    """``["mpse.window=60", ...]`` → ``{"mpse": {"window": 60}}``; values parse as JSON, else strings."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        name, dot, param = key.partition(".")
        if not sep or not dot or not param:
            raise ConfigError(f"--set: expected NAME.PARAM=VALUE, got {item!r}")
        if name not in known:
            raise ConfigError(f"--set: unknown estimator {name!r} in {item!r} (known: {', '.join(known)})")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.setdefault(name, {})[param] = value
    return out


def _estimator_factory() -> tuple[Any, list[str]]:
    try:
        from ..estimation import ESTIMATORS, make_estimator
    except ImportError as e:
        raise TvpomdpError(
            f"the estimators are not available: tvpomdp_hil.estimation has no make_estimator/ESTIMATORS ({e})"
        ) from None
    # the oracle reads the simulator's truth, not evidence: it has no place in an evidence bench
    return make_estimator, [n for n, cls in ESTIMATORS.items() if not getattr(cls, "needs_truth", False)]


def ci95(values: np.ndarray) -> float:
    """Half-width of the 95 % Student-t interval of the mean (NaN for fewer than 2 values)."""
    from scipy.stats import t as student_t

    n = values.size
    if n < 2:
        return math.nan
    return float(student_t.ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n))


def run_estimator_on(est: Any, ro: Rollout, times: np.ndarray, *, oracle: bool = False) -> np.ndarray:
    """Feed the usable steps of ``ro`` to ``est``; return ``T̂`` after each step (carried over gaps).

    ``oracle``: feed every step's true outcome instead (likelihood one-hot, ``z`` 1 or 0).
    """
    out = np.empty(ro.t.size)
    current = float(np.asarray(est.estimate)[0])
    for k in range(ro.t.size):
        if oracle:
            lk = np.array([0.0, 1.0]) if ro.deviated[k] else np.array([1.0, 0.0])
            current = float(est.update(float(times[k]), lk, float(lk[0]))[0])
        elif ro.usable[k]:
            current = float(est.update(float(times[k]), ro.likelihoods[k], float(ro.z[k]))[0])
        out[k] = current
    return out


def bench(
    setup: BenchSetup,
    names: list[str],
    seeds: int,
    *,
    first_seed: int = 0,
    steps: int | None = None,
    speed_mps: float | None = None,
    prior: float = 0.5,
    time_base: str = "seconds",
    overrides: dict[str, dict[str, Any]] | None = None,
    oracle: bool = False,
    anchor: bool = True,
) -> dict[str, Any]:
    """Run the bench and return the JSON-ready result (see module doc)."""
    from ..evidence import EvidenceConfig
    from ..rollout import default_steps, rollout, step_information

    make_estimator, _ = _estimator_factory()
    from ..estimation import takes_step_dt

    n_steps = steps or default_steps(setup.schedule, setup.step_s)
    evidence_config = EvidenceConfig.from_profile(
        setup.profile, gps_sigma_m=max(setup.gps_sigma_m, 1e-6), gps_rate_hz=setup.gps_rate_hz, anchor=anchor
    )
    maes: dict[str, list[float]] = {n: [] for n in names}
    maes_oracle: dict[str, list[float]] = {n: [] for n in names}
    lks, lk_t, usable, sig, dev, true_t = [], [], [], [], [], []
    for i in range(seeds):
        rng = np.random.default_rng([first_seed + i, 0x7E57])
        ro = rollout(
            setup.profile, setup.schedule, setup.mission, rng, steps=n_steps, step_s=setup.step_s,
            speed_mps=speed_mps, gps_sigma_m=setup.gps_sigma_m, gps_rate_hz=setup.gps_rate_hz,
            evidence_config=evidence_config,
        )  # fmt: skip
        times = {"seconds": ro.t, "steps": np.arange(ro.t.size, dtype=float),
                 "schedule": ro.t / setup.schedule.time_unit_s}[time_base]  # fmt: skip
        step_unit = {"seconds": setup.step_s, "steps": 1.0, "schedule": setup.step_s / setup.schedule.time_unit_s}
        for name in names:
            params: dict[str, Any] = {"step_dt": step_unit[time_base]} if takes_step_dt(name) else {}
            params.update((overrides or {}).get(name, {}))
            est = make_estimator(name, setup.delta_max, (prior, 1.0 - prior), **params)
            t_hat = run_estimator_on(est, ro, times)
            maes[name].append(float(np.mean(np.abs(t_hat - ro.true_T))))
            if oracle:
                est = make_estimator(name, setup.delta_max, (prior, 1.0 - prior), **params)
                t_hat = run_estimator_on(est, ro, times, oracle=True)
                maes_oracle[name].append(float(np.mean(np.abs(t_hat - ro.true_T))))
        lks.append(ro.likelihoods[ro.usable])
        lk_t.append(ro.true_T[ro.usable])
        usable.append(ro.usable)
        sig.append(ro.sigma[ro.usable])
        dev.append(ro.deviated)
        true_t.append(ro.true_T)
    all_sig = np.concatenate(sig)
    all_t = np.concatenate(true_t)
    ests = {}
    for name in names:
        v = np.asarray(maes[name])
        ests[name] = {
            "mae_mean": float(v.mean()),
            "mae_ci95": ci95(v),
            "mae_std": float(v.std(ddof=1)) if v.size > 1 else math.nan,
            "mae_per_seed": [round(x, 6) for x in v.tolist()],
        }
        if oracle:
            w = np.asarray(maes_oracle[name])
            ests[name]["mae_oracle_mean"] = float(w.mean())
            ests[name]["mae_oracle_ci95"] = ci95(w)
    return {
        "vehicle": setup.profile.name,
        "schedule": setup.schedule_name,
        "seeds": seeds,
        "first_seed": first_seed,
        "steps": n_steps,
        "step_s": setup.step_s,
        "delta_max": setup.delta_max,
        "prior": prior,
        "time_base": time_base,
        "overrides": overrides or {},
        "oracle": oracle,
        "anchor": anchor,
        "speed_mps": float(setup.profile.speeds.max() if speed_mps is None else speed_mps),
        "gps": {"sigma_m": setup.gps_sigma_m, "rate_hz": setup.gps_rate_hz},
        "evidence": {
            "usable_fraction": float(np.concatenate(usable).mean()),
            "sigma_chi_deg_median": math.degrees(float(np.median(all_sig))) if all_sig.size else math.nan,
            "deviated_fraction": float(np.concatenate(dev).mean()),
            "expected_deviated_fraction": float(1.0 - all_t.mean()),
            "information_per_step": step_information(np.vstack(lks), np.concatenate(lk_t)) if all_sig.size else math.nan,
        },
        "estimators": ests,
    }


def _table(res: dict[str, Any]) -> str:
    ev = res["evidence"]
    lines = [
        f"schedule {res['schedule']}  vehicle {res['vehicle']}  seeds {res['seeds']}  steps {res['steps']} x "
        f"{res['step_s']:g} s  speed {res['speed_mps']:.2f} m/s  prior {res['prior']:g}  t: {res['time_base']}"
        + ("" if res["anchor"] else "  (no anchor)"),
        f"evidence: usable {ev['usable_fraction']:.3f}  sigma_chi {ev['sigma_chi_deg_median']:.2f} deg  "
        f"deviated {ev['deviated_fraction']:.3f} (expected {ev['expected_deviated_fraction']:.3f})  "
        f"information/step {ev['information_per_step']:.2f} of an observed outcome",
        "",
        f"{'estimator':<12} {'MAE':>7} {'±95% CI':>8}" + (f"  {'MAE if outcomes seen':>21}" if res["oracle"] else ""),
    ]
    for name, e in sorted(res["estimators"].items(), key=lambda kv: kv[1]["mae_mean"]):
        row = f"{name:<12} {e['mae_mean']:7.4f} {e['mae_ci95']:8.4f}"
        if res["oracle"]:
            row += f"  {e['mae_oracle_mean']:12.4f} ± {e['mae_oracle_ci95']:.4f}"
        lines.append(row)
    return "\n".join(lines)


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nan_to_none(v) for v in x]
    return x


def run(args: argparse.Namespace) -> int:
    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {args.seeds}")
    if args.steps is not None and args.steps < 1:
        raise ConfigError(f"--steps must be >= 1, got {args.steps}")
    if not 0.0 < args.prior < 1.0:
        raise ConfigError(f"--prior must be in (0, 1), got {args.prior}")
    if args.speed is not None and not args.speed > 0.0:
        raise ConfigError(f"--speed must be > 0, got {args.speed}")
    setup = resolve_setup(args.vehicle, args.schedule, args.step_s)
    _, known = _estimator_factory()
    names = known if args.estimators is None else [n.strip() for n in args.estimators.split(",") if n.strip()]
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise ConfigError(f"--estimators: unknown {unknown or names!r} (known: {', '.join(known)})")
    overrides = parse_overrides(args.set, known)
    res = bench(
        setup, names, args.seeds, first_seed=args.seed, steps=args.steps, speed_mps=args.speed,
        prior=args.prior, time_base=args.time_base, overrides=overrides, oracle=args.oracle,
        anchor=not args.no_anchor,
    )  # fmt: skip
    text = json.dumps(_nan_to_none(res), indent=2) if args.json else _table(res)
    try:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    except BrokenPipeError:  # e.g. piped into head: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0
