"""The paper's baselines as vehicle planners: DT-POMDP, TA-PBVI and TA-DESPOT behind :class:`Planner`.

Built by the controller loop like the MPSE planner::

    planner = make_baseline("ta-despot", time_budget_s=0.1, clock=time.perf_counter)
    planner.reset(mission, profile)
    decision = planner.decide(belief, t_s, T_hat, progress, rng)

``T_hat`` is the estimate of the planner's *own* estimator, which the loop chooses per planner
(:data:`ESTIMATOR_FOR`): DT-POMDP expects ``"classical"`` (cumulative MLE), TA-PBVI and TA-DESPOT
``"window"`` (most-recent-samples MLE), as in the paper.

The shared local model
----------------------
All three are solvers of the same problem as the MPSE planner,
:class:`~tvpomdp_hil.planning.problem.GridTVPOMDP` (see :mod:`tvpomdp_hil.planning`), built by
each baseline for its mission with ``model_turns=False`` (their published model: every course
taken at once): the leg frame and window grid, the padded cells' value-to-go heuristic
(``terminal``, the absorbing value of cells off the window), step rewards, the absorbing "past the
goal" cells, and the waypoint-crossing rewards of the deep action set; the kernels are
:class:`~tvpomdp_hil.model.TransitionModel`'s stencils, ``T·N_a + (1−T)·D_a``. Action sets: every
action at the root (152 for the USV), the problem's deep set one step below it, its deeper set
further down (full-speed courses by default: 19 for the USV) — the reduced set below the root.

Time: the horizon's layers ``k = 0..H−1`` (``H`` = ``[planner].horizon_steps``) use ``T_k`` from
:func:`~tvpomdp_hil.planning.problem.T_schedule` — ``T̂`` plus the rate-bounded trend of the estimate
(``extrapolate``; DT-POMDP holds ``T̂``, as a stationary classical estimate means).

Budgets: TA-PBVI and TA-DESPOT take ``time_budget_s`` (needs ``clock``, e.g. ``time.perf_counter``:
the core reads no clock itself) and/or an iteration budget (``max_trials``; ``points_per_layer``).
DT-POMDP's cost is fixed by its horizon (one layered solve per epoch). Latencies: ``bench/bench_baselines.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np
import scipy.sparse as sp
from scipy.special import ndtr

from ..belief import GridBelief
from ..missions import Mission
from ..profiles import VehicleProfile
from ..progress import MissionProgress
from .base import Decision, Planner
from .despot import despot_search
from .mpse import qmdp_root_q
from .problem import GridTVPOMDP, LocalModel, ProblemOptions, TTrend

__all__ = [
    "BASELINES",
    "DTPOMDPPlanner",
    "ESTIMATOR_FOR",
    "TADespotPlanner",
    "TAPBVIPlanner",
    "make_baseline",
]

ESTIMATOR_FOR = {"mpse": "mpse", "dt-pomdp": "classical", "ta-pbvi": "window", "ta-despot": "window"}

Clock = Callable[[], float]


# ------------------------------------------------------------------------------ shared local model


@dataclass
class _Context(LocalModel):
    """One decision's local model of the problem, with the ``T`` sequence the solver plans with."""

    T_seq: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (H,)


class _GridPlanning:
    """The machinery the three baselines share: the problem, layered MDP / default-policy values, root rewards."""

    name = "baseline"
    estimator = "window"

    def __init__(
        self,
        *,
        horizon_steps: int | None = None,
        discount: float | None = None,
        delta_max: float | None = None,
        extent_m: float | None = None,
        extrapolate: bool = True,
        deep_speeds: int = 1,
        deeper_speeds: int = 1,
        max_support: int = 64,
        time_limit_s: float | None = None,
    ) -> None:
        self.extrapolate = extrapolate
        self.options = ProblemOptions(
            time_limit_s=time_limit_s,
            horizon_steps=horizon_steps,
            discount=discount,
            delta_max=delta_max,
            extent_m=extent_m,
            deep_speeds=deep_speeds,
            deeper_speeds=deeper_speeds,
            max_support=max_support,
            model_turns=False,  # the baselines' published model: every course taken at once
        )
        self.problem: GridTVPOMDP | None = None

    # ------------------------------------------------------------------ setup

    def reset(self, mission: Mission, profile: VehicleProfile) -> None:
        from ..kernels import warm_up  # the compiled kernels loaded now, not at the first decision

        warm_up()
        pb = self.problem = GridTVPOMDP(mission, profile, self.options)
        self.mission, self.profile = mission, profile
        self.H, self.gamma, self.delta_max = pb.horizon, pb.gamma, pb.delta_max
        self.na, self.nc, self.margin = pb.n_along, pb.n_cross, pb.margin
        self.pw, self.P, self.S = pb.pw, pb.n_padded, pb.n_interior
        self.interior = pb.interior
        self.deep = pb.deep  # profile indices, rows of the layout's deep rewards
        self.deeper_rows = pb.deeper_rows  # rows of the deep set kept further down
        self.N_ops, self.D_ops = pb.deep_operators
        (self.n_off, self.n_w, self.n_cnt), (self.d_off, self.d_w, self.d_cnt) = pb.root_stencils
        self.is_interior = pb.is_interior
        self.row_of = pb.row_of
        self.deep_offsets = profile.course_offsets[self.deep]
        self._trend = TTrend(self.H, self.delta_max, profile.decision_step_s, self.extrapolate)

    def actions_at(self, depth: int) -> np.ndarray:
        """Profile action indices considered at ``depth`` below the root."""
        return self._problem().actions_at(depth)

    def _deep_rows_at(self, depth: int) -> np.ndarray:
        return self._problem().deep_rows_at(depth)

    def _problem(self) -> GridTVPOMDP:
        if self.problem is None:
            raise RuntimeError("call reset(mission, profile) before decide()")
        return self.problem

    # ------------------------------------------------------------------ per decision

    def _T_seq(self, t_s: float, T_hat: float) -> np.ndarray:
        return self._trend(t_s, T_hat)

    def _check(self, T_hat: float) -> None:
        self._problem()
        if not math.isfinite(T_hat) or not 0.0 <= T_hat <= 1.0:
            raise ValueError(f"T_hat must be in [0, 1], got {T_hat}")

    def _finished(self, belief: GridBelief, progress: MissionProgress) -> Decision | None:
        pb = self._problem()
        if pb.finished(progress):
            beta = pb.reference_bearing(belief, progress)
            a = self.profile.actions[pb.stop_action]
            return Decision(a.index, 0.0, None, beta + a.course_offset_rad, a.speed_mps, beta, {"done": True})
        return None

    def _context(
        self, belief: GridBelief, progress: MissionProgress, T_seq: np.ndarray, t_s: float | None = None
    ) -> _Context:
        local = self._problem().local(belief, progress, t_s=t_s, T_hat=float(T_seq[0]))
        return _Context(*(getattr(local, f.name) for f in fields(LocalModel)), T_seq=T_seq)

    def _layered_values(self, ctx: _Context, policy: np.ndarray | None = None) -> tuple[list, list]:
        """Backward induction over the layered states ``(cell, k)``, ``k = H..0``, on the reduced action sets.

        Returns ``V[k]`` (padded, ``P``) of the MDP (max over the layer's actions) and ``Q[k]``
        (layer's actions × interior cells); with ``policy`` (interior → deeper-set row) instead the
        values of that fixed policy (``Q`` then empty).
        """
        lay = ctx.lay
        V: list[np.ndarray | None] = [None] * (self.H + 1)
        Q: list[np.ndarray | None] = [None] * (self.H + 1)
        V[self.H] = ctx.value_at_rest
        inner_live = ctx.live[self.interior]
        for k in range(self.H - 1, -1, -1):
            W = lay.step_reward + self.gamma * V[k + 1]
            T = float(ctx.T_seq[k])
            rows = self.deeper_rows if policy is not None else self._deep_rows_at(k)
            N_rows, D_rows = self._stacked_ops(rows)
            q = T * (lay.deep_rn[rows] + (N_rows @ W).reshape(rows.size, self.S)) + (1.0 - T) * (
                lay.deep_rd[rows] + (D_rows @ W).reshape(rows.size, self.S)
            )
            v = ctx.value_at_rest.copy()
            if policy is None:
                v[self.interior] = np.where(inner_live, q.max(axis=0), v[self.interior])
                Q[k] = q
            else:
                v[self.interior] = np.where(inner_live, q[policy, np.arange(self.S)], v[self.interior])
            V[k] = v
        return V, Q

    def _stacked_ops(self, rows: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """The nominal and deviated operators of deep-set ``rows`` stacked ``(len(rows)·S, P)``, cached per
        row set for the current ``N_ops``: one sparse product per layer instead of two per row (each
        row's entries in the same order, so the same sums)."""
        cache = getattr(self, "_stack_cache", None)
        if cache is None or cache[0] is not self.N_ops:
            cache = self._stack_cache = (self.N_ops, {})
        key = rows.tobytes()
        if key not in cache[1]:
            cache[1][key] = tuple(
                sp.vstack([ops[r] for r in rows.tolist()], format="csr") for ops in (self.N_ops, self.D_ops)
            )
        return cache[1][key]  # type: ignore[no-any-return]

    def _default_policy(self, ctx: _Context) -> np.ndarray:
        """Per interior cell, the deeper-set row heading at full speed for the first waypoint at least ¾ of a
        step ahead of the cell (pure pursuit with a one-step look-ahead)."""
        lay = ctx.lay
        uv = lay.grid.centres_uv().reshape(-1, 2)
        wps = lay.wps_uv
        if wps.shape[0] == 0:
            target = np.tile([uv[:, 0].max() + 1.0, 0.0], (uv.shape[0], 1))
        else:
            ahead = wps[None, :, 0] > uv[:, :1] + 0.75 * self._problem().step_len_m
            j = np.where(ahead.any(axis=1), np.argmax(ahead, axis=1), wps.shape[0] - 1)
            target = wps[j]
        d = target - uv
        phi = np.arctan2(d[:, 1], np.maximum(d[:, 0], 1e-9))
        offs = self.deep_offsets[self.deeper_rows]
        return np.argmin(np.abs(phi[:, None] - offs[None, :]), axis=1)

    def _root_rewards(self, ctx: _Context, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Waypoint rewards ``(A, n)`` of every action from ``cells`` (interior): nominal and expected deviated."""
        m = self._problem()
        grid = ctx.lay.grid
        rows = cells // self.nc
        cols = cells % self.nc
        urows, rinv = np.unique(rows, return_inverse=True)
        A = len(self.profile.actions)
        disp, row, weight = m.root_outcomes
        r_all = m.crossing_rewards(
            urows, grid, disp, row, weight, 2 * A, ctx.lay.wps_uv, ctx.lay.wp_values, at=(rinv.ravel(), cols)
        )
        return r_all[:A], r_all[A:]

    def _decision(
        self, ctx: _Context, action: int, value: float, q: np.ndarray | None, info: dict
    ) -> Decision:
        act = self.profile.actions[action]
        info = {"T_seq": [float(x) for x in ctx.T_seq], "support_cells": int(ctx.cells.size), **info}
        return Decision(
            action, float(value), q, ctx.beta + act.course_offset_rad, act.speed_mps, ctx.beta, info
        )


# ------------------------------------------------------------------------------------------ DT-POMDP


@dataclass
class _Epoch:
    n0: int
    key: tuple
    ctx: _Context
    Q: list


class DTPOMDPPlanner(_GridPlanning):
    """DT-POMDP: time-layered states ``(cell, k)`` over a *fixed* horizon, solved once per epoch.

    Decision steps are numbered ``n = round(t_s / Δ)``; an epoch covers ``n0 .. n0+H−1``. At its
    first step the layered model on that step's window is solved by backward induction (QMDP over the
    layered states: state values per layer, the belief enters at the decision); the first decision
    takes the best of every action at the belief, later ones look up layer ``n − n0`` (reduced action
    set, shrinking horizon: the fixed-horizon and discretisation limits the paper names). ``T̂`` (the
    classical cumulative MLE, expected from the loop) is held over the layers. A new epoch starts
    early when the mission target changes or the belief leaves the epoch's window.
    Options: ``horizon_steps``, ``discount``, ``extent_m``, ``deep_speeds``, ``deeper_speeds``,
    ``max_support``. Cost: one layered solve (about one MPSE decision) per epoch, a lookup otherwise.
    """

    name = "dt-pomdp"
    estimator = "classical"

    def __init__(self, **options: object) -> None:
        options.setdefault("extrapolate", False)
        super().__init__(**options)  # type: ignore[arg-type]
        self._epoch: _Epoch | None = None

    def reset(self, mission: Mission, profile: VehicleProfile) -> None:
        super().reset(mission, profile)
        self._epoch = None

    def decide(
        self,
        belief: GridBelief,
        t_s: float,
        T_hat: float,
        progress: MissionProgress,
        rng: np.random.Generator,
    ) -> Decision:
        """The action for this step (deterministic; ``rng`` unused)."""
        del rng
        self._check(T_hat)
        done = self._finished(belief, progress)
        if done is not None:
            return done
        n = int(round(t_s / self.profile.decision_step_s))
        ep = self._epoch
        key = (progress.next_index,)
        if ep is not None and ep.n0 < n < ep.n0 + self.H and ep.key == key and self._inside(ep.ctx, belief):
            j = n - ep.n0
            cells, w = self._problem().support(belief.resampled(ep.ctx.lay.grid).ravel())
            rows = self._deep_rows_at(j)
            q = ep.Q[j][:, cells] @ w
            i = int(np.argmax(q))
            info = {"layer": j, "epoch_start_step": ep.n0, "layer_actions": int(rows.size)}
            # only the layer's reduced action set has values: no per-action array
            return self._decision(ep.ctx, int(self.deep[rows[i]]), float(q[i]), None, info)
        T_seq = self._T_seq(t_s, T_hat)
        ctx = self._context(belief, progress, T_seq, t_s)
        _, Q = self._layered_values(ctx)
        self._epoch = _Epoch(n, key, ctx, Q)
        q = qmdp_root_q(self._problem(), ctx.lay, ctx.cells, ctx.weights, T_seq)
        best = int(np.argmax(q))
        return self._decision(ctx, best, float(q[best]), q, {"layer": 0, "epoch_start_step": n})

    def _inside(self, ctx: _Context, belief: GridBelief) -> bool:
        """Whether the belief's mean lies in the epoch window, a stencil's reach from its edges."""
        g = ctx.lay.grid
        u, v = g.frame.to_frame(belief.mean_enu)
        reach = (self.margin - 1) * g.cell_m
        return bool(
            g.u0 <= u <= g.u0 + g.n_along * g.cell_m - reach
            and g.v0 + reach <= v <= g.v0 + g.n_cross * g.cell_m - reach
        )


# ------------------------------------------------------------------------------------------ TA-PBVI


class TAPBVIPlanner(_GridPlanning):
    """TA-PBVI: point-based value iteration with belief points ``(b, k)`` per time layer of the horizon.

    Observation model: the cell a step's GPS fix (``σ = gps.sigma_m/√obs_fixes``) falls in — a
    separable stencil ``O(o | s')`` of Gaussian cell masses around ``s'`` — so backups are exact
    PBVI backups over a finite observation set. Per decision: ``B_0 = {b}`` (the current belief on
    the window); ``B_{k+1}`` holds successors of ``B_k`` under ``T_k`` simulated for
    ``expand_actions`` actions per point (the MDP-greedy, the default, then random ones), kept
    farthest-first in L1 up to ``points_per_layer``. Alpha vectors live on the padded window:
    ``Γ_H = {value-to-go heuristic}``; ``Γ_k = {default-policy value} ∪ {point backup of each b ∈ B_k}``
    for ``k = H−1..1`` over the layer's action set with ``T_k`` mixing the kernels (observations no
    point reaches take the default-policy vector, so every vector is a conditional plan's value);
    the root takes the best of *all* actions by ``R + γ Σ_o max_{α∈Γ_1} P(o)·b^{a,o}·α``.
    Anytime: with ``time_budget_s`` (and ``clock``) the layers' backups stop once the budget less the
    root's cost at the previous decision is spent (the default-policy vector stays); the root always
    runs. Options (besides the shared ones):
    ``points_per_layer`` (2), ``expand_actions`` (3), ``obs_fixes`` (5), ``time_budget_s``,
    ``clock``. Cost ≈ Σ_k |B_k|·|A_k| sparse backups over the window + ``|A|`` root projections.
    """

    name = "ta-pbvi"
    estimator = "window"

    def __init__(
        self,
        *,
        points_per_layer: int = 2,
        expand_actions: int = 3,
        obs_fixes: int = 5,
        time_budget_s: float | None = None,
        clock: Clock | None = None,
        **options: object,
    ) -> None:
        super().__init__(**options)  # type: ignore[arg-type]
        if time_budget_s is not None and clock is None:
            raise ValueError("time_budget_s needs a clock (e.g. time.perf_counter)")
        self.points_per_layer = points_per_layer
        self.expand_actions = expand_actions
        self.obs_fixes = obs_fixes
        self.time_budget_s = time_budget_s
        self.clock = clock
        self._root_cost_s = 0.0

    def reset(self, mission: Mission, profile: VehicleProfile) -> None:
        super().reset(mission, profile)
        self._root_cost_s = 0.0
        c = self._problem().cell
        sigma = profile.gps.sigma_m / math.sqrt(max(1, self.obs_fixes))
        R = max(1, min(self.margin - 1, int(math.ceil(3.0 * sigma / c))))
        i = np.arange(-R, R + 1)
        k1 = ndtr((i + 0.5) * c / sigma) - ndtr((i - 0.5) * c / sigma)
        k1 /= k1.sum()
        di, dj = np.meshgrid(i, i, indexing="ij")
        self.obs_off = (di * self.pw + dj).ravel()  # o = s' + offset
        self.obs_w = np.outer(k1, k1).ravel()
        keep = self.obs_w > 1e-6
        self.obs_off, self.obs_w = self.obs_off[keep], self.obs_w[keep] / self.obs_w[keep].sum()

    # belief operations on the padded window

    def _push(self, b: np.ndarray, a: int, T: float, live: np.ndarray) -> np.ndarray:
        """Mass of ``b`` after action ``a`` (profile index) under ``T``; absorbed mass stays put."""
        from ..kernels import push_mass  # compiled (see there why); numba imported on first use

        return push_mass(
            b, live, self.n_off, self.n_w, self.n_cnt, self.d_off, self.d_w, self.d_cnt, int(a), float(T)
        )

    def _obs_scores(self, pred: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Observations reachable from ``pred`` and ``P(o)·b^{a,o}·α_j`` for each alpha ``j``: ``(n_o,)``, ``(J, n_o)``."""
        from ..kernels import observation_scores  # compiled (see there why)

        return observation_scores(pred, np.ascontiguousarray(G, dtype=float), self.obs_off, self.obs_w)

    def _successor(self, pred: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A posterior ``b^{a,o}`` for one observation simulated from ``pred``."""
        cdf = np.cumsum(pred)
        s = int(min(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"), self.P - 1))
        o = s + int(self.obs_off[rng.choice(self.obs_w.size, p=self.obs_w)])
        x = o - self.obs_off
        post = np.zeros(self.P)
        post[x] = pred[x] * self.obs_w
        return post / post.sum()

    def _point_alpha(self, ctx: _Context, b: np.ndarray, r: int, T: float, G_next: np.ndarray) -> np.ndarray:
        """The backed-up vector of deep-set row ``r`` at point ``b``: ``R + T_k-mixed kernel of (r_step + γ Z)``."""
        from ..kernels import observed_value  # compiled (see there why)

        lay = ctx.lay
        pred = self._push(b, int(self.deep[r]), T, ctx.live)
        obs, scores = self._obs_scores(pred, G_next)
        best = np.zeros(self.P, np.int64)  # unreached observations: the default-policy vector (row 0)
        best[obs] = np.argmax(scores, axis=0)
        # Z(s') = Σ_o O(o|s') α_{best(o)}(s'): row 0 except for cells from which a reached o is observable
        Z = observed_value(G_next, best, obs, self.obs_off, self.obs_w, ctx.live)
        Zp = np.where(ctx.live, Z, ctx.value_at_rest)
        cells = self.interior
        Y = lay.step_reward + self.gamma * Zp
        alpha = ctx.value_at_rest.copy()
        inner = T * (lay.deep_rn[r] + self.N_ops[r] @ Y) + (1.0 - T) * (lay.deep_rd[r] + self.D_ops[r] @ Y)
        alpha[cells] = np.where(ctx.live[cells], inner, alpha[cells])
        return alpha

    def decide(
        self,
        belief: GridBelief,
        t_s: float,
        T_hat: float,
        progress: MissionProgress,
        rng: np.random.Generator,
    ) -> Decision:
        """One TA-PBVI decision (deterministic for a given ``rng`` state)."""
        self._check(T_hat)
        done = self._finished(belief, progress)
        if done is not None:
            return done
        start = self.clock() if self.clock is not None else 0.0

        def out_of_time() -> bool:
            # leave the root's cost (as measured last decision) inside the budget
            return (
                self.time_budget_s is not None
                and self.clock is not None
                and self.clock() - start + self._root_cost_s >= self.time_budget_s
            )

        ctx = self._context(belief, progress, self._T_seq(t_s, T_hat), t_s)
        policy = self._default_policy(ctx)
        _, Q_mdp = self._layered_values(ctx)
        V_pi, _ = self._layered_values(ctx, policy)
        b0 = np.zeros(self.P)
        b0[self.interior[ctx.cells]] = ctx.weights
        layers = self._belief_points(ctx, b0, Q_mdp, policy, rng)
        G_next = ctx.value_at_rest[None, :].copy()
        backed = 0
        for k in range(self.H - 1, 0, -1):
            G = [V_pi[k]]
            T = float(ctx.T_seq[k])
            for b in layers[k]:
                if out_of_time():
                    break
                alphas = [self._point_alpha(ctx, b, r, T, G_next) for r in self._deep_rows_at(k).tolist()]
                G.append(max(alphas, key=lambda al: float(b @ al)))
                backed += 1
            G_next = np.array(G)
        root_start = self.clock() if self.clock is not None else 0.0
        q = self.root_q(ctx, b0, G_next)
        if self.clock is not None:
            self._root_cost_s = self.clock() - root_start
        best = int(np.argmax(q))
        info = {
            "points": [len(x) for x in layers],
            "points_backed": backed,
            "alphas_layer1": int(G_next.shape[0]),
        }
        return self._decision(ctx, best, float(q[best]), q, info)

    def _belief_points(
        self, ctx: _Context, b0: np.ndarray, Q_mdp: list, policy: np.ndarray, rng: np.random.Generator
    ) -> list[list[np.ndarray]]:
        layers: list[list[np.ndarray]] = [[b0]]
        for k in range(self.H - 1):
            cands = []
            rows = self._deep_rows_at(k)
            for b in layers[-1]:
                live_b = b * ctx.live
                picks: list[int] = []
                if live_b.any():
                    r = int(self.row_of[int(np.argmax(live_b))])
                    picks.append(int(self.deep[rows[int(np.argmax(Q_mdp[k][:, r]))]]))
                    picks.append(int(self.deep[self.deeper_rows[policy[r]]]))
                while len(picks) < self.expand_actions:
                    picks.append(int(self.deep[rng.choice(rows)]))
                for a in picks[: self.expand_actions]:
                    cands.append(self._successor(self._push(b, a, float(ctx.T_seq[k]), ctx.live), rng))
            layers.append(self._farthest(cands, self.points_per_layer))
        return layers

    def root_q(self, ctx: _Context, b0: np.ndarray, G1: np.ndarray) -> np.ndarray:
        lay = ctx.lay
        T = float(ctx.T_seq[0])
        rn, rd = self._root_rewards(ctx, ctx.cells)
        w_live = ctx.weights * ctx.live[self.interior[ctx.cells]]
        r_wp = (T * rn + (1.0 - T) * rd) @ w_live  # (A,) expected waypoint reward of the step
        resting = b0 * ~ctx.live
        q = np.empty(len(self.profile.actions))
        for a in range(q.size):
            pred = self._push(b0, a, T, ctx.live)
            _, scores = self._obs_scores(pred, G1)
            q[a] = (
                r_wp[a]
                + float((pred - resting) @ lay.step_reward)
                + self.gamma * float(scores.max(axis=0).sum())
            )
        return q

    @staticmethod
    def _farthest(cands: list[np.ndarray], cap: int) -> list[np.ndarray]:
        if len(cands) <= cap:
            return cands
        keep = [0]
        while len(keep) < cap:
            d = np.array([min(float(np.abs(c - cands[j]).sum()) for j in keep) for c in cands])
            d[keep] = -1.0
            keep.append(int(np.argmax(d)))
        return [cands[i] for i in keep]


# ---------------------------------------------------------------------------------------- TA-DESPOT


class _GridScenarioModel:
    """DESPOT's simulative model of one decision's local grid (states: padded cells, plus a sink).

    A scenario's two numbers per depth pick nominal vs deviated (``u₀ < T_k``) and the stencil entry
    (inverse CDF of the rescaled ``u₀``); the observation is the block of ``obs_block`` × ``obs_block``
    cells the move ends in (the step's GPS fixes localise the vehicle to about a cell). A move off
    the window pays its value-to-go heuristic and ends in the sink. Bounds: the layered MDP value
    (upper) and the default policy's value (lower, the expectation of its rollouts) per layer; at
    the horizon both are the value-to-go heuristic.
    """

    def __init__(self, pl: _GridPlanning, ctx: _Context, V_mdp: list, V_pi: list, obs_block: int) -> None:
        self.gamma = pl.gamma
        self.pl = pl
        self.ctx = ctx
        P = pl.P
        self.sink = P
        self.up = [np.append(v, 0.0) for v in V_mdp]
        self.lo = [np.append(v, 0.0) for v in V_pi]
        self.live = np.append(ctx.live, False)
        self.step_reward = ctx.lay.step_reward
        self.rest = ctx.value_at_rest
        self.is_interior = pl.is_interior
        rn, rd = pl._root_rewards(ctx, ctx.cells)
        self.root_pos = np.full(P + 1, -1, np.int64)
        self.root_pos[pl.interior[ctx.cells]] = np.arange(ctx.cells.size)
        self.root_rn, self.root_rd = rn, rd
        self.deep_row = np.full(len(pl.profile.actions), -1, np.int64)
        self.deep_row[pl.deep] = np.arange(pl.deep.size)
        self.cumN = np.cumsum(pl.n_w, axis=1)
        self.cumD = np.cumsum(pl.d_w, axis=1)
        self.block = max(1, int(obs_block))
        self.blocks_per_row = pl.pw // self.block + 1

    def actions(self, depth: int) -> np.ndarray:
        return self.pl.actions_at(depth)

    def _pick(self, cum: np.ndarray, cnt: int, v: np.ndarray) -> np.ndarray:
        c = cum[:cnt]
        return np.minimum(np.searchsorted(c / c[-1], v, side="right"), cnt - 1)

    def step(
        self, states: np.ndarray, t: int, action: int, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pl = self.pl
        ns = states.copy()
        r = np.zeros(states.size)
        go = self.live[states]
        s = states[go]
        if s.size:
            T = float(self.ctx.T_seq[min(t, pl.H - 1)])
            u0 = u[go, 0]
            nominal = u0 < T
            vn = np.where(nominal, u0 / max(T, 1e-12), 0.0)
            vd = np.where(nominal, 0.0, (u0 - T) / max(1.0 - T, 1e-12))
            iN = self._pick(self.cumN[action], int(pl.n_cnt[action]), vn)
            iD = self._pick(self.cumD[action], int(pl.d_cnt[action]), vd)
            off = np.where(nominal, pl.n_off[action, iN], pl.d_off[action, iD])
            nxt = s + off
            if t == 0:
                pos = self.root_pos[s]
                wp = np.where(nominal, self.root_rn[action, pos], self.root_rd[action, pos])
            else:
                row = self.deep_row[action]
                inner = pl.row_of[s]
                lay = self.ctx.lay
                wp = np.where(nominal, lay.deep_rn[row, inner], lay.deep_rd[row, inner])
            rew = wp + self.step_reward[nxt]
            off_grid = ~self.is_interior[nxt]
            rew = rew + np.where(off_grid, self.gamma * self.rest[nxt], 0.0)
            nxt = np.where(off_grid, self.sink, nxt)
            ns[go] = nxt
            r[go] = rew
        rows, cols = np.divmod(ns, pl.pw)
        obs = np.where(ns == self.sink, -1, (rows // self.block) * self.blocks_per_row + cols // self.block)
        return ns, r, obs

    def step_actions(
        self, states: np.ndarray, t: int, actions: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step` of every action in ``actions`` at once, stacked ``(len(actions), n)`` (the same
        numbers: DESPOT's node expansion calls this instead of one ``step`` per action)."""
        pl = self.pl
        acts = np.asarray(actions, np.int64)
        ns = np.tile(states, (acts.size, 1))
        r = np.zeros(ns.shape)
        go = self.live[states]
        s = states[go]
        if s.size:
            T = float(self.ctx.T_seq[min(t, pl.H - 1)])
            u0 = u[go, 0]
            nominal = u0 < T
            vn = np.where(nominal, u0 / max(T, 1e-12), 0.0)
            vd = np.where(nominal, 0.0, (u0 - T) / max(1.0 - T, 1e-12))
            iN = self._pick_rows(self.cumN[acts], pl.n_cnt[acts], vn)
            iD = self._pick_rows(self.cumD[acts], pl.d_cnt[acts], vd)
            a2 = acts[:, None]
            off = np.where(nominal, pl.n_off[a2, iN], pl.d_off[a2, iD])
            nxt = s[None, :] + off
            if t == 0:
                pos = self.root_pos[s][None, :]
                wp = np.where(nominal, self.root_rn[a2, pos], self.root_rd[a2, pos])
            else:
                row = self.deep_row[acts][:, None]
                inner = pl.row_of[s][None, :]
                lay = self.ctx.lay
                wp = np.where(nominal, lay.deep_rn[row, inner], lay.deep_rd[row, inner])
            rew = wp + self.step_reward[nxt]
            off_grid = ~self.is_interior[nxt]
            rew = rew + np.where(off_grid, self.gamma * self.rest[nxt], 0.0)
            ns[:, go] = np.where(off_grid, self.sink, nxt)
            r[:, go] = rew
        rows, cols = np.divmod(ns, pl.pw)
        obs = np.where(ns == self.sink, -1, (rows // self.block) * self.blocks_per_row + cols // self.block)
        return ns, r, obs

    @staticmethod
    def _pick_rows(cum: np.ndarray, cnt: np.ndarray, v: np.ndarray) -> np.ndarray:
        """:meth:`_pick` for each row of ``cum`` ``(A', K)`` with its own entry count: ``(A', n)``."""
        K = cum.shape[1]
        last = cum[np.arange(cum.shape[0]), cnt - 1][:, None]
        c = np.where(np.arange(K)[None, :] < cnt[:, None], cum / last, np.inf)
        # searchsorted(side="right") on a non-decreasing row = how many entries are <= v
        idx = (c[:, None, :] <= v[None, :, None]).sum(axis=2)
        return np.minimum(idx, (cnt - 1)[:, None])

    def bounds(
        self, states: np.ndarray, t: int, u: np.ndarray, groups: np.ndarray, n_groups: int
    ) -> tuple[np.ndarray, np.ndarray]:
        k = min(t, self.pl.H)
        cnt = np.bincount(groups, minlength=n_groups)
        up = np.bincount(groups, weights=self.up[k][states], minlength=n_groups) / cnt
        lo = np.bincount(groups, weights=self.lo[k][states], minlength=n_groups) / cnt
        return up, lo


class TADespotPlanner(_GridPlanning):
    """TA-DESPOT: DESPOT over the decision's local grid with the time step in the state.

    ``n_scenarios`` scenarios (start cells drawn from the belief, numbers from ``rng``), tree depth =
    the horizon ``H``; a node at depth ``k`` steps with ``T_k`` (see :class:`_GridScenarioModel`).
    Every action at the root, the reduced sets below. Options (besides the shared ones):
    ``n_scenarios`` (64), ``regularization`` λ (0.01), ``xi`` (0.95), ``obs_block`` (2 cells),
    ``max_trials`` (default 200 when no time budget), ``time_budget_s`` with ``clock``. Cost: the
    layered bounds (≈ two MPSE backups) plus per trial one expansion (every action's step over the
    node's scenarios in one batched call, :meth:`_GridScenarioModel.step_actions`).
    """

    name = "ta-despot"
    estimator = "window"

    def __init__(
        self,
        *,
        n_scenarios: int = 64,
        regularization: float = 0.01,
        xi: float = 0.95,
        obs_block: int = 2,
        max_trials: int | None = None,
        time_budget_s: float | None = None,
        clock: Clock | None = None,
        **options: object,
    ) -> None:
        super().__init__(**options)  # type: ignore[arg-type]
        if time_budget_s is not None and clock is None:
            raise ValueError("time_budget_s needs a clock (e.g. time.perf_counter)")
        self.n_scenarios = n_scenarios
        self.regularization = regularization
        self.xi = xi
        self.obs_block = obs_block
        self.max_trials = max_trials if (max_trials is not None or time_budget_s is not None) else 200
        self.time_budget_s = time_budget_s
        self.clock = clock

    def decide(
        self,
        belief: GridBelief,
        t_s: float,
        T_hat: float,
        progress: MissionProgress,
        rng: np.random.Generator,
    ) -> Decision:
        """One TA-DESPOT decision (deterministic for a given ``rng`` state and trial budget)."""
        self._check(T_hat)
        done = self._finished(belief, progress)
        if done is not None:
            return done
        start = self.clock() if self.clock is not None else 0.0
        ctx = self._context(belief, progress, self._T_seq(t_s, T_hat), t_s)
        V_mdp, _ = self._layered_values(ctx)
        V_pi, _ = self._layered_values(ctx, self._default_policy(ctx))
        model = _GridScenarioModel(self, ctx, V_mdp, V_pi, self.obs_block)
        starts = self.interior[ctx.cells[rng.choice(ctx.cells.size, size=self.n_scenarios, p=ctx.weights)]]
        budget = None
        if self.time_budget_s is not None and self.clock is not None:
            budget = max(0.0, self.time_budget_s - (self.clock() - start))
        res = despot_search(
            model,
            starts,
            rng,
            max_depth=self.H,
            regularization=self.regularization,
            xi=self.xi,
            max_trials=self.max_trials,
            time_budget_s=budget,
            clock=self.clock if budget is not None else None,
        )
        q = np.full(len(self.profile.actions), -np.inf)
        q[res.actions] = res.q_lower
        info = {"trials": res.trials, "nodes": res.nodes, "gap": res.gap, "scenarios": self.n_scenarios}
        return self._decision(ctx, res.action, res.value, q, info)


BASELINES: dict[str, type] = {
    "dt-pomdp": DTPOMDPPlanner,
    "ta-pbvi": TAPBVIPlanner,
    "ta-despot": TADespotPlanner,
}


def make_baseline(name: str, **options: object) -> Planner:
    """A baseline planner by name (``"dt-pomdp"``, ``"ta-pbvi"``, ``"ta-despot"``); options go to its constructor."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r} (known: {', '.join(BASELINES)})")
    return BASELINES[name](**options)  # type: ignore[no-any-return]
