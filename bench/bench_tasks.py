"""Screen task geometries in seconds: each scenario × planner × seed flown by the pure step-wise simulator.

    .venv/bin/python bench/bench_tasks.py --scenario rover-s2 --planners oracle,nominal --seeds 6
    .venv/bin/python bench/bench_tasks.py --scenario usv-s1,usv-s2 --scenario my-task.toml --seeds 8
    .venv/bin/python bench/bench_tasks.py --scenario usv-s2 --duration 600 --option discount=0.9

Every run is :func:`tvpomdp_hil.simulate.simulate` (the controller's brain in the loop, the SITL's
disturbance model, no MAVLink; see its docstring for how it differs from the SITL). Prints, per
scenario, each planner's task metric (USV: waypoints reached, rover: cost incurred, as the
experiment tables) as mean ± 95 % half-width, and the paired gap of the first planner minus the
second (default ``oracle − nominal``: what knowing ``T_t`` is worth on this task) with its 95 %
interval and ``|gap| / half-width`` — issue #9's bar is 3 in every time-varying scenario — then the
CPU seconds per run. Seed ``k`` gives every planner the same disturbance draws (paired).
``--duration`` replaces the scenarios' time limit (s); ``--option KEY=VALUE`` (repeatable) is handed
to every planner (e.g. ``discount``, ``horizon_steps``, ``extent_m``). A screening figure: the SITL
run (``tvpomdp-hil experiment``) is the measurement.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tvpomdp_hil.brain import BrainSettings
from tvpomdp_hil.experiment.report import mean_ci, paired_difference
from tvpomdp_hil.experiment.spec import TASK_METRIC
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.scenarios import load_scenario
from tvpomdp_hil.simulate import SimResult, simulate


def run_one(
    scenario: str, planner: str, seed: int, duration_s: float | None = None, options: dict | None = None
) -> SimResult:
    """One simulated mission of ``scenario`` flown by ``planner`` on seed ``seed``."""
    sc = load_scenario(scenario)
    profile = load_profile(sc.vehicle)
    settings = BrainSettings(planner=planner, seed=seed, planner_options=dict(options or {}))
    return simulate(
        profile, sc.mission, sc.schedule, settings, np.random.default_rng(seed),
        duration_s=duration_s or sc.duration_s, gps_sigma_m=sc.gps_sigma_m, gps_rate_hz=sc.gps_rate_hz,
        period_s=sc.disturbance_period_s,
    )


def parse_option(text: str) -> tuple[str, float | int]:
    """``KEY=VALUE`` → (key, int or float value); a clear error otherwise."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, int(value) if value.lstrip("-").isdigit() else float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: {value!r} is not a number") from None


def _fmt(mean: float, half: float | None) -> str:
    return f"{mean:8.2f} ± {half:5.2f}" if half is not None else f"{mean:8.2f} ±   n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", action="append", required=True,
                    help="bundled name or TOML path; comma-separated and/or repeated")
    ap.add_argument("--planners", default="oracle,nominal", help="comma-separated; the gap is first − second")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None, help="mission time limit (s), instead of the scenario's")
    ap.add_argument("--option", type=parse_option, action="append", default=[], metavar="KEY=VALUE",
                    help="planner option for every planner; repeatable")
    args = ap.parse_args()
    options = dict(args.option)
    scenarios = [s for arg in args.scenario for s in arg.split(",") if s]
    planners = [p for p in args.planners.split(",") if p]
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    for name in scenarios:
        kind = load_profile(load_scenario(name).vehicle).kind
        key, label = TASK_METRIC[kind]
        per: dict[str, dict[int, float]] = {}
        cpu: list[float] = []
        for pl in planners:
            per[pl] = {}
            for seed in seeds:
                c0 = time.process_time()
                per[pl][seed] = run_one(name, pl, seed, args.duration, options).metric(key)
                cpu.append(time.process_time() - c0)
        print(f"{name} ({label}, {len(seeds)} seeds, {np.mean(cpu):.1f} s CPU per run)", flush=True)
        for pl in planners:
            m, h, _ = mean_ci(per[pl].values())
            print(f"  {pl:12s} {_fmt(m, h)}")
        if len(planners) >= 2:
            a, b = planners[:2]
            gap, half, n, method = paired_difference(per[a], per[b])
            if half is None or (half == 0.0 and gap == 0.0):
                ratio = "n/a"
            else:
                ratio = f"{abs(gap) / half:.1f}" if half > 0.0 else "inf"
            hw = f"{half:.2f}" if half is not None else "n/a"
            print(f"  gap {a} − {b}: {gap:+.2f} ± {hw} (95 %, {method}, n={n}); |gap|/half-width {ratio}", flush=True)


if __name__ == "__main__":
    main()
