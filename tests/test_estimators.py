"""Estimators: interface, determinism, validity, MPSE rate bound, baselines' defining behaviour, EM."""

from __future__ import annotations

import math
import subprocess
import sys
from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from tvpomdp_hil.estimation import (
    BOCPD,
    ESTIMATORS,
    MPSE,
    ClassicalMLE,
    DiscountedMLE,
    Estimator,
    MPSEParams,
    WindowBuffer,
    WindowMLE,
    constrained_weighted_mle,
    make_estimator,
    maximise_weighted_mixture,
    mpse_weights,
    nominal_score,
    weighted_log_likelihood,
)
from tvpomdp_hil.estimation.synthetic import (
    SCENARIOS,
    deviation_likelihood,
    generate_evidence,
    mae,
    nominal_likelihood,
    run_estimator,
)

DEG = math.pi / 180.0
# Estimators that learn from evidence; ``oracle`` reports the simulator's ground truth instead and
# refuses evidence-only use (tvpomdp_hil.estimation.reference has its own tests).
NAMES = sorted(n for n in ESTIMATORS if not getattr(ESTIMATORS[n], "needs_truth", False))


def onehot_stream(rng: np.random.Generator, T: np.ndarray) -> np.ndarray:
    """Fully observed outcomes as one-hot likelihood rows (outcome 0 = nominal with prob T)."""
    nominal = rng.random(T.size) < T
    return np.column_stack((nominal, ~nominal)).astype(float)


def feed(est: Estimator, ell: np.ndarray, dt: float = 0.25) -> np.ndarray:
    out = np.empty((ell.shape[0], est.k))
    for i, row in enumerate(ell):
        out[i] = est.update(i * dt, row, nominal_score(row))
    return out


# --------------------------------------------------------------------------------------------------
# interface, determinism, validity
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_registry_builds_every_estimator(name: str) -> None:
    est = make_estimator(name, delta_max=0.02, prior=[0.5, 0.5])
    assert isinstance(est, Estimator)
    assert est.name == name
    np.testing.assert_array_equal(est.estimate, [0.5, 0.5])


@pytest.mark.parametrize("name", NAMES)
def test_same_evidence_same_estimates_bit_for_bit(name: str) -> None:
    ev = generate_evidence("rover_s3", np.random.default_rng(11))
    ev2 = generate_evidence("rover_s3", np.random.default_rng(11))
    np.testing.assert_array_equal(ev.likelihood, ev2.likelihood)
    a = run_estimator(make_estimator(name, 0.03), ev)
    b = run_estimator(make_estimator(name, 0.03), ev2)
    np.testing.assert_array_equal(a, b)
    # reset restarts from scratch: a reused estimator gives the same again
    est = make_estimator(name, 0.03)
    run_estimator(est, generate_evidence("usv_s1", np.random.default_rng(5)))
    np.testing.assert_array_equal(run_estimator(est, ev), a)


likelihood_rows = st.lists(
    st.tuples(st.floats(0.0, 1e3), st.floats(0.0, 1e3)).filter(lambda r: max(r) > 1e-300),
    min_size=1,
    max_size=60,
)


@settings(max_examples=60, deadline=None)
@given(likelihood_rows, st.sampled_from(NAMES))
def test_estimates_are_probability_vectors(rows, name: str) -> None:
    est = make_estimator(name, 0.05)
    ell = np.array(rows, dtype=float)
    for p in feed(est, ell):
        assert np.all(p >= 0.0) and np.all(p <= 1.0)
        assert abs(p.sum() - 1.0) <= 1e-12


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-6, 1.0), st.floats(1e-6, 1.0), st.floats(1e-6, 1.0)),
                min_size=1, max_size=30))
def test_three_outcomes_work_everywhere(rows) -> None:
    ell = np.array(rows)
    for name in NAMES:
        if name == "rb-path":  # the path solver is for two outcomes: a clear error instead
            with pytest.raises(ValueError, match="two-outcome"):
                make_estimator(name, 0.05, prior=[0.6, 0.3, 0.1])
            continue
        est = make_estimator(name, 0.05, prior=[0.6, 0.3, 0.1])
        for p in feed(est, ell):
            assert abs(p.sum() - 1.0) <= 1e-12 and np.all(p >= 0.0)


def test_update_returns_a_copy_and_estimate_matches() -> None:
    est = MPSE()
    p = est.update(0.0, [1.0, 0.1], 0.9)
    p[0] = -1.0
    assert est.estimate[0] > 0.0


# --------------------------------------------------------------------------------------------------
# MPSE
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("negative", ["clip", "abs", "shift"])
@pytest.mark.parametrize("normalise", ["sum", "max", "none"])
def test_mpse_respects_rate_bound(negative: str, normalise: str) -> None:
    ev = generate_evidence("rover_s3", np.random.default_rng(2), n_steps=120)
    est = MPSE(delta_max=0.02, negative=negative, normalise=normalise, w_a=1.0, w_r=1.0,
               w_d=1.0)
    p = run_estimator(est, ev)
    steps = np.abs(np.diff(np.vstack(([0.5, 0.5], p)), axis=0))
    warm = est.params.warmup  # the first `warmup` updates are unbounded by design
    assert steps[warm:].max() <= 0.02 + 1e-12
    assert steps[warm:].max() >= 0.02 - 1e-12  # the bound is really active on this schedule
    # the paper's scheme (no warm-up) bounds every step, the first one included
    p0 = run_estimator(MPSE(delta_max=0.02, warmup=0, negative=negative, normalise=normalise),
                       ev)
    assert np.abs(np.diff(np.vstack(([0.5, 0.5], p0)), axis=0)).max() <= 0.02 + 1e-12


# One evidence step: likelihood pair (any positive scale, either may be 0) and the gap to the previous
# step in decision steps (0.3 .. 6: several steps may pass without evidence).
evidence_steps = st.lists(
    st.tuples(st.floats(0.0, 1e3), st.floats(0.0, 1e3), st.floats(0.3, 6.0)).filter(lambda r: max(r[:2]) > 1e-300),
    min_size=1,
    max_size=90,
)


@settings(max_examples=150, deadline=None)
@given(evidence_steps, st.sampled_from([0.005, 0.02, 0.03, 0.1]), st.sampled_from([2, 5, 20, 40, 80]),
       st.floats(0.05, 0.95), st.sampled_from([None, 10.0]))
def test_mpse_defaults_keep_the_rate_bound_after_warmup(rows, delta: float, window: int, prior: float,
                                                        step_dt: float | None) -> None:
    # The paper's constraint |T_t - T_{t-1}| <= delta_max per decision step, at the shipped weights,
    # for random likelihoods, random gaps and any window fill (runs shorter and longer than the window).
    est = make_estimator("mpse", delta, prior=[prior, 1.0 - prior], window=window, step_dt=step_dt)
    assert est.params.warmup <= 5
    dt = 10.0 if step_dt is None else step_dt
    t, prev = 0.0, est.estimate[0]
    for i, (a, b, gap) in enumerate(rows):
        t += gap * dt
        p = est.update(t, [a, b], a / (a + b))[0]
        steps = 1 if step_dt is None else max(1, round(gap))
        if i >= est.params.warmup:
            assert abs(p - prev) <= delta * steps + 1e-12, (i, p, prev, steps)
        prev = p


def test_rate_bounded_estimators_take_the_decision_step() -> None:
    from tvpomdp_hil.estimation import takes_step_dt

    assert takes_step_dt("mpse") and takes_step_dt("rb-path")
    assert not any(takes_step_dt(n) for n in ("classical", "window", "discounted", "bocpd", "adwin"))
    assert make_estimator("rb-path", 0.03, step_dt=10.0).step_dt == 10.0
    assert make_estimator("rb-path", 0.03).delta_max == 0.03  # the registry hands delta_max on


def test_mpse_bound_scales_with_skipped_steps() -> None:
    est = MPSE(delta_max=0.02, step_dt=0.5, warmup=0)
    est.update(0.0, [0.0, 1.0], 0.0)
    before = est.estimate[0]
    after = est.update(2.0, [0.0, 1.0], 0.0)[0]  # four decision steps later
    assert before - after == pytest.approx(0.08, abs=1e-12)


def test_mpse_warmup_lifts_the_bound_for_first_updates() -> None:
    est = MPSE(delta_max=0.02, warmup=1, prior_strength=2.0)
    p = est.update(0.0, [1.0, 0.0], 1.0)
    assert p[0] == pytest.approx(2.0 / 3.0)  # (1 pseudo + 1 observed) / (2 pseudo + 1)
    q = est.update(0.25, [1.0, 0.0], 1.0)
    assert q[0] - p[0] <= 0.02 + 1e-12


def paper_acf(z: np.ndarray, lag: int) -> float:
    """rho(k) exactly as the paper writes it (both denominator sums over the whole series)."""
    zb = z.mean()
    num = sum((z[t] - zb) * (z[t - lag] - zb) for t in range(lag, z.size))
    den = math.sqrt(sum((z - zb) ** 2) * sum((z - zb) ** 2))
    return num / den


def test_mpse_weights_follow_the_paper_scores() -> None:
    rng = np.random.default_rng(0)
    z = rng.random(30)
    ts = np.arange(30) * 0.25
    t = ts[-1]
    acf = np.array([paper_acf(z, 29 - i) for i in range(30)])
    raw = dict(normalise="none", w_r=0.0, w_d=0.0, w_a=1.0)
    np.testing.assert_allclose(mpse_weights(t, ts, z, MPSEParams(**raw, negative="abs")), np.abs(acf),
                               atol=1e-12)
    np.testing.assert_allclose(mpse_weights(t, ts, z, MPSEParams(**raw, negative="clip")),
                               np.maximum(acf, 0.0), atol=1e-12)
    np.testing.assert_allclose(mpse_weights(t, ts, z, MPSEParams(**raw, negative="shift")),
                               0.5 * (1.0 + acf), atol=1e-12)
    # recency: age in decision steps, from step_dt, or the number of updates back without it
    rec = mpse_weights(t, ts, z, MPSEParams(normalise="none", w_a=0.0, w_d=0.0, w_r=1.0, eps=0.1, step_dt=0.125))
    np.testing.assert_allclose(rec, 1.0 / ((t - ts) / 0.125 + 0.1))
    rec = mpse_weights(t, ts, z, MPSEParams(normalise="none", w_a=0.0, w_d=0.0, w_r=1.0, eps=0.1))
    np.testing.assert_allclose(rec, 1.0 / (np.arange(29, -1, -1) + 0.1))
    dev = mpse_weights(t, ts, z, MPSEParams(normalise="none", w_a=0.0, w_r=0.0, w_d=1.0))
    np.testing.assert_allclose(dev, np.abs(z - z.mean()))
    # sum-normalised: each term contributes exactly its mixing weight
    w = mpse_weights(t, ts, z, MPSEParams(normalise="sum", w_a=0.0, w_r=0.7, w_d=0.3))
    assert w.sum() == pytest.approx(1.0)
    w = mpse_weights(t, ts, z, MPSEParams(normalise="sum", w_a=2.0, w_r=0.0, w_d=0.0))
    assert w.sum() == pytest.approx(2.0) and np.all(w >= 0.0)


def test_mpse_weights_degenerate_window() -> None:
    w = mpse_weights(1.0, np.array([1.0]), np.array([0.5]), MPSEParams())
    assert w.shape == (1,) and w[0] > 0.0
    w = mpse_weights(1.0, np.array([0.0, 0.5, 1.0]), np.full(3, 0.7), MPSEParams(w_r=0.0, w_d=1.0))
    assert np.all(np.isfinite(w)) and w.sum() > 0.0


def test_mpse_beats_classical_on_drifting_schedule() -> None:
    # USV scenario 2 (T = 1 - t/20, sensor noise 2 deg), seeds 500..519, shipped defaults.
    # Measured: MPSE 0.184, classical 0.261, gap 0.077 (standard error 0.007), MPSE better on 20 of 20
    # seeds. The thresholds sit well below that, so the test fails if the advantage halves.
    gaps = []
    for seed in range(20):
        ev = generate_evidence("usv_s2", np.random.default_rng(500 + seed))
        m = mae(run_estimator(make_estimator("mpse", 0.02), ev), ev.T)
        c = mae(run_estimator(make_estimator("classical", 0.02), ev), ev.T)
        gaps.append(c - m)
    assert np.mean(gaps) > 0.03
    assert np.mean(np.array(gaps) > 0) >= 0.7


@pytest.mark.parametrize(
    ("field", "value"),
    [("window", 1), ("w_a", -1.0), ("w_r", math.nan), ("eps", 0.0), ("negative", "keep"),
     ("normalise", "l2"), ("delta_max", -0.1), ("step_dt", 0.0), ("em_iters", 0), ("method", "x"),
     ("warmup", -1), ("prior_strength", -1.0)],
)
def test_mpse_params_errors_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        MPSE(**{field: value})


# --------------------------------------------------------------------------------------------------
# baselines
# --------------------------------------------------------------------------------------------------


def test_classical_converges_on_constant_T() -> None:
    rng = np.random.default_rng(1)
    ell = onehot_stream(rng, np.full(3000, 0.7))
    p = feed(ClassicalMLE(), ell)
    assert abs(p[-1, 0] - 0.7) < 0.03
    # exact: (pseudo + nominal count) / (pseudo + n)
    assert p[-1, 0] == pytest.approx((1.0 + ell[:, 0].sum()) / (2.0 + ell.shape[0]))
    # and from soft evidence
    ev = generate_evidence(SCENARIOS["usv_s1"], np.random.default_rng(2), n_steps=1500)
    est = run_estimator(ClassicalMLE(), ev)
    assert abs(est[-1, 0] - 0.7) < 0.06
    assert np.mean(np.abs(est[-300:, 0] - 0.7)) < np.mean(np.abs(est[:300, 0] - 0.7))


def test_window_and_discounted_on_onehot_evidence_are_exact() -> None:
    rng = np.random.default_rng(3)
    ell = onehot_stream(rng, np.full(80, 0.6))
    p = feed(WindowMLE(window=10), ell)
    assert p[-1, 0] == pytest.approx((1.0 + ell[-10:, 0].sum()) / 12.0)
    d = feed(DiscountedMLE(gamma=0.9), ell)
    n = ell.shape[0]
    mem = int(math.ceil(math.log(1e-4) / math.log(0.9))) + 1
    w = 0.9 ** np.arange(n - 1, -1, -1)[-mem:]
    assert d[-1, 0] == pytest.approx((1.0 + w @ ell[-mem:, 0]) / (2.0 + w.sum()))


def test_bocpd_with_negligible_hazard_is_the_beta_posterior() -> None:
    rng = np.random.default_rng(4)
    ell = onehot_stream(rng, np.full(50, 0.3))
    p = feed(BOCPD(hazard=1e-12), ell)
    assert p[-1, 0] == pytest.approx((1.0 + ell[:, 0].sum()) / 52.0, abs=1e-9)


def test_bocpd_reacts_to_abrupt_change_faster_than_classical() -> None:
    lags_b, lags_c = [], []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        T = np.r_[np.full(150, 0.9), np.full(150, 0.2)]
        ell = onehot_stream(rng, T)
        for est, lags in ((BOCPD(), lags_b), (ClassicalMLE(), lags_c)):
            p = feed(est, ell)[150:, 0]
            below = np.nonzero(p < 0.55)[0]
            lags.append(int(below[0]) if below.size else 150)
    assert np.median(lags_b) <= 15
    assert np.median(lags_c) >= 3 * np.median(lags_b)


def test_adwin_cuts_its_window_at_an_abrupt_change() -> None:
    from river.drift import ADWIN

    rng = np.random.default_rng(7)
    T = np.r_[np.full(120, 0.9), np.full(120, 0.15)]
    ell = onehot_stream(rng, T)
    est = make_estimator("adwin", 0.02)
    p = feed(est, ell)
    # river's ADWIN fed the same z series keeps the same window: the estimator uses it, not its own
    ref = ADWIN(delta=0.002, clock=1, min_window_length=5, grace_period=10)
    for row in ell:
        ref.update(nominal_score(row))
    assert est.width == int(ref.width) and est.changes >= 1
    assert est.width < 120  # only samples after the change are left ...
    n = est.width  # ... and the estimate is the window MLE of exactly those
    assert p[-1, 0] == pytest.approx((1.0 + ell[-n:, 0].sum()) / (2.0 + n))
    assert abs(p[-1, 0] - 0.15) < 0.1
    c = feed(ClassicalMLE(), ell)
    assert abs(c[-1, 0] - 0.15) > 0.25  # the cumulative MLE still averages both regimes
    # no change: the window is the whole run, and the estimate the classical MLE
    ell2 = onehot_stream(np.random.default_rng(8), np.full(100, 0.7))
    a = make_estimator("adwin", 0.02)
    pa = feed(a, ell2)
    assert a.changes == 0 and a.width == 100
    np.testing.assert_allclose(pa, feed(ClassicalMLE(), ell2), atol=1e-9)


def test_bocpd_pruning_bounds_hypotheses() -> None:
    est = BOCPD(max_runs=20)
    feed(est, onehot_stream(np.random.default_rng(0), np.full(200, 0.5)))
    runs, probs = est.run_length_posterior
    assert runs.size <= 20 and probs.sum() == pytest.approx(1.0)


# --------------------------------------------------------------------------------------------------
# EM
# --------------------------------------------------------------------------------------------------


def brute_force_k2(ell: np.ndarray, w: np.ndarray, lo: float, hi: float) -> float:
    """Reference: coarse grid, then a bounded scalar search around the best grid point."""
    from scipy.optimize import minimize_scalar

    grid = np.linspace(lo, hi, 2001)
    f = np.log(np.outer(grid, ell[:, 0]) + np.outer(1 - grid, ell[:, 1])) @ w
    i = int(np.argmax(f))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = minimize_scalar(lambda p: -float(np.log(p * ell[:, 0] + (1 - p) * ell[:, 1]) @ w),
                          bounds=(a, b), method="bounded", options={"xatol": 1e-12})
    return float(res.x) if -res.fun >= f[i] else float(grid[i])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.02, 0.1, 1.0]))
def test_em_reaches_the_constrained_optimum_k2(seed: int, delta: float) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 40))
    ell = rng.random((n, 2)) + 1e-3
    w = rng.random(n)
    anchor = np.array([0.5, 0.5]) if seed % 2 else np.array([0.8, 0.2])
    lo, hi = max(anchor[0] - delta, 0.0), min(anchor[0] + delta, 1.0)
    ref = brute_force_k2(ell, w, lo, hi)
    em = maximise_weighted_mixture(ell, w, anchor, delta, iters=2000, tol=1e-13)
    nt = maximise_weighted_mixture(ell, w, anchor, delta, method="newton", tol=1e-13)
    f = lambda p: weighted_log_likelihood(ell, w, np.array([p, 1 - p]))  # noqa: E731
    assert f(em[0]) >= f(ref) - 1e-8
    assert f(nt[0]) >= f(ref) - 1e-8
    assert abs(em[0] - nt[0]) <= 1e-4


def test_em_is_monotone_and_exact_on_onehot() -> None:
    rng = np.random.default_rng(9)
    ell = rng.random((25, 3)) + 0.01
    w = rng.random(25)
    anchor = np.array([0.5, 0.3, 0.2])
    vals = [weighted_log_likelihood(ell, w, anchor)]
    p = anchor
    for _ in range(30):
        p = maximise_weighted_mixture(ell, w, anchor, 0.1, start=p, iters=1, pull=0.0)
        vals.append(weighted_log_likelihood(ell, w, p))
    assert np.all(np.diff(vals) >= -1e-12)
    hard = np.eye(3)[rng.integers(0, 3, 25)]
    one = maximise_weighted_mixture(hard, w, anchor, 0.1, iters=1)
    np.testing.assert_allclose(one, constrained_weighted_mle(w @ hard, anchor, 0.1), atol=1e-12)


# --------------------------------------------------------------------------------------------------
# evidence model, buffer, errors, purity
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("residual_deg", [-15.0, -4.0, 0.0, 2.5, 9.0, 30.0])
def test_deviation_likelihood_closed_form_matches_quadrature(residual_deg: float) -> None:
    so, sd, clip = 2 * DEG, 10 * DEG, 10 * DEG
    r = residual_deg * DEG
    z_trunc = quad(lambda th: math.exp(-0.5 * (th / sd) ** 2) / (sd * math.sqrt(2 * math.pi)), -clip, clip)[0]

    def integrand(th: float) -> float:
        return float(nominal_likelihood(r - th, so)) * math.exp(-0.5 * (th / sd) ** 2) / (
            sd * math.sqrt(2 * math.pi) * z_trunc)

    ref = quad(integrand, -clip, clip, points=[r] if -clip < r < clip else None, limit=200)[0]
    assert float(deviation_likelihood(r, so, sd, clip)) == pytest.approx(ref, rel=1e-8, abs=1e-300)


def test_generated_evidence_is_consistent() -> None:
    ev = generate_evidence("usv_s2", np.random.default_rng(0), n_steps=4000)
    assert ev.t[0] == 0.0 and ev.t[-1] == 20.0
    np.testing.assert_allclose(ev.T, 1.0 - ev.t / 20.0)
    assert abs(ev.deviated.mean() - (1 - ev.T).mean()) < 0.03
    assert np.all(np.abs(ev.residual[~ev.deviated]) < 6 * 2 * DEG)
    np.testing.assert_allclose(ev.z, ev.likelihood[:, 0] / ev.likelihood.sum(axis=1))
    # the score separates the outcomes on average
    assert ev.z[~ev.deviated].mean() > ev.z[ev.deviated].mean() + 0.2


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 8), st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=60))
def test_window_buffer_matches_deque(cap: int, values: list[float]) -> None:
    buf = WindowBuffer(2, cap)
    ref: deque[float] = deque(maxlen=cap)
    for v in values:
        buf.append(v, np.array([v, -v]), 2 * v)
        ref.append(v)
        np.testing.assert_array_equal(buf.t, list(ref))
        np.testing.assert_array_equal(buf.likelihood[:, 1], [-x for x in ref])
        np.testing.assert_array_equal(buf.z, [2 * x for x in ref])
    grow = WindowBuffer(2, None)
    for v in values * 3:
        grow.append(v, np.array([v, v]), v)
    np.testing.assert_array_equal(grow.t, values * 3)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((0.0, [math.nan, 1.0], 0.5), "likelihood"),
        ((0.0, [-1.0, 1.0], 0.5), "likelihood"),
        ((0.0, [0.0, 0.0], 0.5), "likelihood"),
        ((0.0, [1.0, 1.0, 1.0], 0.5), "likelihood"),
        ((0.0, [1.0, math.inf], 0.5), "likelihood"),
        ((math.nan, [1.0, 1.0], 0.5), "t"),
        ((0.0, [1.0, 1.0], math.inf), "z"),
        (("x", [1.0, 1.0], 0.5), "t"),
    ],
)
@pytest.mark.parametrize("name_est", NAMES)
def test_update_errors_name_the_argument(args, name: str, name_est: str) -> None:
    est = make_estimator(name_est, 0.02)
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        est.update(*args)


@pytest.mark.parametrize("name_est", NAMES)
def test_time_must_not_decrease(name_est: str) -> None:
    est = make_estimator(name_est, 0.02)
    est.update(1.0, [1.0, 0.5], 0.6)
    with pytest.raises(ValueError, match="t must not decrease"):
        est.update(0.5, [1.0, 0.5], 0.6)


def test_registry_and_constructor_errors() -> None:
    with pytest.raises(ValueError, match="name"):
        make_estimator("kalman", 0.02)
    with pytest.raises(ValueError, match="gamma_x"):
        make_estimator("discounted", 0.02, gamma_x=0.9)
    with pytest.raises(ValueError, match="windw"):
        make_estimator("mpse", 0.02, windw=10)
    with pytest.raises(ValueError, match="prior"):
        make_estimator("bocpd", 0.02, prior=[0.7, 0.7])
    with pytest.raises(ValueError, match="gamma"):
        DiscountedMLE(gamma=1.0)
    with pytest.raises(ValueError, match="hazard"):
        BOCPD(hazard=0.0)
    with pytest.raises(ValueError, match="window"):
        WindowMLE(window=0)
    with pytest.raises(ValueError, match="prior_strength"):
        ClassicalMLE(prior_strength=-1.0)
    with pytest.raises(ValueError, match="scenario"):
        generate_evidence("usv_s9", np.random.default_rng(0))


def test_estimation_core_imports_no_io_modules() -> None:
    # scipy itself imports socket, so check the modules' own imports by AST, and the heavy I/O stacks
    # in a fresh interpreter
    import ast
    import pathlib

    import tvpomdp_hil.estimation as pkg

    forbidden = {"socket", "serial", "pymavlink", "mcap", "time", "datetime", "random", "os", "io"}
    for path in pathlib.Path(pkg.__file__).parent.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module.split(".")[0]]
            assert not forbidden.intersection(names), f"{path.name} imports {names}"
    code = (
        "import sys, tvpomdp_hil.estimation, tvpomdp_hil.estimation.synthetic\n"
        "print(','.join(m for m in ('serial', 'pymavlink', 'mcap') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
