"""Belief filter: matches a dense brute-force Bayes filter, conserves mass across re-gridding, summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tvpomdp_hil.belief import DEVIATION_FLOOR, GridBelief, resample_mass
from tvpomdp_hil.model import Grid, LegFrame, TransitionModel, gps_likelihood, kernel_matrix
from tvpomdp_hil.profiles import load_profile


def _tiny_model() -> TransitionModel:
    p = load_profile("turtlebot")
    # short steps on 1 m cells: moves of ~1.3 m, so a 15-cell window never leaks
    return TransitionModel(p.actions, 6.0, 1.0, math.radians(20.0), math.radians(30.0), n_quad=7)


def test_filter_matches_dense_brute_force_update() -> None:
    tm = _tiny_model()
    rng = np.random.default_rng(3)
    frame = LegFrame(np.array([2.0, -1.0]), 0.4)
    small = Grid.around(frame, np.zeros(2), 1.0, 25, 25)
    big = Grid(frame, small.u0 - 20.0, small.v0 - 20.0, 1.0, 65, 65)
    prior = np.zeros(small.shape)
    prior[9:16, 9:16] = rng.random((7, 7)) ** 4
    b = GridBelief(tm, small, prior)
    dense = resample_mass(small, b.probs, big).ravel()
    truth = np.array([2.0, -1.0])
    for k in range(8):
        a = int(rng.integers(len(tm.actions)))
        T = float(rng.uniform(0.2, 1.0))
        ref = 0.4 + float(rng.uniform(-0.3, 0.3))  # the action's leg differs from the filter's frame
        b.predict(a, T, ref)
        # the filter's floor on the deviated weight (T up to 1 here, so it binds in some steps)
        K = kernel_matrix(big, tm.stencil(a, min(T, 1.0 - DEVIATION_FLOOR), ref - 0.4)).toarray()
        assert K[:-1, -1].max() < 1e-15 or dense @ K[:-1, -1] < 1e-12  # nothing leaves the big grid
        dense = dense @ K[:-1, :-1]
        truth = truth + 1.3 * np.array([math.cos(ref), math.sin(ref)])
        z = truth + rng.normal(0, 1.0, 2)
        sigma = 0.6 + 0.2 * k
        res = b.update(z, sigma)
        lu, lv = gps_likelihood(big, z, sigma)
        dense = dense * np.outer(lu, lv).ravel()
        dense /= dense.sum()
        assert not res.reset
        got = resample_mass(b.grid, b.probs, big).ravel()
        # the filter drops dust below 1e-12 of the peak; otherwise identical
        np.testing.assert_allclose(got, dense, atol=1e-9)
    assert b.grid != small  # the window followed the vehicle


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    bearing=st.floats(-math.pi, math.pi),
    dx=st.floats(-30, 30),
    dy=st.floats(-30, 30),
    n=st.integers(3, 20),
)
def test_resampling_conserves_mass(seed: int, bearing: float, dx: float, dy: float, n: int) -> None:
    rng = np.random.default_rng(seed)
    src = Grid.around(LegFrame(np.zeros(2), 0.2), np.zeros(2), 1.5, 12, 9)
    p = rng.random(src.shape)
    p /= p.sum()
    dst = Grid.around(LegFrame(np.array([dx, dy]), bearing), np.zeros(2), 1.5, n, n)
    q = resample_mass(src, p, dst)
    assert q.min() >= 0
    assert q.sum() == pytest.approx(1.0, abs=1e-12)


def test_whole_cell_shift_is_exact_and_rotation_keeps_the_mean() -> None:
    tm = _tiny_model()
    b = GridBelief.from_fix(tm, np.array([10.0, 5.0]), 1.5, 21.0, bearing_rad=0.3)
    m0 = b.mean_enu.copy()
    p0 = b.probs.copy()
    b.recentre(centre_enu=m0 + np.array([3.0, -2.0]))
    assert b.probs.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(b.mean_enu, m0, atol=1e-9)
    np.testing.assert_allclose(np.sort(b.probs.ravel())[-50:], np.sort(p0.ravel())[-50:], atol=1e-12)
    b.recentre(bearing_rad=1.2)
    assert b.grid.frame.bearing_rad == 1.2
    assert b.probs.sum() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(b.mean_enu, m0, atol=0.05)


def test_belief_follows_a_slipped_vehicle_even_when_told_no_slip_happens() -> None:
    """At ``T̂ = 1`` the prediction still has the floor's spread, so the fixes of a vehicle whose track
    was rotated by the clip (10 deg over 19.8 m: 3.4 m sideways) pull the belief onto it; with no
    floor the belief stays on the nominal move, metres from the truth."""
    p = load_profile("turtlebot")
    tm = TransitionModel(p.actions, 90.0, 0.5, math.radians(5.0), math.radians(10.0), n_quad=15)
    straight = max((a for a in tm.actions if a.course_offset_rad == 0.0), key=lambda a: a.speed_mps).index
    move = tm.displacement_m(straight)
    rng = np.random.default_rng(7)
    errors = {}
    for floor in (0.0, DEVIATION_FLOOR):
        b = GridBelief.from_fix(tm, np.zeros(2), 0.47, 40.0)
        b.deviation_floor = floor
        truth = np.zeros(2)
        c, s = math.cos(math.radians(10.0)), math.sin(math.radians(10.0))
        slipped = np.array([c * move[0] - s * move[1], s * move[0] + c * move[1]])
        for _ in range(3):
            truth = truth + slipped
            b.predict(straight, 1.0, 0.0)
            b.update(truth + rng.normal(0.0, 0.47, 2), 0.47)
        errors[floor] = float(np.hypot(*(b.mean_enu - truth)))
    assert errors[DEVIATION_FLOOR] < 1.0  # followed: within about two GPS σ of the averaged fix
    assert errors[0.0] > 2.0  # without the floor: lost


def test_prediction_near_the_edge_keeps_all_mass() -> None:
    p = load_profile("usv")
    tm = TransitionModel.from_profile(p)
    b = GridBelief.from_fix(tm, np.zeros(2), 1.5, 20.0)  # window smaller than one 25 m step
    fast = max(p.actions, key=lambda a: (a.speed_mps, -abs(a.course_offset_rad))).index
    for _ in range(5):
        b.predict(fast, 0.5, 0.0)
        assert b.probs.sum() == pytest.approx(1.0, abs=1e-12)
    # the window moved along with the mass, about 5 × 25 m east
    assert b.mean_enu[0] == pytest.approx(5 * 25.0, abs=12.0)


def test_summary_mean_covariance_entropy() -> None:
    tm = TransitionModel.from_profile(load_profile("turtlebot"))
    fix = np.array([3.3, -7.1])
    b = GridBelief.from_fix(tm, fix, 1.5, 40.0, bearing_rad=0.7)
    np.testing.assert_allclose(b.mean_enu, fix, atol=0.05)
    c = b.covariance_enu
    np.testing.assert_allclose(c, np.eye(2) * (1.5**2 + 2 / 12), atol=0.05)
    s = b.summary()
    assert s["support_cells"] > 10 and 0 < s["entropy_nats"] < math.log(1600)
    b2 = b.copy()
    r = b2.update_fixes(np.array([fix, fix + 0.2, fix - 0.2]), 1.5)
    assert not r.reset and b2.entropy < b.entropy


def test_incompatible_fix_resets_to_the_fix() -> None:
    tm = TransitionModel.from_profile(load_profile("turtlebot"))
    b = GridBelief.from_fix(tm, np.zeros(2), 0.5, 40.0)
    r = b.update(np.array([500.0, 0.0]), 0.5)
    assert r.reset
    np.testing.assert_allclose(b.mean_enu, [500.0, 0.0], atol=0.1)
    assert b.grid.shape == (40, 40)


def test_update_with_averaged_fixes_is_close_to_sequential_updates() -> None:
    tm = TransitionModel.from_profile(load_profile("turtlebot"))
    rng = np.random.default_rng(1)
    fixes = rng.normal(0, 1.5, (9, 2))
    a = GridBelief.from_fix(tm, np.zeros(2), 3.0, 40.0)
    b = a.copy()
    a.update_fixes(fixes, 1.5)
    for f in fixes:
        b.update(f, 1.5)
    np.testing.assert_allclose(a.mean_enu, b.mean_enu, atol=0.05)


def test_from_profile_uses_the_profile_grid() -> None:
    p = load_profile("usv")
    b = GridBelief.from_profile(p, np.array([1.0, 2.0]), bearing_rad=0.4)
    assert b.grid.cell_m == p.planner.cell_m and b.grid.shape == (40, 40)
    assert b.grid.frame.bearing_rad == 0.4
    np.testing.assert_allclose(b.mean_enu, [1.0, 2.0], atol=0.05)
