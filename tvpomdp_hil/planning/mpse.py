"""The MPSE planner: QMDP over time-varying finite-horizon value iteration on the estimated model.

A solver of :class:`~tvpomdp_hil.planning.problem.GridTVPOMDP`: :func:`values_after_root` backs the
problem's layout up over the horizon with ``T_k`` mixing the kernels, :func:`qmdp_root_q` takes every
action's ``Q`` at the belief's support. :class:`MPSEPlanner` is the :class:`~tvpomdp_hil.planning.base.Planner`
that builds the problem per mission and calls them per decision; the oracle and nominal reference
rows are this planner fed other ``T``. See :mod:`tvpomdp_hil.planning` for the design.
"""

from __future__ import annotations

import math

import numpy as np

from ..belief import GridBelief
from ..missions import Mission
from ..profiles import VehicleProfile
from ..progress import MissionProgress
from .base import Decision
from .problem import (
    MIN_VALUE_RATIO,
    GridTVPOMDP,
    LocalLayout,
    ProblemOptions,
    T_schedule,
    TTrend,
    turn_offsets,
)

__all__ = [
    "MIN_VALUE_RATIO",
    "LocalLayout",
    "MPSEPlanner",
    "T_schedule",
    "qmdp_root_q",
    "turn_offsets",
    "values_after_root",
]


def _wrap(a: float) -> float:
    """Angle wrapped to [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def values_after_root(
    problem: GridTVPOMDP, lay: LocalLayout, T_seq: np.ndarray, at: np.ndarray | None = None
) -> np.ndarray:
    """``W_1 = r + γ V_1`` on the padded grid, by backward induction from the terminal heuristic.

    ``at`` (padded cell indices; optional): ``W_1`` is wanted there only, so each backup runs on just
    the cells that those depend on through the remaining steps (the cells within the levels' move
    reach of them, level by level); elsewhere ``W_1`` then holds ``r + γ`` times the terminal
    heuristic. The values at ``at`` are the same as those of the full backup, bit for bit."""
    from ..kernels import backup_cells, backup_max, dilate_rows, row_hull  # compiled (see there why)

    g = problem.gamma
    interior = problem.interior
    inner_absorbing = lay.absorbing[interior]
    levels = ["deep" if d == 1 else "deeper" for d in range(problem.horizon)]
    # the interior cells each depth's backup runs on, from the root down (depth 0 unused)
    cells: list[np.ndarray] = [np.zeros(0, np.int64)]
    if at is None:
        every = np.flatnonzero(~inner_absorbing)
        cells += [every] * (problem.horizon - 1)
    else:
        # the cells needed, as one column interval per padded row (a superset: the hull of each row's)
        lo, hi = row_hull(np.ascontiguousarray(at, dtype=np.int64), problem.pw, problem.ph)
        for d in range(1, problem.horizon):
            cells.append(backup_cells(lo, hi, problem.margin, problem.n_along, problem.n_cross, inner_absorbing))
            if d + 1 < problem.horizon:
                lo, hi = dilate_rows(lo, hi, problem.move_ops[levels[d]][1].reach_rows)
    V = lay.terminal
    for d in range(problem.horizon - 1, 0, -1):
        W = lay.step_reward + g * V
        T = float(T_seq[d])
        sel, basis = problem.move_ops[levels[d]]
        coef = T * basis.w_nom + (1.0 - T) * basis.w_dev
        # every shared move applied once, then the best action's mix of them per cell
        v_in = backup_max(
            W, interior, cells[d], basis.move_off, basis.move_w, basis.move_n, basis.idx, coef,
            lay.deep_rn, lay.deep_rd, sel, T,
        )
        V = lay.terminal.copy()
        V[interior[cells[d]]] = v_in
    return lay.step_reward + g * V


def qmdp_root_q(
    problem: GridTVPOMDP, lay: LocalLayout, cells: np.ndarray, weights: np.ndarray, T_seq: np.ndarray
) -> np.ndarray:
    """QMDP at the root over all actions: ``Σ_s b(s) [R(s,a) + Σ_s' T̂(s'|s,a) (r(s') + γ V_1(s'))]``."""
    from ..kernels import root_values  # compiled (see there why)

    p = problem.interior[cells]  # (K,) flat padded index
    W1 = values_after_root(problem, lay, T_seq, at=(p[:, None] + problem.root_reach[None, :]).ravel())
    grid = lay.grid
    rows = cells // problem.n_cross
    cols = cells % problem.n_cross
    urows, rinv = np.unique(rows, return_inverse=True)
    A = len(problem.profile.actions)
    disp, row, weight = problem.root_outcomes
    # only waypoints one step can cross (either way) from the support's rows
    u_rows = grid.u_centres[urows]
    L = problem.step_len_m
    near = (lay.wps_uv[:, 0] > u_rows[0] - L - grid.cell_m) & (lay.wps_uv[:, 0] <= u_rows[-1] + L + grid.cell_m)
    r_all = problem.crossing_rewards(
        urows, grid, disp, row, weight, 2 * A, lay.wps_uv[near], lay.wp_values[near], at=(rinv, cols)
    )  # (2A, K)
    return root_values(
        W1, p, problem.root_n_off, problem.root_n_w, problem.root_d_off, problem.root_d_w,
        np.ascontiguousarray(r_all[:A]), np.ascontiguousarray(r_all[A:]), float(T_seq[0]), lay.done[p],
        np.ascontiguousarray(weights, dtype=float),
    )


class MPSEPlanner:
    """The paper's planning strategy on the MPSE estimate ``T̂_t`` (see :mod:`tvpomdp_hil.planning`).

    Options: ``extrapolate`` (``True``: ``T`` over the horizon follows the rate-bounded trend of
    ``T̂``, :class:`~tvpomdp_hil.planning.problem.TTrend`; ``False``: hold ``T̂``), and every field of
    :class:`~tvpomdp_hil.planning.problem.ProblemOptions` (how the mission is cast as a grid POMDP).
    After :meth:`reset`, :attr:`problem` is the mission's
    :class:`~tvpomdp_hil.planning.problem.GridTVPOMDP`.
    """

    name = "mpse"

    def __init__(self, *, extrapolate: bool = True, **options: object) -> None:
        self.extrapolate = extrapolate
        self.options = ProblemOptions(**options)  # type: ignore[arg-type]
        self.problem: GridTVPOMDP | None = None

    def reset(self, mission: Mission, profile: VehicleProfile) -> None:
        """Cast the mission as a grid POMDP (kernels, action subsets, path geometry) and start a new trend;
        load the compiled kernels (:func:`tvpomdp_hil.kernels.warm_up`) so the first decision does not."""
        from ..kernels import warm_up

        warm_up()
        self.problem = GridTVPOMDP(mission, profile, self.options)
        self._trend = TTrend(self.problem.horizon, self.problem.delta_max, profile.decision_step_s, self.extrapolate)

    def decide(
        self,
        belief: GridBelief,
        t_s: float,
        T_hat: float,
        progress: MissionProgress,
        rng: np.random.Generator,
    ) -> Decision:
        """The action for this decision step (deterministic; ``rng`` is not used)."""
        del rng
        pb = self.problem
        if pb is None:
            raise RuntimeError("call reset(mission, profile) before decide()")
        if not math.isfinite(T_hat) or not 0.0 <= T_hat <= 1.0:
            raise ValueError(f"T_hat must be in [0, 1], got {T_hat}")
        T_seq = self._trend(float(t_s), float(T_hat))
        beta = pb.reference_bearing(belief, progress)
        if pb.finished(progress):
            a = pb.profile.actions[pb.stop_action]
            return Decision(
                a.index, 0.0, None, _wrap(beta + a.course_offset_rad), a.speed_mps, beta, {"done": True}
            )
        lay = pb.layout_for(belief, progress, beta, float(t_s), T_hat=float(T_hat))
        cells, weights = pb.support(belief.resampled(lay.grid).ravel())
        q = qmdp_root_q(pb, lay, cells, weights, T_seq)
        best = int(np.argmax(q))
        act = pb.profile.actions[best]
        info = {
            "T_seq": [float(x) for x in T_seq],
            "support_cells": int(cells.size),
            "waypoints_ahead": int(lay.wps_uv.shape[0]),
            "frame_bearing_rad": beta,
            "horizon": pb.horizon,
        }
        return Decision(
            best, float(q[best]), q, _wrap(beta + act.course_offset_rad), act.speed_mps, beta, info
        )
