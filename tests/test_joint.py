"""Joint rate-bounded path MLE (k = 2): optimum against CVXOPT, edge cases, and the ``rb-path`` estimator."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tvpomdp_hil.estimation import (
    EstimationInputError,
    RBPath,
    joint_path_mle2,
    make_estimator,
    maximise_weighted_mixture,
    path_objective,
)
from tvpomdp_hil.estimation.synthetic import generate_evidence, run_estimator

cvxopt = pytest.importorskip("cvxopt")


def cvxopt_path(a, b, w, d, c0, c1) -> np.ndarray:
    """Reference optimum by CVXOPT's convex solver (``solvers.cp``), tight tolerances."""
    from cvxopt import matrix, solvers, spmatrix

    n = a.size
    e = a - b

    def F(x=None, z=None):  # noqa: N802 - CVXOPT's name
        if x is None:
            return 0, matrix(0.5, (n, 1))
        xv = np.array(x).ravel()
        if np.any(xv <= 0.0) or np.any(xv >= 1.0):
            return None
        m = b + xv * e
        f = -(np.sum(w * np.log(m)) + np.sum(c0 * np.log(xv)) + np.sum(c1 * np.log(1.0 - xv)))
        g = -(w * e / m + c0 / xv - c1 / (1.0 - xv))
        if z is None:
            return f, matrix(g, (1, n))
        hd = w * e * e / (m * m) + c0 / xv**2 + c1 / (1.0 - xv) ** 2
        return f, matrix(g, (1, n)), z[0] * spmatrix(hd.tolist(), range(n), range(n))

    rows, cols, vals, h = [], [], [], []
    r = 0
    for i in range(n - 1):
        rows += [r, r, r + 1, r + 1]
        cols += [i + 1, i, i + 1, i]
        vals += [1.0, -1.0, -1.0, 1.0]
        h += [float(d[i]), float(d[i])]
        r += 2
    for i in range(n):
        rows += [r, r + 1]
        cols += [i, i]
        vals += [-1.0, 1.0]
        h += [0.0, 1.0]
        r += 2
    G, hm = spmatrix(vals, rows, cols, (r, n)), matrix(h)
    for tol in (1e-12, 1e-10):  # the tightest tolerance CVXOPT certifies
        opts = {"show_progress": False, "abstol": tol, "reltol": tol, "feastol": tol, "maxiters": 300}
        sol = solvers.cp(F, G=G, h=hm, options=opts)
        if sol["status"] == "optimal":
            break
    assert sol["status"] == "optimal"
    return np.array(sol["x"]).ravel()


def random_instance(rng: np.random.Generator, n: int):
    T = np.clip(np.cumsum(rng.normal(0.0, 0.05, n)) + rng.uniform(0.2, 0.8), 0.0, 1.0)
    dev = rng.random(n) > T
    noise = rng.normal(0.0, 1.0, n)
    a = np.exp(-0.5 * (noise + 3.0 * dev) ** 2)
    b = 0.7 * np.exp(-0.5 * (noise + 3.0 * dev - 3.0) ** 2)
    top = np.maximum(a, b)
    return a / top, b / top


@pytest.mark.parametrize("seed", range(40))
def test_optimum_matches_cvxopt(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    a, b = random_instance(rng, n)
    w = rng.random(n)
    d = rng.choice([0.0, 0.005, 0.02, 0.05, 0.2, 1.0]) * rng.uniform(0.5, 1.5, n - 1)
    c = float(rng.choice([0.0, 0.05, 0.5]))
    c0 = np.full(n, c)
    c1 = np.full(n, c * rng.uniform(0.2, 2.0))
    ours = joint_path_mle2(a, b, w, d, c0=c0, c1=c1)
    ref = cvxopt_path(a, b, w, d, c0, c1)
    assert np.abs(ours.x - ref).max() <= 1e-6
    assert path_objective(a, b, w, ours.x, c0, c1) >= path_objective(a, b, w, np.clip(ref, 0, 1), c0, c1) - 1e-9
    # feasible
    assert np.all(np.abs(np.diff(ours.x)) <= d + 1e-9) and np.all((ours.x >= 0.0) & (ours.x <= 1.0))


@pytest.mark.parametrize("seed", range(10))
def test_zero_rate_is_the_weighted_window_mle(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(2, 50))
    a, b = random_instance(rng, n)
    w = rng.random(n)
    sol = joint_path_mle2(a, b, w, 0.0, c0=0.02 * w, c1=0.03 * w)
    assert np.ptp(sol.x) <= 1e-7
    ref = maximise_weighted_mixture(np.column_stack((a, b)), w, np.array([0.5, 0.5]), math.inf,
                                    pseudo_counts=np.array([0.02, 0.03]) * w.sum(), method="newton",
                                    iters=200, tol=1e-14)
    assert sol.x[-1] == pytest.approx(ref[0], abs=1e-6)


def test_unit_rate_gives_independent_per_step_mles() -> None:
    rng = np.random.default_rng(7)
    n = 30
    a, b = random_instance(rng, n)
    w = rng.uniform(0.5, 2.0, n)
    c0, c1 = 0.3, 0.2
    sol = joint_path_mle2(a, b, w, 1.0, c0=c0, c1=c1)
    for i in range(n):
        ref = maximise_weighted_mixture(np.array([[a[i], b[i]]]), np.array([w[i]]), np.array([0.5, 0.5]), math.inf,
                                        pseudo_counts=np.array([c0, c1]), method="newton", iters=200, tol=1e-14)
        assert sol.x[i] == pytest.approx(ref[0], abs=1e-6)
    # and without pseudo-counts each step sits on the vertex its likelihood favours
    sol = joint_path_mle2(a, b, w, 5.0)
    np.testing.assert_allclose(sol.x, (a > b).astype(float), atol=1e-6)


def test_uninformative_evidence_returns_the_reference() -> None:
    n = 20
    ref = np.clip(0.3 + 0.01 * np.arange(n), 0.0, 1.0)
    sol = joint_path_mle2(np.ones(n), np.ones(n), np.ones(n), 0.02, x_ref=ref)
    np.testing.assert_allclose(sol.x, ref, atol=1e-6)
    # with pseudo-counts the prior decides
    sol = joint_path_mle2(np.ones(n), np.ones(n), np.ones(n), 0.02, c0=0.6, c1=0.4)
    np.testing.assert_allclose(sol.x, 0.6, atol=1e-6)
    # zero weights: the same
    sol = joint_path_mle2(np.array([1.0, 0.1]), np.array([0.1, 1.0]), np.zeros(2), 0.1, c0=1.0, c1=1.0)
    np.testing.assert_allclose(sol.x, 0.5, atol=1e-6)


def test_single_step_and_vertices() -> None:
    assert joint_path_mle2([1.0], [0.0], [0.7], []).x[0] == pytest.approx(1.0, abs=1e-9)
    assert joint_path_mle2([0.0], [1.0], [0.7], []).x[0] == pytest.approx(0.0, abs=1e-9)
    # one-hot evidence on a rising path with a binding rate
    a = np.array([0.0] * 5 + [1.0] * 5)
    sol = joint_path_mle2(a, 1.0 - a, np.ones(10), 0.1)
    assert np.all(np.abs(np.diff(sol.x)) <= 0.1 + 1e-9)
    assert sol.x[-1] > sol.x[0]


def test_input_errors() -> None:
    with pytest.raises(EstimationInputError, match="same length"):
        joint_path_mle2([1.0, 0.5], [0.5], [1.0, 1.0], 0.1)
    with pytest.raises(EstimationInputError, match="w must"):
        joint_path_mle2([1.0], [0.5], [-1.0], [])
    with pytest.raises(EstimationInputError, match="d must"):
        joint_path_mle2([1.0, 1.0], [0.5, 0.5], [1.0, 1.0], -0.1)
    with pytest.raises(EstimationInputError, match="not both 0"):
        joint_path_mle2([0.0], [0.0], [1.0], [])


# --------------------------------------------------------------------------------------------------
# rb-path: the estimator built on the path MLE
# --------------------------------------------------------------------------------------------------


def test_rb_path_reports_the_newest_point_of_the_optimal_path() -> None:
    ev = generate_evidence("usv_s2", np.random.default_rng(3), n_steps=40)
    est = make_estimator("rb-path", 0.02)
    assert isinstance(est, RBPath) and est.name == "rb-path"
    out = run_estimator(est, ev)
    path = est.last_path
    assert path.size == est.window
    assert out[-1, 0] == pytest.approx(path[-1], abs=1e-12)
    assert np.all(np.abs(np.diff(path)) <= 0.02 + 1e-9)
    # the same window solved directly: equal weights, pseudo-counts 2 * prior spread over the steps
    lk = ev.likelihood[-path.size :]
    lk = lk / lk.max(axis=1, keepdims=True)
    share = np.full(path.size, 1.0 / path.size)
    ref = cvxopt_path(lk[:, 0], lk[:, 1], np.ones(path.size), np.full(path.size - 1, 0.02), share, share)
    assert np.abs(path - ref).max() <= 1e-5


def test_rb_path_rate_scales_with_skipped_steps() -> None:
    est = RBPath(delta_max=0.05, step_dt=1.0, prior_strength=0.0)
    est.update(0.0, [1.0, 0.0], 1.0)
    est.update(4.0, [0.0, 1.0], 0.0)  # four steps later: the path may fall by 0.2
    # max log x0 + log(1 - x1) with x0 - x1 <= 0.2: x0 = 0.6, x1 = 0.4
    np.testing.assert_allclose(est.last_path, [0.6, 0.4], atol=1e-6)
    est = RBPath(delta_max=0.05, step_dt=None, prior_strength=0.0)
    est.update(0.0, [1.0, 0.0], 1.0)
    est.update(4.0, [0.0, 1.0], 0.0)  # step_dt None: one update is one step
    assert est.last_path[0] - est.last_path[1] == pytest.approx(0.05, abs=1e-6)


def test_rb_path_consecutive_outputs_are_not_rate_bounded() -> None:
    # What separates it from MPSE: the path is refitted every step, so its newest point can jump by
    # far more than delta_max between updates even though each path keeps the bound.
    jumps = []
    for seed in range(5):
        ev = generate_evidence("usv_s2", np.random.default_rng(40 + seed))
        p = run_estimator(make_estimator("rb-path", 0.02), ev)[:, 0]
        jumps.append(np.abs(np.diff(p)).max())
    assert max(jumps) > 3 * 0.02


def test_rb_path_errors() -> None:
    with pytest.raises(EstimationInputError, match="two-outcome"):
        RBPath(prior=[0.5, 0.3, 0.2])
    est = RBPath()
    with pytest.raises(EstimationInputError, match="two-outcome"):
        est.reset([0.5, 0.3, 0.2])
    for kw, field in (({"window": 1}, "window"), ({"delta_max": -0.1}, "delta_max"), ({"step_dt": 0.0}, "step_dt"),
                      ({"tol": 0.0}, "tol"), ({"prior_strength": math.nan}, "prior_strength")):
        with pytest.raises(EstimationInputError, match=field):
            RBPath(**kw)
