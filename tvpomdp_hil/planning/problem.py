"""The planning problem: one mission's time-varying grid POMDP, separate from the solvers that act on it.

:class:`GridTVPOMDP` holds what every solver plans on (see :mod:`tvpomdp_hil.planning` for the
model): the horizon and discount, the kernels ``N_a``/``D_a`` (root and reduced levels, as sparse
operators and as shared straight moves), the action subsets below the root, the reward outcomes,
the path geometry and waypoint values, and per leg and window placement the :class:`LocalLayout`
(terminal value-to-go, step rewards, absorbing rows, waypoint-crossing rewards). Per decision,
:meth:`GridTVPOMDP.local` gives the :class:`LocalModel` a solver needs (layout, the belief's
support, the cells still backed up). ``T`` is not part of the problem: a solver is handed a ``T``
sequence over the horizon (:class:`TTrend` extrapolates the estimate within ``Δmax``).

Solvers: :mod:`tvpomdp_hil.planning.mpse` (QMDP over time-varying value iteration; also the oracle
and nominal reference rows), :mod:`tvpomdp_hil.planning.baselines` (DT-POMDP, TA-PBVI, TA-DESPOT).
Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from ..belief import GridBelief
from ..evidence import DEFAULT_HEADING_GAIN
from ..missions import Mission, check_flyable
from ..model import (
    CrossingScratch,
    Grid,
    LegFrame,
    Stencil,
    TransitionModel,
    crossing_moves,
    deviation_quadrature,
    splat_stencil,
    waypoint_crossing_rewards,
)
from ..profiles import VehicleProfile
from ..progress import MissionProgress
from .base import reference_bearing
from .geodesic import CorridorGeodesic
from .geometry import PathGeometry, PathMetrics, bilinear_upsample_matrix
from .risk_to_go import CorridorRiskToGo

__all__ = [
    "MIN_VALUE_RATIO",
    "TIE_BREAK",
    "GridTVPOMDP",
    "LocalLayout",
    "LocalModel",
    "ProblemOptions",
    "TTrend",
    "T_schedule",
    "turn_offsets",
]

TIE_BREAK = 1e-3  # share of the uncut value-to-go kept under a time limit: progress breaks ties, no more
MIN_VALUE_RATIO = 1e-6  # a waypoint's discounted value at the start of its leg, at least (see max_leg_m)


def _gamma_pow(g: float, x: np.ndarray) -> np.ndarray:
    """``g ** x`` for an array ``x``, as ``exp(x · ln g)`` for ``0 < g``: numpy's vectorised ``exp`` is
    ~3.5x faster than its ``pow`` on the USV's ~5 100 padded cells (the layout's costliest calls), and
    agrees with it to a few 1e-16 relative at the terminal's exponents; ``g ≤ 0`` takes ``**``."""
    if g <= 0.0:
        return g**x
    return np.exp(x * math.log(g))


def T_schedule(T_hat: float, slope: float, horizon: int, delta_max: float) -> np.ndarray:
    """``T`` assumed for steps ``0..horizon-1``: ``T̂ + k·slope``, ``|slope| ≤ Δmax``, clipped to [0, 1]."""
    s = float(np.clip(slope, -delta_max, delta_max))
    return np.clip(T_hat + s * np.arange(horizon), 0.0, 1.0)


def _deep_action_set(profile: VehicleProfile, n_speeds: int) -> np.ndarray:
    """Action indices used below the root: every course at ``n_speeds`` speed levels (max, spread down to
    the slowest), one action for each distinct zero-speed move."""
    speeds = np.unique(profile.speeds)
    moving = speeds[speeds > 0]
    if moving.size == 0 or n_speeds >= speeds.size:
        keep_speeds = speeds
    else:
        k = max(1, min(n_speeds, moving.size))
        picks = (
            np.linspace(moving.size - 1, 0, k + 1)[:k].round().astype(int)
        )  # the fastest, then evenly down
        keep_speeds = moving[np.unique(picks)]
        if speeds[0] == 0.0 and n_speeds > keep_speeds.size:
            keep_speeds = np.concatenate([[0.0], keep_speeds])
    out: list[int] = []
    zero_taken = False
    for a in profile.actions:
        if a.speed_mps not in keep_speeds:
            continue
        if a.speed_mps == 0.0:
            if zero_taken:
                continue
            zero_taken = True
        out.append(a.index)
    return np.array(out, dtype=np.int64)


def _reach_rows(offsets: list[tuple[int, int]]) -> np.ndarray:
    """``(R, 3)``: for each row offset ``di`` among the cell offsets ``(di, dj)``, ``di`` and the
    least and greatest ``dj`` with it."""
    rows: dict[int, list[int]] = {}
    for di, dj in offsets:
        rows.setdefault(di, []).append(dj)
    return np.array([(di, min(js), max(js)) for di, js in sorted(rows.items())], np.int64).reshape(-1, 3)


def _sorted_flat_stencils(stencils: list[Stencil], pw: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat padded offsets ``(M, E)`` in increasing order, their weights ``(M, E)`` (zero-padded) and
    entry counts ``(M,)``: each stencil's gather from a padded grid of width ``pw``, summed in that
    order by :func:`~tvpomdp_hil.kernels.backup_max`."""
    E = max(st.w.size for st in stencils)
    off = np.zeros((len(stencils), E), np.int64)
    w = np.zeros((len(stencils), E))
    n = np.zeros(len(stencils), np.int64)
    for m, st in enumerate(stencils):
        o = st.di * pw + st.dj
        order = np.argsort(o, kind="stable")
        off[m, : o.size], w[m, : o.size], n[m] = o[order], st.w[order], o.size
    return off, w, n


@dataclass(frozen=True)
class _MoveBasis:
    """The backups' kernels of a set of actions as mixtures of a few shared straight moves.

    Each action's nominal move and each node of its deviation quadrature is a straight move
    (distance, frame angle); identical moves of different actions — the nominal of one course is a
    deviation node of its neighbour when the clip is a multiple of the course step — are one move
    (the bilinear split of that move as flat padded offsets ``move_off``, weights ``move_w`` and entry
    counts ``move_n``, :func:`_sorted_flat_stencils`). Action ``a`` then is
    ``Σ_k (T·w_nom[a,k] + (1−T)·w_dev[a,k]) · move[idx[a,k]]``, exactly ``T·N_a + (1−T)·D_a`` of the
    level's :class:`~tvpomdp_hil.model.TransitionModel`.
    """

    move_off: np.ndarray  # (M, E) flat padded offsets, increasing
    move_w: np.ndarray  # (M, E)
    move_n: np.ndarray  # (M,) entries per move
    reach_rows: np.ndarray  # (R, 3) per row offset di of any move's landing cells: di, min dj, max dj
    n_moves: int
    idx: np.ndarray  # (A, K) move rows
    w_nom: np.ndarray  # (A, K)
    w_dev: np.ndarray  # (A, K)


def _move_basis(
    profile: VehicleProfile, actions: np.ndarray, n_quad: int, kind: str, grid: Grid, margin: int
) -> _MoveBasis:
    th, wq = deviation_quadrature(profile.disturbance.sigma_rad, profile.disturbance.clip_rad, n_quad, kind)
    keys: dict[tuple[float, float], int] = {}
    moves: list[tuple[float, float]] = []
    rows: list[dict[int, list[float]]] = []

    def key_of(dist: float, ang: float) -> int:
        k = (round(dist, 9), round(math.atan2(math.sin(ang), math.cos(ang)), 9))
        if dist == 0.0:
            k = (0.0, 0.0)
        if k not in keys:
            keys[k] = len(moves)
            moves.append((dist, ang))
        return keys[k]

    for a in actions:
        act = profile.actions[int(a)]
        dist = act.speed_mps * profile.decision_step_s
        entry: dict[int, list[float]] = {}
        entry.setdefault(key_of(dist, act.course_offset_rad), [0.0, 0.0])[0] += 1.0
        for t, w in zip(th, wq, strict=True):
            entry.setdefault(key_of(dist, act.course_offset_rad + float(t)), [0.0, 0.0])[1] += float(w)
        rows.append(entry)
    K = max(len(e) for e in rows)
    idx = np.zeros((len(rows), K), np.int64)
    w_nom = np.zeros((len(rows), K))
    w_dev = np.zeros((len(rows), K))
    for i, e in enumerate(rows):
        for k, (m, (wn, wd)) in enumerate(sorted(e.items())):
            idx[i, k], w_nom[i, k], w_dev[i, k] = m, wn, wd
    c = grid.cell_m
    stencils = [
        splat_stencil(np.array([[d * math.cos(g) / c, d * math.sin(g) / c]]), np.ones(1)) for d, g in moves
    ]
    off, w, n = _sorted_flat_stencils(stencils, grid.n_cross + 2 * margin)
    landing = [(int(di), int(dj)) for st in stencils for di, dj in zip(st.di, st.dj, strict=True)]
    return _MoveBasis(off, w, n, _reach_rows(landing), len(moves), idx, w_nom, w_dev)


def _padded_stencil_arrays(stencils: list[Stencil], pw: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat offsets and weights ``(A, P)`` (zero-weight padding) for gathers from a padded grid."""
    P = max(s.w.size for s in stencils)
    off = np.zeros((len(stencils), P), np.int64)
    w = np.zeros((len(stencils), P))
    for k, s in enumerate(stencils):
        off[k, : s.w.size] = s.di * pw + s.dj
        w[k, : s.w.size] = s.w
    return off, w


@dataclass
class LocalLayout:
    """Everything of one decision that depends on the grid's placement and progress but not on ``T``."""

    key: tuple
    grid: Grid
    terminal: np.ndarray  # (P,) heuristic value on the padded grid
    step_reward: np.ndarray  # (P,) reward of ending a step in each padded cell
    done: np.ndarray  # (P,) bool: past the goal, absorbing with value 0
    absorbing: np.ndarray  # (P,) bool: not backed up, valued by ``terminal`` (``done``, and rows past a turn)
    deep_rn: np.ndarray  # (A', S) waypoint reward, nominal outcome
    deep_rd: np.ndarray  # (A', S) waypoint reward, expected over the deviation
    wps_uv: np.ndarray
    wp_values: np.ndarray


@dataclass(frozen=True)
class _NearWaypoints:
    """The waypoints of one layout: ``uv``/``values`` of the ones paid by crossing (see
    :meth:`GridTVPOMDP.near_waypoints`), ``idx_all`` their indices followed by the first one that is
    not (if any), ``through_index`` the last of ``idx_all``; ``turn``: the run ends because the next
    leg is not one the held frame can follow (a turn beyond the actions' course span, or a leg whose
    station rises by no more than the reach radius), not because it is out of reach."""

    uv: np.ndarray
    values: np.ndarray
    idx_all: np.ndarray
    through_index: int
    turn: bool  # the run ends at a turn the frame cannot follow (not at the window's reach)


def _value_from(values: np.ndarray, stations_m: np.ndarray, gamma: float, step_len_m: float) -> np.ndarray:
    """``C_j = Σ_{k≥j} value_k γ^((s_k − s_j)/L)``: what the waypoints from ``j`` on are worth, discounted,
    to a vehicle at waypoint ``j`` following the path at full speed (one step per ``L`` metres)."""
    out = np.zeros(values.size)
    acc = 0.0
    for j in range(values.size - 1, -1, -1):
        if j < values.size - 1:
            acc *= gamma ** ((stations_m[j + 1] - stations_m[j]) / step_len_m)
        acc += float(values[j])
        out[j] = acc
    return out


def turn_offsets(
    moves: np.ndarray, heading_rad: float, step_s: float, yaw_rate_max_rad_s: float,
    gain_per_s: float | None, n_samples: int = 64,
) -> np.ndarray:
    """Where each move's straight part really runs when the vehicle starts the step on ``heading_rad``
    (rad, same frame as ``moves``): ``(U, 2)`` offsets (m) of the track's end from the move's own end.

    A move ``(du, dv)`` is a course and a speed held for ``step_s``; the heading follows the autopilot's
    loop of :func:`tvpomdp_hil.rollout.heading_response` (slew at ``yaw_rate_max_rad_s`` down to the
    gain's knee, then ``e^{−k t}``; vectorised over the moves here), and the track is its integral at
    the move's speed (trapezoid on ``n_samples`` times). After the turn the track runs parallel to the
    move, shifted by this offset: at 2.5 m/s and 30°/s a 90° turn puts it ~5 m to the outside.
    Zero-length moves have no offset.
    """
    d = np.asarray(moves, float).reshape(-1, 2)
    speed = np.hypot(d[:, 0], d[:, 1]) / step_s
    course = np.arctan2(d[:, 1], d[:, 0])
    err0 = (course - heading_rad + math.pi) % (2.0 * math.pi) - math.pi
    a, sign, w = np.abs(err0)[:, None], np.sign(err0)[:, None], yaw_rate_max_rad_s
    t = np.linspace(0.0, step_s, n_samples)[None, :]
    if gain_per_s is None:
        err = np.maximum(a - w * t, 0.0)
    else:
        knee = w / gain_per_s
        t1 = np.maximum(0.0, a - knee) / w
        start = np.minimum(a, knee)
        err = np.where(t <= t1, a - w * t, start * np.exp(-gain_per_s * np.maximum(t - t1, 0.0)))
    psi = course[:, None] - sign * err
    # the gap to the held course only: the part of the track that differs from the move
    gx, gy = np.cos(psi) - np.cos(course)[:, None], np.sin(psi) - np.sin(course)[:, None]
    off = np.stack([np.trapezoid(gx, t, axis=1), np.trapezoid(gy, t, axis=1)], -1) * speed[:, None]
    off[speed <= 0.0] = 0.0
    return off


def _shared_moves(
    displacements: np.ndarray, outcome_action: np.ndarray, outcome_weight: np.ndarray, n_actions: int
) -> tuple[np.ndarray, sp.csr_matrix]:
    """The distinct displacements ``(U, 2)`` (equal to 1 nm) of a set of reward outcomes, and the
    ``(n_actions, U)`` matrix of their weights per result row."""
    d = np.asarray(displacements, float).reshape(-1, 2)
    _, first, inv = np.unique(np.round(d, 9), axis=0, return_index=True, return_inverse=True)
    moves = d[first]
    mix = sp.csr_matrix(
        (np.asarray(outcome_weight, float), (np.asarray(outcome_action, np.int64), inv.ravel())),
        shape=(n_actions, moves.shape[0]),
    )
    return moves, mix


def _mix(mix: sp.csr_matrix, per_move: np.ndarray) -> np.ndarray:
    """``mix @ per_move`` (the same sums in the same order, :func:`~tvpomdp_hil.kernels.csr_mix`)."""
    from ..kernels import csr_mix  # compiled: scipy's product costs more in its call than in its sums

    return csr_mix(mix.indptr, mix.indices, mix.data, np.ascontiguousarray(per_move, dtype=float))


class TTrend:
    """The ``T`` sequence a solver plans with: ``T̂`` plus its change since the previous call per
    decision step, clipped to ``±Δmax`` (:func:`T_schedule`); ``extrapolate=False`` holds ``T̂``.
    Stateful across a mission's decisions (the previous ``(t, T̂)``)."""

    def __init__(self, horizon: int, delta_max: float, step_s: float, extrapolate: bool = True) -> None:
        self.horizon, self.delta_max, self.step_s = int(horizon), float(delta_max), float(step_s)
        self.extrapolate = bool(extrapolate)
        self._last: tuple[float, float] | None = None

    def __call__(self, t_s: float, T_hat: float) -> np.ndarray:
        slope = 0.0
        if self.extrapolate and self._last is not None:
            t0, T0 = self._last
            steps = (t_s - t0) / self.step_s
            if steps > 0.5:
                slope = (T_hat - T0) / steps
        self._last = (t_s, T_hat)
        return T_schedule(T_hat, slope, self.horizon, self.delta_max)


@dataclass(frozen=True)
class ProblemOptions:
    """How a mission is cast as a grid POMDP; ``None`` takes the profile's ``[planner]`` value.

    ``horizon_steps``, ``discount``, ``delta_max`` (bound on ``|T_{k+1} − T_k|``), ``extent_m``
    (cross-track width of the window, m), ``along_m`` (its length; default: the extent or enough for
    all but the last step of the horizon to stay on it, whichever is longer), ``along_fraction``
    (where the vehicle sits along the window, 0 = back edge), ``deep_speeds`` / ``deeper_speeds``
    (speed levels kept one step below the root / further down; every course is kept), ``n_quad`` /
    ``n_quad_deep`` (bins of the deviation quadrature at the root / below it; the two clip masses
    come on top), ``support_mass`` / ``max_support`` (belief cells kept for a decision),
    ``aim_fraction`` / ``aim_levels`` (a waypoint passed within this fraction of the scored radius,
    at least one cell, pays in full, and by ``aim_levels`` equal steps less out to the scored
    radius), ``model_turns`` (waypoint credit on each move's track after the vehicle's turn from the
    leg's bearing, :func:`turn_offsets`; ``False``: every course taken at once), ``time_limit_s``
    (the task's time limit in mission seconds, ``None``: none; see :meth:`GridTVPOMDP.reach_m`).
    """

    horizon_steps: int | None = None
    discount: float | None = None
    delta_max: float | None = None
    extent_m: float | None = None
    along_m: float | None = None
    along_fraction: float = 0.15
    deep_speeds: int = 1
    deeper_speeds: int = 1
    n_quad: int = 5
    n_quad_deep: int = 1
    support_mass: float = 0.9999
    max_support: int = 64
    aim_fraction: float = 0.5
    aim_levels: int = 3
    model_turns: bool = True
    time_limit_s: float | None = None

    def __post_init__(self) -> None:
        if self.time_limit_s is not None and not (math.isfinite(self.time_limit_s) and self.time_limit_s > 0.0):
            raise ValueError(f"time_limit_s must be a positive number of seconds or None, got {self.time_limit_s}")
        if not 0.0 < self.aim_fraction <= 1.0:
            raise ValueError(f"aim_fraction must be in (0, 1], got {self.aim_fraction}")
        if self.aim_levels < 1:
            raise ValueError(f"aim_levels must be at least 1, got {self.aim_levels}")


@dataclass
class LocalModel:
    """One decision's local model: the layout, the belief's support on it, and which padded cells a
    solver backs up (``live``: interior and not absorbing; the rest keep ``value_at_rest``, the
    terminal value-to-go, 0 past the goal)."""

    lay: LocalLayout
    beta: float  # the frame's bearing (rad, ENU): the actions' course offsets are relative to it
    cells: np.ndarray  # support, interior flat indices
    weights: np.ndarray
    padded: Grid
    live: np.ndarray  # (P,) bool
    value_at_rest: np.ndarray  # (P,)


class GridTVPOMDP:
    """A mission's time-varying grid POMDP for one vehicle (see the module docstring).

    Built once per mission; raises :class:`~tvpomdp_hil.errors.ConfigError` (via
    :func:`~tvpomdp_hil.missions.check_flyable`) for a mission it cannot represent. Layouts are
    cached: a second request on the same placement and progress returns the same object.
    """

    def __init__(self, mission: Mission, profile: VehicleProfile, options: ProblemOptions | None = None) -> None:
        o = options or ProblemOptions()
        self.options = o
        pl = profile.planner
        self.mission = mission
        self.profile = profile
        self.along_fraction = o.along_fraction
        self.deep_speeds, self.deeper_speeds = o.deep_speeds, o.deeper_speeds
        self.n_quad, self.n_quad_deep = o.n_quad, o.n_quad_deep
        self.support_mass, self.max_support = o.support_mass, o.max_support
        self.aim_fraction, self.aim_levels = o.aim_fraction, int(o.aim_levels)
        self.model_turns = bool(o.model_turns)
        self.horizon = int(o.horizon_steps or pl.horizon_steps)
        self.gamma = float(pl.discount if o.discount is None else o.discount)
        self.delta_max = float(pl.delta_max if o.delta_max is None else o.delta_max)
        extent = float(o.extent_m or pl.extent_m)
        self.cell = pl.cell_m
        step_len = float(profile.speeds.max() * profile.decision_step_s)
        # long enough ahead that all but the last step of the horizon stay on the grid
        along = o.along_m or max(
            extent, (self.horizon - 1) * step_len / (1.0 - self.along_fraction) + 2 * self.cell
        )
        self.n_along = max(4, int(math.ceil(float(along) / self.cell)))
        self.n_cross = max(4, int(round(extent / self.cell)))
        # kernels and waypoint rewards share one deviation quadrature per level, so that a waypoint's
        # credit and the mass the kernel lands past its station agree exactly (no double credit)
        self.tm = TransitionModel.from_profile(profile, self.cell, n_quad=self.n_quad)
        self.tm_deep = TransitionModel.from_profile(profile, self.cell, n_quad=self.n_quad_deep)
        self.margin = max(self.tm.reach_cells, self.tm_deep.reach_cells) + 1
        self.geometry = PathGeometry(mission)
        # the mission's choice of distance-to-go in a corridor (the centreline's path length by default)
        self.geodesic = (
            CorridorGeodesic(mission)
            if mission.value_to_go in ("geodesic", "risk") and mission.corridor_centerline is not None
            else None
        )
        self.deep = _deep_action_set(profile, self.deep_speeds)
        na, nc, m = self.n_along, self.n_cross, self.margin
        self.pw = nc + 2 * m
        self.ph = na + 2 * m
        proto = Grid(LegFrame(np.zeros(2), 0.0), 0.0, 0.0, self.cell, na, nc)
        deeper = _deep_action_set(profile, min(self.deeper_speeds, self.deep_speeds))
        self.deeper_rows = np.flatnonzero(
            np.isin(self.deep, deeper)
        )  # rows of the deep set kept further down
        self.move_ops = {
            level: (sel, _move_basis(profile, self.deep[sel], self.n_quad_deep, self.tm_deep.kind, proto, m))
            for level, sel in (("deep", np.arange(self.deep.size)), ("deeper", self.deeper_rows))
        }
        A = len(profile.actions)
        self.root_n_off, self.root_n_w = _padded_stencil_arrays(list(self.tm.nominal), self.pw)
        self.root_d_off, self.root_d_w = _padded_stencil_arrays(list(self.tm.deviation), self.pw)
        ii, jj = np.meshgrid(np.arange(na), np.arange(nc), indexing="ij")
        self.interior = ((ii + m) * self.pw + (jj + m)).ravel()
        # reward outcomes per action: the nominal move (rows 0..A-1 of the result) and a quadrature of
        # the deviated ones (rows A..2A-1); finer at the root than below it
        L = profile.speeds * profile.decision_step_s
        c = profile.course_offsets
        self.root_outcomes = self._outcomes(profile, np.arange(A), self.n_quad)
        self.deep_outcomes = self._outcomes(profile, self.deep, self.n_quad_deep)
        self.step_len_m = float(L.max())
        max_off = float(np.max(np.abs(c))) if c.size else 0.0
        self._max_offset = max_off
        self._lateral_len = max(self.step_len_m * math.sin(max(max_off, 1e-3)), 1e-6)
        self.stop_action = self._slowest_action(profile)
        check_flyable(mission, profile.reward.radius_m, self.max_leg_m)
        # a crossing pays in full within the aim radius and less toward the scored one (equal shares of
        # ``aim_levels`` radii from there out to it): the plan passes close to the centre, with room for
        # the position error (GPS, filter lag) the scorer on truth sees, and the values stay smooth in
        # the start cell (a single 0/1 radius makes them jump with the course grid)
        r = profile.reward.radius_m
        inner = min(max(self.aim_fraction * r, self.cell), r)
        self.aim_radii_m = np.linspace(inner, r, self.aim_levels) if self.aim_levels > 1 else np.array([inner])
        # the planner's value of a waypoint: the paper's reward, or — for a vehicle whose reward pays
        # only the goal (the rover) on a plain track mission, whose waypoints are the task — the goal's,
        # so that reaching a waypoint outweighs cutting its corner; the scorer still scores the paper's
        rw = profile.reward
        self.waypoint_value = float(rw.waypoint)
        if self.waypoint_value <= 0.0 and mission.corridor_centerline is None:
            self.waypoint_value = float(rw.goal)
        n = len(mission.waypoints)
        self._values = np.full(n, self.waypoint_value)
        self._values[-1] = rw.goal
        self._stations = self.geometry.stations_m
        self._value_from = _value_from(self._values, self._stations, self.gamma, self.step_len_m)
        self.time_limit_s = o.time_limit_s
        self.step_s = float(profile.decision_step_s)
        # the terminal heuristic is smooth: evaluate it on every other cell and interpolate
        self._coarse_i, self._coarse_Mi = bilinear_upsample_matrix(self.ph, 2)
        self._coarse_j, self._coarse_Mj = bilinear_upsample_matrix(self.pw, 2)
        self._layout: LocalLayout | None = None
        self._shared: dict[tuple, tuple] = {}
        self._near_cache: dict[tuple, tuple] = {}  # near_waypoints' part per leg and frame
        self._crossing_scratch = CrossingScratch()  # crossing_rewards' work arrays, reused per call
        # value_to_go = "risk": the rover MDP's expected return to go under T̂ replaces the terminal value
        self.risk_to_go = (
            CorridorRiskToGo(mission, profile, discount=self.gamma, aim_radii_m=self.aim_radii_m)
            if mission.value_to_go == "risk" else None
        )

    @property
    def max_leg_m(self) -> float:
        """The longest leg the planner accepts (m): its waypoint's discounted value seen from the leg's
        start, ``γ^(leg/L)``, is at least ``MIN_VALUE_RATIO`` of its value, so the value-to-go that
        steers the vehicle along the leg is never a vanishing fraction of the other terms."""
        if self.gamma >= 1.0:
            return math.inf
        return self.step_len_m * math.log(1.0 / MIN_VALUE_RATIO) / math.log(1.0 / self.gamma)

    @staticmethod
    def _outcomes(profile: VehicleProfile, actions: np.ndarray, n_quad: int) -> tuple[np.ndarray, ...]:
        """Displacements (m, frame), result row and probability of each reward outcome of ``actions``."""
        th, wq = deviation_quadrature(profile.disturbance.sigma_rad, profile.disturbance.clip_rad, n_quad)
        L = profile.speeds[actions] * profile.decision_step_s
        c = profile.course_offsets[actions]
        n = actions.size
        ang = np.concatenate([c, (c[:, None] + th[None, :]).ravel()])
        dist = np.concatenate([L, np.repeat(L, th.size)])
        disp = np.stack([dist * np.cos(ang), dist * np.sin(ang)], -1)
        row = np.concatenate([np.arange(n), n + np.repeat(np.arange(n), th.size)])
        weight = np.concatenate([np.ones(n), np.tile(wq, n)])
        return disp, row, weight

    @staticmethod
    def _slowest_action(profile: VehicleProfile) -> int:
        slow = min(profile.actions, key=lambda a: (a.speed_mps, abs(a.course_offset_rad)))
        return slow.index

    def support(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The most likely cells of the flat belief ``b`` holding ``support_mass`` of it (at most
        ``max_support``), and their renormalised weights."""
        order = np.argsort(-b, kind="stable")
        cum = np.cumsum(b[order])
        k = int(np.searchsorted(cum, self.support_mass * cum[-1])) + 1
        k = max(1, min(k, self.max_support))
        cells = order[:k]
        w = b[cells]
        return cells, w / w.sum()

    # ------------------------------------------------------------------------------------ layout

    def reach_m(self, t_s: float | None) -> float | None:
        """How far (m) the vehicle can still go at full speed after a horizon that starts at mission
        time ``t_s``, before the task's time limit; ``None`` when there is no limit (or no time given).

        The terminal value counts only the waypoints within this distance along the path (one the
        vehicle cannot reach in time is worth nothing). A reward that pays only the goal (the rover's
        corridor) is left as it is: were the goal out of reach in time, every safe policy would cost the
        same, and progress toward it is the tie-break. The horizon's own steps are not truncated: a
        limit that falls inside the last horizon (the final ``horizon · step`` seconds) still pays their
        crossings."""
        if self.time_limit_s is None or t_s is None:
            return None
        left_s = self.time_limit_s - (float(t_s) + self.horizon * self.step_s)
        return max(0.0, left_s) * self.step_len_m / self.step_s

    def layout_for(
        self, belief: GridBelief, progress: MissionProgress, beta: float, t_s: float | None = None,
        T_hat: float | None = None,
    ) -> LocalLayout:
        """The window around the belief's mean in the leg frame of bearing ``beta`` (rad), with its
        rewards and terminal heuristic (for a decision at mission time ``t_s``: what the time limit
        leaves reachable, :meth:`reach_m`); reused while the placement, progress and the binding part
        of that reach stay the same. With ``value_to_go = "risk"`` the terminal value is
        :class:`~tvpomdp_hil.planning.risk_to_go.CorridorRiskToGo` under ``T_hat``'s bucket (required
        then, and part of the reuse key)."""
        k = progress.next_index
        origin = self.mission.start if k == 0 else self.mission.waypoints[k - 1]
        frame = LegFrame(np.asarray(origin, float), beta)
        grid = Grid.around(
            frame, frame.to_frame(belief.mean_enu), self.cell, self.n_along, self.n_cross, self.along_fraction
        )
        reach = self.reach_m(t_s) if self.waypoint_value > 0.0 else None
        if reach is not None:
            # the limit binds only if the path left from beyond the window is longer than the reach
            ahead_m = self._stations[-1] - self._stations[min(k, self._stations.size - 1)]
            window_m = math.hypot(self.n_along + 2 * self.margin, self.pw) * self.cell
            if reach > ahead_m + 2.0 * window_m:
                reach = None
            else:
                reach = round(reach / self.cell) * self.cell  # whole cells: layouts are reused within one
        risk_T = None
        if self.risk_to_go is not None:  # the terminal value depends on T̂'s bucket
            if T_hat is None:
                raise ValueError("value_to_go = 'risk' needs T_hat for the layout")
            risk_T = self.risk_to_go.bucket(float(T_hat)) * self.risk_to_go.T_step
        key = (k, beta, grid.u0, grid.v0, reach, risk_T)
        if self._layout is not None and self._layout.key == key:
            return self._layout
        self._layout = self._build_layout(key, grid, progress, reach)
        return self._layout

    def _build_layout(
        self, key: tuple, grid: Grid, progress: MissionProgress, reach_m: float | None = None
    ) -> LocalLayout:
        na, nc, m, c = self.n_along, self.n_cross, self.margin, self.cell
        padded = Grid(grid.frame, grid.u0 - m * c, grid.v0 - m * c, c, na + 2 * m, nc + 2 * m)
        centre = grid.frame.to_enu(np.array([grid.u0 + 0.5 * na * c, grid.v0 + 0.5 * nc * c]))
        radius = 0.5 * math.hypot(na + 2 * m, nc + 2 * m) * c
        near = self.near_waypoints(grid, progress.next_index)
        ci, cj = self._coarse_i, self._coarse_j
        # ENU centres of the coarse cells only: the value-to-go's distances on every cell come from the
        # frame coordinates (:func:`~tvpomdp_hil.kernels.cell_distances`)
        uv = np.empty((ci.size, cj.size, 2))
        uv[..., 0] = padded.u_centres[ci][:, None]
        uv[..., 1] = padded.v_centres[cj][None, :]
        coarse = self.geometry.metrics(
            grid.frame.to_enu(uv.reshape(-1, 2)), progress.next_index, centre, radius,
            through_index=near.through_index,
        )

        def up(x: np.ndarray) -> np.ndarray:
            return (self._coarse_Mi @ x.reshape(ci.size, cj.size) @ self._coarse_Mj.T).ravel()

        # distances are smooth away from the polylines themselves, so linear interpolation from every
        # other cell is accurate where it matters (the corridor's edges, far from its centreline)
        if coarse.corridor_m is not None:
            outside = np.maximum(up(coarse.corridor_m) - self.geometry.half_width_m, 0.0)
        else:
            outside = np.zeros(padded.size)
        met = PathMetrics(up(coarse.cross_track_m), up(coarse.remaining_m), outside)
        rw = self.profile.reward
        g = self.gamma

        def G(steps: np.ndarray) -> np.ndarray:
            if g >= 1.0:
                return steps
            # G(0) = 0 exactly: the power (the block's costliest call) only where the steps are not zero
            # (every cell's distance outside H_safe, for a mission without a corridor)
            nz = steps != 0.0
            if nz.all():
                return (1.0 - _gamma_pow(g, steps)) / (1.0 - g)
            out = np.zeros_like(steps)
            out[nz] = (1.0 - _gamma_pow(g, steps[nz])) / (1.0 - g)
            return out

        kappa = self.waypoint_value / self.geometry.mean_spacing_m
        step_reward = np.where(met.outside_m > 0.0, rw.unsafe_step, rw.safe_step).astype(float)
        # value-to-go from each cell: straight to the first waypoint still ahead of it, then along the
        # path at full speed (``γ`` per step length ``L``). For the near waypoints "ahead" is the
        # crossing rule's own test (the cell's row is before the station), so a waypoint is never both
        # credited and still expected; once every near one is behind a row, its target is the first
        # far one. With no near waypoint left and the goal among them, the row is past the goal: done.
        u_near = near.uv[:, 0]
        j0 = np.searchsorted(u_near - 1e-9, padded.u_centres, side="right")  # per padded row
        left = j0 < near.idx_all.size
        target = near.idx_all[np.minimum(j0, near.idx_all.size - 1)]
        row_target = np.repeat(target, padded.n_cross)
        if self.risk_to_go is not None:  # value_to_go = "risk": the rover MDP's return to go replaces the heuristic
            risk_T = key[-1]  # the key's last entry: T̂'s bucket
            terminal = self.risk_to_go(padded.centres_enu().reshape(-1, 2), min(1.0, risk_T))
        else:
            if self.waypoint_value > 0.0:
                from ..kernels import cell_distances  # compiled: one pass, no (P, 2) centres

                wps = np.asarray(self.mission.waypoints, float)
                f = grid.frame
                togo = cell_distances(padded.u_centres, padded.v_centres, f.axes, f.origin, wps[target])
                n_rem = (togo + self._stations[-1] - self._stations[row_target]) / self.step_len_m
                future = _gamma_pow(g, togo / self.step_len_m) * self._reachable_value(row_target, togo, reach_m)
            else:
                # only the goal pays (the rover's corridor): its waypoints are guidance on the centreline, so
                # the distance-to-go is the path length left from the cell's nearest point of the path, or,
                # for a mission whose value_to_go is "geodesic", the shortest route's length through H_safe
                n_rem = (
                    met.remaining_m if self.geodesic is None else self.geodesic(padded.centres_enu().reshape(-1, 2))
                ) / self.step_len_m
                future = _gamma_pow(g, n_rem) * rw.goal
            terminal = (
                rw.safe_step * G(n_rem)
                + (rw.unsafe_step - rw.safe_step) * G(met.outside_m / self._lateral_len)
                + future
                - kappa * met.cross_track_m
            )
        done = np.repeat(~left, padded.n_cross)
        terminal = np.where(done, 0.0, terminal)
        step_reward = np.where(done, 0.0, step_reward)
        # rows past the last near station before a turn the held frame cannot follow (beyond the
        # actions' course span; offsets within ±90° never bring a row back): backing them up would
        # charge every plan that reaches the turn within the horizon for the frame, not for the
        # mission, and the planner would rather dawdle before it. They are absorbing instead, valued by the distance-to-go to the
        # waypoint after the turn, as the window's padding is.
        absorbing = done | (np.repeat(j0 >= u_near.size, padded.n_cross) if near.turn else False)
        nd = self.deep.size
        disp, row, weight = self.deep_outcomes
        uv, values = near.uv, near.values
        r_all = self.crossing_rewards(np.arange(na), grid, disp, row, weight, 2 * nd, uv, values)
        rn_all, rd_all = r_all[:nd], r_all[nd:]
        return LocalLayout(
            key,
            grid,
            terminal,
            step_reward,
            done,
            absorbing,
            rn_all.reshape(nd, -1),
            rd_all.reshape(nd, -1),
            uv,
            values,
        )

    def _reachable_value(self, target: np.ndarray, togo_m: np.ndarray, reach_m: float | None) -> np.ndarray:
        """``C(w₀)`` of each cell (:func:`_value_from`), cut to the waypoints within ``reach_m`` of the
        cell along its route (``togo`` to ``w₀``, then the path): ``C_j − γ^((s_K − s_j)/L)·C_K`` with
        ``K`` the first waypoint out of reach, plus ``TIE_BREAK`` times the uncut ``C_j`` so that a
        vehicle with nothing left in reach still makes progress rather than stopping (every plan then
        scores the same on the task)."""
        c = self._value_from[target]
        if reach_m is None:
            return c
        s = self._stations
        s_j = s[target]
        first_out = np.searchsorted(s, s_j + (reach_m - togo_m), side="right")
        first_out = np.maximum(first_out, target)  # a target itself out of reach: nothing is left
        cut = first_out < s.size
        k = np.minimum(first_out, s.size - 1)
        tail = np.where(cut, self.gamma ** ((s[k] - s_j) / self.step_len_m) * self._value_from[k], 0.0)
        return c - tail + TIE_BREAK * c

    def near_waypoints(self, grid: Grid, next_index: int) -> _NearWaypoints:
        """The waypoints the window's crossing rewards represent: from ``next_index`` on, while their
        stations ``u`` in the frame rise by more than the reach radius from the previous one and lie
        within one step (plus the radius) of its far edge.

        The crossing rule pays a waypoint on crossing its station forward, and course offsets within
        ±90° never move a row back, so only a run of increasing stations can be paid in order; and the
        held frame can follow a leg only within the actions' course span. The first waypoint after the
        run — behind a turn the frame cannot follow, beyond the window, or simply the next one when
        even that is out of reach — is valued by distance in the terminal value.
        """
        frame = grid.frame
        key = (next_index, frame.bearing_rad, *frame.origin.tolist())
        hit = self._near_cache.get(key)
        if hit is None:
            # the waypoints in the frame depend on the leg and the frame only: kept while the window moves
            wps = np.asarray(self.mission.waypoints, float)
            idx = np.arange(next_index, len(wps))
            uv = frame.to_frame(wps[idx])
            # a leg the held frame can follow: its station rises by more than the reach radius and its
            # bearing in the frame is within the actions' course span (±90° for the USV; ±30° for the
            # rover, which cannot turn further in it). A rise within the radius (a leg near 90° to the
            # frame, or exactly 90° up to the metres-to-degrees round trip of a mission file) is a turn:
            # crossing the previous station all but crosses this one too, however far from it, and past
            # the goal's station every row would be 'done' (value 0), so the plan would wait short of
            # the corner
            du = np.diff(uv[:, 0], prepend=-np.inf)
            dv = np.diff(uv[:, 1], prepend=0.0)
            rise_min = self.profile.reward.radius_m
            rising = (du > rise_min) & (
                np.abs(np.arctan2(dv, np.where(np.isfinite(du), du, 1.0))) <= self._max_offset + 1e-9
            )
            if len(self._near_cache) >= 8:  # the frames of the last few decisions (the leg's and the turned one)
                self._near_cache.clear()
            self._near_cache[key] = hit = (idx, uv, rising)
        idx, uv, rising = hit
        reach = grid.u0 + self.n_along * self.cell + self.step_len_m + self.profile.reward.radius_m
        ok = (uv[:, 0] <= reach) & rising
        n_near = int(np.argmin(ok)) if not ok.all() else idx.size
        values = self._values[idx[:n_near]]
        idx_all = idx[: n_near + 1]
        turn = n_near < idx.size and not bool(rising[n_near])
        return _NearWaypoints(uv[:n_near].copy(), values, idx_all, int(idx_all[-1]), turn)

    def crossing_rewards(
        self,
        u_rows: np.ndarray,
        grid: Grid,
        displacements: np.ndarray,
        outcome_action: np.ndarray,
        outcome_weight: np.ndarray,
        n_actions: int,
        waypoints_uv: np.ndarray,
        waypoint_values: np.ndarray,
        at: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """:func:`~tvpomdp_hil.model.waypoint_crossing_rewards` averaged over the aim radii: a waypoint
        passed within the inner one pays its value, and a share less per radius it falls outside.
        Each term telescopes along a path, so the average does too (still no double credit). The
        crossings are enumerated once for all radii, and once per distinct displacement: outcomes of
        different actions that are the same move (the nominal of one course is a deviation node of
        its neighbour) share one evaluation, mixed into the actions' rows by a sparse matrix. With
        ``model_turns`` the radius test runs on each move's track after its turn from the frame's
        bearing (:func:`turn_offsets`; every step alike, so no plan gains by putting a turn off): a
        sharp turn at speed next to a waypoint misses it as the boat would, and the plan comes in
        along the leg, slows down or aims wide of it instead. ``at`` (positions in ``u_rows``, columns)
        evaluates only those cells' columns and picks the cells before the mix, for
        ``(n_actions, len(at[0]))``: the values of the full result (to rounding) at a fraction of the
        cost when only a belief's support is needed."""
        key = (id(displacements), id(outcome_action), id(outcome_weight), n_actions)
        hit = self._shared.get(key)
        if hit is None or hit[0] is not displacements or hit[1] is not outcome_action or hit[2] is not outcome_weight:
            # memoised per outcome set (the planner's own are fixed after reset; the identity check
            # keeps an id reused by a freed array from matching)
            moves, mix = _shared_moves(displacements, outcome_action, outcome_weight, n_actions)
            offsets = None
            if self.model_turns:
                # the vehicle starts each step on the leg's bearing: offsets are fixed in the frame
                offsets = turn_offsets(
                    moves, 0.0, self.profile.decision_step_s, self.profile.dynamics.yaw_rate_max_rad_s,
                    DEFAULT_HEADING_GAIN.get(self.profile.frame, 1.0),
                )
            # each distinct move its own result row, with its per-move set-up built once here
            own_row, unit = np.arange(moves.shape[0]), np.ones(moves.shape[0])
            setup = crossing_moves(moves, own_row, unit, self.cell, offsets)
            hit = (displacements, outcome_action, outcome_weight, moves, mix, offsets, own_row, unit, setup)
            if len(self._shared) >= 8:
                self._shared.clear()
            self._shared[key] = hit
        moves, mix, offsets, own_row, unit, setup = hit[3:]
        U = moves.shape[0]
        # the per-move results go straight into the mix: their work arrays are reused (CrossingScratch)
        if at is not None:
            columns, col_of = np.unique(at[1], return_inverse=True)
            per_move = waypoint_crossing_rewards(
                u_rows, grid, moves, own_row, unit, U, waypoints_uv, waypoint_values, self.aim_radii_m,
                offsets, columns, (at[0], col_of.ravel()), moves=setup, scratch=self._crossing_scratch,
            )
            return _mix(mix, per_move)
        per_move = waypoint_crossing_rewards(
            u_rows, grid, moves, own_row, unit, U, waypoints_uv, waypoint_values, self.aim_radii_m, offsets,
            moves=setup, scratch=self._crossing_scratch,
        )
        return _mix(mix, per_move.reshape(U, -1)).reshape(n_actions, *per_move.shape[1:])

    # ------------------------------------------------------------------------------------ backups

    # ------------------------------------------------------------------------------------ per decision

    def reference_bearing(self, belief: GridBelief, progress: MissionProgress) -> float:
        """The frame's bearing for this decision (:func:`~tvpomdp_hil.planning.base.reference_bearing`;
        with the geodesic value-to-go, the shortest route's direction at the belief's mean,
        :meth:`~tvpomdp_hil.planning.geodesic.CorridorGeodesic.descent_bearing`, unless the mission's
        ``frame`` is ``"leg"``)."""
        if self.geodesic is not None and self.mission.frame == "route":  # the shortest route's own direction
            return self.geodesic.descent_bearing(belief.mean_enu)
        return reference_bearing(self.mission, progress, belief.mean_enu, self.profile.reward.radius_m)

    def finished(self, progress: MissionProgress) -> bool:
        """No waypoint is left to plan for: solvers then take :attr:`stop_action`."""
        return progress.done or progress.next_index >= len(self.mission.waypoints)

    def local(
        self, belief: GridBelief, progress: MissionProgress, beta: float | None = None, t_s: float | None = None,
        T_hat: float | None = None,
    ) -> LocalModel:
        """The decision's :class:`LocalModel` at mission time ``t_s``: the layout around the belief's mean
        in the frame of ``beta`` (default :meth:`reference_bearing`), the belief's support on it and the
        live cells (``T_hat``: as :meth:`layout_for`)."""
        if beta is None:
            beta = self.reference_bearing(belief, progress)
        lay = self.layout_for(belief, progress, beta, t_s, T_hat)
        cells, weights = self.support(belief.resampled(lay.grid).ravel())
        g = lay.grid
        mg = self.margin
        padded = Grid(g.frame, g.u0 - mg * g.cell_m, g.v0 - mg * g.cell_m, g.cell_m, self.n_along + 2 * mg, self.pw)
        live = self.is_interior & ~lay.absorbing
        return LocalModel(lay, beta, cells, weights, padded, live, lay.terminal)  # terminal is 0 past the goal

    # ------------------------------------------------------------------------------------ explicit kernels

    @property
    def n_padded(self) -> int:
        """Cells of the padded window (``P``)."""
        return self.ph * self.pw

    @property
    def n_interior(self) -> int:
        """Cells of the window (``S``)."""
        return self.n_along * self.n_cross

    @cached_property
    def is_interior(self) -> np.ndarray:
        """``(P,)`` bool: the padded cell is inside the window."""
        out = np.zeros(self.n_padded, bool)
        out[self.interior] = True
        return out

    @cached_property
    def row_of(self) -> np.ndarray:
        """``(P,)`` padded index → interior flat index (−1 on the padding)."""
        out = np.full(self.n_padded, -1, np.int64)
        out[self.interior] = np.arange(self.n_interior)
        return out

    @cached_property
    def deep_operators(self) -> tuple[list[sp.csr_matrix], list[sp.csr_matrix]]:
        """Per action of the deep set, the ``(S, P)`` nominal and deviated operators of the reduced
        level's kernels (interior cells onto the padded grid)."""
        tm, args = self.tm_deep, (self.n_along, self.n_cross, self.margin)
        return (
            _action_operators([tm.nominal[a] for a in self.deep], *args),
            _action_operators([tm.deviation[a] for a in self.deep], *args),
        )

    @cached_property
    def root_stencils(self) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Every action's root kernel as flat padded offsets, weights and entry counts, nominal then
        deviated (:func:`_flat_stencils`)."""
        return _flat_stencils(list(self.tm.nominal), self.pw), _flat_stencils(list(self.tm.deviation), self.pw)

    @cached_property
    def root_reach(self) -> np.ndarray:
        """Every flat padded offset a root kernel (nominal or deviated, any action) lands on, distinct."""
        st = list(self.tm.nominal) + list(self.tm.deviation)
        return np.unique(np.concatenate([s.di * self.pw + s.dj for s in st]))

    def actions_at(self, depth: int) -> np.ndarray:
        """Profile action indices considered at ``depth`` below the root."""
        if depth == 0:
            return np.arange(len(self.profile.actions))
        return self.deep if depth == 1 else self.deep[self.deeper_rows]

    def deep_rows_at(self, depth: int) -> np.ndarray:
        """Rows of the deep set considered at ``depth`` (≥ 1)."""
        return np.arange(self.deep.size) if depth <= 1 else self.deeper_rows


def _action_operators(stencils: list[Stencil], na: int, nc: int, margin: int) -> list[sp.csr_matrix]:
    """Per action, the ``(S, P)`` operator of its stencil from the interior cells onto the padded grid."""
    pw = nc + 2 * margin
    ii, jj = np.meshgrid(np.arange(na), np.arange(nc), indexing="ij")
    base = ((ii + margin) * pw + (jj + margin)).ravel()
    P = (na + 2 * margin) * pw
    out = []
    for st in stencils:
        cols = base[:, None] + (st.di * pw + st.dj)[None, :]
        vals = np.broadcast_to(st.w[None, :], cols.shape)
        rows = np.repeat(np.arange(base.size), st.w.size)
        out.append(sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(base.size, P)))
    return out


def _flat_stencils(stencils: list[Stencil], pw: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat padded offsets ``(A, K)``, weights ``(A, K)`` (zero-padded) and entry counts ``(A,)``."""
    K = max(s.w.size for s in stencils)
    off = np.zeros((len(stencils), K), np.int64)
    w = np.zeros((len(stencils), K))
    n = np.zeros(len(stencils), np.int64)
    for k, s in enumerate(stencils):
        off[k, : s.w.size] = s.di * pw + s.dj
        w[k, : s.w.size] = s.w
        n[k] = s.w.size
    return off, w, n
