"""Baseline solvers on the Tiger POMDP (γ = 0.95, V*(uniform) = 19.371): PBVI, TA-PBVI, DT-POMDP, DESPOT."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tvpomdp_hil.planning.despot import ExplicitScenarioModel, despot_search, sample_particles
from tvpomdp_hil.planning.dtpomdp import layered_pomdp, prune, solve_finite_horizon
from tvpomdp_hil.planning.pbvi import AlphaSet, point_backup, solve_pbvi, solve_ta_pbvi
from tvpomdp_hil.planning.tiger import (
    TIGER_OPTIMUM,
    FinitePOMDP,
    PooledPolicy,
    discounted_returns,
    mean_ci,
    tiger,
    tiger_with_drift,
)

DRIFT = np.array([0.0, 0.05, 0.1, 0.15, 0.2])


def expectimax(p: FinitePOMDP, b: np.ndarray, t: int, H: int) -> float:
    """Brute-force finite-horizon optimum over the belief tree (zero terminal value)."""
    if t == H:
        return 0.0
    best = -np.inf
    for a in range(p.n_actions):
        v = float(b @ p.R[:, a])
        for o in range(p.n_obs):
            b2, pr = p.belief_update(b, a, o, t)
            if pr > 0:
                v += p.gamma * pr * expectimax(p, b2, t + 1, H)
        best = max(best, v)
    return best


def test_tiger_model() -> None:
    p = tiger()
    assert (p.n_states, p.n_actions, p.n_obs) == (2, 3, 2)
    assert not p.time_varying and tiger_with_drift(DRIFT).time_varying
    b, pr = p.belief_update(p.b0, 0, 0)
    assert pr == pytest.approx(0.5) and b == pytest.approx([0.85, 0.15])
    with pytest.raises(ValueError):
        FinitePOMDP(p.T * 2, p.O, p.R, 0.95, p.b0)


def test_pbvi_reaches_the_tiger_optimum() -> None:
    res = solve_pbvi(tiger(), np.random.default_rng(0))
    v = res.value()
    assert res.converged
    assert abs(v - TIGER_OPTIMUM) <= 0.01 * TIGER_OPTIMUM
    assert v == pytest.approx(19.3712, abs=2e-3)  # inside SARSOP's bracket 19.3711–19.3721 (to 1e-3)
    assert res.alphas.action(tiger().b0) == 0  # listen first


def test_pbvi_vectors_are_lower_bounds_of_the_finite_horizon_optimum_plus_tail() -> None:
    # a PBVI vector is the value of a conditional plan: never above V* (checked against the exact
    # 12-step value with the blind upper bound max R/(1-γ) as tail)
    p = tiger()
    res = solve_pbvi(p, np.random.default_rng(1))
    tail = AlphaSet(np.full((1, 2), 10.0 / (1 - p.gamma)), np.zeros(1, np.int64))
    upper = solve_finite_horizon(p, 6, terminal=tail)[0]
    for x in np.linspace(0.0, 1.0, 11):
        b = np.array([x, 1 - x])
        assert res.alphas.value(b) <= upper.value(b) + 1e-9


def test_ta_pbvi_with_constant_T_equals_pbvi() -> None:
    p = tiger()
    stationary = solve_pbvi(p, np.random.default_rng(0)).value()
    layered = p.with_layers(np.repeat(p.transition()[None], 6, axis=0))
    ta = solve_ta_pbvi(layered, 5, np.random.default_rng(0))
    assert ta.value() == pytest.approx(stationary, abs=1e-5)
    assert abs(ta.value() - TIGER_OPTIMUM) <= 0.01 * TIGER_OPTIMUM


def test_ta_pbvi_is_exact_on_a_time_varying_finite_horizon() -> None:
    p = tiger_with_drift(DRIFT)
    zero = AlphaSet(np.zeros((1, 2)), np.zeros(1, np.int64))
    ta = solve_ta_pbvi(p, 4, np.random.default_rng(0), tail=zero)
    assert ta.value() == pytest.approx(expectimax(p, p.b0, 0, 4), abs=1e-9)
    # and it differs from the stationary answer: time matters
    assert ta.value() != pytest.approx(expectimax(p.frozen(0), p.b0, 0, 4), abs=1e-3)


def test_dt_pomdp_exact_finite_horizon_matches_expectimax() -> None:
    p = tiger_with_drift(DRIFT)
    layers = solve_finite_horizon(p, 4)
    for t in range(4):
        for x in (0.5, 0.85, 0.97):
            b = np.array([x, 1 - x])
            assert layers[t].value(b) == pytest.approx(
                expectimax(p.with_layers(p.T[t:]), b, 0, 4 - t), abs=1e-9
            )


def test_layered_states_model_solved_by_pbvi_agrees_with_backward_induction() -> None:
    p = tiger_with_drift(DRIFT)
    lp = layered_pomdp(p, 4)
    assert lp.n_states == 2 * 5
    res = solve_pbvi(lp, np.random.default_rng(1), expansions=12)
    assert res.value() == pytest.approx(solve_finite_horizon(p, 4)[0].value(p.b0), abs=1e-5)


def test_prune_keeps_the_upper_envelope() -> None:
    V = np.array([[1.0, 0.0], [0.0, 1.0], [0.4, 0.4], [0.6, 0.6], [0.5, 0.5]])
    kept, _ = prune(V)
    assert sorted(map(tuple, kept.tolist())) == [(0.0, 1.0), (0.6, 0.6), (1.0, 0.0)]


def test_point_backup_improves_a_lower_bound() -> None:
    p = tiger()
    B = np.array([[0.5, 0.5], [0.85, 0.15], [0.15, 0.85]])
    g0 = AlphaSet(np.full((1, 2), -2000.0), np.zeros(1, np.int64))
    g1 = point_backup(p, B, g0)
    assert np.all(g1.values(B) >= g0.values(B))


# ----------------------------------------------------------------------------------------- DESPOT


def _despot(p: FinitePOMDP, b: np.ndarray, seed: int, **kw):
    rng = np.random.default_rng(seed)
    return despot_search(ExplicitScenarioModel(p, rollout_depth=30), sample_particles(b, 100, rng), rng, **kw)


def test_despot_listens_when_unsure_and_opens_when_sure() -> None:
    p = tiger()
    assert _despot(p, p.b0, 0, max_trials=10).action == 0
    assert _despot(p, np.array([0.999, 0.001]), 0, max_trials=10).action == 2  # tiger left: open right


def test_ta_despot_with_constant_T_matches_despot() -> None:
    p = tiger()
    layered = p.with_layers(np.repeat(p.transition()[None], 8, axis=0))
    for b in (p.b0, np.array([0.85, 0.15])):
        a = _despot(p, b, 3, max_trials=15)
        c = _despot(layered, b, 3, max_trials=15)
        assert a.action == c.action and a.trials == c.trials and a.nodes == c.nodes
        np.testing.assert_allclose(c.q_lower, a.q_lower, rtol=0, atol=1e-9)
        np.testing.assert_allclose(c.q_upper, a.q_upper, rtol=0, atol=1e-9)


def test_despot_honours_trial_and_time_budgets() -> None:
    p = tiger()
    assert _despot(p, p.b0, 1, max_trials=3).trials <= 3
    ticks = itertools.count()  # a fake clock: 1 ms per reading
    r = _despot(p, p.b0, 1, time_budget_s=0.01, clock=lambda: 1e-3 * next(ticks))
    assert 1 <= r.trials <= 11
    with pytest.raises(ValueError):
        _despot(p, p.b0, 1, time_budget_s=0.01)


def test_despot_bounds_bracket_the_root() -> None:
    p = tiger()
    r = _despot(p, p.b0, 2, max_trials=20)
    assert np.all(r.q_lower <= r.q_upper + 1e-9) and np.all(r.q_regularized <= r.q_lower + 1e-12)


@pytest.mark.slow
def test_despot_return_on_tiger_contains_the_optimum() -> None:
    """≥1000 episodes × 100 steps (γ^100 · |V| < 0.2); the 95% CI of the discounted return holds 19.371."""
    p = tiger()
    model = ExplicitScenarioModel(p, rollout_depth=30)

    def plan(b: np.ndarray, t: int, rng: np.random.Generator) -> int:
        return despot_search(model, sample_particles(b, 100, rng), rng, max_trials=10).action

    policy = PooledPolicy(plan, pool_size=30)
    returns = discounted_returns(p, policy, 1000, 100, np.random.default_rng(7))
    mean, half = mean_ci(returns)
    assert mean - half <= TIGER_OPTIMUM <= mean + half, (mean, half)
    assert policy.planned >= 150


# ------------------------------------------------------ the point backup against its straightforward form


def _reference_point_backup(p: FinitePOMDP, B: np.ndarray, alphas: AlphaSet, t: int = 0) -> AlphaSet:
    """The point backup as first written (einsum projections, ``np.unique(axis=0)``): the oracle."""
    T = p.transition(t)
    G = np.einsum("ast,ato,kt->aoks", T, p.O, alphas.vectors, optimize=True)
    score = np.einsum("ns,aoks->naok", B, G, optimize=True)
    best = np.argmax(score, axis=3)
    A, Z = G.shape[:2]
    chosen = G[np.arange(A)[None, :, None], np.arange(Z)[None, None, :], best]
    cand = p.R.T[None] + p.gamma * chosen.sum(axis=2)
    a_best = np.argmax(np.einsum("ns,nas->na", B, cand), axis=1)
    vectors = cand[np.arange(B.shape[0]), a_best]
    _, first = np.unique(np.round(vectors, 12), axis=0, return_index=True)
    first = np.sort(first)
    return AlphaSet(vectors[first], a_best[first].astype(np.int64))


@pytest.mark.parametrize("seed", range(5))
def test_point_backup_matches_its_reference_on_random_pomdps(seed: int) -> None:
    rng = np.random.default_rng(seed)
    S, A, Z, L = 6, 4, 3, 3
    p = FinitePOMDP(
        rng.dirichlet(np.full(S, 0.4), size=(L, A, S)),
        rng.dirichlet(np.full(Z, 0.6), size=(A, S)),
        rng.normal(0.0, 1.0, (S, A)),
        0.9,
        rng.dirichlet(np.ones(S)),
    )
    B = rng.dirichlet(np.full(S, 0.5), size=20)
    alphas = AlphaSet(rng.normal(0.0, 3.0, (7, S)), rng.integers(0, A, 7))
    for t in range(L + 1):  # repeated backups, every layer and the held last one
        ref = _reference_point_backup(p, B, alphas, t)
        new = point_backup(p, B, alphas, t)
        assert len(ref) > 1
        np.testing.assert_allclose(new.vectors, ref.vectors, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(new.actions, ref.actions)
        alphas = new
