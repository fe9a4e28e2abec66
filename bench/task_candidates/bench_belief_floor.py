"""How much spread must the belief's prediction keep? Its error against truth per ``deviation_floor``.

    PYTHONPATH=. .venv/bin/python bench/task_candidates/bench_belief_floor.py \
        --scenario bench/task_candidates/forks90-s2.toml --floors 0,0.01,0.02,0.05,0.1,0.2 --seeds 4 --jobs 2

For each floor (:attr:`tvpomdp_hil.belief.GridBelief.deviation_floor`, the least weight of the deviated
stencil in the prediction) the pure simulator flies the scenario with ``T̂`` held at 1 (no slip expected:
the case where the floor binds) and with the oracle's true ``T_t``, and prints the belief mean's distance
to the true position at the decisions (RMS and the 95th percentile, m, pooled over seeds) and the mean
task cost. The floor is chosen by the error, not by the cost.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.brain import BrainSettings
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.scenarios import load_scenario
from tvpomdp_hil.simulate import simulate


def run_one(job: tuple[str, str, float, int]) -> tuple[np.ndarray, float]:
    """Belief errors (m) at each decision and the cost of one run: ``(scenario, planner, floor, seed)``."""
    scenario, planner, floor, seed = job
    GridBelief.deviation_floor = floor  # this worker process only
    sc = load_scenario(scenario)
    profile = load_profile(sc.vehicle)
    r = simulate(
        profile, sc.mission, sc.schedule, BrainSettings(planner=planner, seed=seed, prior_T=1.0),
        np.random.default_rng(seed), duration_s=sc.duration_s, gps_sigma_m=sc.gps_sigma_m,
        gps_rate_hz=sc.gps_rate_hz, period_s=sc.disturbance_period_s,
    )
    err = np.array([np.hypot(s.belief_east_m - s.east_m, s.belief_north_m - s.north_m) for s in r.steps])
    return err, r.cost


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="bench/task_candidates/forks90-s2.toml")
    ap.add_argument("--floors", default="0,0.01,0.02,0.05,0.1,0.2")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args(argv)
    floors = [float(x) for x in a.floors.split(",")]
    jobs = [(a.scenario, p, f, s) for p in ("nominal", "oracle") for f in floors for s in range(a.seeds)]
    with ProcessPoolExecutor(max(1, a.jobs)) as ex:
        out = list(ex.map(run_one, jobs))
    print(f"{a.scenario}: belief mean minus truth at the decisions, {a.seeds} seeds")
    k = 0
    for p in ("nominal (T-hat held at 1)", "oracle (true T_t)"):
        for f in floors:
            errs = np.concatenate([out[k + s][0] for s in range(a.seeds)])
            cost = np.mean([out[k + s][1] for s in range(a.seeds)])
            k += a.seeds
            print(f"  {p:26s} floor {f:4.2f}: RMS {np.sqrt(np.mean(errs**2)):5.2f} m, "
                  f"p95 {np.percentile(errs, 95):5.2f} m, max {errs.max():5.2f} m, cost {cost:7.1f}")


if __name__ == "__main__":
    main()
