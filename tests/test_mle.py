"""The exact constrained weighted MLE: KKT conditions, CVXOPT reference, edge cases, errors, OSQP path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tvpomdp_hil.estimation import (
    EstimationInputError,
    constrained_weighted_mle,
    constrained_weighted_mle_kkt,
    coupled_weighted_mle_osqp,
    log_likelihood,
    mle2,
)
from tvpomdp_hil.estimation.mle import _fast_small, _solve_general

cvxopt = pytest.importorskip("cvxopt")
from cvxopt import matrix, solvers, spdiag  # noqa: E402

solvers.options.update({"show_progress": False, "abstol": 1e-11, "reltol": 1e-11, "feastol": 1e-11,
                        "maxiters": 200})


# --------------------------------------------------------------------------------------------------
# reference formulation (CVXOPT's nonlinear convex solver, as the paper used)
# --------------------------------------------------------------------------------------------------


def cvxopt_mle(c: np.ndarray, q: np.ndarray, delta: float) -> np.ndarray:
    """min -sum c log p  s.t.  1'p = 1,  max(0, q - delta) <= p <= min(1, q + delta)."""
    k = c.size
    lo = np.maximum(q - delta, 0.0)
    hi = np.minimum(q + delta, 1.0)
    pos = c > 0

    def F(x=None, z=None):  # noqa: N802 (cvxopt's calling convention)
        if x is None:
            return 0, matrix(np.full(k, 1.0 / k))
        xa = np.array(x).ravel()
        if np.any(xa[pos] <= 0.0):  # the domain only involves counted outcomes
            return None
        xa = np.where(pos, xa, 1.0)
        f = -float(np.dot(c, np.log(xa)))
        df = matrix(-(c / xa)).T
        if z is None:
            return f, df
        h = spdiag(matrix(z[0] * c / xa**2))
        return f, df, h

    G = matrix(np.vstack([np.eye(k), -np.eye(k)]))
    h = matrix(np.concatenate([hi, -lo]))
    A = matrix(np.ones((1, k)))
    b = matrix(1.0)
    sol = solvers.cp(F, G=G, h=h, A=A, b=b)
    x = np.array(sol["x"]).ravel()
    feasible = bool(np.all(x >= lo - 1e-9) and np.all(x <= hi + 1e-9) and abs(x.sum() - 1) <= 1e-9)
    return x, sol["status"] == "optimal" and feasible


def cvxopt_coupled(c: np.ndarray, q: np.ndarray, delta: float, shared_l1: float) -> np.ndarray:
    """Rows coupled by one shared L1 budget: variables [p, s], s >= |p - q|, sum s <= budget."""
    m, k = c.shape
    n = m * k
    cf, qf = c.ravel(), q.ravel()
    lo = np.maximum(qf - delta, 0.0)
    hi = np.minimum(qf + delta, 1.0)

    def F(x=None, z=None):  # noqa: N802
        if x is None:
            x0 = np.concatenate([np.full(n, 1.0 / k), np.full(n, 0.5)])
            return 0, matrix(x0)
        xa = np.array(x).ravel()
        p = xa[:n]
        if np.any(p[cf > 0] <= 0.0):
            return None
        p = np.where(cf > 0, p, 1.0)
        f = -float(np.dot(cf, np.log(p)))
        grad = np.concatenate([-(cf / p), np.zeros(n)])
        if z is None:
            return f, matrix(grad).T
        hd = np.concatenate([z[0] * cf / p**2, np.zeros(n)])
        return f, matrix(grad).T, spdiag(matrix(hd))

    eye, zer = np.eye(n), np.zeros((n, n))
    G = np.vstack([
        np.hstack([eye, zer]), np.hstack([-eye, zer]),  # box
        np.hstack([eye, -eye]), np.hstack([-eye, -eye]),  # s >= |p - q|
        np.hstack([np.zeros((1, n)), np.ones((1, n))]),  # shared budget
    ])
    h = np.concatenate([hi, -lo, qf, -qf, [shared_l1]])
    A = np.hstack([np.kron(np.eye(m), np.ones((1, k))), np.zeros((m, n))])
    sol = solvers.cp(F, G=matrix(G), h=matrix(h), A=matrix(A), b=matrix(np.ones(m)))
    return np.array(sol["x"]).ravel()[:n].reshape(m, k)


# --------------------------------------------------------------------------------------------------
# strategies and the KKT checker
# --------------------------------------------------------------------------------------------------

count_value = st.one_of(st.just(0.0), st.floats(0.01, 10.0))
deltas = st.one_of(st.sampled_from([0.0, 1e-3, 0.01, 0.05, 0.2, 0.5, 1.0, 3.0]), st.floats(1e-4, 1.2))


@st.composite
def instances(draw, k_min: int = 2, k_max: int = 8, positive_delta: bool = False):
    k = draw(st.integers(k_min, k_max))
    c = np.array(draw(st.lists(count_value, min_size=k, max_size=k)))
    w = np.array(draw(st.lists(st.one_of(st.just(0.0), st.floats(0.01, 1.0)), min_size=k, max_size=k)))
    if w.sum() <= 0:
        w[draw(st.integers(0, k - 1))] = 1.0
    q = w / w.sum()
    d = draw(st.floats(1e-3, 1.2) if positive_delta else deltas)
    return c, q, d


def assert_kkt(c: np.ndarray, q: np.ndarray, d: float, tol: float = 1e-9) -> None:
    sol = constrained_weighted_mle_kkt(c, q, d)
    p, lam = sol.p, sol.lam
    lo = np.maximum(q - d, 0.0)
    hi = np.minimum(q + d, 1.0)
    # primal feasibility
    assert abs(p.sum() - 1.0) <= 1e-12
    assert np.all(p >= lo - 1e-12) and np.all(p <= hi + 1e-12)
    if d == 0.0 or not np.any(c > 0):
        np.testing.assert_allclose(p, q, atol=1e-15)
        return
    assert lam >= 0.0
    counted = c > 0
    assert np.all(p[counted] > 0.0), "a counted outcome got probability 0"
    # stationarity:  grad_j - lam + alpha_j - beta_j = 0,  grad_j = c_j / p_j (0 if uncounted)
    grad = np.where(counted, c / np.where(counted, p, 1.0), 0.0)
    r = grad - lam  # = beta - alpha
    scale = max(1.0, lam, float(grad.max()))
    at_lo = p <= lo + tol
    at_hi = p >= hi - tol
    alpha = np.where(at_lo & ~at_hi, np.maximum(-r, 0.0), 0.0)
    beta = np.where(at_hi, np.maximum(r, 0.0), 0.0)
    # dual feasibility: the residual sign matches the active bound
    assert np.all(r[~at_lo & ~at_hi] ** 2 <= (tol * scale) ** 2), "free outcome off c/p = lam"
    assert np.all(r[at_lo & ~at_hi] <= tol * scale), "lower bound with the wrong multiplier sign"
    assert np.all(r[at_hi & ~at_lo] >= -tol * scale), "upper bound with the wrong multiplier sign"
    np.testing.assert_allclose(r - beta + alpha, 0.0, atol=tol * scale)
    # complementary slackness
    assert np.all(alpha * (p - lo) <= tol * scale)
    assert np.all(beta * (hi - p) <= tol * scale)
    if sol.saturated:
        np.testing.assert_allclose(p[counted], hi[counted], atol=1e-15)
        # closest to previous: uncounted outcomes strictly inside their box move by one common tau
        inside = ~counted & (p > lo + 1e-12) & (p < hi - 1e-12)
        shifts = (p - q)[inside]
        if shifts.size > 1:
            assert np.ptp(shifts) <= 1e-12


# --------------------------------------------------------------------------------------------------
# properties
# --------------------------------------------------------------------------------------------------


@settings(max_examples=250, deadline=None)
@given(instances(k_max=10))
def test_kkt_conditions_hold(inst) -> None:
    assert_kkt(*inst)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(instances(k_max=8, positive_delta=True))
def test_matches_cvxopt_optimum(inst) -> None:
    c, q, d = inst
    if not np.any(c > 0):
        return
    p = constrained_weighted_mle(c, q, d)
    ref, ok = cvxopt_mle(c, q, d)
    assume(ok)  # CVXOPT itself fails on some degenerate boxes (counted outcome with a box of 2e-3 at 0)
    f, fref = log_likelihood(c, p), log_likelihood(c, np.clip(ref, 1e-300, None))
    assert f >= fref - 1e-6, (f, fref)
    assert abs(f - fref) <= 1e-6, (f, fref)


def test_cvxopt_reference_agrees_on_saturated_instances() -> None:
    rng = np.random.default_rng(7)
    n_sat = 0
    for _ in range(60):
        k = int(rng.integers(3, 9))
        c = rng.random(k) * (rng.random(k) < 0.4)
        c[0] = 1.0 + rng.random()
        q = rng.dirichlet(np.ones(k))
        d = float(rng.choice([0.005, 0.02, 0.05]))
        sol = constrained_weighted_mle_kkt(c, q, d)
        n_sat += sol.saturated
        ref, ok = cvxopt_mle(c, q, d)
        assert ok
        assert abs(log_likelihood(c, sol.p) - log_likelihood(c, ref)) <= 1e-6
    assert n_sat >= 10  # the saturation branch was really exercised


@settings(max_examples=200, deadline=None)
@given(instances(k_min=2, k_max=2))
def test_k2_fast_path_equals_general_path(inst) -> None:
    c, q, d = inst
    fast = constrained_weighted_mle(c, q, d)
    if d > 0 and c.sum() > 0:
        np.testing.assert_allclose(fast, _solve_general(c, q.copy(), d).p, atol=1e-14)
    np.testing.assert_allclose(fast[0], mle2(c[0], c[1], q[0], d), atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(instances(k_min=3, k_max=24))
def test_pure_python_small_k_path_equals_numpy_path(inst) -> None:
    c, q, d = inst
    fast = _fast_small(c, q, d)
    ref = constrained_weighted_mle_kkt(c, q, d)
    assert fast is not None
    np.testing.assert_allclose(fast.p, ref.p, atol=1e-13)
    np.testing.assert_allclose(constrained_weighted_mle(c, q, d), ref.p, atol=1e-13)


@settings(max_examples=100, deadline=None)
@given(instances(k_max=6), st.floats(0.1, 1e6))
def test_scale_invariance(inst, kappa) -> None:
    c, q, d = inst
    np.testing.assert_allclose(constrained_weighted_mle(kappa * c, q, d), constrained_weighted_mle(c, q, d),
                               atol=1e-12)


# --------------------------------------------------------------------------------------------------
# edge cases
# --------------------------------------------------------------------------------------------------


def test_unconstrained_interior() -> None:
    np.testing.assert_allclose(constrained_weighted_mle([3, 2, 5], [0.3, 0.2, 0.5], 0.1), [0.3, 0.2, 0.5])


def test_delta_ge_one_is_plain_mle() -> None:
    c = np.array([3.0, 1.0, 0.0, 4.0])
    for d in (1.0, 5.0, math.inf):
        np.testing.assert_allclose(constrained_weighted_mle(c, [0.25] * 4, d), c / c.sum())


def test_delta_zero_returns_previous() -> None:
    q = np.array([0.2, 0.3, 0.5])
    np.testing.assert_array_equal(constrained_weighted_mle([10, 0, 0], q, 0.0), q)
    np.testing.assert_array_equal(constrained_weighted_mle([10, 0], [0.4, 0.6], 0.0), [0.4, 0.6])


def test_all_zero_counts_returns_previous() -> None:
    q = np.array([0.1, 0.6, 0.3])
    out = constrained_weighted_mle([0, 0, 0], q, 0.2)
    np.testing.assert_array_equal(out, q)
    assert out is not q


def test_zero_count_goes_to_lower_bound() -> None:
    p = constrained_weighted_mle([1.0, 1.0, 0.0], [0.3, 0.3, 0.4], 0.05)
    np.testing.assert_allclose(p, [0.325, 0.325, 0.35])


def test_box_clipped_at_zero_and_one() -> None:
    # the count on an outcome with previous 0 can only raise it to delta
    np.testing.assert_allclose(constrained_weighted_mle([0.0, 5.0, 0.0], [0.5, 0.0, 0.5], 0.05),
                               [0.475, 0.05, 0.475])
    # previous already at 1: the box is [1 - delta, 1]
    np.testing.assert_allclose(constrained_weighted_mle([1.0, 0.0], [1.0, 0.0], 0.1), [1.0, 0.0])
    np.testing.assert_allclose(constrained_weighted_mle([0.0, 1.0], [1.0, 0.0], 0.1), [0.9, 0.1])


def test_saturation_returns_closest_optimum_to_previous() -> None:
    # the counted outcome 0 can reach only 0.55; the uncounted share 0.45 as clip(q + tau, lo, hi)
    q = np.array([0.5, 0.2, 0.2, 0.1])
    sol = constrained_weighted_mle_kkt([1.0, 0.0, 0.0, 0.0], q, 0.05)
    assert sol.saturated
    np.testing.assert_allclose(sol.p, [0.55, 0.2 - 0.05 / 3, 0.2 - 0.05 / 3, 0.1 - 0.05 / 3], atol=1e-12)
    # a lower bound binds: q = (.5, .3, .02, .18), delta .1 -> outcome 2 stops at 0
    q = np.array([0.5, 0.3, 0.02, 0.18])
    sol = constrained_weighted_mle_kkt([1.0, 0.0, 0.0, 0.0], q, 0.1)
    assert sol.saturated
    np.testing.assert_allclose(sol.p, [0.6, 0.26, 0.0, 0.14], atol=1e-12)  # tau = -0.04
    q = np.array([0.4, 0.3, 0.3])
    sol = constrained_weighted_mle_kkt([2.0, 0.0, 0.0], q, 0.1)
    assert sol.saturated
    np.testing.assert_allclose(sol.p, [0.5, 0.25, 0.25])


def test_counts_on_a_zero_box_are_ignored() -> None:
    # previous 0 and delta 0 would make any counted outcome impossible; delta 0 returns previous
    np.testing.assert_array_equal(constrained_weighted_mle([1, 1, 1], [0.5, 0.5, 0.0], 0.0), [0.5, 0.5, 0.0])


def test_previous_within_tolerance_is_renormalised() -> None:
    p = constrained_weighted_mle([1.0, 1.0, 1.0], [0.2, 0.3, 0.5 + 1e-9], 0.0)
    assert abs(p.sum() - 1.0) <= 1e-15


# --------------------------------------------------------------------------------------------------
# errors name the argument
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("counts", "previous", "delta", "name"),
    [
        ([1.0, math.nan], [0.5, 0.5], 0.1, "counts"),
        ([1.0, math.inf], [0.5, 0.5], 0.1, "counts"),
        ([1.0, -1.0], [0.5, 0.5], 0.1, "counts"),
        ([1.0, -1.0, 2.0], [0.3, 0.3, 0.4], 0.1, "counts"),
        ([1.0], [1.0], 0.1, "counts"),
        ([[1.0, 2.0]], [0.5, 0.5], 0.1, "counts"),
        ("ab", [0.5, 0.5], 0.1, "counts"),
        ([1.0, 2.0], [0.5, math.nan], 0.1, "previous"),
        ([1.0, 2.0], [0.5, math.inf], 0.1, "previous"),
        ([1.0, 2.0], [0.6, 0.6], 0.1, "previous"),
        ([1.0, 2.0, 3.0], [1.2, -0.2, 0.0], 0.1, "previous"),
        ([1.0, 2.0], [0.3, 0.3, 0.4], 0.1, "previous"),
        ([1.0, 2.0, 3.0], [0.5, 0.5], 0.1, "previous"),
        ([1.0, 2.0], [0.5, 0.5], -0.1, "delta"),
        ([1.0, 2.0], [0.5, 0.5], math.nan, "delta"),
        ([1.0, 2.0, 3.0], [0.2, 0.3, 0.5], -1e-9, "delta"),
        ([1.0, 2.0], [0.5, 0.5], "x", "delta"),
    ],
)
def test_invalid_input_names_argument(counts, previous, delta, name) -> None:
    with pytest.raises(ValueError, match=name) as info:
        constrained_weighted_mle(counts, previous, delta)
    assert isinstance(info.value, EstimationInputError)
    with pytest.raises(ValueError, match=name):
        constrained_weighted_mle_kkt(counts, previous, delta)


# --------------------------------------------------------------------------------------------------
# OSQP path
# --------------------------------------------------------------------------------------------------


def test_osqp_matches_exact_on_separable_problems() -> None:
    rng = np.random.default_rng(3)
    for _ in range(40):
        k = int(rng.integers(2, 10))
        c = rng.integers(0, 4, k) * rng.random(k)
        q = rng.dirichlet(np.ones(k) * 0.7)
        d = float(rng.choice([0.005, 0.05, 0.2, 0.6]))
        exact = constrained_weighted_mle(c, q, d)
        sol = coupled_weighted_mle_osqp(c, q, d)
        assert sol.converged
        assert sol.max_violation <= 1e-8
        assert abs(sol.objective - log_likelihood(c, exact)) <= 1e-7


def test_osqp_several_rows_without_coupling_equal_rowwise_exact() -> None:
    rng = np.random.default_rng(4)
    c = rng.random((4, 3)) * 5
    q = rng.dirichlet(np.ones(3), size=4)
    sol = coupled_weighted_mle_osqp(c, q, 0.05)
    exact = np.vstack([constrained_weighted_mle(c[r], q[r], 0.05) for r in range(4)])
    np.testing.assert_allclose(sol.p, exact, atol=1e-6)


def test_osqp_shared_l1_budget_matches_cvxopt() -> None:
    rng = np.random.default_rng(5)
    for _ in range(5):
        c = rng.random((2, 3)) * 5
        q = rng.dirichlet(np.ones(3) * 2, size=2)
        budget = 0.05
        sol = coupled_weighted_mle_osqp(c, q, 0.2, shared_l1=budget)
        ref = cvxopt_coupled(c, q, 0.2, budget)
        assert sol.converged
        assert np.abs(sol.p - q).sum() <= budget + 1e-7
        assert abs(sol.objective - log_likelihood(c.ravel(), ref.ravel())) <= 1e-6
        # the budget really binds: the uncoupled optimum moves further
        free = np.vstack([constrained_weighted_mle(c[r], q[r], 0.2) for r in range(2)])
        assert np.abs(free - q).sum() > budget


def test_osqp_row_l1_ball() -> None:
    c = np.array([[5.0, 1.0, 0.0]])
    q = np.array([[0.2, 0.4, 0.4]])
    sol = coupled_weighted_mle_osqp(c, q, 1.0, row_l1=0.2)
    # mass 0.1 moves into outcome 0; it comes from the uncounted outcome 2
    np.testing.assert_allclose(sol.p[0], [0.3, 0.4, 0.3], atol=1e-6)


def test_osqp_invalid_inputs_name_argument() -> None:
    with pytest.raises(ValueError, match="previous"):
        coupled_weighted_mle_osqp(np.ones((2, 3)), np.ones((3, 3)) / 3, 0.1)
    with pytest.raises(ValueError, match="shared_l1"):
        coupled_weighted_mle_osqp(np.ones((2, 3)), np.ones((2, 3)) / 3, 0.1, shared_l1=-1.0)
    with pytest.raises(ValueError, match="counts"):
        coupled_weighted_mle_osqp(-np.ones((2, 3)), np.ones((2, 3)) / 3, 0.1)
