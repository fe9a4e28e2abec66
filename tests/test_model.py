"""TV-POMDP model: stencils and kernels, deviation law, GPS likelihood, waypoint rewards."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ndtr

from tvpomdp_hil.missions import corridor_mission
from tvpomdp_hil.model import (
    Grid,
    LegFrame,
    TransitionModel,
    deviation_quadrature,
    gps_likelihood,
    kernel_matrix,
    motion_stencils,
    splat_stencil,
    step_cost_cells,
    waypoint_crossing_rewards,
)
from tvpomdp_hil.profiles import load_profile


def _clipped_var(sigma: float, clip: float, kind: str) -> float:
    a = clip / sigma
    phi = math.exp(-0.5 * a * a) / math.sqrt(2 * math.pi)
    inner = sigma**2 * ((2 * ndtr(a) - 1) - 2 * a * phi)
    if kind == "clipped":
        return inner + 2 * clip**2 * ndtr(-a)
    return inner / (2 * ndtr(a) - 1)


@pytest.mark.parametrize("kind", ["clipped", "truncated"])
@pytest.mark.parametrize("sigma_deg,clip_deg", [(10.0, 10.0), (5.0, 10.0), (3.0, 20.0)])
def test_deviation_quadrature_matches_the_law(kind: str, sigma_deg: float, clip_deg: float) -> None:
    s, c = math.radians(sigma_deg), math.radians(clip_deg)
    th, w = deviation_quadrature(s, c, 41, kind)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.abs(th) <= c + 1e-12)
    assert np.dot(w, th) == pytest.approx(0.0, abs=1e-12)
    # bin means lose at most the within-bin variance (width²/12)
    width = 2 * c / 41
    assert (
        _clipped_var(s, c, kind) - width**2 / 12 - 1e-12
        <= np.dot(w, th**2)
        <= _clipped_var(s, c, kind) + 1e-12
    )
    if kind == "clipped":
        assert w[0] == pytest.approx(ndtr(-c / s))


def test_splat_keeps_total_and_mean() -> None:
    rng = np.random.default_rng(0)
    off = rng.normal(0, 4, (30, 2))
    w = rng.random(30)
    st_ = splat_stencil(off, w)
    assert st_.w.sum() == pytest.approx(w.sum())
    np.testing.assert_allclose(st_.mean_offset_m(1.0), w @ off, atol=1e-10)


@pytest.mark.parametrize("vehicle", ["usv", "turtlebot"])
def test_nominal_moves_mass_by_speed_times_step_along_the_course(vehicle: str) -> None:
    p = load_profile(vehicle)
    tm = TransitionModel.from_profile(p)
    for a in p.actions[:: max(1, len(p.actions) // 17)]:
        n = tm.nominal[a.index]
        assert n.w.sum() == pytest.approx(1.0)
        d = a.speed_mps * p.decision_step_s
        expect = d * np.array([math.cos(a.course_offset_rad), math.sin(a.course_offset_rad)])
        np.testing.assert_allclose(n.mean_offset_m(tm.cell_m), expect, atol=1e-9)
        assert n.di.size <= 4


@pytest.mark.parametrize("vehicle", ["usv", "turtlebot"])
def test_deviation_has_the_clipped_gaussian_angular_spread(vehicle: str) -> None:
    p = load_profile(vehicle)
    s, c = p.disturbance.sigma_rad, p.disturbance.clip_rad
    tm = TransitionModel.from_profile(p, n_quad=41)
    a = max(p.actions, key=lambda a: (a.speed_mps, -abs(a.course_offset_rad)))  # fastest, straight
    assert a.course_offset_rad == 0.0
    L = a.speed_mps * p.decision_step_s
    dev = tm.deviation[a.index]
    assert dev.w.sum() == pytest.approx(1.0)
    th, w = deviation_quadrature(s, c, 401, "clipped")
    mean = dev.mean_offset_m(tm.cell_m)
    assert mean[0] == pytest.approx(L * np.dot(w, np.cos(th)), rel=1e-5)  # bilinear keeps the mean
    assert mean[1] == pytest.approx(0.0, abs=1e-9)
    var_v = dev.covariance_m2(tm.cell_m)[1, 1]
    exact = L**2 * np.dot(w, np.sin(th) ** 2)
    # bilinear splitting adds at most c²/4 of variance per axis
    assert exact - 1e-3 * exact <= var_v <= exact + tm.cell_m**2 / 4 + 1e-9
    # support inside the ±clip wedge, widened by one cell of splitting
    ang = np.arctan2(dev.dj * tm.cell_m, dev.di * tm.cell_m)
    reach = np.hypot(dev.di, dev.dj) * tm.cell_m
    assert np.all((np.abs(ang) <= c + math.atan2(1.5 * tm.cell_m, L)) | (reach < 2 * tm.cell_m))


def _check_stochastic(m) -> None:
    rs = np.asarray(m.sum(axis=1)).ravel()
    np.testing.assert_allclose(rs, 1.0, atol=1e-12)
    assert m.data.min() >= 0.0


@settings(max_examples=40, deadline=None)
@given(
    n_along=st.integers(1, 9),
    n_cross=st.integers(1, 9),
    cell=st.floats(0.3, 5.0),
    dist=st.floats(0.0, 20.0),
    course=st.floats(-math.pi, math.pi),
    sigma_deg=st.floats(0.5, 30.0),
    clip_deg=st.floats(0.5, 40.0),
    T=st.floats(0.0, 1.0),
    kind=st.sampled_from(["clipped", "truncated"]),
)
def test_kernel_rows_sum_to_one_and_respect_support(
    n_along, n_cross, cell, dist, course, sigma_deg, clip_deg, T, kind
) -> None:
    g = Grid(LegFrame(np.zeros(2), 0.3), -1.0, 2.0, cell, n_along, n_cross)
    n, d = motion_stencils(dist, course, math.radians(sigma_deg), math.radians(clip_deg), cell, 7, kind)
    mix = n.mixed(T, d, 1 - T)
    m = kernel_matrix(g, mix)
    _check_stochastic(m)
    S = g.size
    # support: every target of a cell lies within the stencil's reach (or is the outside state)
    coo = m.tocoo()
    inner = (coo.row < S) & (coo.col < S)
    ri, rj = np.divmod(coo.row[inner], n_cross)
    ci, cj = np.divmod(coo.col[inner], n_cross)
    reach = math.ceil(dist / cell) + 1
    assert np.all(np.abs(ci - ri) <= reach) and np.all(np.abs(cj - rj) <= reach)
    # a move shorter than a cell-spacing diagonal cannot reach further than one step past it
    assert np.all(np.hypot(ci - ri, cj - rj) <= dist / cell + math.sqrt(2) + 1e-9)
    # outside is absorbing
    assert m[S, S] == 1.0


def test_mixing_is_linear_in_T() -> None:
    p = load_profile("usv")
    tm = TransitionModel.from_profile(p)
    g = Grid(LegFrame(np.zeros(2), 0.0), 0.0, 0.0, 2.0, 30, 20)
    a = 100
    m0 = kernel_matrix(g, tm.stencil(a, 0.0)).toarray()
    m1 = kernel_matrix(g, tm.stencil(a, 1.0)).toarray()
    mh = kernel_matrix(g, tm.stencil(a, 0.3)).toarray()
    np.testing.assert_allclose(mh, 0.3 * m1 + 0.7 * m0, atol=1e-12)


def test_gps_likelihood_matches_dense_cell_mass() -> None:
    g = Grid(LegFrame(np.array([5.0, -3.0]), 0.7), -10.0, -6.0, 1.0, 20, 12)
    z = np.array([3.2, 1.1])
    lu, lv = gps_likelihood(g, z, 1.5)
    dense = np.outer(lu, lv)
    # brute force: integrate the isotropic Gaussian over each cell by fine sampling
    cu = g.u_centres
    cv = g.v_centres
    zu, zv = g.frame.to_frame(z)
    f = np.linspace(-0.5, 0.5, 41)
    fu = (cu[:, None] + f[None, :]).ravel()
    fv = (cv[:, None] + f[None, :]).ravel()
    pu = np.exp(-0.5 * ((fu - zu) / 1.5) ** 2).reshape(20, 41)
    pv = np.exp(-0.5 * ((fv - zv) / 1.5) ** 2).reshape(12, 41)
    brute = np.outer(np.trapezoid(pu, dx=1 / 40, axis=1), np.trapezoid(pv, dx=1 / 40, axis=1))
    np.testing.assert_allclose(dense / dense.sum(), brute / brute.sum(), atol=1e-5)


def _crossing_share(su: float, du: float, uw: float, cell: float) -> float:
    """Brute force of the crossing rule: share of the landing mass (bilinear rows fl, fl+1) at or past
    the station, minus 1 if the start already was."""
    fl = math.floor(du / cell)
    f = du / cell - fl
    after = (1 - f) * (su + fl * cell >= uw - 1e-9) + f * (su + (fl + 1) * cell >= uw - 1e-9)
    return float(after) - float(su >= uw)


def _seg_dist(p, a, b) -> float:
    ab = b - a
    L2 = float(ab @ ab)
    t = 0.0 if L2 == 0 else min(1.0, max(0.0, float((p - a) @ ab) / L2))
    return float(np.linalg.norm(p - (a + t * ab)))


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    r=st.floats(0.5, 5.0),
)
def test_waypoint_crossing_rewards_match_brute_force(seed: int, r: float) -> None:
    rng = np.random.default_rng(seed)
    g = Grid(LegFrame(np.zeros(2), 0.0), -4.0, -8.0, 1.0, 14, 16)
    K = 6
    ang = rng.uniform(-1.7, 1.7, K)
    L = rng.uniform(0.0, 12.0, K)
    disp = np.stack([L * np.cos(ang), L * np.sin(ang)], -1)
    act = np.array([0, 0, 1, 1, 2, 2])
    wt = rng.random(K)
    wps = np.stack([rng.uniform(-4, 15, 5), rng.uniform(-8, 8, 5)], -1)
    vals = rng.uniform(1, 10, 5)
    rows = np.arange(g.n_along)
    got = waypoint_crossing_rewards(rows, g, disp, act, wt, 3, wps, vals, r)
    want = np.zeros_like(got)
    c = g.centres_uv()
    for i in rows:
        for j in range(g.n_cross):
            s = c[i, j]
            for k in range(K):
                e = s + disp[k]
                for w in range(len(wps)):
                    share = _crossing_share(s[0], disp[k, 0], wps[w, 0], g.cell_m)
                    if share != 0 and _seg_dist(wps[w], s, e) <= r:
                        want[act[k], i, j] += wt[k] * share * vals[w]
    # boundaries at exactly r can flip by round-off; compare with a tiny tolerance on the count of cells
    bad = ~np.isclose(got, want, atol=1e-9)
    assert bad.sum() <= 2, (np.argwhere(bad), got[bad], want[bad])


def test_step_cost_cells_corridor() -> None:
    m = corridor_mission(100.0, 6.0, 0.0, 10.0)
    pts = np.array([[10.0, 0.0], [10.0, 2.9], [10.0, 3.5], [50.0, -10.0]])
    np.testing.assert_array_equal(step_cost_cells(m, pts, -1.0, -10.0), [-1, -1, -10, -10])
