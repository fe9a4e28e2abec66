"""Decision latency of the baseline planners on the shipped profiles, and their Tiger figures.

    .venv/bin/python bench/bench_baselines.py [--calls 40] [--vehicle usv --vehicle turtlebot]
        [--budget-ms 100] [--planner ta-despot] [--tiger-episodes 1000] [--no-tiger]

Vehicle part: a closed loop on the pure model (the scenario's mission and ``T_t`` schedule, nominal
or deviated moves drawn per step, 5 GPS fixes per step), timing each ``decide`` of DT-POMDP,
TA-PBVI and TA-DESPOT (the last two with ``time_budget_s = --budget-ms`` on ``time.perf_counter``;
``--budget-ms 0``: no time budget, the planners' fixed default work as in the paper tables: TA-DESPOT
200 trials, TA-PBVI 2 points per layer); prints wall p50/p99/max ms and the calling thread's CPU time
p50/p99 (``time.thread_time``: robust to other processes' load). Tiger part: PBVI's value from the uniform belief (V* = 19.371) and DESPOT's
discounted return over ``--tiger-episodes`` episodes of 100 steps, ± 95% CI (decisions planned
afresh on the first 30 visits of each belief, then replayed from that pool).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.model import TransitionModel
from tvpomdp_hil.planning.baselines import make_baseline
from tvpomdp_hil.planning.despot import ExplicitScenarioModel, despot_search, sample_particles
from tvpomdp_hil.planning.pbvi import solve_pbvi, solve_ta_pbvi
from tvpomdp_hil.planning.tiger import TIGER_OPTIMUM, PooledPolicy, discounted_returns, mean_ci, tiger
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionScorer
from tvpomdp_hil.scenarios import load_scenario

SCENARIO = {"usv": "usv-s2", "turtlebot": "rover-s2"}


def planner_options(name: str, budget_s: float) -> dict:
    if name == "dt-pomdp" or budget_s <= 0.0:
        return {}
    return {"time_budget_s": budget_s, "clock": time.perf_counter}


def run_vehicle(vehicle: str, name: str, calls: int, seed: int, budget_s: float) -> dict[str, float]:
    profile = load_profile(vehicle)
    sc = load_scenario(SCENARIO[vehicle])
    mission = sc.mission
    rng = np.random.default_rng(seed)
    planner = make_baseline(name, **planner_options(name, budget_s))
    planner.reset(mission, profile)
    tm = TransitionModel.from_profile(profile)
    sigma, step, dist = profile.gps.sigma_m, profile.decision_step_s, profile.disturbance
    decide_ms: list[float] = []
    cpu_ms: list[float] = []
    while len(decide_ms) < calls:
        scorer = MissionScorer(mission, profile.reward)
        pos = np.array(mission.start, float)
        belief = GridBelief.from_fix(tm, pos, sigma, profile.planner.extent_m, mission.leg_bearing(0))
        t_s = 0.0
        while len(decide_ms) < calls and not scorer.progress.done and t_s < sc.duration_s:
            T_true = float(np.clip(sc.schedule(t_s), 0.0, 1.0))
            T_hat = float(np.clip(T_true + rng.normal(0, 0.05), 0.0, 1.0))
            c0 = time.thread_time()
            t0 = time.perf_counter()
            d = planner.decide(belief, t_s, T_hat, scorer.progress, rng)
            decide_ms.append((time.perf_counter() - t0) * 1e3)
            cpu_ms.append((time.thread_time() - c0) * 1e3)
            theta = 0.0
            if rng.random() >= T_true:
                theta = float(np.clip(rng.normal(0.0, dist.sigma_rad), -dist.clip_rad, dist.clip_rad))
            course = d.course_rad + theta
            new = pos + d.speed_mps * step * np.array([math.cos(course), math.sin(course)])
            for f in np.linspace(0.0, 1.0, 25):
                scorer.observe(*(pos + f * (new - pos)))
            scorer.step(*new)
            pos = new
            belief.predict(d.action_index, T_hat, d.reference_bearing_rad)
            belief.update_fixes(pos + rng.normal(0.0, sigma, (5, 2)), sigma)
            t_s += step
    # the run's first decision apart: in a fresh process it imports numba and loads (or, without the
    # on-disk cache, compiles) the compiled kernels
    dm, cm = np.array(decide_ms[1:] or decide_ms), np.array(cpu_ms[1:] or cpu_ms)
    return {
        "first": float(decide_ms[0]),
        "p50": float(np.percentile(dm, 50)),
        "p99": float(np.percentile(dm, 99)),
        "max": float(dm.max()),
        "cpu_p50": float(np.percentile(cm, 50)),
        "cpu_p99": float(np.percentile(cm, 99)),
        "calls": float(dm.size),
        "reached": float(scorer.progress.waypoints_reached),
    }


def tiger_figures(episodes: int, seed: int) -> None:
    p = tiger()
    t0 = time.perf_counter()
    res = solve_pbvi(p, np.random.default_rng(seed))
    pbvi_s = time.perf_counter() - t0
    layered = p.with_layers(np.repeat(p.transition()[None], 6, axis=0))
    ta = solve_ta_pbvi(layered, 5, np.random.default_rng(seed)).value()
    print(
        f"Tiger PBVI  V(uniform) = {res.value():.5f}  (V* = {TIGER_OPTIMUM}, error "
        f"{100 * abs(res.value() - TIGER_OPTIMUM) / TIGER_OPTIMUM:.3f}%; {len(res.beliefs)} points, "
        f"{len(res.alphas)} vectors, {pbvi_s:.2f} s);  TA-PBVI (constant T, H=5) = {ta:.5f}"
    )
    model = ExplicitScenarioModel(p, rollout_depth=30)

    def plan(b: np.ndarray, t: int, rng: np.random.Generator) -> int:
        return despot_search(model, sample_particles(b, 100, rng), rng, max_trials=10).action

    policy = PooledPolicy(plan, pool_size=30)
    t0 = time.perf_counter()
    returns = discounted_returns(p, policy, episodes, 100, np.random.default_rng(seed + 7))
    mean, half = mean_ci(returns)
    inside = "contains" if mean - half <= TIGER_OPTIMUM <= mean + half else "MISSES"
    print(
        f"Tiger DESPOT (K=100, 10 trials, QMDP-greedy rollouts to 30 steps): return {mean:.2f} ± {half:.2f} "
        f"(95% CI, {episodes} episodes × 100 steps; {inside} {TIGER_OPTIMUM}); {policy.planned} plans, "
        f"{time.perf_counter() - t0:.0f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", action="append", choices=sorted(SCENARIO), help="repeatable; default both")
    ap.add_argument("--calls", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--budget-ms", type=float, default=100.0, help="TA-PBVI / TA-DESPOT time budget (0: none)"
    )
    ap.add_argument(
        "--planner",
        action="append",
        choices=["dt-pomdp", "ta-pbvi", "ta-despot"],
        help="repeatable; default all three",
    )
    ap.add_argument("--tiger-episodes", type=int, default=1000)
    ap.add_argument("--no-tiger", action="store_true")
    args = ap.parse_args()
    print(
        f"{'vehicle':10s} {'planner':10s} {'calls':>5s} {'p50':>9s} {'p99':>9s} {'max':>9s}"
        f" {'cpu p50':>9s} {'cpu p99':>9s} {'first':>9s}"
    )
    for v in args.vehicle or ["usv", "turtlebot"]:
        for name in args.planner or ["dt-pomdp", "ta-pbvi", "ta-despot"]:
            r = run_vehicle(v, name, args.calls, args.seed, args.budget_ms / 1e3)
            print(
                f"{v:10s} {name:10s} {int(r['calls']):5d} {r['p50']:7.1f}ms {r['p99']:7.1f}ms {r['max']:7.1f}ms"
                f" {r['cpu_p50']:7.1f}ms {r['cpu_p99']:7.1f}ms {r['first']:7.1f}ms"
            )
    if not args.no_tiger:
        tiger_figures(args.tiger_episodes, args.seed)


if __name__ == "__main__":
    main()
