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


def values_after_root(problem: GridTVPOMDP, lay: LocalLayout, T_seq: np.ndarray) -> np.ndarray:
    """``W_1 = r + γ V_1`` on the padded grid, by backward induction from the terminal heuristic."""
    g = problem.gamma
    V = lay.terminal
    interior = problem.interior
    inner_absorbing = lay.absorbing[interior]
    inner_terminal = lay.terminal[interior]
    for d in range(problem.horizon - 1, 0, -1):
        W = lay.step_reward + g * V
        T = float(T_seq[d])
        sel, basis = problem.move_ops["deep" if d == 1 else "deeper"]
        Y = (basis.shifts @ W).reshape(basis.n_moves, -1)  # every shared move applied once
        coef = T * basis.w_nom + (1.0 - T) * basis.w_dev
        if sel.size == lay.deep_rn.shape[0]:  # the level keeps every row: no gathered copies
            q = T * lay.deep_rn
            q += (1.0 - T) * lay.deep_rd
        else:
            q = T * lay.deep_rn[sel] + (1.0 - T) * lay.deep_rd[sel]
        for k in range(coef.shape[1]):
            q += coef[:, k, None] * Y[basis.idx[:, k]]
        v_in = q.max(axis=0)
        V = lay.terminal.copy()
        V[interior] = np.where(inner_absorbing, inner_terminal, v_in)
    return lay.step_reward + g * V


def qmdp_root_q(
    problem: GridTVPOMDP, lay: LocalLayout, cells: np.ndarray, weights: np.ndarray, T_seq: np.ndarray
) -> np.ndarray:
    """QMDP at the root over all actions: ``Σ_s b(s) [R(s,a) + Σ_s' T̂(s'|s,a) (r(s') + γ V_1(s'))]``."""
    W1 = values_after_root(problem, lay, T_seq)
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
    rn, rd = r_all[:A], r_all[A:]
    p = problem.interior[cells]  # (K,) flat padded index
    wn = (W1[p[None, :, None] + problem.root_n_off[:, None, :]] * problem.root_n_w[:, None, :]).sum(-1)
    wd = (W1[p[None, :, None] + problem.root_d_off[:, None, :]] * problem.root_d_w[:, None, :]).sum(-1)
    T0 = float(T_seq[0])
    q = T0 * (rn + wn) + (1.0 - T0) * (rd + wd)  # (A, K)
    done = lay.done[p]
    q = np.where(done[None, :], 0.0, q)
    return q @ weights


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
        """Cast the mission as a grid POMDP (kernels, action subsets, path geometry) and start a new trend."""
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
        lay = pb.layout_for(belief, progress, beta, float(t_s))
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
