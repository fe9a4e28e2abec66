"""The ablation bench's lower bound on a rate-bounded estimate's MAE (``bench/bench_ablation.py --sections bound``)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_ablation", ROOT / "bench" / "bench_ablation.py")
assert _spec is not None and _spec.loader is not None
ablation = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = ablation  # its dataclasses look their module up
_spec.loader.exec_module(ablation)


def _lp_bound(T: np.ndarray, delta: float, free: int) -> float:
    """The same minimum as a linear programme: x_t, e_t >= |x_t - T_t|, |x_t - x_{t-1}| <= delta after ``free``."""
    n = T.size
    c = np.r_[np.zeros(n), np.ones(n)]
    rows, rhs = [], []
    for t in range(n):
        for sign in (1.0, -1.0):  # sign*(x_t - T_t) - e_t <= 0
            r = np.zeros(2 * n)
            r[t], r[n + t] = sign, -1.0
            rows.append(r)
            rhs.append(sign * T[t])
    for t in range(free + 1, n):
        for sign in (1.0, -1.0):
            r = np.zeros(2 * n)
            r[t], r[t - 1] = sign, -sign
            rows.append(r)
            rhs.append(delta)
    res = linprog(c, A_ub=np.array(rows), b_ub=np.array(rhs), bounds=[(0, 1)] * n + [(0, None)] * n)
    assert res.status == 0
    return float(res.fun) / n


def test_a_truth_within_the_bound_costs_nothing() -> None:
    assert ablation.best_bounded_path_mae(np.full(40, 0.7), 0.02) == pytest.approx(0.0, abs=1e-12)
    ramp = 0.3 + 0.015 * np.arange(40)
    assert ablation.best_bounded_path_mae(ramp, 0.02) < 1e-3  # only the 0.001 grid's rounding


@pytest.mark.parametrize("seed", range(4))
def test_matches_the_linear_programme_on_fast_truths(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T = np.clip(np.cumsum(rng.normal(0.0, 0.08, 30)) + 0.5, 0.0, 1.0).round(3)  # moves ~4x faster than delta
    dp = ablation.best_bounded_path_mae(T, 0.02, free=5)
    assert dp > 0.01  # the truth outruns the bound, so the floor is not zero
    assert dp == pytest.approx(_lp_bound(T, 0.02, free=5), abs=2e-3)


def test_free_updates_only_lower_the_floor() -> None:
    T = np.r_[np.full(10, 0.5), np.full(10, 0.9)]
    assert ablation.best_bounded_path_mae(T, 0.02, free=5) <= ablation.best_bounded_path_mae(T, 0.02, free=0) + 1e-12
    assert ablation.best_bounded_path_mae(T, 0.02, free=12) == pytest.approx(0.0, abs=1e-12)
