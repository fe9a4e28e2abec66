"""Vehicle baselines (DT-POMDP, TA-PBVI, TA-DESPOT): interface, determinism, sensible actions, budgets."""

from __future__ import annotations

import dataclasses
import itertools
import math
import time

import numpy as np
import pytest

from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.missions import corridor_mission, track_mission
from tvpomdp_hil.model import TransitionModel
from tvpomdp_hil.planning import despot
from tvpomdp_hil.planning.base import Decision, Planner
from tvpomdp_hil.planning.baselines import BASELINES, ESTIMATOR_FOR, make_baseline
from tvpomdp_hil.planning.despot import ExplicitScenarioModel, despot_search, sample_particles
from tvpomdp_hil.planning.tiger import FinitePOMDP
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionProgress, MissionScorer

NAMES = sorted(BASELINES)
FAST = {"dt-pomdp": {}, "ta-pbvi": {}, "ta-despot": {"max_trials": 40}}


def _belief(profile, at, sigma=0.5, bearing=0.0) -> GridBelief:
    tm = TransitionModel.from_profile(profile)
    return GridBelief.from_fix(tm, np.asarray(at, float), sigma, profile.planner.extent_m, bearing)


def _usv_leg(bearing: float = 0.0):
    m0 = track_mission(40, 10.0, 0.0, 1000.0)
    rot = np.array([[math.cos(bearing), -math.sin(bearing)], [math.sin(bearing), math.cos(bearing)]])
    return dataclasses.replace(m0, waypoints=m0.waypoints @ rot.T)


def test_registry_and_estimators() -> None:
    for name in NAMES:
        pl = make_baseline(name)
        assert isinstance(pl, Planner) and pl.name == name
        assert ESTIMATOR_FOR[name] == pl.estimator
    assert ESTIMATOR_FOR["dt-pomdp"] == "classical"
    assert ESTIMATOR_FOR["ta-pbvi"] == ESTIMATOR_FOR["ta-despot"] == "window"
    with pytest.raises(ValueError):
        make_baseline("mpse")
    with pytest.raises(ValueError):
        make_baseline("ta-despot", time_budget_s=0.1)  # a time budget needs a clock
    with pytest.raises(RuntimeError):
        make_baseline("ta-pbvi").decide(None, 0.0, 0.9, MissionProgress(), np.random.default_rng(0))  # type: ignore[arg-type]


@pytest.mark.parametrize("name", NAMES)
def test_valid_decision_deterministic_for_the_seed(name: str) -> None:
    p = load_profile("usv")
    m = track_mission(40, 10.0, 20.0, 400.0)
    runs = []
    for _ in range(2):
        pl = make_baseline(name, **FAST[name])
        pl.reset(m, p)
        out = []
        for k, T in enumerate([0.9, 0.85, 0.8]):
            b = _belief(p, [k * 20.0, 1.0], 1.0)
            out.append(pl.decide(b, 10.0 * k, T, MissionProgress(next_index=2 * k), np.random.default_rng(k)))
        runs.append(out)
    for d1, d2 in zip(*runs, strict=True):
        assert isinstance(d1, Decision)
        assert 0 <= d1.action_index < len(p.actions) and math.isfinite(d1.value)
        a = p.actions[d1.action_index]
        assert d1.course_rad == pytest.approx(d1.reference_bearing_rad + a.course_offset_rad)
        assert d1.speed_mps == a.speed_mps
        assert d1.q_values is not None and d1.q_values.shape == (len(p.actions),)
        assert d1.action_index == d2.action_index and d1.value == d2.value
        np.testing.assert_array_equal(d1.q_values, d2.q_values)
        assert d1.info == d2.info


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bearing", [0.0, 0.9])
def test_full_T_straight_leg_heads_along_the_leg(name: str, bearing: float) -> None:
    p = load_profile("usv")
    pl = make_baseline(name, **FAST[name])
    pl.reset(_usv_leg(bearing), p)
    d = pl.decide(_belief(p, [0.0, 0.0]), 0.0, 1.0, MissionProgress(), np.random.default_rng(0))
    a = p.actions[d.action_index]
    assert a.course_offset_rad == 0.0 and a.speed_mps == p.speeds.max(), a.label
    assert d.course_rad == pytest.approx(bearing) and d.reference_bearing_rad == pytest.approx(bearing)


@pytest.mark.parametrize("name", NAMES)
def test_rover_on_the_centreline_goes_straight(name: str) -> None:
    p = load_profile("turtlebot")
    pl = make_baseline(name, **FAST[name])
    pl.reset(corridor_mission(300.0, 6.0, 0.0, 10.0), p)
    d = pl.decide(
        _belief(p, [50.3, 0.0], 0.2), 0.0, 1.0, MissionProgress(next_index=5), np.random.default_rng(0)
    )
    assert p.actions[d.action_index].course_offset_rad == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_off_track_usv_steers_back(name: str) -> None:
    p = load_profile("usv")
    pl = make_baseline(name, **FAST[name])
    pl.reset(track_mission(40, 10.0, 0.0, 1000.0), p)
    d = pl.decide(_belief(p, [0.0, 8.0]), 0.0, 1.0, MissionProgress(), np.random.default_rng(0))
    assert p.actions[d.action_index].course_offset_rad < 0  # the track is to the right


def test_finished_mission_stops() -> None:
    p = load_profile("usv")
    for name in NAMES:
        pl = make_baseline(name)
        pl.reset(track_mission(5, 10.0, 0.0, 100.0), p)
        done = MissionProgress(next_index=6, goal_reached=True)
        d = pl.decide(_belief(p, [50.0, 0.0]), 0.0, 0.9, done, np.random.default_rng(0))
        assert d.info.get("done") and d.speed_mps == 0.0


def test_dt_pomdp_plans_once_per_fixed_horizon_epoch() -> None:
    p = load_profile("usv")
    pl = make_baseline("dt-pomdp")
    pl.reset(track_mission(40, 10.0, 0.0, 1000.0), p)
    layers = []
    for k in range(p.planner.horizon_steps + 1):
        b = _belief(p, [k * 2.0, 0.0])
        d = pl.decide(b, k * p.decision_step_s, 0.9, MissionProgress(), np.random.default_rng(0))
        layers.append(d.info["layer"])
    H = p.planner.horizon_steps
    assert layers == [*range(H), 0]


def test_ta_despot_honours_trial_and_time_budgets() -> None:
    p = load_profile("usv")
    m = track_mission(40, 10.0, 0.0, 1000.0)
    b = _belief(p, [0.0, 1.0], 1.0)
    pl = make_baseline("ta-despot", max_trials=5)
    pl.reset(m, p)
    d = pl.decide(b, 0.0, 0.8, MissionProgress(), np.random.default_rng(0))
    assert 1 <= d.info["trials"] <= 5
    ticks = itertools.count()
    fake = make_baseline("ta-despot", time_budget_s=0.02, clock=lambda: 1e-3 * next(ticks))
    fake.reset(m, p)
    d = fake.decide(b, 0.0, 0.8, MissionProgress(), np.random.default_rng(0))
    assert 1 <= d.info["trials"] <= 20
    real = make_baseline("ta-despot", time_budget_s=0.1, clock=time.perf_counter)
    real.reset(m, p)
    t0 = time.perf_counter()
    d = real.decide(b, 0.0, 0.8, MissionProgress(), np.random.default_rng(0))
    assert time.perf_counter() - t0 < 2.0  # generous: budget 0.1 s plus one trial and the bounds


def test_ta_pbvi_honours_its_time_budget() -> None:
    p = load_profile("usv")
    m = track_mission(40, 10.0, 0.0, 1000.0)
    b = _belief(p, [0.0, 1.0], 1.0)
    ticks = itertools.count()
    pl = make_baseline("ta-pbvi", time_budget_s=0.0, clock=lambda: 1e-3 * next(ticks))
    pl.reset(m, p)
    d = pl.decide(b, 0.0, 0.8, MissionProgress(), np.random.default_rng(0))
    assert d.info["points_backed"] == 0 and 0 <= d.action_index < len(p.actions)
    full = make_baseline("ta-pbvi", points_per_layer=2)
    full.reset(m, p)
    d = full.decide(b, 0.0, 0.8, MissionProgress(), np.random.default_rng(0))
    assert d.info["points_backed"] >= p.planner.horizon_steps - 1


def test_time_aware_planners_use_the_trend_of_T_hat() -> None:
    p = load_profile("usv")
    m = track_mission(40, 10.0, 0.0, 1000.0)
    for name in ("ta-pbvi", "ta-despot"):
        pl = make_baseline(name, **FAST[name])
        pl.reset(m, p)
        pl.decide(_belief(p, [0.0, 0.0]), 0.0, 0.9, MissionProgress(), np.random.default_rng(0))
        d = pl.decide(_belief(p, [20.0, 0.0]), 10.0, 0.88, MissionProgress(), np.random.default_rng(0))
        assert d.info["T_seq"] == pytest.approx([0.88, 0.86, 0.84, 0.82])
    dt = make_baseline("dt-pomdp")
    dt.reset(m, p)
    d = dt.decide(_belief(p, [0.0, 0.0]), 0.0, 0.9, MissionProgress(), np.random.default_rng(0))
    assert d.info["T_seq"] == pytest.approx([0.9] * 4)


@pytest.mark.parametrize("name", NAMES)
def test_closed_loop_usv_follows_the_waypoints_at_full_T(name: str) -> None:
    p = load_profile("usv")
    m = track_mission(12, 10.0, 15.0, 300.0)
    pl = make_baseline(name, **FAST[name])
    pl.reset(m, p)
    scorer = MissionScorer(m, p.reward)
    b = _belief(p, m.start, 1.5, m.leg_bearing(0))
    pos = np.array(m.start, float)
    rng = np.random.default_rng(5)
    for k in range(12):
        d = pl.decide(b, k * p.decision_step_s, 1.0, scorer.progress, rng)
        if d.info.get("done"):
            break
        new = pos + d.speed_mps * p.decision_step_s * np.array(
            [math.cos(d.course_rad), math.sin(d.course_rad)]
        )
        for f in np.linspace(0.0, 1.0, 50):
            scorer.observe(*(pos + f * (new - pos)))
        pos = new
        b.predict(d.action_index, 1.0, d.reference_bearing_rad)
        b.update(pos + rng.normal(0, 0.5, 2), 0.5)
    pr = scorer.progress
    assert pr.goal_reached and pr.waypoints_reached >= 10, (pr.reached, pr.missed)


# ------------------------------------------------ fast solver kernels against their straightforward form


class _ReferenceTree(despot._Tree):
    """DESPOT's node expansion as first written (one ``np.unique`` and one mask per observation of each
    action): the oracle the batched grouping of :meth:`despot._Tree.expand` must reproduce exactly."""

    def expand(self, node):  # type: ignore[no-untyped-def]
        d = node.depth
        acts = self.model.actions(d)
        disc = self.model.gamma**d
        children, new = [], []
        rho = np.zeros(acts.size)
        u = self.u[node.particles, d]
        for i, a in enumerate(acts.tolist()):
            ns, r, obs = self.model.step(node.states, self.t0 + d, a, u)
            rho[i] = disc * float(r.sum()) / self.K
            _, inv = np.unique(obs, return_inverse=True)
            inv = inv.ravel()
            kids = []
            for g in range(int(inv.max()) + 1 if inv.size else 0):
                m = inv == g
                kids.append(despot._Node(node.particles[m], ns[m], d + 1, float(m.sum()) / self.K))
            children.append(kids)
            new.extend(kids)
        self.leaf_bounds(new)
        node.children, node.acts, node.rho = children, acts, rho
        node.Ua, node.La, node.mua = np.empty(acts.size), np.empty(acts.size), np.empty(acts.size)
        self.update(node)


def _with_reference_tree(monkeypatch: pytest.MonkeyPatch, run):  # type: ignore[no-untyped-def]
    with monkeypatch.context() as mp:
        mp.setattr(despot, "_Tree", _ReferenceTree)
        return run()


def _random_pomdp(
    rng: np.random.Generator, S: int = 7, A: int = 4, Z: int = 3, layers: int = 4
) -> FinitePOMDP:
    T = rng.dirichlet(np.full(S, 0.3), size=(layers, A, S))
    O = rng.dirichlet(np.full(Z, 0.5), size=(A, S))  # noqa: E741
    R = rng.normal(0.0, 1.0, (S, A))
    return FinitePOMDP(T, O, R, 0.9, rng.dirichlet(np.ones(S)))


@pytest.mark.parametrize("seed", range(4))
def test_despot_kernel_matches_its_reference_on_random_pomdps(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = _random_pomdp(np.random.default_rng(seed))
    model = ExplicitScenarioModel(p, rollout_depth=10)

    def run() -> despot.DespotResult:
        rng = np.random.default_rng(100 + seed)
        return despot_search(model, sample_particles(p.b0, 50, rng), rng, t0=1, max_depth=12, max_trials=60)

    ref = _with_reference_tree(monkeypatch, run)
    new = run()
    assert ref.trials > 1 and ref.nodes > len(ref.actions)  # a real tree was grown
    assert (new.action, new.value, new.trials, new.nodes, new.gap) == (
        ref.action,
        ref.value,
        ref.trials,
        ref.nodes,
        ref.gap,
    )
    for f in ("actions", "q_lower", "q_regularized", "q_upper"):
        np.testing.assert_array_equal(getattr(new, f), getattr(ref, f))


def _vehicle_inputs(vehicle: str, n: int, seed: int):  # type: ignore[no-untyped-def]
    """``n`` seeded decision inputs along the vehicle's scenario-2 mission: belief, time, ``T̂``, progress."""
    from tvpomdp_hil.scenarios import load_scenario

    p = load_profile(vehicle)
    sc = load_scenario({"usv": "usv-s2", "turtlebot": "rover-s2"}[vehicle])
    m = sc.mission
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        i = int(rng.integers(0, len(m.waypoints) - 1))
        at = np.asarray(m.waypoints[i], float) + rng.normal(0.0, 1.0, 2)
        b = _belief(p, at, float(rng.uniform(0.3, 1.5)), m.leg_bearing(min(i, len(m.waypoints) - 2)))
        out.append(
            (b, k * p.decision_step_s, float(rng.uniform(0.5, 1.0)), MissionProgress(next_index=i + 1))
        )
    return p, m, out


@pytest.mark.parametrize("vehicle", ["usv", "turtlebot"])
def test_ta_despot_decisions_match_the_reference_kernel(
    vehicle: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    p, m, inputs = _vehicle_inputs(vehicle, 4, 11)

    def run() -> list[Decision]:
        pl = make_baseline("ta-despot", max_trials=60)
        pl.reset(m, p)
        return [pl.decide(b, t, T, pr, np.random.default_rng(j)) for j, (b, t, T, pr) in enumerate(inputs)]

    ref = _with_reference_tree(monkeypatch, run)
    new = run()
    assert sum(d.info["nodes"] for d in ref) > 4 * len(p.actions)  # beyond the root's children
    for a, b in zip(ref, new, strict=True):
        assert (b.action_index, b.value, b.info) == (a.action_index, a.value, a.info)
        np.testing.assert_array_equal(b.q_values, a.q_values)


def _reference_layered_values(self, ctx, policy=None):  # type: ignore[no-untyped-def]
    """The layered backups as first written: two sparse products per action row (the oracle)."""
    lay = ctx.lay
    V = [None] * (self.H + 1)
    Q = [None] * (self.H + 1)
    V[self.H] = ctx.value_at_rest
    inner_live = ctx.live[self.interior]
    for k in range(self.H - 1, -1, -1):
        W = lay.step_reward + self.gamma * V[k + 1]
        T = float(ctx.T_seq[k])
        rows = self.deeper_rows if policy is not None else self._deep_rows_at(k)
        q = np.empty((rows.size, self.S))
        for i, r in enumerate(rows.tolist()):
            q[i] = T * (lay.deep_rn[r] + self.N_ops[r] @ W) + (1.0 - T) * (lay.deep_rd[r] + self.D_ops[r] @ W)
        v = ctx.value_at_rest.copy()
        if policy is None:
            v[self.interior] = np.where(inner_live, q.max(axis=0), v[self.interior])
            Q[k] = q
        else:
            v[self.interior] = np.where(inner_live, q[policy, np.arange(self.S)], v[self.interior])
        V[k] = v
    return V, Q


@pytest.mark.parametrize("vehicle", ["usv", "turtlebot"])
def test_baseline_decisions_match_the_reference_layered_backups(
    vehicle: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tvpomdp_hil.planning.baselines import _GridPlanning

    p, m, inputs = _vehicle_inputs(vehicle, 3, 13)

    def run() -> list[Decision]:
        out = []
        for name in NAMES:
            pl = make_baseline(name, **FAST[name])
            pl.reset(m, p)
            for j, (b, t, T, pr) in enumerate(inputs):
                out.append(pl.decide(b, t, T, pr, np.random.default_rng(j)))
        return out

    with monkeypatch.context() as mp:
        mp.setattr(_GridPlanning, "_layered_values", _reference_layered_values)
        ref = run()
    new = run()
    assert len({d.action_index for d in ref}) > 1
    for a, b in zip(ref, new, strict=True):
        assert (b.action_index, b.value, b.info) == (a.action_index, a.value, a.info)
        if a.q_values is None:
            assert b.q_values is None
        else:
            np.testing.assert_array_equal(b.q_values, a.q_values)
