"""The rover's value-to-go with the ``T``-dependent risk of the route: value iteration over the whole corridor.

The planner looks ``H`` steps ahead; beyond them a cell is valued by a value-to-go. The geodesic
(:mod:`tvpomdp_hil.planning.geodesic`) prices a route by its length alone, so a narrow channel looks as
cheap as it is short whatever ``T̂`` says, and at a fork each branch can look better from the other (the
horizon sees the channel's slip risk, the value-to-go does not). :class:`CorridorRiskToGo` gives instead
the optimal expected discounted return of the rover MDP itself under ``T``, from every point of a coarse
grid over the whole corridor:

- the same actions (every course offset and speed of the profile, relative to one fixed frame: the
  bearing from the start to the first waypoint, which for the goal-only corridors is the start–goal
  line, the planner's frame under ``frame = "leg"``) and the same kernels ``T·N_a + (1 − T)·D_a``
  (bilinear splats of the nominal move and of the deviation quadrature, the planner's own move basis
  :func:`~tvpomdp_hil.planning.problem._move_basis`, at this grid's cell);
- the paper's rewards: −1 per step ending in ``H_safe``, −10 outside, +5 for passing the goal within
  the aim radii (:func:`~tvpomdp_hil.model.waypoint_crossing_rewards`, as the planner pays it); rows at
  or past the goal's station are absorbing with value 0, as in the planner's layout;
- the discount of the planner.

Each ``T`` bucket (``T`` rounded to ``T_step``; ``T̂`` moves by at most ``Δmax`` per step, so a mission
needs a handful) is solved once by Gauss–Seidel value iteration in blocks of grid rows from the goal
back to the start (every course within ±90° of the frame moves forward or sideways, so one sweep
carries the goal's value to the start and the rest converge the sideways parts), until no value moves
by more than ``tol``; the solve starts from the nearest bucket already solved. The backup is the
planner's compiled one (:func:`tvpomdp_hil.kernels.backup_max`). Queries interpolate bilinearly; a
point beyond the table gets the value of its nearest edge point minus a step outside per step length
of the way to it. What it leaves out: the turn transient at the start of a step (the planner's
``model_turns``) and the belief (the value is the fully observed MDP's, as QMDP assumes). Pure: no I/O.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.ndimage as ndi

from ..kernels import backup_max
from ..missions import Mission
from ..model import Grid, LegFrame, waypoint_crossing_rewards
from ..profiles import VehicleProfile

__all__ = ["CorridorRiskToGo", "T_STEP"]

T_STEP = 0.05  # the T buckets' width: T̂ moves ≤ Δmax = 0.02 per step, so a bucket lasts ~2–3 steps
_ROWS_PER_BLOCK = 16  # rows backed up together in a Gauss–Seidel block


class CorridorRiskToGo:
    """Optimal expected discounted return to go (the paper's rewards) of a corridor mission per ``T``.

    ``cell_m``: the grid's cell (m; at most half the narrowest corridor width resolves it); ``pad_m``:
    how far beyond the corridor the table reaches; ``aim_radii_m``: the radii the goal's +5 is averaged
    over (the planner's; default half the reach radius to it, three levels); ``n_quad``: bins of the
    deviation quadrature; ``tol``: convergence of the value iteration (max change of a sweep);
    ``max_sweeps``: a bound on the sweeps (:attr:`sweeps` says how many each bucket took).
    """

    def __init__(
        self,
        mission: Mission,
        profile: VehicleProfile,
        *,
        cell_m: float = 1.0,
        pad_m: float = 12.0,
        discount: float | None = None,
        aim_radii_m: np.ndarray | None = None,
        n_quad: int = 5,
        T_step: float = T_STEP,
        tol: float = 1e-4,
        max_sweeps: int = 400,
    ) -> None:
        from .problem import GridTVPOMDP, _move_basis  # the planner's own kernels and outcomes

        if mission.corridor_centerline is None:
            raise ValueError("the risk value-to-go needs a corridor mission")
        if not (cell_m > 0.0 and pad_m >= 0.0 and 0.0 < T_step <= 1.0 and tol > 0.0 and max_sweeps >= 1):
            raise ValueError(
                f"bad arguments: cell_m={cell_m}, pad_m={pad_m}, T_step={T_step}, tol={tol}, max_sweeps={max_sweeps}"
            )
        rw = profile.reward
        self.gamma = float(profile.planner.discount if discount is None else discount)
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"the risk value-to-go needs a discount in (0, 1), got {self.gamma}")
        self.cell_m, self.T_step, self.tol, self.max_sweeps = float(cell_m), float(T_step), float(tol), int(max_sweeps)
        self.frame = LegFrame(np.asarray(mission.start, float), mission.leg_bearing(0))
        c_uv = self.frame.to_frame(np.asarray(mission.corridor_centerline, float))
        margin_m = float(mission.segment_half_widths().max()) + float(pad_m)
        lo = np.floor((c_uv.min(axis=0) - margin_m) / cell_m) * cell_m  # whole cells of the frame
        n_u, n_v = (np.ceil((c_uv.max(axis=0) + margin_m - lo) / cell_m).astype(int) + 1).tolist()
        self.grid = Grid(self.frame, float(lo[0]), float(lo[1]), self.cell_m, n_u, n_v)
        self.step_len_m = float(profile.speeds.max() * profile.decision_step_s)
        self.unsafe_step = float(rw.unsafe_step)
        actions = np.arange(len(profile.actions))
        A = actions.size
        self._margin = int(math.ceil(self.step_len_m / cell_m)) + 2
        m = self._margin
        self._pw = n_v + 2 * m
        self._basis = _move_basis(profile, actions, n_quad, "clipped", self.grid, m)
        ii, jj = np.meshgrid(np.arange(n_u), np.arange(n_v), indexing="ij")
        self._interior = ((ii + m) * self._pw + (jj + m)).ravel()
        inside = mission.in_safe(self.grid.centres_enu()).reshape(n_u, n_v)
        goal_uv = self.frame.to_frame(np.asarray(mission.waypoints[-1], float))
        # rows at or past the goal's station: absorbing, value 0 (the planner's layout's "done")
        self._done_rows = self.grid.u_centres >= goal_uv[0] - 1e-9
        step = np.where(inside, rw.safe_step, rw.unsafe_step).astype(float)
        step[self._done_rows] = 0.0
        self.inside = inside
        self._step_reward = step.ravel()
        # the goal's +5 on crossing its station within the radii, nominal (rows 0..A-1) and deviated (A..2A-1)
        disp, row, weight = GridTVPOMDP._outcomes(profile, actions, n_quad)
        r = float(rw.radius_m)
        radii = np.linspace(0.5 * r, r, 3) if aim_radii_m is None else np.asarray(aim_radii_m, float)
        cross = waypoint_crossing_rewards(
            np.arange(n_u), self.grid, disp, row, weight, 2 * A, goal_uv[None, :], np.array([float(rw.goal)]), radii
        ).reshape(2 * A, -1)
        self._rn = np.ascontiguousarray(cross[:A])
        self._rd = np.ascontiguousarray(cross[A:])
        self._rows = np.arange(A, dtype=np.int64)
        # value of the padding beyond the table: outside H_safe for good
        self._v_far = self.unsafe_step / (1.0 - self.gamma)
        self._tables: dict[int, np.ndarray] = {}
        self.sweeps: dict[int, int] = {}

    # ------------------------------------------------------------------------------------ solve

    def bucket(self, T: float) -> int:
        """The index of ``T``'s bucket (``T`` rounded to ``T_step``)."""
        if not (math.isfinite(T) and 0.0 <= T <= 1.0):
            raise ValueError(f"T must be in [0, 1], got {T}")
        return int(round(T / self.T_step))

    def table(self, T: float) -> np.ndarray:
        """``(n_u, n_v)`` values at the grid's cell centres for ``T``'s bucket (solved on first use)."""
        k = self.bucket(T)
        hit = self._tables.get(k)
        if hit is None:
            start = None
            if self._tables:
                start = self._tables[min(self._tables, key=lambda j: abs(j - k))]
            hit = self._solve(min(1.0, k * self.T_step), start)
            self._tables[k] = hit
        return hit

    def _padded_W(self, V: np.ndarray) -> np.ndarray:
        """``R + γ·V`` of landing in each padded cell (the padding: outside for good)."""
        W = np.full((self.grid.n_along + 2 * self._margin) * self._pw, self._v_far)
        W[self._interior] = self._step_reward + self.gamma * V.ravel()
        return W

    def action_values(self, point: np.ndarray, T: float) -> np.ndarray:
        """``(A,)``: each action's expected return from the grid cell holding ``point`` (ENU, m) under
        ``T``'s bucket — one backup of its table, the value iteration's own choice there."""
        V = self.table(T)
        i, j = np.round(self.grid.fractional_index(self.frame.to_frame(np.asarray(point, float)))).astype(int)
        if not (0 <= i < self.grid.n_along and 0 <= j < self.grid.n_cross):
            raise ValueError(f"point {np.asarray(point).tolist()} is outside the table")
        c = i * self.grid.n_cross + j
        W = self._padded_W(V)
        b = self._basis
        base = self._interior[c]
        Y = np.array([b.move_w[m, : b.move_n[m]] @ W[base + b.move_off[m, : b.move_n[m]]] for m in range(b.n_moves)])
        Tb = min(1.0, self.bucket(T) * self.T_step)
        coef = Tb * b.w_nom + (1.0 - Tb) * b.w_dev
        return Tb * self._rn[:, c] + (1.0 - Tb) * self._rd[:, c] + (coef * Y[b.idx]).sum(axis=1)

    def _solve(self, T: float, start: np.ndarray | None) -> np.ndarray:
        n_u, n_v = self.grid.shape
        g = self.gamma
        V = np.zeros(n_u * n_v) if start is None else start.ravel().copy()
        V[np.repeat(self._done_rows, n_v)] = 0.0
        W = self._padded_W(V)
        b = self._basis
        coef = T * b.w_nom + (1.0 - T) * b.w_dev
        live_rows = np.flatnonzero(~self._done_rows)
        blocks = [live_rows[i : i + _ROWS_PER_BLOCK] for i in range(0, live_rows.size, _ROWS_PER_BLOCK)][::-1]
        sweeps = 0
        while sweeps < self.max_sweeps:
            sweeps += 1
            change = 0.0
            for rows in blocks:  # from the goal back to the start: each block sees the fresh values ahead
                cells = (rows[:, None] * n_v + np.arange(n_v)[None, :]).ravel()
                v = backup_max(W, self._interior, cells, b.move_off, b.move_w, b.move_n, b.idx, coef,
                               self._rn, self._rd, self._rows, T)
                change = max(change, float(np.max(np.abs(v - V[cells]))))
                V[cells] = v
                W[self._interior[cells]] = self._step_reward[cells] + g * v
            if change < self.tol:
                break
        self.sweeps[self.bucket(T)] = sweeps
        return V.reshape(n_u, n_v)

    # ------------------------------------------------------------------------------------ query

    def __call__(self, points: np.ndarray, T: float) -> np.ndarray:
        """Value to go from each point ``(..., 2)`` (ENU, m) under ``T`` (its bucket's table)."""
        p = np.asarray(points, float)
        table = self.table(T)
        uv = self.frame.to_frame(p.reshape(-1, 2))
        f = self.grid.fractional_index(uv)
        hi = np.array(table.shape, float) - 1.0
        fc = np.clip(f, 0.0, hi)
        val = ndi.map_coordinates(table, fc.T, order=1, mode="nearest")
        beyond_m = np.hypot(*((f - fc) * self.cell_m).T)
        val = val + self.unsafe_step * beyond_m / self.step_len_m
        return val.reshape(p.shape[:-1])
