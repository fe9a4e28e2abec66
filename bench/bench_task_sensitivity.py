"""Can a task rank estimators? Its metric with ``T̂`` held at fixed values, paired against the oracle.

    .venv/bin/python bench/bench_task_sensitivity.py --scenario usv-s1 --T 0.3,0.5,0.7,0.9,1.0 --seeds 6
    .venv/bin/python bench/bench_task_sensitivity.py --scenario rover-s2,usv-s2 --seeds 6 --jobs 2

For each scenario the planner (``nominal``: the MPSE planner on a ``T̂`` that never moves) is flown
with ``T̂`` fixed at each value of ``--T``, and the ``oracle`` (the same planner on the true ``T_t``)
on the same seeds, by the pure step-wise simulator (:func:`tvpomdp_hil.simulate.simulate`; a
screening figure, the SITL run is the measurement). It prints the task metric per fixed ``T̂``
(USV: waypoints reached, rover: cost incurred; higher is better) and its paired difference to the
oracle with the 95 % half-width. A task whose metric is flat in ``T̂`` — every row within its
interval of the oracle — cannot tell a good estimate from a bad one, whatever estimator feeds it:
``oracle − nominal`` is then zero because the task does not depend on ``T̂``, not by chance. Seed ``k`` gives every row the same
disturbance draws.
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from tvpomdp_hil.brain import BrainSettings
from tvpomdp_hil.experiment.report import paired_difference
from tvpomdp_hil.experiment.spec import TASK_METRIC
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.scenarios import load_scenario
from tvpomdp_hil.simulate import simulate


def run_one(job: tuple[str, str, float, int, dict[str, float]]) -> tuple[float, float]:
    """(task metric, CPU s) of one simulated mission: ``(scenario, planner, T̂ held, seed, planner options)``."""
    scenario, planner, T_fixed, seed, options = job
    sc = load_scenario(scenario)
    profile = load_profile(sc.vehicle)
    t0 = time.process_time()
    r = simulate(
        profile, sc.mission, sc.schedule, BrainSettings(planner=planner, seed=seed, prior_T=T_fixed, planner_options=dict(options)),
        np.random.default_rng(seed), duration_s=sc.duration_s, gps_sigma_m=sc.gps_sigma_m,
        gps_rate_hz=sc.gps_rate_hz, period_s=sc.disturbance_period_s,
    )
    return r.metric(TASK_METRIC[profile.kind][0]), time.process_time() - t0


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="usv-s1,usv-s2,rover-s1,rover-s2,rover-s3",
                    help="comma-separated scenario names or TOML paths")
    ap.add_argument("--T", default="0.1,0.5,0.9,1.0", help="comma-separated values T-hat is held at")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--jobs", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--per-seed", action="store_true", help="also print every run's metric, by seed")
    ap.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                    help="a numeric planner option for every row, e.g. discount=0.99 (repeatable)")
    a = ap.parse_args(argv)
    options: dict[str, float] = {}
    for item in a.planner_option:
        key, sep, value = item.partition("=")
        try:
            options[key.strip()] = float(value)
        except ValueError:
            ap.error(f"--planner-option wants KEY=NUMBER, got {item!r}")
        if not sep or not key.strip():
            ap.error(f"--planner-option wants KEY=NUMBER, got {item!r}")
    values = [float(x) for x in a.T.split(",")]
    if a.seeds < 2 or any(not 0.0 <= v <= 1.0 for v in values):
        ap.error("--seeds must be at least 2 and every --T value in [0, 1]")
    for scenario in a.scenario.split(","):
        kind = load_profile(load_scenario(scenario).vehicle).kind
        jobs = [(scenario, "oracle", 0.5, s, options) for s in range(a.seeds)]
        jobs += [(scenario, "nominal", v, s, options) for v in values for s in range(a.seeds)]
        t0 = time.perf_counter()
        with ProcessPoolExecutor(max(1, a.jobs)) as ex:
            out = list(ex.map(run_one, jobs))
        metric = np.array([m for m, _ in out]).reshape(len(values) + 1, a.seeds)
        cpu = np.mean([c for _, c in out])
        print(f"{scenario} {options or ''} ({TASK_METRIC[kind][1]}, {a.seeds} seeds, {cpu:.1f} s CPU per run, "
              f"{time.perf_counter() - t0:.0f} s wall)")
        print(f"  oracle (true T_t)   {metric[0].mean():8.2f}" + (f"   per seed {metric[0].tolist()}" if a.per_seed else ""))
        for i, v in enumerate(values, start=1):
            mean, half, _, _ = paired_difference(dict(enumerate(metric[i])), dict(enumerate(metric[0])))
            hw = f"{half:5.2f}" if half is not None else "  n/a"
            print(f"  T-hat held at {v:4.2f}  {metric[i].mean():8.2f}   minus oracle {mean:+7.2f} ± {hw} (95 %, paired)"
                  + (f"   per seed {metric[i].tolist()}" if a.per_seed else ""))


if __name__ == "__main__":
    main()
