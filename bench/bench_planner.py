"""Decision latency of the MPSE planner and cost of the belief filter, on the shipped profiles.

Runs a closed loop on the pure model (the scenario's mission and ``T_t`` schedule, nominal or
deviated moves drawn per step, GPS fixes with the profile's ``σ``) and times each call:

    .venv/bin/python bench/bench_planner.py [--calls 300] [--vehicle usv --vehicle turtlebot]

Prints, per vehicle: ``decide`` latency p50/p99/max (ms, wall clock) and the CPU time of the same
calls (ms, ``process_time``: what the call costs when it is not preempted, a fairer figure on a
shared machine), and the belief's predict (µs per step) and update (µs per fix). The run's first
decision is left out of those and shown apart (``first``, wall): in a fresh process it imports numba
and loads the compiled kernels from numba's on-disk cache (or compiles them, without one). Also the
load average, for context. Not a test; the target is p50 ≤ 2 ms, p99 ≤ 10 ms.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.model import TransitionModel
from tvpomdp_hil.planning import MPSEPlanner
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionScorer
from tvpomdp_hil.scenarios import load_scenario

SCENARIO = {"usv": "usv-s2", "turtlebot": "rover-s2"}


def run(vehicle: str, calls: int, seed: int) -> dict[str, float]:
    profile = load_profile(vehicle)
    sc = load_scenario(SCENARIO[vehicle])
    mission = sc.mission
    rng = np.random.default_rng(seed)
    planner = MPSEPlanner()
    t0 = time.perf_counter()
    planner.reset(mission, profile)
    reset_ms = (time.perf_counter() - t0) * 1e3
    tm = TransitionModel.from_profile(profile)
    sigma = profile.gps.sigma_m
    step = profile.decision_step_s
    dist = profile.disturbance
    decide_ms: list[float] = []
    decide_cpu_ms: list[float] = []
    predict_us: list[float] = []
    update_us: list[float] = []
    laps = 0
    while len(decide_ms) < calls:
        laps += 1
        scorer = MissionScorer(mission, profile.reward)
        pos = np.array(mission.start, float)
        belief = GridBelief.from_fix(tm, pos, sigma, profile.planner.extent_m, mission.leg_bearing(0))
        t_s = 0.0
        while len(decide_ms) < calls and not scorer.progress.done and t_s < sc.duration_s:
            T_true = float(np.clip(sc.schedule(t_s), 0.0, 1.0))
            T_hat = float(np.clip(T_true + rng.normal(0, 0.05), 0.0, 1.0))
            c0 = time.process_time()
            t0 = time.perf_counter()
            d = planner.decide(belief, t_s, T_hat, scorer.progress, rng)
            decide_ms.append((time.perf_counter() - t0) * 1e3)
            decide_cpu_ms.append((time.process_time() - c0) * 1e3)
            theta = 0.0
            if rng.random() >= T_true:
                theta = float(np.clip(rng.normal(0.0, dist.sigma_rad), -dist.clip_rad, dist.clip_rad))
            course = d.course_rad + theta
            new = pos + d.speed_mps * step * np.array([math.cos(course), math.sin(course)])
            for f in np.linspace(0.0, 1.0, 25):
                scorer.observe(*(pos + f * (new - pos)))
            scorer.step(*new)
            pos = new
            t0 = time.perf_counter()
            belief.predict(d.action_index, T_hat, d.reference_bearing_rad)
            predict_us.append((time.perf_counter() - t0) * 1e6)
            for _ in range(5):  # the fixes of the step's last half second, one update each
                z = pos + rng.normal(0.0, sigma, 2)
                t0 = time.perf_counter()
                belief.update(z, sigma)
                update_us.append((time.perf_counter() - t0) * 1e6)
            t_s += step
    # the run's first decision apart: in a fresh process it imports numba and loads (or, without the
    # on-disk cache, compiles) the compiled kernels
    dm, cm = np.array(decide_ms[1:] or decide_ms), np.array(decide_cpu_ms[1:] or decide_cpu_ms)
    return {
        "reset_ms": reset_ms,
        "first_ms": float(decide_ms[0]),
        "decide_p50_ms": float(np.percentile(dm, 50)),
        "decide_p99_ms": float(np.percentile(dm, 99)),
        "decide_max_ms": float(dm.max()),
        "cpu_p50_ms": float(np.percentile(cm, 50)),
        "cpu_p99_ms": float(np.percentile(cm, 99)),
        "predict_p50_us": float(np.percentile(predict_us, 50)),
        "update_p50_us": float(np.percentile(update_us, 50)),
        "update_p99_us": float(np.percentile(update_us, 99)),
        "calls": float(dm.size),
        "laps": float(laps),
        "actions": float(len(profile.actions)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", action="append", choices=sorted(SCENARIO), help="repeatable; default both")
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    print(
        f"{'vehicle':10s} {'actions':>7s} {'calls':>5s} {'wall p50':>9s} {'p99':>8s} {'max':>8s}"
        f" {'cpu p50':>8s} {'cpu p99':>8s} {'predict':>9s} {'update/fix':>10s} {'upd p99':>9s} {'reset':>7s}"
        f" {'first':>7s}"
    )
    for v in args.vehicle or ["usv", "turtlebot"]:
        r = run(v, args.calls, args.seed)
        print(
            f"{v:10s} {int(r['actions']):7d} {int(r['calls']):5d} {r['decide_p50_ms']:7.2f}ms {r['decide_p99_ms']:6.2f}ms"
            f" {r['decide_max_ms']:6.1f}ms {r['cpu_p50_ms']:6.2f}ms {r['cpu_p99_ms']:6.2f}ms"
            f" {r['predict_p50_us']:7.0f}µs {r['update_p50_us']:8.1f}µs {r['update_p99_us']:7.1f}µs {r['reset_ms']:5.0f}ms"
            f" {r['first_ms']:5.0f}ms"
        )


if __name__ == "__main__":
    main()
