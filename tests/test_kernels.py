"""The compiled kernels (:mod:`tvpomdp_hil.kernels`) give bit for bit what the numpy forms they
replaced gave: those forms are kept here as references and run on the same inputs, recorded from
seeded closed loops of both vehicles on their default grids and on seeded random ones (degenerate
moves, segment offsets, column subsets)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

import tvpomdp_hil.model as model
import tvpomdp_hil.planning.mpse as mpse
import tvpomdp_hil.planning.problem as problem
from tvpomdp_hil.belief import GridBelief
from tvpomdp_hil.missions import corridor_mission, track_mission
from tvpomdp_hil.model import Grid, LegFrame, TransitionModel
from tvpomdp_hil.planning import MPSEPlanner
from tvpomdp_hil.planning.baselines import TAPBVIPlanner
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.progress import MissionScorer

# ------------------------------------------------------------------------------ numpy references


def _ref_capsule_interval(x, k, du, dv, radii):  # type: ignore[no-untyped-def]
    inf, big = np.inf, 1e12
    r = radii[:, None]
    r2 = r * r
    L_m = np.hypot(du, dv)
    Ls = np.where(L_m > 0, L_m, 1.0)
    cu_m, cv_m = du / Ls, dv / Ls
    ok_u_m = np.abs(cu_m) > 1e-12
    ok_v_m = np.abs(cv_m) > 1e-12
    cu, cv, L, dvk = cu_m[k], cv_m[k], L_m[k], dv[k]
    ok_u, ok_v = ok_u_m[k], ok_v_m[k]
    h2 = r2 - x * x
    ok = h2 >= 0
    h = np.sqrt(np.maximum(h2, 0.0))
    lo = np.where(ok, -h, inf)
    hi = np.where(ok, h, -inf)
    xd = x - du[k]
    h2 = r2 - xd * xd
    ok = h2 >= 0
    h = np.sqrt(np.maximum(h2, 0.0), out=h)
    np.minimum(lo, dvk - h, out=lo, where=ok)
    np.maximum(hi, dvk + h, out=hi, where=ok)
    with np.errstate(divide="ignore", invalid="ignore"):
        xcv = x * cv
        a1 = np.where(ok_u, (xcv - r) / cu, -big)
        a2 = np.where(ok_u, (xcv + r) / cu, big)
        lat_ok = np.where(ok_u, True, np.abs(x) <= r)
        xcu = x * cu
        t1 = np.where(ok_v, (0.0 - xcu) / cv, -big)
        t2 = np.where(ok_v, (L - xcu) / cv, big)
        t_ok = np.where(ok_v, True, (xcu >= 0) & (xcu <= L)) & (L > 0)
        t_lo, t_hi = np.minimum(t1, t2), np.maximum(t1, t2)
    band_lo = np.maximum(np.minimum(a1, a2), t_lo)
    band_hi = np.minimum(np.maximum(a1, a2), t_hi)
    band_ok = lat_ok & t_ok & (band_lo <= band_hi)
    np.minimum(lo, band_lo, out=lo, where=band_ok)
    np.maximum(hi, band_hi, out=hi, where=band_ok)
    return lo, hi


def _ref_crossing_rewards(  # type: ignore[no-untyped-def]
    u_rows, grid, displacements, outcome_action, outcome_weight, n_actions, waypoints_uv, waypoint_values,
    radius_m, segment_offsets=None, columns=None, pick=None, *, moves=None, scratch=None,
):
    """``waypoint_crossing_rewards`` as it was in numpy (commit b8d9346); ``pick`` indexes its result.
    ``moves`` and ``scratch`` (the per-move set-up and the work arrays the planner reuses) are
    ignored: this form computes everything from the other arguments."""
    del moves, scratch
    if pick is not None:
        full = _ref_crossing_rewards(
            u_rows, grid, displacements, outcome_action, outcome_weight, n_actions, waypoints_uv,
            waypoint_values, radius_m, segment_offsets, columns,
        )
        return full[:, pick[0], pick[1]]
    radii = np.atleast_1d(np.asarray(radius_m, dtype=float)).ravel()
    rows = np.asarray(u_rows, dtype=np.int64)
    nr, nc = rows.size, grid.n_cross
    n_out = nc if columns is None else len(columns)
    wps = np.asarray(waypoints_uv, dtype=float).reshape(-1, 2)
    if wps.size == 0 or rows.size == 0 or len(displacements) == 0:
        return np.zeros((n_actions, nr, n_out))
    uc = grid.u_centres[rows]
    du = displacements[:, 0]
    c = grid.cell_m
    e = du / c
    fl = np.floor(e)
    frac = e - fl
    uw = wps[None, :, 0]
    spans = (
        (
            np.searchsorted(uc, uw - ((fl + 1.0) * c)[:, None], side="left"),
            np.searchsorted(uc, uw, side="left"),
        ),
        (np.searchsorted(uc, uw, side="left"), np.searchsorted(uc, uw - (fl * c)[:, None], side="left")),
    )
    ks, rs, ws, sg = [], [], [], []
    for sign, (r_lo, r_hi) in zip((1.0, -1.0), spans, strict=True):
        r_lo, r_hi = np.broadcast_arrays(r_lo, r_hi)
        counts = np.maximum(r_hi - r_lo, 0).ravel()
        total = int(counts.sum())
        if total == 0:
            continue
        pair = np.repeat(np.arange(counts.size), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        kk, ww = np.divmod(pair, wps.shape[0])
        ks.append(kk)
        ws.append(ww)
        rs.append(r_lo.ravel()[pair] + (np.arange(total) - first))
        sg.append(np.full(total, sign))
    if not ks:
        return np.zeros((n_actions, nr, n_out))
    k, w, r, sign = (np.concatenate(a) for a in (ks, ws, rs, sg))
    x = wps[w, 0] - uc[r]
    share = np.where(
        sign > 0,
        np.where(x <= fl[k] * c + 1e-9, 1.0, frac[k]),
        np.where(x > (fl[k] + 1.0) * c + 1e-9, -1.0, -(1.0 - frac[k])),
    )
    paid = share != 0.0
    k, w, r, x, share = k[paid], w[paid], r[paid], x[paid], share[paid]
    vw = wps[w, 1]
    val_all = outcome_weight[k] * share * waypoint_values[w] / radii.size
    base_all = (outcome_action[k] * nr + r) * (nc + 1)
    m_all = x.size
    if segment_offsets is None:
        lo, hi = _ref_capsule_interval(x, k, du, displacements[:, 1], radii)
    else:
        lo, hi = _ref_capsule_interval(x - segment_offsets[k, 0], k, du, displacements[:, 1], radii)
        ov = segment_offsets[k, 1]
        lo += ov
        hi += ov
    j_lo = np.ceil((vw - hi - grid.v0) / c - 0.5 - 1e-9)
    j_hi = np.floor((vw - lo - grid.v0) / c - 0.5 + 1e-9)
    j_lo = np.clip(j_lo, 0, nc).astype(np.int64)
    j_hi = np.clip(j_hi, -1, nc - 1).astype(np.int64)
    ok = (j_lo <= j_hi) & (lo <= hi)
    if not np.any(ok):
        return np.zeros((n_actions, nr, n_out))
    base = np.broadcast_to(base_all, (radii.size, m_all))[ok]
    val = np.broadcast_to(val_all, (radii.size, m_all))[ok]
    j_lo, j_hi = j_lo[ok], j_hi[ok]
    if columns is not None:
        cols = np.asarray(columns, dtype=np.int64)
        base = base // (nc + 1) * (n_out + 1)
        j_lo = np.searchsorted(cols, j_lo, side="left")
        j_hi = np.searchsorted(cols, j_hi, side="right") - 1
        nc = n_out
    n = n_actions * nr * (nc + 1)
    diff = np.bincount(base + j_lo, weights=val, minlength=n) - np.bincount(
        base + j_hi + 1, weights=val, minlength=n
    )
    out = np.cumsum(diff).reshape(n_actions, nr, nc + 1)
    return out[..., :nc]


def _shift_operator(basis, pb) -> sp.csr_matrix:  # type: ignore[no-untyped-def]
    """The moves as the sparse operator the numpy backup used: rows ``(move, cell)``, padded columns."""
    S = pb.interior.size
    indptr, cols, vals, total = [np.zeros(1, np.int64)], [], [], 0
    for m in range(basis.n_moves):
        n = int(basis.move_n[m])
        cols.append((pb.interior[:, None] + basis.move_off[m, :n][None, :]).ravel())
        vals.append(np.broadcast_to(basis.move_w[m, :n][None, :], (S, n)).ravel())
        indptr.append(total + np.arange(1, S + 1) * n)
        total += S * n
    shape = (basis.n_moves * S, pb.n_padded)
    return sp.csr_matrix((np.concatenate(vals), np.concatenate(cols), np.concatenate(indptr)), shape=shape)


def _ref_values_after_root(pb, lay, T_seq):  # type: ignore[no-untyped-def]
    """``values_after_root`` as it was in numpy (commit 021f6b0)."""
    g = pb.gamma
    V = lay.terminal
    inner_absorbing = lay.absorbing[pb.interior]
    inner_terminal = lay.terminal[pb.interior]
    for d in range(pb.horizon - 1, 0, -1):
        W = lay.step_reward + g * V
        T = float(T_seq[d])
        sel, basis = pb.move_ops["deep" if d == 1 else "deeper"]
        Y = (_shift_operator(basis, pb) @ W).reshape(basis.n_moves, -1)
        coef = T * basis.w_nom + (1.0 - T) * basis.w_dev
        q = T * lay.deep_rn[sel] + (1.0 - T) * lay.deep_rd[sel]
        for k in range(coef.shape[1]):
            q += coef[:, k, None] * Y[basis.idx[:, k]]
        v_in = q.max(axis=0)
        V = lay.terminal.copy()
        V[pb.interior] = np.where(inner_absorbing, inner_terminal, v_in)
    return lay.step_reward + g * V


def _ref_root_q(pb, lay, cells, weights, T_seq):  # type: ignore[no-untyped-def]
    """``qmdp_root_q`` as it was in numpy (commit b8d9346), on the full backup."""
    W1 = _ref_values_after_root(pb, lay, T_seq)
    grid = lay.grid
    urows, rinv = np.unique(cells // pb.n_cross, return_inverse=True)
    A = len(pb.profile.actions)
    disp, row, weight = pb.root_outcomes
    u_rows = grid.u_centres[urows]
    L = pb.step_len_m
    near = (lay.wps_uv[:, 0] > u_rows[0] - L - grid.cell_m) & (lay.wps_uv[:, 0] <= u_rows[-1] + L + grid.cell_m)
    r_all = pb.crossing_rewards(
        urows, grid, disp, row, weight, 2 * A, lay.wps_uv[near], lay.wp_values[near], at=(rinv, cells % pb.n_cross)
    )
    rn, rd = r_all[:A], r_all[A:]
    p = pb.interior[cells]
    wn = (W1[p[None, :, None] + pb.root_n_off[:, None, :]] * pb.root_n_w[:, None, :]).sum(-1)
    wd = (W1[p[None, :, None] + pb.root_d_off[:, None, :]] * pb.root_d_w[:, None, :]).sum(-1)
    T0 = float(T_seq[0])
    q = T0 * (rn + wn) + (1.0 - T0) * (rd + wd)
    q = np.where(lay.done[p][None, :], 0.0, q)
    return q @ weights


# ------------------------------------------------------------------------------ recorded inputs


def _recorded_calls(vehicle: str, mission, steps: int, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """The crossing-reward and backup calls of ``steps`` seeded MPSE decisions on the default grid."""
    crossing, backups, roots = [], [], []
    wcr, var, root = model.waypoint_crossing_rewards, mpse.values_after_root, mpse.qmdp_root_q

    def rec_wcr(*a, **k):  # type: ignore[no-untyped-def]
        crossing.append((a, k))
        return wcr(*a, **k)

    def rec_var(*a, **k):  # type: ignore[no-untyped-def]
        backups.append((a, k))
        return var(*a, **k)

    def rec_root(*a):  # type: ignore[no-untyped-def]
        roots.append(a)
        return root(*a)

    monkeypatch.setattr(problem, "waypoint_crossing_rewards", rec_wcr)
    monkeypatch.setattr(mpse, "qmdp_root_q", rec_root)
    monkeypatch.setattr(mpse, "values_after_root", rec_var)
    profile = load_profile(vehicle)
    rng = np.random.default_rng(3)
    planner = MPSEPlanner()
    planner.reset(mission, profile)
    tm = TransitionModel.from_profile(profile)
    sigma, step = profile.gps.sigma_m, profile.decision_step_s
    scorer = MissionScorer(mission, profile.reward)
    pos = np.array(mission.start, float)
    belief = GridBelief.from_fix(tm, pos, sigma, profile.planner.extent_m, mission.leg_bearing(0))
    for k in range(steps):
        T_hat = float(np.clip(0.8 - 0.03 * k + rng.normal(0, 0.05), 0.0, 1.0))
        d = planner.decide(belief, k * step, T_hat, scorer.progress, rng)
        theta = float(np.clip(rng.normal(0.0, 0.4), -1.0, 1.0)) if rng.random() < 0.3 else 0.0
        new = pos + d.speed_mps * step * np.array([math.cos(d.course_rad + theta), math.sin(d.course_rad + theta)])
        scorer.step(*new)
        pos = new
        belief.predict(d.action_index, T_hat, d.reference_bearing_rad)
        belief.update(pos + rng.normal(0.0, sigma, 2), sigma)
    return crossing, backups, roots


MISSIONS = {
    "usv": lambda: track_mission(12, 10.0, 8.0, 80.0),
    "turtlebot": lambda: corridor_mission(20.0, 6.0, 2.0, 4.0),
}


@pytest.mark.parametrize("vehicle", sorted(MISSIONS))
def test_kernels_match_the_numpy_forms_on_recorded_decisions(vehicle: str, monkeypatch: pytest.MonkeyPatch) -> None:
    wcr, var, root = model.waypoint_crossing_rewards, mpse.values_after_root, mpse.qmdp_root_q
    crossing, backups, roots = _recorded_calls(vehicle, MISSIONS[vehicle](), 12, monkeypatch)
    with_columns = [(a[10] if len(a) > 10 else k.get("columns")) is not None for a, k in crossing]
    assert any(with_columns) and not all(with_columns)  # the root's support columns, the layout's full rows
    nonzero = 0
    for a, k in crossing:
        got, want = wcr(*a, **k), _ref_crossing_rewards(*a, **k)
        assert got.shape == want.shape
        assert np.array_equal(got, want)
        nonzero += int(np.count_nonzero(got))
    assert nonzero > 0  # some step earns a waypoint: the comparison is not of zeros
    assert len(backups) == 12
    for a, k in backups:
        want = _ref_values_after_root(*a)
        assert np.array_equal(var(*a), want)
        # the root's cells only: the backups run on what they depend on, with the same values there
        at = k["at"]
        assert 0 < np.unique(at).size < a[0].n_padded
        assert np.array_equal(var(*a, at=at)[at], want[at])
    # the root's sums run in another order than numpy's (its pairwise sums, BLAS): equal to rounding
    assert len(roots) == 12
    for a in roots:
        got, want = root(*a), _ref_root_q(*a)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        assert int(np.argmax(got)) == int(np.argmax(want))


@pytest.mark.parametrize("seed", range(12))
def test_crossing_kernel_matches_the_numpy_form_on_random_inputs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    g = Grid(LegFrame(np.zeros(2), 0.3), -4.0, -8.0, 1.0, 14, 16)
    K = 9
    ang = rng.uniform(-1.7, 1.7, K)
    ang[:2] = (0.0, math.pi / 2)  # a pure forward and a pure lateral move
    L = rng.uniform(0.0, 12.0, K)
    L[2] = 0.0  # a zero-length move
    disp = np.stack([L * np.cos(ang), L * np.sin(ang)], -1)
    act = rng.integers(0, 4, K)
    wt = rng.random(K)
    wps = np.stack([rng.uniform(-4, 15, 6), rng.uniform(-8, 8, 6)], -1)
    vals = rng.uniform(1, 10, 6)
    rows = np.sort(rng.choice(g.n_along, 9, replace=False))
    radii = np.sort(rng.uniform(0.5, 4.0, 3))
    offsets = rng.normal(0.0, 1.0, (K, 2))
    cols = np.sort(rng.choice(g.n_cross, 5, replace=False))
    pick = (rng.integers(0, rows.size, 11), rng.integers(0, cols.size, 11))
    for extra in (
        {}, {"segment_offsets": offsets}, {"columns": cols}, {"segment_offsets": offsets, "columns": cols},
        {"columns": cols, "pick": pick}, {"segment_offsets": offsets, "columns": cols, "pick": pick},
    ):
        for r in (radii, float(radii[0])):
            got = model.waypoint_crossing_rewards(rows, g, disp, act, wt, 4, wps, vals, r, **extra)
            want = _ref_crossing_rewards(rows, g, disp, act, wt, 4, wps, vals, r, **extra)
            assert np.array_equal(got, want), extra


def test_crossing_scratch_and_moves_give_the_fresh_result() -> None:
    """One scratch through calls of different sizes (full rows, columns, picks) and a per-move set-up
    built once give what fresh arrays give, bit for bit; the kernel leaves the accumulators zero; a
    set-up built from other arrays is refused."""
    rng = np.random.default_rng(7)
    g = Grid(LegFrame(np.zeros(2), 0.3), -4.0, -8.0, 1.0, 14, 16)
    K = 9
    ang, L = rng.uniform(-1.7, 1.7, K), rng.uniform(0.0, 12.0, K)
    disp = np.stack([L * np.cos(ang), L * np.sin(ang)], -1)
    act, wt, offsets = rng.integers(0, 4, K), rng.random(K), rng.normal(0.0, 1.0, (K, 2))
    wps = np.stack([rng.uniform(-4, 15, 6), rng.uniform(-8, 8, 6)], -1)
    vals, radii = rng.uniform(1, 10, 6), np.sort(rng.uniform(0.5, 4.0, 3))
    setup = model.crossing_moves(disp, act, wt, g.cell_m, offsets)
    scratch = model.CrossingScratch()
    nonzero = 0
    for t in range(6):
        rows = np.sort(rng.choice(g.n_along, int(rng.integers(3, 14)), replace=False))
        extra: dict = {}
        if t % 2:
            cols = np.sort(rng.choice(g.n_cross, int(rng.integers(2, 9)), replace=False))
            extra = {"columns": cols, "pick": (rng.integers(0, rows.size, 11), rng.integers(0, cols.size, 11))}
        args = (rows, g, disp, act, wt, 4, wps, vals, radii, offsets)
        want = model.waypoint_crossing_rewards(*args, **extra)
        got = model.waypoint_crossing_rewards(*args, **extra, moves=setup, scratch=scratch)
        assert np.array_equal(got, want)
        nonzero += int(np.count_nonzero(got))
        s, e, touched, _, _ = scratch.arrays(0, 0, 0)
        assert not s.any() and not e.any() and not touched.any()
    assert nonzero > 0
    with pytest.raises(ValueError, match="moves were built from other"):
        model.waypoint_crossing_rewards(rows, g, disp.copy(), act, wt, 4, wps, vals, radii, offsets, moves=setup)


# ------------------------------------------------------------------------------ TA-PBVI


class _NumpyTAPBVI(TAPBVIPlanner):
    """TA-PBVI with its belief push, observation scores and observed value as they were in numpy
    (commit 48182d0)."""

    def _push(self, b, a, T, live):  # type: ignore[no-untyped-def]
        src = np.flatnonzero(b * live)
        out = b * ~live
        for off, w, n, scale in ((self.n_off, self.n_w, self.n_cnt, T), (self.d_off, self.d_w, self.d_cnt, 1.0 - T)):
            if scale == 0.0:
                continue
            k = int(n[a])
            idx = src[:, None] + off[a, :k][None, :]
            vals = (b[src][:, None] * (scale * w[a, :k])[None, :]).ravel()
            out += np.bincount(idx.ravel(), weights=vals, minlength=self.P)
        return out

    def _obs_scores(self, pred, G):  # type: ignore[no-untyped-def]
        x = np.flatnonzero(pred)
        o = np.clip(x[:, None] + self.obs_off[None, :], 0, self.P - 1).ravel()
        w = (pred[x][:, None] * self.obs_w[None, :]).ravel()
        obs = np.flatnonzero(np.bincount(o, weights=w, minlength=self.P))
        n_o = obs.size
        pos = np.full(self.P, n_o, np.int64)
        pos[obs] = np.arange(n_o)
        J = G.shape[0]
        gw = np.repeat(G[:, x], self.obs_off.size, axis=1) * w[None, :]
        bins = (np.arange(J)[:, None] * (n_o + 1) + pos[o][None, :]).ravel()
        scores = np.bincount(bins, weights=gw.ravel(), minlength=J * (n_o + 1)).reshape(J, n_o + 1)
        return obs, scores[:, :n_o]

    def _point_alpha(self, ctx, b, r, T, G_next):  # type: ignore[no-untyped-def]
        lay = ctx.lay
        pred = self._push(b, int(self.deep[r]), T, ctx.live)
        obs, scores = self._obs_scores(pred, G_next)
        best = np.zeros(self.P, np.int64)
        best[obs] = np.argmax(scores, axis=0)
        Z = G_next[0].copy()
        near = np.unique((obs[:, None] - self.obs_off[None, :]).ravel())
        near = near[(near >= 0) & (near < self.P)]
        near = near[ctx.live[near]]
        o_near = np.clip(near[:, None] + self.obs_off[None, :], 0, self.P - 1)
        Z[near] = (self.obs_w[None, :] * G_next[best[o_near], near[:, None]]).sum(axis=1)
        Zp = np.where(ctx.live, Z, ctx.value_at_rest)
        cells = self.interior
        Y = lay.step_reward + self.gamma * Zp
        alpha = ctx.value_at_rest.copy()
        inner = T * (lay.deep_rn[r] + self.N_ops[r] @ Y) + (1.0 - T) * (lay.deep_rd[r] + self.D_ops[r] @ Y)
        alpha[cells] = np.where(ctx.live[cells], inner, alpha[cells])
        return alpha


def _pbvi_q(planner: TAPBVIPlanner, vehicle: str, mission, steps: int) -> list[np.ndarray]:  # type: ignore[no-untyped-def]
    """Every action's value at ``steps`` seeded TA-PBVI decisions of a loop that follows them."""
    profile = load_profile(vehicle)
    rng = np.random.default_rng(5)
    planner.reset(mission, profile)
    tm = TransitionModel.from_profile(profile)
    sigma, step = profile.gps.sigma_m, profile.decision_step_s
    scorer = MissionScorer(mission, profile.reward)
    pos = np.array(mission.start, float)
    belief = GridBelief.from_fix(tm, pos, sigma, profile.planner.extent_m, mission.leg_bearing(0))
    out = []
    for k in range(steps):
        T_hat = float(np.clip(0.7 - 0.04 * k, 0.0, 1.0))
        d = planner.decide(belief, k * step, T_hat, scorer.progress, rng)
        out.append(np.asarray(d.q_values))
        new = pos + d.speed_mps * step * np.array([math.cos(d.course_rad), math.sin(d.course_rad)])
        scorer.step(*new)
        pos = new
        belief.predict(d.action_index, T_hat, d.reference_bearing_rad)
        belief.update(pos + rng.normal(0.0, sigma, 2), sigma)
    return out


@pytest.mark.parametrize("vehicle", sorted(MISSIONS))
def test_ta_pbvi_kernels_match_the_numpy_forms(vehicle: str) -> None:
    got = _pbvi_q(TAPBVIPlanner(), vehicle, MISSIONS[vehicle](), 5)
    want = _pbvi_q(_NumpyTAPBVI(), vehicle, MISSIONS[vehicle](), 5)
    assert len(got) == 5 and all(np.isfinite(q).all() for q in got)
    assert len({round(float(q.max()), 9) for q in got}) > 1  # the decisions differ: not one fixed answer
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)


@pytest.mark.parametrize("n", [1, 5, 8, 9, 16, 49, 128, 129, 300, 1000])
def test_pairwise_sum_is_numpys(n: int) -> None:
    from tvpomdp_hil.kernels import _pairwise_sum

    rng = np.random.default_rng(n)
    for _ in range(20):
        a = rng.normal(0.0, 1.0, n) * 10.0 ** rng.integers(-3, 4, n)
        assert _pairwise_sum(a, 0, n) == np.ascontiguousarray(np.broadcast_to(a, (2, n))).sum(axis=1)[0]


@pytest.mark.parametrize("planner", ["mpse", "ta-pbvi"])
def test_reset_loads_every_kernel_for_the_types_decisions_use(planner: str) -> None:
    """After ``reset`` (which calls ``warm_up``) each kernel holds its compiled form, and a mission's
    decisions add none: the warm-up used the argument types the planners pass."""
    import tvpomdp_hil.kernels as kernels
    from tvpomdp_hil.planning import make_planner

    names = [n for n in kernels.__all__ if n != "warm_up"]
    p = make_planner(planner)
    vehicle = "usv"
    profile = load_profile(vehicle)
    p.reset(MISSIONS[vehicle](), profile)
    after_reset = {n: len(getattr(kernels, n).signatures) for n in names}
    assert all(after_reset.values()), after_reset
    rng = np.random.default_rng(0)
    tm = TransitionModel.from_profile(profile)
    mission = MISSIONS[vehicle]()
    belief = GridBelief.from_fix(tm, np.array(mission.start, float), profile.gps.sigma_m, profile.planner.extent_m,
                                 mission.leg_bearing(0))
    scorer = MissionScorer(mission, profile.reward)
    for k in range(2):
        d = p.decide(belief, k * profile.decision_step_s, 0.8, scorer.progress, rng)
        belief.predict(d.action_index, 0.8, d.reference_bearing_rad)
    assert {n: len(getattr(kernels, n).signatures) for n in names} == after_reset


# ------------------------------------------------------------------------------ path geometry


def _ref_segment_distance(points, a, b):  # type: ignore[no-untyped-def]
    """``planning.geometry._segment_distance`` as it was in numpy (commit 107760d)."""
    abx, aby = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    l2 = np.maximum(abx * abx + aby * aby, 1e-18)
    apx = points[:, 0, None] - a[None, :, 0]
    apy = points[:, 1, None] - a[None, :, 1]
    t = np.clip((apx * abx + apy * aby) / l2, 0.0, 1.0)
    dx = apx - t * abx
    dy = apy - t * aby
    dist2 = dx * dx + dy * dy
    m = np.argmin(dist2, axis=1)
    rows = np.arange(points.shape[0])
    return np.sqrt(dist2[rows, m]), m, t[rows, m]


def _ref_band_distance(p, a, b, hw):  # type: ignore[no-untyped-def]
    """``PathGeometry._band_distance`` as it was in numpy (commit 107760d), without the half-width added."""
    abx, aby = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    l2 = np.maximum(abx * abx + aby * aby, 1e-18)
    apx = p[:, 0, None] - a[None, :, 0]
    apy = p[:, 1, None] - a[None, :, 1]
    t = np.clip((apx * abx + apy * aby) / l2, 0.0, 1.0)
    d = np.hypot(apx - t * abx, apy - t * aby)
    return np.min(d - hw[None, :], axis=1)


@pytest.mark.parametrize("seed", range(8))
def test_segment_kernels_match_the_numpy_forms(seed: int) -> None:
    from tvpomdp_hil.kernels import band_distance, segment_distance

    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 300)), int(rng.integers(1, 12))
    p = rng.normal(0.0, 40.0, (n, 2))
    a = rng.normal(0.0, 40.0, (m, 2))
    b = a + rng.normal(0.0, 15.0, (m, 2))
    b[0] = a[0]  # a degenerate segment
    if m > 1:
        a[1] = b[m - 1]  # a shared vertex: equal distances, the first segment is kept
    p[: min(n, m)] = a[: min(n, m)]  # points on the segments' ends
    hw = rng.uniform(0.5, 4.0, m)
    got, want = segment_distance(p, a, b), _ref_segment_distance(p, a, b)
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g, w)
    assert np.array_equal(band_distance(p, a, b, hw), _ref_band_distance(p, a, b, hw))
    assert np.unique(got[1]).size > 1 or m == 1  # more than one segment is nearest somewhere


@pytest.mark.parametrize("seed", range(4))
def test_csr_mix_is_scipys_product(seed: int) -> None:
    """The crossing rewards' action mix: scipy's CSR product, bit for bit (duplicates summed as
    ``csr_matrix`` stores them)."""
    from tvpomdp_hil.planning.problem import _mix

    rng = np.random.default_rng(seed)
    n_rows, n_moves, m = 30, 50, int(rng.integers(1, 40))
    nnz = 200
    rows, cols = rng.integers(0, n_rows, nnz), rng.integers(0, n_moves, nnz)
    mix = sp.csr_matrix((rng.random(nnz), (rows, cols)), shape=(n_rows, n_moves))
    x = rng.normal(0.0, 1.0, (n_moves, m)) * 10.0 ** rng.integers(-3, 4, (n_moves, m))
    got = _mix(mix, x)
    assert got.shape == (n_rows, m) and np.count_nonzero(got) > 0
    assert np.array_equal(got, mix @ x)


# ------------------------------------------------------------------------------ belief resampling


def _ref_bilinear_splat(f, w, na, nc):  # type: ignore[no-untyped-def]
    """The bilinear split of ``belief.resample_mass`` as it was in numpy (commit 107760d)."""
    f = f.copy()
    f[:, 0] = np.clip(f[:, 0], 0, na - 1)
    f[:, 1] = np.clip(f[:, 1], 0, nc - 1)
    b = np.floor(f).astype(np.int64)
    fr = f - b
    out = np.zeros(na * nc)
    for ai, aj, ww in (
        (0, 0, (1 - fr[:, 0]) * (1 - fr[:, 1])),
        (1, 0, fr[:, 0] * (1 - fr[:, 1])),
        (0, 1, (1 - fr[:, 0]) * fr[:, 1]),
        (1, 1, fr[:, 0] * fr[:, 1]),
    ):
        ii = np.minimum(b[:, 0] + ai, na - 1)
        jj = np.minimum(b[:, 1] + aj, nc - 1)
        out += np.bincount(ii * nc + jj, weights=w * ww, minlength=na * nc)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_bilinear_splat_matches_the_numpy_form(seed: int) -> None:
    from tvpomdp_hil.kernels import bilinear_splat

    rng = np.random.default_rng(seed)
    na, nc, n = 12, 9, 300
    f = np.stack([rng.uniform(-3.0, na + 2.0, n), rng.uniform(-3.0, nc + 2.0, n)], -1)  # some off the grid
    f[:10] = np.round(f[:10])  # on cell centres: a zero share
    w = rng.random(n)
    got = bilinear_splat(f, w, na, nc)
    assert np.array_equal(got, _ref_bilinear_splat(f, w, na, nc))
    assert math.isclose(got.sum(), w.sum(), rel_tol=1e-12)


def test_resampled_belief_keeps_mass_and_mean_on_a_turned_grid() -> None:
    """The planner's resampling (another frame's grid): total mass kept, the mean within a cell."""
    profile = load_profile("usv")
    tm = TransitionModel.from_profile(profile)
    b = GridBelief.from_fix(tm, np.array([3.0, -7.0]), 4.0, profile.planner.extent_m, 0.3)
    dst = Grid.around(LegFrame(np.array([-20.0, 5.0]), 1.1), np.zeros(2), tm.cell_m, 30, 26)
    dst = Grid.around(dst.frame, dst.frame.to_frame(b.mean_enu), tm.cell_m, 30, 26)
    p = b.resampled(dst)
    assert math.isclose(p.sum(), 1.0, rel_tol=1e-12)
    mean_uv = np.array([p.sum(axis=1) @ dst.u_centres, p.sum(axis=0) @ dst.v_centres])
    assert np.linalg.norm(dst.frame.to_enu(mean_uv) - b.mean_enu) < tm.cell_m


def test_cell_distances_match_the_numpy_form() -> None:
    """The value-to-go's distance from every cell centre to its row's target: the numpy form it replaced
    (ENU centres by ``Grid.centres_enu``, then ``hypot``; commit 107760d) to rounding: the centres' sums
    run without the fused multiply-adds BLAS may use."""
    from tvpomdp_hil.kernels import cell_distances

    rng = np.random.default_rng(7)
    for _ in range(20):
        frame = LegFrame(rng.normal(0.0, 500.0, 2), float(rng.uniform(-math.pi, math.pi)))
        g = Grid(frame, 2.0 * int(rng.integers(-200, 200)), 2.0 * int(rng.integers(-200, 200)), 2.0, 23, 17)
        targets = rng.normal(0.0, 500.0, (g.n_along, 2))
        d = g.centres_enu() - targets[:, None, :]
        want = np.hypot(d[..., 0], d[..., 1]).ravel()
        got = cell_distances(g.u_centres, g.v_centres, frame.axes, frame.origin, targets)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
        assert np.unique(np.round(got, 6)).size > g.n_along  # distances vary along each row, not one per row


@pytest.mark.parametrize(("n_terms", "entries"), [(3, 4), (2, 4), (4, 3), (3, 2)])
def test_backup_kernel_matches_the_numpy_form_on_random_inputs(n_terms: int, entries: int) -> None:
    """``backup_max`` against the numpy backup of ``_ref_values_after_root`` (gather per move, then the
    actions' mix and their max), on random moves with fewer entries than the widest and actions of
    ``n_terms`` moves: the general loops and the one-pass ones (4 entries, 3 moves) alike."""
    from tvpomdp_hil.kernels import backup_max

    rng = np.random.default_rng(10 * n_terms + entries)
    na, nc, mg = 9, 11, 2
    pw = nc + 2 * mg
    P = (na + 2 * mg) * pw
    ii, jj = np.meshgrid(np.arange(na), np.arange(nc), indexing="ij")
    interior = ((ii + mg) * pw + (jj + mg)).ravel()
    M, A = 7, 5
    move_n = rng.integers(1, entries + 1, M)
    move_n[0] = entries
    move_off = np.zeros((M, entries), np.int64)
    move_w = np.zeros((M, entries))
    for m in range(M):
        k = int(move_n[m])
        reach = (np.arange(-mg, mg + 1)[:, None] * pw + np.arange(-mg, mg + 1)).ravel()
        move_off[m, :k] = np.sort(rng.choice(reach, k, replace=False))
        move_w[m, :k] = rng.random(k)
    idx = rng.integers(0, M, (A, n_terms))
    coef = rng.random((A, n_terms))
    rn, rd = rng.normal(0.0, 1.0, (A + 2, na * nc)), rng.normal(0.0, 1.0, (A + 2, na * nc))
    rows = rng.permutation(A + 2)[:A]
    W = rng.normal(0.0, 10.0, P)
    cells = np.sort(rng.choice(na * nc, 60, replace=False))  # runs broken inside rows and at their ends
    T = 0.37
    Y = np.zeros((M, cells.size))
    for m in range(M):
        for e in range(int(move_n[m])):
            Y[m] += move_w[m, e] * W[interior[cells] + move_off[m, e]]
    q = T * rn[rows][:, cells] + (1.0 - T) * rd[rows][:, cells]
    for k in range(n_terms):
        q += coef[:, k, None] * Y[idx[:, k]]
    got = backup_max(W, interior, cells, move_off, move_w, move_n, idx, coef, rn, rd, rows, T)
    assert np.array_equal(got, q.max(axis=0))
    assert np.unique(np.argmax(q, axis=0)).size > 1  # different actions win at different cells
