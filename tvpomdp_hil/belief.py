"""The belief over the vehicle's position: a discrete Bayes filter on a moving grid window.

``b'(s') ∝ Ω(z | s') Σ_s T̂_t(s' | s, a) b(s)`` over the cells of a :class:`~tvpomdp_hil.model.Grid`.

What a cycle is
    The state is the vehicle's position at a decision instant. Once per decision step the controller
    calls :meth:`GridBelief.predict` with the action that was executed, the reference bearing its
    course offset was relative to (the leg it was chosen on) and the estimate ``T̂_t``; then it feeds
    the position evidence of the step's end: :meth:`GridBelief.update` with a fix (``σ`` of the
    GPS) or :meth:`GridBelief.update_fixes` with the last few fixes, averaged (``σ/√n``; they must
    describe the same instant — e.g. the fixes of the last ~0.3 s, or a track filter's position
    with its own ``σ``). Fixes taken in the middle of a step are not evidence about the step's
    end state and should not be fed here (the course evidence of the step is
    :mod:`tvpomdp_hil.evidence`'s job). Calling ``update`` several times at one instant is exact
    (independent fixes multiply).

Cost, bounded per fix
    A prediction is one slice-add per stencil entry over the window (``O(S·|stencil|)``, S the
    cells of the window); an update is a separable Gaussian (``O(n_along + n_cross)`` to build)
    and one multiply over the window (``O(S)``). Nothing grows with the mission.

The window
    The grid keeps its frame bearing (the one it was created with) and follows the vehicle by whole
    cells, which is exact: after every prediction, if the mass's mean is more than a quarter of the
    window from the centre (or mass reached the margin) the window shifts to re-centre it. Mass that
    would still fall outside is moved to the nearest border cell, so no mass is lost.
    :meth:`GridBelief.recentre` re-grids explicitly — by an exact whole-cell shift when the bearing
    is kept, by mass-conserving bilinear splitting when it changes (one spread of < 1 cell, so do it
    on leg changes, not every step). :meth:`GridBelief.resampled` gives the mass on any other grid
    (the planner's) without touching the filter.

After an update, cells below ``1e-12`` of the peak are set to zero (the update renormalises), which
keeps the support — and the cost of the next prediction — compact. A fix so far from the belief
that every cell's likelihood underflows resets the belief to the fix (``FixUpdate.reset``); the
controller should log it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model import Grid, LegFrame, TransitionModel, gps_likelihood
from .profiles import VehicleProfile

__all__ = ["DEVIATION_FLOOR", "FixUpdate", "GridBelief"]

_TINY = 1e-300
_DUST = 1e-12  # relative to the peak, after an update
# The least weight the prediction gives the deviated stencil, whatever T̂ says: a real vehicle always has
# some unmodelled motion, and a prediction with no spread beyond the nominal move's bilinear split (T̂ → 1)
# is one the fixes cannot move, so a slipped vehicle would be lost. 0.05 from a measurement of the
# belief's error against truth (bench/task_candidates/bench_belief_floor.py; figures in bench/task_candidates/README.md).
# Only the filter uses it; the planner's kernels keep T̂ as it is.
DEVIATION_FLOOR = 0.05


@dataclass(frozen=True)
class FixUpdate:
    """Result of one Bayes update: log marginal likelihood of the fix (log 1/m²) and whether it reset."""

    log_evidence: float
    reset: bool


def _clamped_window(padded: np.ndarray, r0: int, c0: int, na: int, nc: int) -> np.ndarray:
    """The ``na × nc`` window at ``(r0, c0)`` of ``padded``, with the mass outside moved to the nearest border cell."""
    if r0 >= 0 and c0 >= 0 and r0 + na <= padded.shape[0] and c0 + nc <= padded.shape[1]:
        inner = padded[r0 : r0 + na, c0 : c0 + nc]
        if math.isclose(float(inner.sum()), float(padded.sum()), rel_tol=0.0, abs_tol=1e-15):
            return inner.copy()
    rows = np.clip(np.arange(padded.shape[0]) - r0, 0, na - 1)
    cols = np.clip(np.arange(padded.shape[1]) - c0, 0, nc - 1)
    idx = rows[:, None] * nc + cols[None, :]
    return np.bincount(idx.ravel(), weights=padded.ravel(), minlength=na * nc).reshape(na, nc)


def resample_mass(src: Grid, probs: np.ndarray, dst: Grid) -> np.ndarray:
    """Mass of ``probs`` on ``src`` moved onto ``dst`` by bilinear splitting of cell centres (total kept).

    Exact (a copy) when ``dst`` is ``src`` shifted by whole cells in the same frame; mass whose
    centre falls outside ``dst`` goes to the nearest border cell.
    """
    p = np.asarray(probs, dtype=float)
    if (
        dst.cell_m == src.cell_m
        and dst.frame.bearing_rad == src.frame.bearing_rad
        and np.array_equal(dst.frame.origin, src.frame.origin)
    ):
        di = (dst.u0 - src.u0) / src.cell_m
        dj = (dst.v0 - src.v0) / src.cell_m
        if abs(di - round(di)) < 1e-9 and abs(dj - round(dj)) < 1e-9:
            di, dj = int(round(di)), int(round(dj))
            m = max(abs(di), abs(dj), dst.n_along, dst.n_cross)
            pad = np.zeros((src.n_along + 2 * m, src.n_cross + 2 * m))
            pad[m : m + src.n_along, m : m + src.n_cross] = p
            return _clamped_window(pad, m + di, m + dj, dst.n_along, dst.n_cross)
    nz = np.nonzero(p)
    w = p[nz]
    centres = src.frame.to_enu(np.stack([src.u_centres[nz[0]], src.v_centres[nz[1]]], -1))
    f = dst.fractional_index(dst.frame.to_frame(centres))
    # the split itself compiled (one pass per corner instead of a dozen array passes; the planner
    # resamples the belief onto its grid at every decision): imported here, so that a process whose
    # belief only ever shifts by whole cells does not import numba
    from .kernels import bilinear_splat

    out = bilinear_splat(np.ascontiguousarray(f), np.ascontiguousarray(w), dst.n_along, dst.n_cross)
    return out.reshape(dst.shape)


class GridBelief:
    """A probability mass over the cells of ``grid`` (``probs`` shaped ``grid.shape``, summing to one).

    ``deviation_floor`` (class attribute, default :data:`DEVIATION_FLOOR`): the least weight of the
    deviated stencil in :meth:`predict`."""

    deviation_floor: float = DEVIATION_FLOOR

    def __init__(self, model: TransitionModel, grid: Grid, probs: np.ndarray) -> None:
        p = np.asarray(probs, dtype=float)
        if p.shape != grid.shape:
            raise ValueError(f"probs shape {p.shape} does not match grid {grid.shape}")
        if not np.all(np.isfinite(p)) or p.min() < 0 or p.sum() <= 0:
            raise ValueError("probs must be finite, non-negative and not all zero")
        if grid.cell_m != model.cell_m:
            raise ValueError(f"grid cell {grid.cell_m} m differs from the model's {model.cell_m} m")
        self.model = model
        self.grid = grid
        self.probs = p / p.sum()

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_fix(
        cls,
        model: TransitionModel,
        fix_enu: np.ndarray,
        sigma_m: float,
        extent_m: float,
        bearing_rad: float = 0.0,
    ) -> GridBelief:
        """A square window of side ``extent_m`` in a frame of ``bearing_rad`` around a fix, ``b ∝ Ω(z | ·)``."""
        n = max(1, int(round(extent_m / model.cell_m)))
        frame = LegFrame(np.asarray(fix_enu, dtype=float).copy(), float(bearing_rad))
        grid = Grid.around(frame, np.zeros(2), model.cell_m, n, n)
        lu, lv = gps_likelihood(grid, fix_enu, sigma_m)
        p = np.outer(lu, lv)
        if p.sum() <= 0:
            p = np.zeros(grid.shape)
            p[n // 2, n // 2] = 1.0
        return cls(model, grid, p)

    @classmethod
    def from_profile(
        cls,
        profile: VehicleProfile,
        fix_enu: np.ndarray,
        sigma_m: float | None = None,
        bearing_rad: float = 0.0,
        n_quad: int = 15,
    ) -> GridBelief:
        """The filter a profile asks for (cells ``[planner].cell_m``, window ``extent_m``, its deviation
        law) started from a fix with ``σ`` (default the profile's GPS ``σ``)."""
        tm = TransitionModel.from_profile(profile, n_quad=n_quad)
        sigma = profile.gps.sigma_m if sigma_m is None else sigma_m
        return cls.from_fix(tm, fix_enu, sigma, profile.planner.extent_m, bearing_rad)

    def copy(self) -> GridBelief:
        """An independent, bit-identical copy."""
        out = GridBelief.__new__(GridBelief)
        out.model, out.grid, out.probs = self.model, self.grid, self.probs.copy()
        return out

    # ---------------------------------------------------------------- filter

    def predict(self, action_index: int, T_hat: float, reference_bearing_rad: float) -> None:
        """Push the belief through ``(1−w)·N_a + w·D_a``, ``w = max(1−T̂, deviation_floor)``, for one
        decision step (:data:`DEVIATION_FLOOR`: the prediction keeps a spread the fixes can move).

        ``reference_bearing_rad`` is the bearing (ENU) the action's course offset was relative to.
        """
        if not 0.0 <= T_hat <= 1.0:
            raise ValueError(f"T_hat must be in [0, 1], got {T_hat}")
        rot = _wrap(reference_bearing_rad - self.grid.frame.bearing_rad)
        nom, dev = self.model.stencils_for(action_index, rot)
        margin = max(nom.reach, dev.reach) + 1
        na, nc = self.grid.shape
        pushed = np.zeros((na + 2 * margin, nc + 2 * margin))
        nzr = np.flatnonzero(self.probs.any(axis=1))
        nzc = np.flatnonzero(self.probs.any(axis=0))
        r0, r1, c0, c1 = int(nzr[0]), int(nzr[-1]) + 1, int(nzc[0]), int(nzc[-1]) + 1
        block = self.probs[r0:r1, c0:c1]
        w_dev = max(1.0 - T_hat, self.deviation_floor)
        for st, weight in ((nom, 1.0 - w_dev), (dev, w_dev)):
            if weight == 0.0:
                continue
            for di, dj, w in zip(st.di.tolist(), st.dj.tolist(), st.w.tolist(), strict=True):
                a, b = margin + di, margin + dj
                pushed[a + r0 : a + r1, b + c0 : b + c1] += (weight * w) * block
        self._adopt_padded(pushed, margin)

    def update(self, fix_enu: np.ndarray, sigma_m: float) -> FixUpdate:
        """Bayes update with one position fix of isotropic std ``sigma_m`` (m)."""
        lu, lv = gps_likelihood(self.grid, fix_enu, sigma_m)
        post = self.probs * lu[:, None] * lv[None, :]
        total = float(post.sum())
        c2 = self.grid.cell_m**2
        if total > _TINY and math.isfinite(total):
            post /= total
            # drop dust far below the peak so the support (and the cost of a prediction) stays compact
            post[post < _DUST * post.max()] = 0.0
            self.probs = post / post.sum()
            return FixUpdate(math.log(total / c2), False)
        # the fix is incompatible with the belief: restart from the fix alone
        fresh = GridBelief.from_fix(
            self.model, fix_enu, sigma_m, self.grid.n_along * self.grid.cell_m, self.grid.frame.bearing_rad
        )
        fresh = fresh.regridded_like(self.grid.n_along, self.grid.n_cross)
        self.grid, self.probs = fresh.grid, fresh.probs
        return FixUpdate(-math.inf, True)

    def update_fixes(self, fixes_enu: np.ndarray, sigma_m: float) -> FixUpdate:
        """Bayes update with ``n`` fixes of one instant, as their mean with ``σ/√n``."""
        f = np.asarray(fixes_enu, dtype=float).reshape(-1, 2)
        if f.shape[0] == 0:
            raise ValueError("need at least one fix")
        return self.update(f.mean(axis=0), sigma_m / math.sqrt(f.shape[0]))

    # ---------------------------------------------------------------- window

    def regridded_like(self, n_along: int, n_cross: int) -> GridBelief:
        if (n_along, n_cross) == self.grid.shape:
            return self
        g = Grid.around(self.grid.frame, self._mean_uv(), self.grid.cell_m, n_along, n_cross)
        return GridBelief(self.model, g, resample_mass(self.grid, self.probs, g))

    def recentre(self, bearing_rad: float | None = None, centre_enu: np.ndarray | None = None) -> None:
        """Move the window to ``centre_enu`` (default: the mean) and optionally turn it to ``bearing_rad``.

        Keeping the bearing shifts by whole cells (exact); a new bearing re-grids by bilinear
        splitting. Total mass is kept in both cases.
        """
        frame = self.grid.frame
        if bearing_rad is not None and _wrap(bearing_rad - frame.bearing_rad) != 0.0:
            frame = LegFrame(frame.origin, float(bearing_rad))
        centre = self.mean_enu if centre_enu is None else np.asarray(centre_enu, dtype=float)
        g = Grid.around(frame, frame.to_frame(centre), self.grid.cell_m, self.grid.n_along, self.grid.n_cross)
        self.probs = resample_mass(self.grid, self.probs, g)
        self.grid = g

    def resampled(self, grid: Grid) -> np.ndarray:
        """The belief's mass on another grid (mass-conserving; the filter is not changed)."""
        return resample_mass(self.grid, self.probs, grid)

    def _adopt_padded(self, padded: np.ndarray, margin: int) -> None:
        na, nc = self.grid.shape
        rows = padded.sum(axis=1)
        cols = padded.sum(axis=0)
        total = rows.sum()
        mi = float(rows @ np.arange(rows.size)) / total - margin
        mj = float(cols @ np.arange(cols.size)) / total - margin
        ci, cj = (na - 1) / 2.0, (nc - 1) / 2.0
        inner = padded[margin : margin + na, margin : margin + nc].sum()
        leaked = total - inner > 1e-12 * total
        di = dj = 0
        if leaked or abs(mi - ci) > na / 4.0 or abs(mj - cj) > nc / 4.0:
            di, dj = int(round(mi - ci)), int(round(mj - cj))
        self.probs = _clamped_window(padded, margin + di, margin + dj, na, nc)
        self.probs /= self.probs.sum()
        if di or dj:
            self.grid = self.grid.shifted(di, dj)

    # ---------------------------------------------------------------- summaries

    def _mean_uv(self) -> np.ndarray:
        p = self.probs
        return np.array([p.sum(axis=1) @ self.grid.u_centres, p.sum(axis=0) @ self.grid.v_centres])

    @property
    def mean_enu(self) -> np.ndarray:
        """Mean position (ENU, m)."""
        return self.grid.frame.to_enu(self._mean_uv())

    @property
    def covariance_enu(self) -> np.ndarray:
        """Position covariance (ENU, m²), including the ``c²/12`` spread of a cell."""
        p = self.probs
        g = self.grid
        mu = self._mean_uv()
        du = g.u_centres - mu[0]
        dv = g.v_centres - mu[1]
        cuu = p.sum(axis=1) @ du**2
        cvv = p.sum(axis=0) @ dv**2
        cuv = du @ p @ dv
        c_uv = np.array([[cuu, cuv], [cuv, cvv]]) + np.eye(2) * g.cell_m**2 / 12.0
        A = g.frame.axes
        return A.T @ c_uv @ A

    @property
    def entropy(self) -> float:
        """Shannon entropy of the cell masses (nats)."""
        p = self.probs[self.probs > 0]
        return float(-(p * np.log(p)).sum())

    def summary(self) -> dict[str, float | list[float] | int]:
        """A small JSON-ready record for logging."""
        m = self.mean_enu
        c = self.covariance_enu
        return {
            "mean_e_m": float(m[0]),
            "mean_n_m": float(m[1]),
            "cov_ee_m2": float(c[0, 0]),
            "cov_en_m2": float(c[0, 1]),
            "cov_nn_m2": float(c[1, 1]),
            "entropy_nats": self.entropy,
            "support_cells": int(np.count_nonzero(self.probs > 1e-9)),
            "max_prob": float(self.probs.max()),
        }


def _wrap(a: float) -> float:
    w = (a + math.pi) % (2 * math.pi) - math.pi
    return 0.0 if abs(w) < 1e-12 else w
