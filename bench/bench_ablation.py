"""MPSE ablation on the pure-model GPS evidence: from the paper's literal formula to the shipped default.

Run:  .venv/bin/python bench/bench_ablation.py [--seeds 30] [--jobs 2] [--sections table,heldout]
      .venv/bin/python bench/bench_ablation.py --sections tune      (the grid the defaults came from)

Evidence: the same as ``tvpomdp-hil estimate`` (the pure model rolled forward, simulated GPS fixes at
10 Hz turned into per-step course evidence; USV 10 s steps, rover 30 s; steps without evidence do
not update an estimator and its last estimate stands for them). MAE = mean over decision steps of
``|T̂_t − T_t|``, then the mean over seeds.

Seeds: ``tune`` uses seeds 0..19 (the defaults were chosen there); ``table`` and ``heldout`` use
seeds 100..(100 + --seeds - 1), disjoint from them. The held-out schedules (:data:`HELDOUT`) were
written after the defaults had been chosen.

Sections:

* table: one row per change, from the paper's MPSE as written (raw scores mixed without
  normalisation, no warm-up, no pseudo-counts, the box ``|T_t − T_{t−1}| ≤ Δmax·steps`` around the
  previous estimate) to the shipped default, then the reference estimators (each at its
  defaults); MAE per paper scenario and the mean, and the largest ``|T̂_t − T̂_{t−1}| / steps`` over
  every run after the estimator's warm-up (``steps`` = decision steps since its previous update).
* heldout: the same rows on the held-out schedules.
* acf: the autocorrelation of ``z`` at lags 1..3 in 30-step windows, per paper scenario.
* bound: per schedule, how fast the true ``T_t`` moves per decision step against ``Δmax``, and the
  lowest MAE any estimate that keeps ``|T̂_t − T̂_{t−1}| ≤ Δmax`` after 5 free updates can reach even
  knowing the truth (the best bounded path, by dynamic programming on a 0.001 grid): where it is
  above 0, the schedule moves faster than the bound the estimator is told.
* tune: the grid of MPSE settings on the tuning seeds, ranked by the largest regret (MPSE's MAE
  minus the reference: the classical MLE on a constant schedule, the best other estimator on a
  drifting one).
"""

from __future__ import annotations

import argparse
import itertools
import math
from dataclasses import dataclass, replace
from multiprocessing import Pool
from typing import Any

import numpy as np

from tvpomdp_hil.commands.estimate import BenchSetup, resolve_setup
from tvpomdp_hil.estimation import MPSE, make_estimator, takes_step_dt
from tvpomdp_hil.evidence import EvidenceConfig
from tvpomdp_hil.rollout import default_steps, rollout
from tvpomdp_hil.schedules import schedule_from_dict

PAPER = ("usv-s1", "usv-s2", "rover-s1", "rover-s2", "rover-s3")
CONSTANT = ("usv-s1", "rover-s1")
REFERENCES = ("classical", "window", "discounted", "bocpd", "adwin", "rb-path")
TUNE_SEEDS = range(0, 20)


def _sched(name: str, unit_s: float, *pieces: dict[str, Any]) -> dict[str, Any]:
    return {"name": name, "time_unit_s": unit_s, "delta_max": 0.02, "piece": list(pieces)}


#: Held-out schedules (vehicle, schedule table), written after the defaults were chosen. Units: the
#: formula's t runs 0..20 over the mission (USV 700 s, rover 2000 s), as in the paper's scenarios.
HELDOUT: dict[str, tuple[str, dict[str, Any]]] = {
    # USV: 35 s per unit, 10 s steps (0.2857 units): slopes <= 0.07 per unit keep Δmax = 0.02 per step
    "usv-sine": ("usv", _sched("usv-sine", 35.0, {"form": "sinusoid", "start": 0.0, "end": 20.0, "offset": 0.6,
                                                   "amplitude": 0.2, "period": 20.0})),
    "usv-ramp-hold": ("usv", _sched("usv-ramp-hold", 35.0,
                                    {"form": "linear", "start": 0.0, "end": 8.0, "intercept": 0.3, "slope": 0.06},
                                    {"form": "constant", "start": 8.0, "end": 20.0, "value": 0.78})),
    "usv-step": ("usv", _sched("usv-step", 35.0, {"form": "constant", "start": 0.0, "end": 10.0, "value": 0.85},
                               {"form": "constant", "start": 10.0, "end": 20.0, "value": 0.4})),
    # rover: 70 s per unit, 30 s steps (0.4286 units): slopes <= 0.0467 per unit
    "rover-sine": ("turtlebot", _sched("rover-sine", 70.0, {"form": "sinusoid", "start": 0.0, "end": 20.0,
                                                            "offset": 0.6, "amplitude": 0.25, "period": 40.0})),
    "rover-ramp-hold": ("turtlebot", _sched("rover-ramp-hold", 70.0,
                                            {"form": "linear", "start": 0.0, "end": 10.0, "intercept": 0.95,
                                             "slope": -0.04},
                                            {"form": "constant", "start": 10.0, "end": 20.0, "value": 0.55})),
    "rover-step": ("turtlebot", _sched("rover-step", 70.0,
                                       {"form": "constant", "start": 0.0, "end": 8.0, "value": 0.5},
                                       {"form": "constant", "start": 8.0, "end": 20.0, "value": 0.9})),
}


@dataclass(frozen=True)
class Run:
    """One rollout's evidence: step times (s), likelihoods, z, usable flags, true T, step (s), Δmax."""

    t: np.ndarray
    ell: np.ndarray
    z: np.ndarray
    usable: np.ndarray
    true_T: np.ndarray
    step_s: float
    delta_max: float


def setup_for(name: str) -> BenchSetup:
    """The ``estimate`` bench's setup for a paper scenario or a held-out schedule."""
    if name in HELDOUT:
        vehicle, table = HELDOUT[name]
        base = resolve_setup(None, "usv-s1" if vehicle == "usv" else "rover-s1", None)
        sched = schedule_from_dict(table, name)
        return replace(base, schedule=sched, schedule_name=name, delta_max=min(1.0, sched.delta_max))
    return resolve_setup(None, name, None)


def gps_runs(name: str, seeds: range) -> list[Run]:
    """Evidence of ``seeds`` rollouts of ``name``, drawn exactly as ``tvpomdp-hil estimate`` draws them."""
    setup = setup_for(name)
    cfg = EvidenceConfig.from_profile(setup.profile, gps_sigma_m=max(setup.gps_sigma_m, 1e-6),
                                      gps_rate_hz=setup.gps_rate_hz, anchor=True)
    n_steps = default_steps(setup.schedule, setup.step_s)
    out = []
    for s in seeds:
        ro = rollout(setup.profile, setup.schedule, setup.mission, np.random.default_rng([s, 0x7E57]), steps=n_steps,
                     step_s=setup.step_s, gps_sigma_m=setup.gps_sigma_m, gps_rate_hz=setup.gps_rate_hz,
                     evidence_config=cfg)
        out.append(Run(ro.t, ro.likelihoods, ro.z, ro.usable, ro.true_T, setup.step_s, setup.delta_max))
    return out


def score(name: str, params: dict[str, Any], run: Run) -> tuple[float, float]:
    """``(MAE, largest |T̂_t − T̂_{t−1}| / steps after the warm-up)`` of one estimator on one run."""
    kw = {"step_dt": run.step_s} if takes_step_dt(name) else {}
    params = dict(params)
    delta = params.pop("delta_max", run.delta_max)  # an ablation row may lift the rate box
    est = make_estimator(name, delta, (0.5, 0.5), **{**kw, **params})
    warm = est.params.warmup if isinstance(est, MPSE) else 0
    out = np.empty(run.t.size)
    cur = 0.5
    t_prev: float | None = None
    n_upd = 0
    worst = 0.0
    for k in range(run.t.size):
        if run.usable[k]:
            new = float(est.update(float(run.t[k]), run.ell[k], float(run.z[k]))[0])
            n_upd += 1
            if n_upd > warm and t_prev is not None:
                steps = max(1, round((run.t[k] - t_prev) / run.step_s))
                worst = max(worst, abs(new - cur) / steps)
            cur, t_prev = new, float(run.t[k])
        out[k] = cur
    return float(np.mean(np.abs(out - run.true_T))), worst


_RUNS: dict[str, list[Run]] = {}


def _cell(job: tuple[str, dict[str, Any], str]) -> tuple[float, float]:
    name, params, scen = job
    res = [score(name, params, r) for r in _RUNS[scen]]
    return float(np.mean([m for m, _ in res])), float(max(s for _, s in res))


def evaluate(rows: list[tuple[str, str, dict[str, Any]]], scenarios: tuple[str, ...], jobs: int) -> dict:
    """``{label: {scenario: (MAE, max step ratio)}}`` for every (label, estimator, params) row."""
    work = [(name, params, sc) for _, name, params in rows for sc in scenarios]
    if jobs > 1:
        with Pool(jobs) as pool:
            cells = pool.map(_cell, work, chunksize=1)
    else:
        cells = [_cell(w) for w in work]
    it = iter(cells)
    return {label: {sc: next(it) for sc in scenarios} for label, _, _ in rows}


def print_table(title: str, res: dict, scenarios: tuple[str, ...]) -> None:
    print(f"== {title} ==")
    widths = [max(9, len(sc)) for sc in scenarios]
    head = " ".join(f"{sc:>{w}}" for sc, w in zip(scenarios, widths, strict=True))
    print(f"{'row':64s} {head} {'mean':>7} {'max|dT|/step':>12}")
    for label, cells in res.items():
        maes = [cells[sc][0] for sc in scenarios]
        step = max(cells[sc][1] for sc in scenarios)
        print(f"{label:64s} " + " ".join(f"{m:{w}.4f}" for m, w in zip(maes, widths, strict=True))
              + f" {np.mean(maes):7.4f} {step:12.4f}")
    print()


#: From the paper's MPSE as written to the shipped default, one change per row (filled in below).
LITERAL: dict[str, Any] = {"normalise": "none", "warmup": 0, "prior_strength": 0.0, "negative": "clip"}
ABLATION: list[tuple[str, dict[str, Any]]] = [
    ("paper as written (raw scores, rho<0 clipped, no warm-up/pseudo)", LITERAL),
    ("+ warm-up 5", {**LITERAL, "warmup": 5}),
    ("+ pseudo-counts 2", {**LITERAL, "warmup": 5, "prior_strength": 2.0}),
    ("+ per-score sum normalisation", {**LITERAL, "warmup": 5, "prior_strength": 2.0, "normalise": "sum"}),
    ("+ rho shifted (1+rho)/2 = mpse (shipped default)", {}),
    ("mpse - autocorrelation (w_a = 0)", {"w_a": 0.0}),
    ("mpse - recency (w_r = 0)", {"w_r": 0.0}),
    ("mpse - deviation (w_d = 0)", {"w_d": 0.0}),
    ("mpse, equal weights (w_a = w_r = w_d = 0)", {"w_a": 0.0, "w_r": 0.0, "w_d": 0.0}),
    ("mpse, window 80", {"window": 80}),
    ("mpse without the rate box (delta_max = 1)", {"delta_max": 1.0}),
]


def ablation_rows() -> list[tuple[str, str, dict[str, Any]]]:
    rows = [(label, "mpse", params) for label, params in ABLATION]
    rows += [(name, name, {}) for name in REFERENCES]
    return rows


def tune_grid(part: str = "all") -> list[dict[str, Any]]:
    """The MPSE settings tried on the tuning seeds: a coarse first grid, then a finer second one."""
    first = _first_grid()
    second = [{"window": window, "eps": eps, "w_a": wa, "negative": "shift", "w_r": 1.0, "w_d": wd}
              for window, eps, wa, wd in itertools.product((30, 40, 60), (1.0, 3.0, 10.0), (0.0, 0.5, 1.0),
                                                           (0.1, 0.2, 0.3, 0.5))]
    if part == "first":
        return first
    if part == "second":
        return second
    return first + second


def _first_grid() -> list[dict[str, Any]]:
    grid = []
    for window, eps, (wa, neg), wd in itertools.product((20, 40, 80), (1.0, 3.0, 10.0, 30.0),
                                                       ((0.0, "clip"), (1.0, "clip"), (1.0, "shift")),
                                                       (0.0, 0.3)):
        grid.append({"window": window, "eps": eps, "w_a": wa, "negative": neg, "w_r": 1.0, "w_d": wd})
    for window, (wa, neg), wd in itertools.product((20, 40, 80), ((1.0, "clip"), (1.0, "shift")), (0.0, 0.3)):
        grid.append({"window": window, "w_a": wa, "negative": neg, "w_r": 0.0, "w_d": wd})
    grid.append({"window": 80, "w_a": 0.0, "w_r": 0.0, "w_d": 0.0})  # equal weights
    return grid


def section_tune(jobs: int, part: str) -> None:
    for sc in PAPER:
        _RUNS[sc] = gps_runs(sc, TUNE_SEEDS)
    refs = evaluate([(n, n, {}) for n in REFERENCES] + [(f"adwin delta={d}", "adwin", {"delta": d})
                                                       for d in (0.02, 0.1, 0.3)], PAPER, jobs)
    print_table(f"references, tuning seeds {TUNE_SEEDS.start}..{TUNE_SEEDS.stop - 1}", refs, PAPER)
    target = {sc: refs["classical"][sc][0] if sc in CONSTANT else min(refs[n][sc][0] for n in REFERENCES)
              for sc in PAPER}
    print("target per scenario:", {k: round(v, 4) for k, v in target.items()})
    grid = tune_grid(part)
    res = evaluate([(str(p), "mpse", p) for p in grid], PAPER, jobs)
    ranked = sorted(res.items(), key=lambda kv: (max(kv[1][sc][0] - target[sc] for sc in PAPER),
                                                 np.mean([kv[1][sc][0] for sc in PAPER])))
    print(f"== MPSE grid ({len(grid)} settings), best 25 by largest regret ==")
    for label, cells in ranked[:25]:
        reg = [cells[sc][0] - target[sc] for sc in PAPER]
        print(f"{label:90s} regret " + " ".join(f"{r:+.3f}" for r in reg)
              + f" | max {max(reg):+.3f} mean MAE {np.mean([cells[sc][0] for sc in PAPER]):.4f}")
    print()


def section_acf(seeds: range) -> None:
    """What MPSE's autocorrelation score sees: rho of ``z`` at lags 1..3 in 30-step windows."""
    print(f"== autocorrelation of z in 30-step windows (every 10 steps), seeds {seeds.start}..{seeds.stop - 1} ==")
    for sc in PAPER:
        rhos = []
        for r in gps_runs(sc, seeds):
            z = r.z[r.usable]
            for s in range(0, z.size - 30, 10):
                zc = z[s : s + 30] - z[s : s + 30].mean()
                var = float(zc @ zc)
                if var > 0.0:
                    rhos.append([float(zc[k:] @ zc[:-k]) / var for k in (1, 2, 3)])
        a = np.array(rhos)
        print(f"{sc:9s} rho(1), rho(2), rho(3) mean {np.round(a.mean(axis=0), 3).tolist()} "
              f"sd {np.round(a.std(axis=0), 3).tolist()} (n={len(a)} windows)")
    print()


def best_bounded_path_mae(true_T: np.ndarray, delta_max: float, free: int = 5, res: float = 0.001) -> float:
    """Lowest mean ``|x_t − T_t|`` over paths ``x`` in [0, 1] with ``|x_t − x_{t−1}| ≤ delta_max`` after the
    first ``free`` steps (which may take any value): a lower bound on the MAE of every estimator with
    MPSE's rate property, whatever evidence it sees. Dynamic programming on a grid of step ``res``."""
    from scipy.ndimage import minimum_filter1d

    grid = np.linspace(0.0, 1.0, int(round(1.0 / res)) + 1)
    reach = int(math.floor(delta_max / res + 1e-9))
    cost = np.abs(grid - true_T[free]) if true_T.size > free else np.zeros(1)
    for k in range(free + 1, true_T.size):
        cost = minimum_filter1d(cost, 2 * reach + 1, mode="nearest") + np.abs(grid - true_T[k])
    return float(cost.min()) / true_T.size


def section_bound() -> None:
    """How fast each schedule's truth moves per step, and the best MAE a Δmax-bounded estimate can reach."""
    print("== the rate bound against the truth (seed 0's steps; the schedule, not the seed, sets T_t) ==")
    print(f"{'schedule':16s} {'steps':>5} {'delta_max':>9} {'max |dT|/step':>13} {'best bounded-path MAE':>21}")
    for sc in PAPER + tuple(HELDOUT):
        r = gps_runs(sc, range(0, 1))[0]
        steps = np.maximum(1, np.round(np.diff(r.t) / r.step_s))
        print(f"{sc:16s} {r.true_T.size:5d} {r.delta_max:9.3f} {float(np.max(np.abs(np.diff(r.true_T)) / steps)):13.4f} "
              f"{best_bounded_path_mae(r.true_T, r.delta_max):21.4f}")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--sections", default="table,heldout")
    ap.add_argument("--grid", choices=("first", "second", "all"), default="all", help="tune: which grid")
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    report = range(100, 100 + args.seeds)
    if "acf" in sections:
        section_acf(report)
    if "bound" in sections:
        section_bound()
    if "tune" in sections:
        section_tune(args.jobs, args.grid)
    if "table" in sections:
        for sc in PAPER:
            _RUNS[sc] = gps_runs(sc, report)
        res = evaluate(ablation_rows(), PAPER, args.jobs)
        print_table(f"ablation, paper scenarios, seeds {report.start}..{report.stop - 1} (defaults tuned on seeds "
                    f"{TUNE_SEEDS.start}..{TUNE_SEEDS.stop - 1})", res, PAPER)
    if "heldout" in sections and HELDOUT:
        names = tuple(HELDOUT)
        for sc in names:
            _RUNS[sc] = gps_runs(sc, report)
        res = evaluate(ablation_rows(), names, args.jobs)
        print_table(f"held-out schedules (written after the defaults were chosen), seeds {report.start}.."
                    f"{report.stop - 1}", res, names)


if __name__ == "__main__":
    main()
