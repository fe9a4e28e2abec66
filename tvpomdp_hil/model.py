"""The TV-POMDP model on a metric grid: frame, grid, transition kernels, GPS likelihood, rewards.

States
    Cells of a uniform grid of side ``cell_m`` laid over a local metric *frame*: an origin in the
    mission's ENU frame and a bearing ``β`` (rad, ENU, counter-clockwise from east). Frame
    coordinates are ``u`` (along ``β``) and ``v`` (to the left of ``β``). A grid is a window of
    ``n_along × n_cross`` cells starting at ``(u0, v0)``; cell ``(i, j)`` has its centre at
    ``u0 + (i + ½)c, v0 + (j + ½)c`` and flat index ``i·n_cross + j``. Windows move by whole cells
    (exact, no resampling) or are re-gridded by mass-conserving bilinear splitting.

Transitions
    One decision step of ``Δ = decision_step_s`` seconds under action ``a`` (speed ``v_a``, course
    offset ``o_a`` relative to the reference bearing) moves the vehicle by ``v_a Δ`` along the
    course: exactly (*nominal*, probability ``T_t``), or along the course rotated by ``θ``
    (*deviated*, probability ``1 − T_t``), ``θ ~ N(0, σ²)`` clipped to ``±clip`` (point masses
    ``Φ(−clip/σ)`` at the bounds, as the SITL and :mod:`tvpomdp_hil.evidence` draw it) or, with
    ``deviation_kind="truncated"``, renormalised on ``(−clip, clip)``. So

        ``T_t(s, a, ·) = T_t · N_a(s, ·) + (1 − T_t) · D_a(s, ·)``

    with ``N_a`` and ``D_a`` fixed. On a uniform grid both are translation invariant: each is a
    :class:`Stencil`, a short list of cell offsets and weights. ``N_a`` is the bilinear split of the
    displaced cell centre onto its four neighbours (the mean displacement is exactly ``v_a Δ``);
    ``D_a`` is the same split over a quadrature of ``θ`` (equal-width bins on ``[−clip, clip]``,
    each node at its bin's conditional mean, weighted by its exact Gaussian mass, plus the two clip
    masses). ``T_t`` enters only as the scalar mixing weight. On a finite grid the mass a stencil
    carries past the edge goes to one absorbing *outside* state (:func:`kernel_matrix`); rows sum
    to one exactly.

Observations
    A GPS fix ``z`` (ENU, m) with isotropic noise ``σ``: ``Ω(z | s')`` is the cell average of
    ``N(z; x, σ² I)``, i.e. the Gaussian mass of the cell around ``z``, which factorises into a
    ``u`` and a ``v`` factor in any rotated frame (:func:`gps_likelihood`, O(n_along + n_cross) to
    build). An average of ``n`` fixes is the same with ``σ/√n``.

Rewards (the paper's, per decision step; the geometry the planner evaluates them on)
    * USV: ``+reward.waypoint`` for each mission waypoint reached in order within
      ``reward.radius_m``, ``+reward.goal`` at the final goal — a function of the step's straight
      path segment, see :func:`waypoint_crossing_rewards`;
    * rover: ``reward.safe_step`` per step that ends in ``H_safe``, ``reward.unsafe_step`` per step
      that ends in ``H_unsafe`` (:func:`step_cost_cells`), ``+reward.goal`` on reaching the goal.
    How the planner keeps "in order" and mission progress is described in :mod:`tvpomdp_hil.planning`.

Pure numpy/scipy: no I/O, no clocks, no global random state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.special import ndtr

from .missions import Mission
from .profiles import Action, VehicleProfile

__all__ = [
    "DEVIATION_KINDS",
    "CrossingMoves",
    "CrossingScratch",
    "Grid",
    "LegFrame",
    "Stencil",
    "TransitionModel",
    "deviation_quadrature",
    "gps_likelihood",
    "kernel_matrix",
    "crossing_moves",
    "motion_stencils",
    "splat_stencil",
    "step_cost_cells",
    "waypoint_crossing_rewards",
]

DEVIATION_KINDS = ("clipped", "truncated")


# --------------------------------------------------------------------------------------------------
# frame and grid


@dataclass(frozen=True)
class LegFrame:
    """A local metric frame: ``origin`` (ENU, m) and ``bearing_rad`` of its ``u`` axis (ENU, CCW from east)."""

    origin: np.ndarray
    bearing_rad: float

    @property
    def axes(self) -> np.ndarray:
        """Rows ``e_u``, ``e_v`` as ENU unit vectors."""
        c, s = math.cos(self.bearing_rad), math.sin(self.bearing_rad)
        return np.array([[c, s], [-s, c]])

    def to_frame(self, points_enu: np.ndarray) -> np.ndarray:
        """ENU points ``(…, 2)`` → frame ``(u, v)`` (m)."""
        return (np.asarray(points_enu, dtype=float) - self.origin) @ self.axes.T

    def to_enu(self, points_uv: np.ndarray) -> np.ndarray:
        """Frame points ``(…, 2)`` → ENU (m)."""
        return np.asarray(points_uv, dtype=float) @ self.axes + self.origin

    def rotate_to_frame(self, vectors_enu: np.ndarray) -> np.ndarray:
        return np.asarray(vectors_enu, dtype=float) @ self.axes.T


@dataclass(frozen=True)
class Grid:
    """A window of ``n_along × n_cross`` square cells of side ``cell_m`` in ``frame``, from ``(u0, v0)``."""

    frame: LegFrame
    u0: float
    v0: float
    cell_m: float
    n_along: int
    n_cross: int

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_along, self.n_cross)

    @property
    def size(self) -> int:
        return self.n_along * self.n_cross

    @property
    def u_centres(self) -> np.ndarray:
        return self.u0 + (np.arange(self.n_along) + 0.5) * self.cell_m

    @property
    def v_centres(self) -> np.ndarray:
        return self.v0 + (np.arange(self.n_cross) + 0.5) * self.cell_m

    def centres_uv(self) -> np.ndarray:
        """Cell centres in frame coordinates, ``(n_along, n_cross, 2)``."""
        uu, vv = np.meshgrid(self.u_centres, self.v_centres, indexing="ij")
        return np.stack([uu, vv], axis=-1)

    def centres_enu(self) -> np.ndarray:
        """Cell centres in ENU, ``(n_along, n_cross, 2)``."""
        return self.frame.to_enu(self.centres_uv())

    def fractional_index(self, points_uv: np.ndarray) -> np.ndarray:
        """Continuous ``(i, j)`` of frame points, cell centres at integers."""
        p = np.asarray(points_uv, dtype=float)
        return np.stack(
            [(p[..., 0] - self.u0) / self.cell_m - 0.5, (p[..., 1] - self.v0) / self.cell_m - 0.5], -1
        )

    def shifted(self, di: int, dj: int) -> Grid:
        """The same grid moved by whole cells (exact: cell ``(i, j)`` of the new one is ``(i+di, j+dj)``)."""
        return Grid(
            self.frame,
            self.u0 + di * self.cell_m,
            self.v0 + dj * self.cell_m,
            self.cell_m,
            self.n_along,
            self.n_cross,
        )

    @staticmethod
    def around(
        frame: LegFrame,
        centre_uv: np.ndarray,
        cell_m: float,
        n_along: int,
        n_cross: int,
        along_fraction: float = 0.5,
    ) -> Grid:
        """A grid whose cell ``(⌊along_fraction·n_along⌋, ⌊n_cross/2⌋)`` holds ``centre_uv``, snapped to whole cells of the frame."""
        i0 = int(along_fraction * n_along)
        j0 = n_cross // 2
        u0 = math.floor(float(centre_uv[0]) / cell_m) * cell_m - i0 * cell_m
        v0 = math.floor(float(centre_uv[1]) / cell_m) * cell_m - j0 * cell_m
        return Grid(frame, u0, v0, cell_m, n_along, n_cross)


# --------------------------------------------------------------------------------------------------
# stencils (translation-invariant sparse kernels)


@dataclass(frozen=True)
class Stencil:
    """A translation-invariant kernel: from any cell ``(i, j)`` weight ``w[k]`` goes to ``(i+di[k], j+dj[k])``."""

    di: np.ndarray
    dj: np.ndarray
    w: np.ndarray

    def __post_init__(self) -> None:
        for a in (self.di, self.dj, self.w):
            a.setflags(write=False)

    @property
    def reach(self) -> int:
        """Largest |offset| in cells (0 for an empty stencil)."""
        return int(max(np.abs(self.di).max(initial=0), np.abs(self.dj).max(initial=0)))

    def mean_offset_m(self, cell_m: float) -> np.ndarray:
        """Expected displacement ``(u, v)`` in metres."""
        return np.array([np.dot(self.w, self.di), np.dot(self.w, self.dj)]) * cell_m

    def covariance_m2(self, cell_m: float) -> np.ndarray:
        d = np.stack([self.di, self.dj], -1) * cell_m
        mu = self.w @ d
        x = d - mu
        return (x * self.w[:, None]).T @ x

    def mixed(self, weight: float, other: Stencil, other_weight: float) -> Stencil:
        """``weight·self + other_weight·other`` as one stencil (offsets merged)."""
        return _merge(
            np.concatenate([self.di, other.di]),
            np.concatenate([self.dj, other.dj]),
            np.concatenate([weight * self.w, other_weight * other.w]),
        )

    def apply_push(self, mass: np.ndarray, margin: int) -> np.ndarray:
        """Push a mass array ``(n_a, n_c)`` through the stencil into a zero-padded ``(n_a+2m, n_c+2m)`` array."""
        na, nc = mass.shape
        out = np.zeros((na + 2 * margin, nc + 2 * margin))
        for di, dj, w in zip(self.di.tolist(), self.dj.tolist(), self.w.tolist(), strict=True):
            out[margin + di : margin + di + na, margin + dj : margin + dj + nc] += w * mass
        return out


def _merge(di: np.ndarray, dj: np.ndarray, w: np.ndarray, tol: float = 0.0) -> Stencil:
    keep = w > tol
    di, dj, w = di[keep].astype(np.int64), dj[keep].astype(np.int64), w[keep]
    if di.size == 0:
        return Stencil(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    key = np.stack([di, dj], -1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    ww = np.bincount(inv.ravel(), weights=w, minlength=len(uniq))
    return Stencil(uniq[:, 0].copy(), uniq[:, 1].copy(), ww)


def splat_stencil(offsets_cells: np.ndarray, weights: np.ndarray) -> Stencil:
    """Bilinear split of continuous offsets ``(K, 2)`` (in cells) with weights ``(K,)`` onto integer offsets.

    Each offset's weight goes to the four surrounding lattice points in proportion to the opposite
    rectangle's area, which keeps the total and the mean exactly.
    """
    off = np.asarray(offsets_cells, dtype=float).reshape(-1, 2)
    w = np.asarray(weights, dtype=float).ravel()
    base = np.floor(off)
    fr = off - base
    b = base.astype(np.int64)
    di = np.concatenate([b[:, 0], b[:, 0] + 1, b[:, 0], b[:, 0] + 1])
    dj = np.concatenate([b[:, 1], b[:, 1], b[:, 1] + 1, b[:, 1] + 1])
    ww = np.concatenate(
        [
            w * (1 - fr[:, 0]) * (1 - fr[:, 1]),
            w * fr[:, 0] * (1 - fr[:, 1]),
            w * (1 - fr[:, 0]) * fr[:, 1],
            w * fr[:, 0] * fr[:, 1],
        ]
    )
    # drop exact zeros (on-lattice offsets) and round-off dust
    return _merge(di, dj, ww, tol=1e-15)


def deviation_quadrature(
    sigma_rad: float, clip_rad: float, n: int = 15, kind: str = "clipped"
) -> tuple[np.ndarray, np.ndarray]:
    """Nodes ``θ`` (rad) and weights summing to one for the deviation law.

    ``n`` equal bins on ``[−clip, clip]``, each node at its bin's conditional mean with the bin's
    exact Gaussian mass; ``kind="clipped"`` adds the two point masses ``Φ(−clip/σ)`` at ``±clip``,
    ``kind="truncated"`` renormalises instead.
    """
    if kind not in DEVIATION_KINDS:
        raise ValueError(f"deviation kind must be one of {DEVIATION_KINDS}, got {kind!r}")
    if not (sigma_rad > 0 and clip_rad > 0 and n >= 1):
        raise ValueError(f"need sigma > 0, clip > 0, n >= 1; got {sigma_rad}, {clip_rad}, {n}")
    edges = np.linspace(-clip_rad, clip_rad, n + 1) / sigma_rad
    mass = ndtr(edges[1:]) - ndtr(edges[:-1])
    pdf = np.exp(-0.5 * edges**2) / math.sqrt(2 * math.pi)
    nodes = sigma_rad * (pdf[:-1] - pdf[1:]) / np.where(mass > 0, mass, 1.0)
    nodes = np.where(mass > 0, nodes, 0.5 * sigma_rad * (edges[1:] + edges[:-1]))
    if kind == "clipped":
        tail = float(ndtr(-clip_rad / sigma_rad))
        nodes = np.concatenate([[-clip_rad], nodes, [clip_rad]])
        mass = np.concatenate([[tail], mass, [tail]])
    return nodes, mass / mass.sum()


def motion_stencils(
    distance_m: float,
    course_rad: float,
    sigma_rad: float,
    clip_rad: float,
    cell_m: float,
    n_quad: int = 15,
    kind: str = "clipped",
) -> tuple[Stencil, Stencil]:
    """``(N, D)`` stencils of a straight move of ``distance_m`` along ``course_rad`` (frame angle)."""
    nodes, wq = deviation_quadrature(sigma_rad, clip_rad, n_quad, kind)
    d = distance_m / cell_m
    nominal = splat_stencil(np.array([[d * math.cos(course_rad), d * math.sin(course_rad)]]), np.ones(1))
    ang = course_rad + nodes
    deviation = splat_stencil(np.stack([d * np.cos(ang), d * np.sin(ang)], -1), wq)
    return nominal, deviation


@dataclass
class TransitionModel:
    """The fixed parts ``N_a``, ``D_a`` of the TV-POMDP kernel for a profile's actions on cells of ``cell_m``.

    Actions' courses are frame angles (course offset relative to the frame's bearing).
    :meth:`stencils_for` builds (and caches) the pair for a frame rotated against the reference
    bearing, e.g. for a belief kept in a frame other than the leg the action was chosen on.
    """

    actions: tuple[Action, ...]
    step_s: float
    cell_m: float
    sigma_rad: float
    clip_rad: float
    n_quad: int = 15
    kind: str = "clipped"
    nominal: tuple[Stencil, ...] = field(init=False)
    deviation: tuple[Stencil, ...] = field(init=False)
    _cache: dict[tuple[int, int], tuple[Stencil, Stencil]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pairs = [self._build(a, 0.0) for a in self.actions]
        self.nominal = tuple(p[0] for p in pairs)
        self.deviation = tuple(p[1] for p in pairs)
        self._cache = {}

    @classmethod
    def from_profile(
        cls, profile: VehicleProfile, cell_m: float | None = None, n_quad: int = 15, kind: str = "clipped"
    ) -> TransitionModel:
        return cls(
            profile.actions,
            profile.decision_step_s,
            cell_m or profile.planner.cell_m,
            profile.disturbance.sigma_rad,
            profile.disturbance.clip_rad,
            n_quad,
            kind,
        )

    def _build(self, a: Action, rotation_rad: float) -> tuple[Stencil, Stencil]:
        return motion_stencils(
            a.speed_mps * self.step_s,
            a.course_offset_rad + rotation_rad,
            self.sigma_rad,
            self.clip_rad,
            self.cell_m,
            self.n_quad,
            self.kind,
        )

    @property
    def reach_cells(self) -> int:
        """Largest offset any stencil reaches (cells)."""
        return max(max(s.reach for s in self.nominal), max(s.reach for s in self.deviation))

    def displacement_m(self, action_index: int) -> np.ndarray:
        """Nominal displacement ``(u, v)`` (m) of one step in the reference frame."""
        a = self.actions[action_index]
        d = a.speed_mps * self.step_s
        return np.array([d * math.cos(a.course_offset_rad), d * math.sin(a.course_offset_rad)])

    def stencils_for(self, action_index: int, rotation_rad: float = 0.0) -> tuple[Stencil, Stencil]:
        """``(N_a, D_a)`` in a frame whose bearing is ``rotation_rad`` less than the action's reference bearing."""
        key = (action_index, int(round(rotation_rad * 1e6)))
        if key[1] == 0:
            return self.nominal[action_index], self.deviation[action_index]
        if key not in self._cache:
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[key] = self._build(self.actions[action_index], rotation_rad)
        return self._cache[key]

    def stencil(self, action_index: int, T: float, rotation_rad: float = 0.0) -> Stencil:
        """The mixed kernel ``T·N_a + (1−T)·D_a`` as one stencil."""
        n, d = self.stencils_for(action_index, rotation_rad)
        return n.mixed(T, d, 1.0 - T)


def kernel_matrix(grid: Grid, stencil: Stencil) -> sp.csr_matrix:
    """``(S+1, S+1)`` row-stochastic matrix of a stencil on a finite grid; state ``S`` is the absorbing outside."""
    na, nc = grid.shape
    S = grid.size
    ii, jj = np.meshgrid(np.arange(na), np.arange(nc), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    rows, cols, vals = [], [], []
    for di, dj, w in zip(stencil.di, stencil.dj, stencil.w, strict=True):
        ti, tj = ii + di, jj + dj
        inside = (ti >= 0) & (ti < na) & (tj >= 0) & (tj < nc)
        rows.append(np.arange(S))
        cols.append(np.where(inside, ti * nc + tj, S))
        vals.append(np.full(S, w))
    rows.append(np.array([S]))
    cols.append(np.array([S]))
    vals.append(np.array([1.0]))
    m = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(S + 1, S + 1)
    )
    return m.tocsr()  # duplicates (several stencil points outside) are summed


# --------------------------------------------------------------------------------------------------
# observation


def _axis_mass(centres: np.ndarray, half: float, z: float, sigma: float) -> np.ndarray:
    if sigma <= 0:
        return (np.abs(centres - z) <= half).astype(float)
    return ndtr((centres + half - z) / sigma) - ndtr((centres - half - z) / sigma)


def gps_likelihood(grid: Grid, fix_enu: np.ndarray, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Separable ``Ω(z | s)`` for a fix: ``(l_u (n_along,), l_v (n_cross,))``, ``Ω = outer(l_u, l_v) / c²``.

    Each factor is the Gaussian mass of the cell's extent around the fix; the product is the cell
    average of ``N(z; x, σ² I)`` times the cell area (a constant that the Bayes update cancels).
    """
    zu, zv = grid.frame.to_frame(np.asarray(fix_enu, dtype=float))
    h = 0.5 * grid.cell_m
    return _axis_mass(grid.u_centres, h, float(zu), sigma_m), _axis_mass(
        grid.v_centres, h, float(zv), sigma_m
    )


# --------------------------------------------------------------------------------------------------
# rewards


class CrossingMoves(NamedTuple):
    """The per-move set-up of :func:`waypoint_crossing_rewards`, which depends only on the outcomes,
    their segment offsets and the cell size (:func:`crossing_moves`): a caller that passes the same
    outcomes every decision (a planner's fixed action set) builds it once. It keeps the arrays it was
    built from, which the call checks by identity."""

    displacements: np.ndarray
    outcome_action: np.ndarray
    outcome_weight: np.ndarray
    segment_offsets: np.ndarray | None
    cell_m: float
    du: np.ndarray  # (K,) along-track displacement (m)
    dv: np.ndarray  # (K,) cross-track displacement (m)
    fl: np.ndarray  # (K,) ⌊du / c⌋
    frac: np.ndarray  # (K,) du / c − ⌊du / c⌋
    cu: np.ndarray  # (K,) the move's direction (unit; (du, dv) / 1 for a zero move)
    cv: np.ndarray
    length: np.ndarray  # (K,) its length (m)
    ok_u: np.ndarray  # (K,) bool: cu is not (near) zero
    ok_v: np.ndarray
    offsets: np.ndarray  # (K, 2) segment offsets (zeros: none)
    weight: np.ndarray  # (K,) float outcome weights
    action: np.ndarray  # (K,) int64 result rows

    def built_from(
        self, displacements: np.ndarray, outcome_action: np.ndarray, outcome_weight: np.ndarray,
        segment_offsets: np.ndarray | None, cell_m: float,
    ) -> bool:
        """Whether these are the very arrays (and the cell size) it was built from."""
        return (
            self.displacements is displacements and self.outcome_action is outcome_action
            and self.outcome_weight is outcome_weight and self.segment_offsets is segment_offsets
            and self.cell_m == cell_m
        )


def crossing_moves(
    displacements: np.ndarray, outcome_action: np.ndarray, outcome_weight: np.ndarray, cell_m: float,
    segment_offsets: np.ndarray | None = None,
) -> CrossingMoves:
    """The per-move set-up of :func:`waypoint_crossing_rewards` for these outcomes on cells of ``cell_m``."""
    du = displacements[:, 0]
    e = du / cell_m
    fl = np.floor(e)
    frac = e - fl
    # per move: length and direction; a (near) zero component degenerates the capsule's band
    dv = np.ascontiguousarray(displacements[:, 1], dtype=float)
    L = np.hypot(du, dv)
    Ls = np.where(L > 0, L, 1.0)
    cu, cv = du / Ls, dv / Ls
    offsets = np.zeros((du.size, 2)) if segment_offsets is None else np.asarray(segment_offsets, float)
    return CrossingMoves(
        displacements, outcome_action, outcome_weight, segment_offsets, float(cell_m),
        np.ascontiguousarray(du, dtype=float), dv, fl, frac, cu, cv, L, np.abs(cu) > 1e-12,
        np.abs(cv) > 1e-12, np.ascontiguousarray(offsets, dtype=float),
        np.ascontiguousarray(outcome_weight, dtype=float), np.ascontiguousarray(outcome_action, dtype=np.int64),
    )


class CrossingScratch:
    """Work arrays of :func:`waypoint_crossing_rewards` kept between calls: its two run accumulators,
    the touched-row flags and the result (~0.3 MB each for a planner's layout or root). Hand-kept
    rather than left to the allocator: glibc serves a fresh array that large from fresh pages (an
    ``mmap``, or a heap top it trimmed back to the system), and their page faults cost more than the
    kernel's arithmetic. The kernel leaves the accumulators zero for the next call. A result computed
    with a scratch is a view of its buffer, valid until the next call with the same scratch; one
    scratch serves one caller at a time."""

    def __init__(self) -> None:
        self._starts = np.zeros(0)
        self._ends = np.zeros(0)
        self._touched = np.zeros(0, np.bool_)
        self._out = np.empty(0)
        self._spans = np.empty(0, np.int64)

    def arrays(self, n_acc: int, n_blocks: int, n_res: int, n_spans: int = 0) -> tuple[np.ndarray, ...]:
        """``(starts, ends, touched, out, spans)`` of at least these sizes: one that is short is
        replaced by a zeroed one of at least twice its size, so that calls whose sizes vary (the root's
        support) grow them a few times, not on every new maximum."""
        if self._starts.size < n_acc:
            n = max(n_acc, 2 * self._starts.size)
            self._starts, self._ends = np.zeros(n), np.zeros(n)
        if self._touched.size < n_blocks:
            self._touched = np.zeros(max(n_blocks, 2 * self._touched.size), np.bool_)
        if self._out.size < n_res:
            self._out = np.empty(max(n_res, 2 * self._out.size))
        if self._spans.size < n_spans:
            self._spans = np.empty(max(n_spans, 2 * self._spans.size), np.int64)
        return self._starts, self._ends, self._touched, self._out, self._spans


def waypoint_crossing_rewards(
    u_rows: np.ndarray,
    grid: Grid,
    displacements: np.ndarray,
    outcome_action: np.ndarray,
    outcome_weight: np.ndarray,
    n_actions: int,
    waypoints_uv: np.ndarray,
    waypoint_values: np.ndarray,
    radius_m: float | np.ndarray,
    segment_offsets: np.ndarray | None = None,
    columns: np.ndarray | None = None,
    pick: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    moves: CrossingMoves | None = None,
    scratch: CrossingScratch | None = None,
) -> np.ndarray:
    """Expected waypoint reward of one step from each cell, per action: ``(n_actions, len(u_rows), n_cross)``.

    An outcome ``k`` (displacement ``displacements[k]`` (m, frame), belonging to action
    ``outcome_action[k]`` with probability ``outcome_weight[k]``) started at a cell centre earns
    ``waypoint_values[w]`` when it *crosses the station* ``u_w`` of waypoint ``w`` forward and its
    straight segment passes within ``radius_m`` of the waypoint. "Crosses" is judged on the cells
    the move lands in, so that it telescopes on the grid: the kernel splits the end point between
    the rows below and above it (weights ``1−f``, ``f``), and the step earns the value times the
    share of the landing mass whose row centre is at or past ``u_w``, minus one if the start row's
    already was (a move back across the station pays the credit back). The credit thus telescopes:
    along any path of cells a waypoint is paid at most once net, so it needs no memory in the state.
    ``u_rows`` (sorted) are the rows of ``grid`` to evaluate. Cost is linear in the number of
    (outcome, row, waypoint) crossings: each adds to a contiguous run of cells in ``v``.
    Several radii (a 1-D ``radius_m``) give the mean of the single-radius results, with the crossings
    enumerated once and one running sum. ``segment_offsets`` ``(K, 2)`` (m, frame; optional) moves
    each outcome's straight segment, for the radius test only, to run from the start plus its offset
    to there plus its displacement (the straight part of a step that begins with a turn); which rows
    cross a station, and so the telescoping, still follow the displacement alone. ``columns``
    (sorted, distinct; optional) evaluates only those columns, ``(n_actions, len(u_rows), len(columns))``:
    each run is cut to the columns it covers, so the running sum spans those alone (a belief's support
    at the root needs a few of ``n_cross``); the sums agree with the full result to rounding.
    ``pick`` (positions in ``u_rows``, positions in ``columns``; with ``columns``) returns only those
    cells, ``(n_actions, len(pick[0]))``: the same values as indexing the result with them.
    ``moves`` (optional): :func:`crossing_moves` of these very outcome arrays, segment offsets and
    the grid's cell size, built once by a caller that repeats them (else built here; other arrays
    raise ``ValueError``). ``scratch`` (optional): work arrays reused across calls
    (:class:`CrossingScratch`); the result is then a view of its buffer.
    """
    radii = np.atleast_1d(np.asarray(radius_m, dtype=float)).ravel()
    rows = np.asarray(u_rows, dtype=np.int64)
    nr, nc = rows.size, grid.n_cross
    n_out = nc if columns is None else len(columns)
    if pick is not None and columns is None:
        raise ValueError("pick needs columns")
    shape = (n_actions, nr, n_out) if pick is None else (n_actions, len(pick[0]))
    wps = np.asarray(waypoints_uv, dtype=float).reshape(-1, 2)
    if wps.size == 0 or rows.size == 0 or len(displacements) == 0:
        return np.zeros(shape)
    uc = grid.u_centres[rows]
    if np.any(np.diff(uc) < 0):
        raise ValueError("u_rows must be sorted")
    c = grid.cell_m
    if moves is None:
        moves = crossing_moves(displacements, outcome_action, outcome_weight, c, segment_offsets)
    elif not moves.built_from(displacements, outcome_action, outcome_weight, segment_offsets, c):
        raise ValueError("moves were built from other outcome arrays, segment offsets or cell size than these")
    cols = np.zeros(0, np.int64) if columns is None else np.ascontiguousarray(columns, dtype=np.int64)
    none = np.zeros(0, np.int64)
    pick_row, pick_col = (none, none) if pick is None else (np.asarray(p, dtype=np.int64).ravel() for p in pick)
    n_res = n_actions * (nr * n_out if pick is None else pick_row.size)
    n_acc, n_spans = n_actions * nr * (n_out + 1), 4 * moves.du.size * wps.shape[0]
    if scratch is None:
        starts, ends, touched = np.zeros(n_acc), np.zeros(n_acc), np.zeros(n_actions * nr, np.bool_)
        out, spans = np.empty(n_res), np.empty(n_spans, np.int64)
    else:
        starts, ends, touched, out, spans = scratch.arrays(n_acc, n_actions * nr, n_res, n_spans)
    # compiled loop (see tvpomdp_hil.kernels for why); imported here so that a process that never
    # plans does not import numba
    from .kernels import crossing_runs

    m = moves
    res = crossing_runs(
        uc, m.du, m.dv, m.fl, m.frac, m.cu, m.cv, m.length, m.ok_u, m.ok_v, np.ascontiguousarray(wps),
        np.ascontiguousarray(waypoint_values, dtype=float), m.weight, m.action, np.ascontiguousarray(radii),
        m.offsets, float(grid.v0), float(c), int(nc), int(n_actions), cols,
        np.ascontiguousarray(pick_row), np.ascontiguousarray(pick_col), starts, ends, touched, out, spans,
    )
    return res.reshape(shape)


def step_cost_cells(
    mission: Mission, points_enu: np.ndarray, safe_step: float, unsafe_step: float
) -> np.ndarray:
    """Per-step reward of ending a step at each point: ``safe_step`` in ``H_safe``, else ``unsafe_step``."""
    if safe_step == 0.0 and unsafe_step == 0.0:
        return np.zeros(np.asarray(points_enu).shape[:-1])
    return np.where(mission.in_safe(points_enu), safe_step, unsafe_step).astype(float)
