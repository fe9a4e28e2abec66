"""Exact KKT solver vs CVXOPT (the paper's solver) vs the OSQP SQP path on the same random instances.

Run:  .venv/bin/python bench/bench_mle.py [--instances 60] [--seed 0]

For k = 2..16 it draws instances (weighted multinomial counts with zeros, Dirichlet ``previous``,
``delta`` from 0.005 to 0.5, so saturation and clipped boxes occur), solves each with all three, and
prints the median time per solve, the speed ratios, and the largest differences in the optimum
(objective ``sum c log p``; and ``max |p - p_ref|`` on instances whose optimum is unique).
Figures, not assertions: the tests check correctness.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from cvxopt import matrix, solvers, spdiag

from tvpomdp_hil.estimation import (
    constrained_weighted_mle,
    constrained_weighted_mle_kkt,
    coupled_weighted_mle_osqp,
    log_likelihood,
    mle2,
)

solvers.options.update({"show_progress": False, "abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10,
                        "maxiters": 200})


def cvxopt_solve(c: np.ndarray, q: np.ndarray, delta: float) -> np.ndarray:
    """The paper's route: CVXOPT ``solvers.cp`` on ``min -sum c log p`` with box and simplex."""
    k = c.size
    lo = np.maximum(q - delta, 0.0)
    hi = np.minimum(q + delta, 1.0)
    pos = c > 0

    def F(x=None, z=None):  # noqa: N802
        if x is None:
            return 0, matrix(np.full(k, 1.0 / k))
        xa = np.array(x).ravel()
        if np.any(xa[pos] <= 0.0):
            return None
        xa = np.where(pos, xa, 1.0)
        f = -float(c @ np.log(xa))
        df = matrix(-(c / xa)).T
        if z is None:
            return f, df
        return f, df, spdiag(matrix(z[0] * c / xa**2))

    G = matrix(np.vstack([np.eye(k), -np.eye(k)]))
    h = matrix(np.concatenate([hi, -lo]))
    sol = solvers.cp(F, G=G, h=h, A=matrix(np.ones((1, k))), b=matrix(1.0))
    return np.array(sol["x"]).ravel()


def draw(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray, float]:
    c = rng.multinomial(int(rng.integers(1, 12)), np.ones(k) / k) * rng.random(k) * 5.0
    if not np.any(c > 0):
        c[int(rng.integers(k))] = 1.0
    q = rng.dirichlet(np.ones(k) * 0.8)
    delta = float(rng.choice([0.005, 0.02, 0.05, 0.2, 0.5]))
    return c, q, delta


def time_call(fn, reps: int) -> float:  # noqa: ANN001
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=60, help="instances per k")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    print(f"{'k':>3} {'exact_us':>9} {'cvxopt_us':>10} {'osqp_us':>9} {'x_cvxopt':>9} {'x_osqp':>8} "
          f"{'df_cvxopt':>10} {'df_osqp':>9} {'dp_cvxopt':>10} {'sat':>4}")
    ratios, dfs, dfo = [], [], []
    for k in range(2, 17):
        te, tc, to = [], [], []
        d_c, d_o, dp_c, n_sat = 0.0, 0.0, 0.0, 0
        for _ in range(args.instances):
            c, q, delta = draw(rng, k)
            sol = constrained_weighted_mle_kkt(c, q, delta)
            n_sat += sol.saturated
            te.append(time_call(lambda c=c, q=q, d=delta: constrained_weighted_mle(c, q, d), 200))
            t0 = time.perf_counter()
            ref = cvxopt_solve(c, q, delta)
            tc.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            osq = coupled_weighted_mle_osqp(c, q, delta).p[0]
            to.append(time.perf_counter() - t0)
            f = log_likelihood(c, sol.p)
            d_c = max(d_c, abs(f - log_likelihood(c, ref)))
            d_o = max(d_o, abs(f - log_likelihood(c, osq)))
            if not sol.saturated:
                dp_c = max(dp_c, float(np.max(np.abs(sol.p - ref))))
        me, mc, mo = (float(np.median(x)) * 1e6 for x in (te, tc, to))
        ratios.append(mc / me)
        dfs.append(d_c)
        dfo.append(d_o)
        print(f"{k:>3} {me:>9.2f} {mc:>10.1f} {mo:>9.1f} {mc / me:>8.0f}x {mo / me:>7.0f}x "
              f"{d_c:>10.1e} {d_o:>9.1e} {dp_c:>10.1e} {n_sat:>4}")
    c2 = np.array([3.0, 1.0])
    q2 = np.array([0.5, 0.5])
    t_vec = time_call(lambda: constrained_weighted_mle(c2, q2, 0.1), 200000) * 1e6
    t_sca = time_call(lambda: mle2(3.0, 1.0, 0.5, 0.1), 200000) * 1e6
    print(f"\nk=2 hot path: constrained_weighted_mle {t_vec:.2f} us (validated, arrays), mle2 {t_sca:.3f} us (scalar)")
    print(f"speed ratio exact vs CVXOPT: min {min(ratios):.0f}x, median {np.median(ratios):.0f}x over k=2..16")
    print(f"largest |objective difference|: CVXOPT {max(dfs):.1e}, OSQP {max(dfo):.1e}")


if __name__ == "__main__":
    main()
