"""How decision cost grows: planner CPU time against grid size (10³–10⁵ cells) and horizon (2–8 steps).

    .venv/bin/python bench/bench_scaling.py [--vehicle usv] [--cells 1e3 3e3 1e4 3e4 1e5]
        [--horizons 2 4 8] [--calls 12] [--baselines] [--baseline-cells 1e3 1e4]

Problems of a given size are built through the planners' public options only: ``extent_m`` (the
window's side across the leg; the along-leg length is ``max(extent, what the horizon needs)``) and
``horizon_steps``. For a target cell count the extent is solved from the planner's own layout rule by
bisection, so the printed ``cells`` (``n_along × n_cross`` of the built planner) is exact and the
target approximate. Each configuration runs a closed loop on the pure model (the scenario's mission
and ``T_t``, nominal or deviated moves, 5 GPS fixes per step, as ``bench_planner.py``) and times each
``decide`` with ``time.thread_time`` (CPU time of the calling thread: robust to the machine's load)
and ``time.perf_counter`` (wall). Per horizon it prints the log-log slope of CPU p50 in cells
(1 = linear). ``--baselines`` adds DT-POMDP, TA-PBVI and TA-DESPOT (their default, fixed work: no
time budget) at ``--baseline-cells`` with the profile's horizon. Figures only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable

import numpy as np

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.model import TransitionModel
from tvpomdp_hil.planning import MPSEPlanner
from tvpomdp_hil.planning.base import Planner
from tvpomdp_hil.planning.baselines import make_baseline
from tvpomdp_hil.profiles import VehicleProfile, load_profile
from tvpomdp_hil.progress import MissionScorer
from tvpomdp_hil.scenarios import load_scenario

SCENARIO = {"usv": "usv-s2", "turtlebot": "rover-s2"}

Factory = Callable[[float, int], Planner]  # (extent_m, horizon_steps) -> planner


def grid_cells(planner: Planner) -> int:
    """``n_along × n_cross`` of a reset planner's problem (:class:`~tvpomdp_hil.planning.problem.GridTVPOMDP`)."""
    return int(planner.problem.n_interior)  # type: ignore[attr-defined]


def extent_for(target: float, horizon: int, make: Factory, mission, profile: VehicleProfile) -> float:  # type: ignore[no-untyped-def]
    """The ``extent_m`` whose built grid has about ``target`` cells (within 3 %, or the closest of 8 probes).

    Secant steps in ``log cells`` against ``log extent`` (the slope is 2 while the extent sets both
    sides, 1 once the horizon sets the along-leg length): each probe resets a planner, which costs
    about as much as the grid is large, so few probes are taken.
    """
    cell = profile.planner.cell_m

    def cells_at(e: float) -> int:
        pl = make(e, horizon)
        pl.reset(mission, profile)
        return grid_cells(pl)

    e0 = math.sqrt(target) * cell
    c0 = cells_at(e0)
    e1 = e0 * (target / c0) ** 0.5
    best = (abs(math.log(c0 / target)), e0)
    for _ in range(8):
        c1 = cells_at(e1)
        best = min(best, (abs(math.log(c1 / target)), e1))
        if abs(c1 / target - 1.0) <= 0.03 or c1 == c0:
            break
        slope = max(0.5, math.log(c1 / c0) / math.log(e1 / e0)) if e1 != e0 else 2.0
        e0, c0 = e1, c1
        e1 = e1 * (target / c1) ** (1.0 / slope)
    return best[1]


def time_decisions(planner: Planner, vehicle: str, calls: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """CPU and wall ms of ``calls`` decisions of a reset planner along the scenario's closed loop."""
    profile = load_profile(vehicle)
    sc = load_scenario(SCENARIO[vehicle])
    mission = sc.mission
    rng = np.random.default_rng(seed)
    tm = TransitionModel.from_profile(profile)
    sigma, step, dist = profile.gps.sigma_m, profile.decision_step_s, profile.disturbance
    cpu: list[float] = []
    wall: list[float] = []
    while len(cpu) < calls:
        scorer = MissionScorer(mission, profile.reward)
        pos = np.array(mission.start, float)
        belief = GridBelief.from_fix(tm, pos, sigma, profile.planner.extent_m, mission.leg_bearing(0))
        t_s = 0.0
        while len(cpu) < calls and not scorer.progress.done and t_s < sc.duration_s:
            T_true = float(np.clip(sc.schedule(t_s), 0.0, 1.0))
            T_hat = float(np.clip(T_true + rng.normal(0, 0.05), 0.0, 1.0))
            c0, w0 = time.thread_time(), time.perf_counter()
            d = planner.decide(belief, t_s, T_hat, scorer.progress, rng)
            cpu.append((time.thread_time() - c0) * 1e3)
            wall.append((time.perf_counter() - w0) * 1e3)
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
    return np.array(cpu), np.array(wall)


def loglog_slope(cells: list[int], ms: list[float]) -> float:
    """Least-squares slope of ``log ms`` against ``log cells`` (nan with fewer than two sizes)."""
    if len(cells) < 2:
        return float("nan")
    return float(np.polyfit(np.log(cells), np.log(ms), 1)[0])


def row(
    vehicle: str, planner: str, H: int, cells: int, extent: float, cpu: np.ndarray, wall: np.ndarray
) -> str:
    return (
        f"{vehicle:10s} {planner:10s} {H:2d} {cells:7d} {extent:7.0f}m {cpu.size:5d}"
        f" {np.percentile(cpu, 50):9.1f} {np.percentile(cpu, 99):9.1f} {np.percentile(wall, 50):9.1f}"
    )


HEADER = (
    f"{'vehicle':10s} {'planner':10s} {'H':>2s} {'cells':>7s} {'extent':>8s} {'calls':>5s}"
    f" {'cpu p50':>9s} {'cpu p99':>9s} {'wall p50':>9s}   (ms)"
)


def scan(
    vehicle: str, name: str, make: Factory, targets: list[float], horizons: list[int], calls: int, seed: int
) -> None:
    profile = load_profile(vehicle)
    mission = load_scenario(SCENARIO[vehicle]).mission
    for H in horizons:
        sizes: list[int] = []
        p50: list[float] = []
        for target in targets:
            extent = extent_for(target, H, make, mission, profile)
            planner = make(extent, H)
            planner.reset(mission, profile)
            cpu, wall = time_decisions(planner, vehicle, calls, seed)
            sizes.append(grid_cells(planner))
            p50.append(float(np.percentile(cpu, 50)))
            print(row(vehicle, name, H, sizes[-1], extent, cpu, wall), flush=True)
        print(f"{'':10s} {name:10s} {H:2d} log-log slope of cpu p50 in cells: {loglog_slope(sizes, p50):.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", action="append", choices=sorted(SCENARIO), help="repeatable; default usv")
    ap.add_argument("--cells", type=float, nargs="+", default=[1e3, 3e3, 1e4, 3e4, 1e5])
    ap.add_argument("--horizons", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--calls", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baselines", action="store_true", help="also DT-POMDP, TA-PBVI, TA-DESPOT")
    ap.add_argument("--baseline-cells", type=float, nargs="+", default=[1e3, 1e4])
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs")
    print(HEADER)
    for v in args.vehicle or ["usv"]:
        scan(
            v,
            "mpse",
            lambda e, h: MPSEPlanner(extent_m=e, horizon_steps=h),
            args.cells,
            args.horizons,
            args.calls,
            args.seed,
        )
        if args.baselines:
            H = load_profile(v).planner.horizon_steps
            for name in ("dt-pomdp", "ta-pbvi", "ta-despot"):

                def make(e: float, h: int, name: str = name) -> Planner:
                    return make_baseline(name, extent_m=e, horizon_steps=h)

                scan(v, name, make, args.baseline_cells, [H], args.calls, args.seed)


if __name__ == "__main__":
    main()
