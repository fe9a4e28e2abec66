"""MPSE bench: update cost with a 200-sample window, and MAE of every estimator on the paper's schedules.

Run:  .venv/bin/python bench/bench_mpse.py [--seeds 40] [--sections timing,table,variants,grid]

* timing: median wall time of one full MPSE update (weights + EM estimate) at the shipped window
  and with a 200-observation window, and its two parts; then ``rb-path``'s update (path solve) at 20 and 50.
* table: MAE (mean and 95% CI over seeds) per estimator, scenario and sensor noise (2 and 4 deg),
  all estimators at their shipped defaults, plus the paired difference mpse - each other estimator.
* variants: mpse with one setting changed at a time from its defaults (negative
  autocorrelation treatment, score scaling, window, weights, eps, warm-up, EM vs Newton).
* controls: every estimator on two schedules nobody tuned for (T = t/20 rising; a sinusoid).
* grid: a sweep of mpse settings on this synthetic evidence (mean MAE over all ten cells, on seeds
  disjoint from the ones the table reports; the shipped defaults were chosen on the GPS evidence,
  ``bench/bench_ablation.py --sections tune``); gridjoint: rb-path's window; slow, not run by default.

Synthetic evidence: :mod:`tvpomdp_hil.estimation.synthetic` (75 decision steps on [0, 20] s).
Seeds: the table and variants use seeds 100.., the grid uses 0..19.
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from dataclasses import asdict
from multiprocessing import Pool

import numpy as np
from scipy import stats

from tvpomdp_hil.estimation import MPSE, MPSEParams, RBPath, make_estimator, mpse_weights
from tvpomdp_hil.estimation.em import maximise_weighted_mixture
from tvpomdp_hil.estimation.synthetic import (
    CONTROL_SCENARIOS,
    SCENARIOS,
    generate_evidence,
    mae,
    run_estimator,
)

DEG = math.pi / 180.0
NOISES = (2.0, 4.0)
TV = ("usv_s2", "rover_s2", "rover_s3")
BASELINES = ("classical", "window", "discounted", "bocpd", "adwin")
MPSES = ("mpse", "rb-path")


def evidence(seeds: range) -> dict[tuple[str, float], list]:
    return {
        (sc, so): [generate_evidence(sc, np.random.default_rng(10_000 * s + 17), sigma_obs=so * DEG) for s in seeds]
        for sc in SCENARIOS
        for so in NOISES
    }


def run_all(evs: dict, name: str, **params: object) -> dict[tuple[str, float], np.ndarray]:
    out = {}
    for (sc, so), lst in evs.items():
        est = make_estimator(name, SCENARIOS[sc].delta_max, **params)
        out[(sc, so)] = np.array([mae(run_estimator(est, ev), ev.T) for ev in lst])
    return out


def ci95(x: np.ndarray) -> float:
    return float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan


def header() -> str:
    cells = " ".join(f"{sc:>8}/{int(so)}" for sc in SCENARIOS for so in NOISES)
    return f"{'':44s} {cells} | {'tv':>6} {'all':>6}"


def row(label: str, res: dict) -> str:
    cells = " ".join(f"{res[(sc, so)].mean():>10.3f}" for sc in SCENARIOS for so in NOISES)
    tv = np.mean([res[(sc, so)].mean() for sc in TV for so in NOISES])
    allm = np.mean([v.mean() for v in res.values()])
    return f"{label:44s} {cells} | {tv:6.3f} {allm:6.3f}"


def section_timing() -> None:
    print("== timing: one MPSE update (weights + estimate), shipped window and a 200-observation one ==")
    ev = generate_evidence("usv_s2", np.random.default_rng(0), n_steps=2400)
    configs = [("shipped defaults", {}), ("window=200", {"window": 200}),
               ("window=200, w=(1,1,1)", {"window": 200, "w_a": 1.0, "w_r": 1.0, "w_d": 1.0})]
    for label, kw in configs:
        for method in ("em", "newton"):
            est = MPSE(method=method, **kw)
            est.reset([0.5, 0.5])
            for i in range(est.params.window):
                est.update(float(ev.t[i]), ev.likelihood[i], float(ev.z[i]))
            times, cpu = [], []
            for i in range(est.params.window, ev.t.size):
                t0 = time.perf_counter()
                c0 = time.thread_time()
                est.update(float(ev.t[i]), ev.likelihood[i], float(ev.z[i]))
                cpu.append(time.thread_time() - c0)
                times.append(time.perf_counter() - t0)
            tt = np.array(times) * 1e6
            tc = np.array(cpu) * 1e6
            print(f"{label:28s} method={method:6s} wall median {np.median(tt):7.1f} us p90 {np.percentile(tt, 90):7.1f} us"
                  f" | CPU median {np.median(tc):7.1f} us p90 {np.percentile(tc, 90):7.1f} us (n={tt.size}, window full)")
        if "window" not in kw:
            continue
        prm = MPSEParams(**kw)
        buf_t, buf_z, buf_l = ev.t[:200].copy(), ev.z[:200].copy(), ev.likelihood[:200].copy()
        reps = 3000
        t0 = time.perf_counter()
        for _ in range(reps):
            w = mpse_weights(float(buf_t[-1]), buf_t, buf_z, prm)
        tw = (time.perf_counter() - t0) / reps * 1e6
        anchor = np.array([0.6, 0.4])
        t0 = time.perf_counter()
        for _ in range(reps):
            maximise_weighted_mixture(buf_l, w, anchor, 0.02, iters=prm.em_iters, tol=prm.em_tol)
        te = (time.perf_counter() - t0) / reps * 1e6
        print(f"{label:28s} parts: weights {tw:.1f} us, EM estimate {te:.1f} us (cold, fixed anchor)")
    print()


def section_timing_joint() -> None:
    print("== timing: one rb-path update (path solve), window full ==")
    ev = generate_evidence("usv_s2", np.random.default_rng(0), n_steps=600)
    for window in (20, 50):
        for label in ("defaults",):
            est = RBPath(window=window)
            est.reset([0.5, 0.5])
            for i in range(window):
                est.update(float(ev.t[i]), ev.likelihood[i], float(ev.z[i]))
            times, cpu = [], []
            for i in range(window, ev.t.size):
                t0 = time.perf_counter()
                c0 = time.thread_time()
                est.update(float(ev.t[i]), ev.likelihood[i], float(ev.z[i]))
                cpu.append(time.thread_time() - c0)
                times.append(time.perf_counter() - t0)
            tt = np.array(times) * 1e6
            tc = np.array(cpu) * 1e6
            print(f"window={window:3d} {label:14s} wall median {np.median(tt):7.1f} us p90 {np.percentile(tt, 90):8.1f} us"
                  f" | CPU (thread) median {np.median(tc):7.1f} us p90 {np.percentile(tc, 90):7.1f} us"
                  f" max {tc.max():7.1f} us (n={tt.size})")
    print()


def section_table(evs: dict) -> dict:
    print(f"== MAE per estimator (shipped defaults), mean +- 95% CI over {len(next(iter(evs.values())))} seeds ==")
    prm = MPSEParams()
    print("MPSE defaults:", {k: v for k, v in asdict(prm).items() if k != "delta_max"},
          "; delta_max per scenario:", {k: v.delta_max for k, v in SCENARIOS.items()})
    res = {name: run_all(evs, name) for name in MPSES + BASELINES}
    print(f"{'scenario':>9} {'noise':>5} " + " ".join(f"{n:>15}" for n in res))
    for sc in SCENARIOS:
        for so in NOISES:
            cells = " ".join(f"{res[n][(sc, so)].mean():7.3f}+-{ci95(res[n][(sc, so)]):5.3f}" for n in res)
            print(f"{sc:>9} {int(so):>4}d {cells}")
    others = ("rb-path",) + BASELINES
    print("\npaired difference mpse - other (negative = mpse better), mean +- 95% CI:")
    print(f"{'scenario':>9} {'noise':>5} " + " ".join(f"{n:>15}" for n in others))
    for sc in SCENARIOS:
        for so in NOISES:
            cells = []
            for n in others:
                d = res["mpse"][(sc, so)] - res[n][(sc, so)]
                mark = "*" if abs(d.mean()) > ci95(d) else " "
                cells.append(f"{d.mean():+7.3f}+-{ci95(d):5.3f}{mark}")
            print(f"{sc:>9} {int(so):>4}d " + " ".join(cells))
    print("(* = the CI excludes 0)\n")
    print(header())
    for n, r in res.items():
        print(row(n, r))
    print()
    return res


def section_variants(evs: dict) -> None:
    print("== mpse variants (mean MAE) ==")
    d = MPSEParams()
    blocks: list[tuple[str, list[tuple[str, dict]]]] = []
    one = [("shipped defaults", {})]
    for w in (10, 20, 40, 75):
        one.append((f"window={w}", {"window": w}))
    for eps in (0.5, 2.0, 8.0):
        one.append((f"eps={eps}", {"eps": eps}))
    for wa, wr, wd in ((0, 0, 0), (1, 0, 0), (0, 0, 1), (0.5, 1, 0), (0, 1, 0.5), (0.5, 1, 0.5), (1, 1, 1)):
        one.append((f"w=({wa},{wr},{wd})", {"w_a": wa, "w_r": wr, "w_d": wd}))
    for warm in (0, 5, 10):
        one.append((f"warmup={warm}", {"warmup": warm}))
    for ps in (0.0, 2.0, 5.0):
        one.append((f"prior_strength={ps}", {"prior_strength": ps}))
    one.append(("warmup=0, prior_strength=0 (paper's scheme)", {"warmup": 0, "prior_strength": 0.0}))
    one.append(("method=newton (exact optimum, k=2)", {"method": "newton"}))
    one.append(("em_iters=3", {"em_iters": 3}))
    blocks.append(("one setting changed from the shipped defaults", one))
    full = {"w_a": 1.0, "w_r": 1.0, "w_d": 1.0}
    paper = []
    for neg in ("clip", "abs", "shift"):
        paper.append((f"negative={neg}", {**full, "negative": neg}))
    for norm in ("sum", "max", "none"):
        paper.append((f"normalise={norm}", {**full, "normalise": norm}))
    paper.append(("normalise=none, eps=1e-3 (raw, paper-like)", {**full, "normalise": "none", "eps": 1e-3}))
    paper.append(("window=75, w=(0.5,1,0.5), eps=0.5", {"window": 75, "w_a": 0.5, "w_r": 1.0, "w_d": 0.5,
                                                        "eps": 0.5}))
    blocks.append(("all three paper scores, w=(1,1,1), other settings shipped", paper))
    del d
    for title, variants in blocks:
        print(f"-- {title}")
        print(header())
        for label, kw in variants:
            print(row(label, run_all(evs, "mpse", **kw)), flush=True)
    print()


def section_controls(seeds: range) -> None:
    print("== control schedules (never used for selection): mean MAE +- 95% CI ==")
    names = MPSES + BASELINES
    print(f"{'scenario':>11} {'noise':>5} " + " ".join(f"{n:>15}" for n in names))
    for sc, scen in CONTROL_SCENARIOS.items():
        for so in NOISES:
            evs = [generate_evidence(sc, np.random.default_rng(10_000 * s + 17), sigma_obs=so * DEG) for s in seeds]
            cells = []
            for n in names:
                est = make_estimator(n, scen.delta_max)
                x = np.array([mae(run_estimator(est, ev), ev.T) for ev in evs])
                cells.append(f"{x.mean():7.3f}+-{ci95(x):5.3f}")
            print(f"{sc:>11} {int(so):>4}d " + " ".join(cells))
    print()


def _grid_job(args: tuple[dict, dict, str]) -> tuple[dict, dict]:
    evs, kw, name = args
    return kw, run_all(evs, name, **kw)


def section_grid_joint(evs: dict, jobs: int) -> None:
    print("== rb-path window (tuning seeds), by mean MAE over the ten cells ==")
    grid = [{"window": w} for w in (10, 20, 40, 75)]
    with Pool(jobs) as pool:
        results = pool.map(_grid_job, [(evs, kw, "rb-path") for kw in grid], chunksize=1)
    scored = [(np.mean([v.mean() for v in res.values()]), kw, res) for kw, res in results]
    scored.sort(key=lambda s: s[0])
    print(header())
    for _, kw, res in scored:
        print(row(" ".join(f"{k}={v}" for k, v in kw.items()), res))
    print()


def section_grid(evs: dict, jobs: int) -> None:
    print("== mpse grid on synthetic evidence (tuning seeds), best 25 by mean MAE over all ten cells ==")
    grid = []
    for window, (wa, wr, wd), eps, warm, ps in itertools.product(
        (20, 40, 75), itertools.product((0, 0.5, 1), (0, 0.5, 1), (0, 0.5, 1)), (0.5, 2.0, 8.0), (0, 5), (2.0, 5.0)
    ):
        if wr == 0 and eps != 2.0:
            continue
        grid.append({"window": window, "w_a": wa, "w_r": wr, "w_d": wd, "eps": eps,
                     "warmup": warm, "prior_strength": ps})
    with Pool(jobs) as pool:
        results = pool.map(_grid_job, [(evs, kw, "mpse") for kw in grid], chunksize=8)
    scored = [(np.mean([v.mean() for v in res.values()]), kw, res) for kw, res in results]
    scored.sort(key=lambda s: s[0])
    print(header())
    for _, kw, res in scored[:25]:
        print(row(" ".join(f"{k}={v}" for k, v in kw.items()), res))
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40, help="seeds for table and variants (>= 20)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes for the grid")
    ap.add_argument("--sections", default="timing,table,variants,controls",
                    help="comma list: timing,table,variants,controls,grid,gridjoint")
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    if "timing" in sections:
        section_timing()
        section_timing_joint()
    if sections & {"table", "variants"}:
        evs = evidence(range(100, 100 + args.seeds))
        if "table" in sections:
            section_table(evs)
        if "variants" in sections:
            section_variants(evs)
    if "controls" in sections:
        section_controls(range(100, 100 + args.seeds))
    if "grid" in sections:
        section_grid(evidence(range(20)), args.jobs)
    if "gridjoint" in sections:
        section_grid_joint(evidence(range(20)), args.jobs)


if __name__ == "__main__":
    main()
