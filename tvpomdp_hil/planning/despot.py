"""DESPOT (Somani, Ye, Hsu & Lee 2013): anytime search of a determinized sparse belief tree, and TA-DESPOT.

*Scenarios.* ``K`` scenarios, each a start state drawn from the belief and a stream of uniform
numbers, one pair per depth (from the caller's ``numpy.random.Generator``). The model's step is a
deterministic function of (state, time, action, numbers), so a scenario fixes a whole future; a
belief node holds the scenarios consistent with its action–observation history.

*Bounds.* Per node, weighted by ``|Φ_b|/K·γ^Δ``: an upper bound ``U`` (the model's, e.g. the fast
informed bound or the MDP value), a lower bound ``L`` (the default policy's value on the node's
scenarios) and the regularised lower bound ``μ`` (``L`` minus ``λ`` per belief node of the policy
tree; λ is the regularisation). Backups: ``ρ(b,a) = Σ_{φ∈Φ_b} γ^Δ R(s_φ, a)/K``,
``U(b) = max_a ρ + Σ U(b')``, ``μ(b) = max(μ_0(b), max_a ρ − λ + Σ μ(b'))``, ``L`` likewise without λ.

*Search.* Trials from the root: at each node take the action of largest upper bound and the child
of largest *excess uncertainty* ``E(b) = (U(b) − μ(b)) − ξ·|Φ_b|/K·(U(b0) − μ(b0))``; stop at depth
``D`` or when ``E ≤ 0``; back up along the path. Trials repeat until the root's gap is below
``target_gap`` or the budget (``max_trials`` and/or ``time_budget_s`` on the injected ``clock``)
is spent. The action is the best by the regularised lower bound ``μ(b0, a)``.

*TA-DESPOT.* The tree carries the time step: a node at depth ``Δ`` below a root at time ``t0`` steps
the model with ``T_{t0+Δ}`` (the ``t`` argument of :meth:`ScenarioModel.step`). A stationary model
ignores ``t``, which is plain DESPOT; with a constant ``T`` the two are the same computation.

Cost per trial: one node expansion (``|A_Δ|`` vectorised steps over the node's scenarios, or one
batched ``step_actions`` call; the children grouped by one stable sort; the model's bounds of the new
children in one call) and a backup of the path. Pure: no clock unless injected.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .tiger import FinitePOMDP

__all__ = [
    "DespotResult",
    "ExplicitScenarioModel",
    "ScenarioModel",
    "despot_search",
    "sample_particles",
]


class ScenarioModel(Protocol):
    """The deterministic simulative model DESPOT searches (vectorised over scenarios)."""

    gamma: float

    def actions(self, depth: int) -> np.ndarray:
        """Action indices expanded at tree depth ``depth`` (all of them, or a reduced set below the root)."""
        ...

    def step(
        self, states: np.ndarray, t: int, action: int, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(next_states, rewards, observations)`` of ``action`` at time ``t`` with numbers ``u`` (n, 2).

        Observations are integer codes. A model may also define ``step_actions(states, t, actions, u)``
        returning the same three arrays stacked ``(len(actions), n)`` — every action's step at once;
        the search then uses it for node expansions (it must equal the rows of :meth:`step`).
        """
        ...

    def bounds(
        self, states: np.ndarray, t: int, u: np.ndarray, groups: np.ndarray, n_groups: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Unweighted ``(upper, lower)`` value bounds of each group of scenarios at time ``t``.

        ``u`` (n, D', 2) are the scenarios' numbers for the remaining depths (for default-policy
        rollouts); ``groups`` (n,) the group of each scenario.
        """
        ...


class _Node:
    __slots__ = (
        "L",
        "L0",
        "La",
        "U",
        "Ua",
        "acts",
        "children",
        "depth",
        "mu",
        "mu0",
        "mua",
        "particles",
        "rho",
        "states",
        "weight",
    )

    def __init__(self, particles: np.ndarray, states: np.ndarray, depth: int, weight: float) -> None:
        self.particles = particles
        self.states = states
        self.depth = depth
        self.weight = weight
        self.children: list[list[_Node]] | None = None
        self.acts: np.ndarray | None = None
        self.U = self.L = self.L0 = self.mu = self.mu0 = 0.0
        self.Ua = self.La = self.mua = self.rho = np.zeros(0)


@dataclass(frozen=True)
class DespotResult:
    """The chosen action and the root's bounds per expanded action (``actions``)."""

    action: int
    value: float  # L(b0, action): unregularised lower bound of the chosen action
    actions: np.ndarray
    q_lower: np.ndarray  # L(b0, a)
    q_regularized: np.ndarray  # μ(b0, a)
    q_upper: np.ndarray  # U(b0, a)
    trials: int
    nodes: int
    gap: float  # U(b0) − μ(b0) at the end


def sample_particles(belief: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """``k`` start states drawn from a belief over ``len(belief)`` states."""
    b = np.asarray(belief, float)
    return rng.choice(b.size, size=k, p=b / b.sum())


class _Tree:
    def __init__(
        self, model: ScenarioModel, numbers: np.ndarray, t0: int, max_depth: int, lam: float
    ) -> None:
        self.model = model
        self.u = numbers
        self.t0 = t0
        self.D = max_depth
        self.lam = lam
        self.K = numbers.shape[0]
        self.nodes = 0

    def leaf_bounds(
        self, nodes: list[_Node], states: np.ndarray | None = None, parts: np.ndarray | None = None
    ) -> None:
        """The model's bounds of new leaves (one depth); ``states``/``parts``: their scenarios concatenated, if at hand."""
        if not nodes:
            return
        depth = nodes[0].depth
        if states is None or parts is None:
            states = np.concatenate([n.states for n in nodes])
            parts = np.concatenate([n.particles for n in nodes])
        groups = np.repeat(np.arange(len(nodes)), [n.states.size for n in nodes])
        up, lo = self.model.bounds(states, self.t0 + depth, self.u[parts, depth:], groups, len(nodes))
        disc = self.model.gamma**depth
        for n, u0, l0 in zip(nodes, up.tolist(), lo.tolist(), strict=True):
            n.L0 = n.weight * disc * l0
            n.U = max(n.weight * disc * u0, n.L0)
            n.L = n.mu = n.mu0 = n.L0
        self.nodes += len(nodes)

    def expand(self, node: _Node) -> None:
        d = node.depth
        acts = self.model.actions(d)
        disc = self.model.gamma**d
        u = self.u[node.particles, d]
        n = node.states.size
        rho = np.zeros(acts.size)
        batched = getattr(self.model, "step_actions", None)
        if batched is not None:
            ns_all, r_all, obs_all = batched(node.states, self.t0 + d, acts, u)
            ns_all = np.asarray(ns_all, np.int64)
            obs_all = np.asarray(obs_all, np.int64)
            for i in range(acts.size):  # row by row: the same sums as one step() per action
                rho[i] = disc * float(r_all[i].sum()) / self.K
        else:
            ns_all = np.empty((acts.size, n), np.int64)
            obs_all = np.empty((acts.size, n), np.int64)
            for i, a in enumerate(acts.tolist()):
                ns, r, obs = self.model.step(node.states, self.t0 + d, a, u)
                rho[i] = disc * float(r.sum()) / self.K
                ns_all[i] = ns
                obs_all[i] = obs
        node.children, states, parts = self._children(node, ns_all, obs_all)
        self.leaf_bounds([c for kids in node.children for c in kids], states, parts)
        node.acts = acts
        node.rho = rho
        node.Ua = np.empty(acts.size)
        node.La = np.empty(acts.size)
        node.mua = np.empty(acts.size)
        self.update(node)

    def _children(
        self, node: _Node, ns_all: np.ndarray, obs_all: np.ndarray
    ) -> tuple[list[list[_Node]], np.ndarray, np.ndarray]:
        """Per action row, one child per distinct observation (ascending), its scenarios in node order;
        and the children's states and particles concatenated in that order.

        One stable sort of ``(action row, observation)`` over every row at once replaces a
        ``np.unique`` and a mask per observation for each action (the same groups, the same order).
        """
        n_act, n = obs_all.shape
        children: list[list[_Node]] = [[] for _ in range(n_act)]
        if n == 0:
            return children, ns_all.ravel(), node.particles[:0]
        lo = int(obs_all.min())
        span = int(obs_all.max()) - lo + 1
        key = (np.arange(n_act, dtype=np.int64)[:, None] * span + (obs_all - lo)).ravel()
        order = np.argsort(key, kind="stable")
        ks = key[order]
        starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
        ends = np.r_[starts[1:], ks.size]
        col = order % n
        parts = node.particles[col]
        states = ns_all.ravel()[order]
        depth = node.depth + 1
        K = self.K
        for a0, b0, row in zip(starts.tolist(), ends.tolist(), (ks[starts] // span).tolist(), strict=True):
            children[row].append(_Node(parts[a0:b0], states[a0:b0], depth, (b0 - a0) / K))
        return children, states, parts

    def update(self, node: _Node, i: int | None = None) -> None:
        """Back up a node's bounds from its children (all actions, or only action row ``i``)."""
        assert node.children is not None
        rows = range(len(node.children)) if i is None else (i,)
        for k in rows:
            kids = node.children[k]
            node.Ua[k] = node.rho[k] + sum(c.U for c in kids)
            node.La[k] = node.rho[k] + sum(c.L for c in kids)
            node.mua[k] = node.rho[k] - self.lam + sum(c.mu for c in kids)
        node.U = float(node.Ua.max())
        node.L = max(node.L0, float(node.La.max()))
        node.mu = max(node.mu0, float(node.mua.max()))

    def excess(self, node: _Node, root: _Node, xi: float) -> float:
        return (node.U - node.mu) - xi * node.weight * (root.U - root.mu)

    def trial(self, root: _Node, xi: float) -> None:
        node = root
        path: list[tuple[_Node, int]] = []
        while node.depth < self.D and self.excess(node, root, xi) > 0.0:
            if node.children is None:
                self.expand(node)
            assert node.children is not None
            i = int(np.argmax(node.Ua))
            path.append((node, i))
            kids = node.children[i]
            if not kids:
                break
            node = max(kids, key=lambda c: self.excess(c, root, xi))
        for n, i in reversed(path):
            self.update(n, i)


def despot_search(
    model: ScenarioModel,
    particles: np.ndarray,
    rng: np.random.Generator,
    *,
    t0: int = 0,
    max_depth: int = 90,
    regularization: float = 0.01,
    xi: float = 0.95,
    max_trials: int | None = None,
    time_budget_s: float | None = None,
    clock: Callable[[], float] | None = None,
    target_gap: float = 1e-6,
) -> DespotResult:
    """One DESPOT decision from the root scenarios' start states ``particles`` (K,) at time ``t0``.

    ``K = len(particles)``; the numbers of the scenarios come from ``rng``. At least one trial
    runs; ``time_budget_s`` needs ``clock`` (e.g. ``time.perf_counter``). Defaults follow the
    DESPOT papers (D = 90, λ = 0.01, ξ = 0.95); give a budget, or it searches until the gap closes.
    """
    if time_budget_s is not None and clock is None:
        raise ValueError("time_budget_s needs a clock")
    if max_trials is None and time_budget_s is None:
        max_trials = 1000
    states = np.asarray(particles)
    K = states.size
    numbers = rng.random((K, max_depth + 1, 2))
    tree = _Tree(model, numbers, t0, max_depth, regularization)
    root = _Node(np.arange(K), states, 0, 1.0)
    tree.leaf_bounds([root])
    start = clock() if clock is not None else 0.0
    trials = 0
    while True:
        if trials >= 1:
            if root.U - root.mu <= target_gap:
                break
            if max_trials is not None and trials >= max_trials:
                break
            if time_budget_s is not None and clock is not None and clock() - start >= time_budget_s:
                break
        if root.children is None and root.depth >= max_depth:
            break
        tree.trial(root, xi)
        trials += 1
    if root.children is None:
        tree.expand(root)
    assert root.acts is not None
    i = int(np.argmax(root.mua))
    return DespotResult(
        int(root.acts[i]),
        float(root.La[i]),
        root.acts.copy(),
        root.La.copy(),
        root.mua.copy(),
        root.Ua.copy(),
        trials,
        tree.nodes,
        float(root.U - root.mu),
    )


# ------------------------------------------------------------------------------ explicit models


def _fixed_point(
    backup: Callable[[np.ndarray], np.ndarray], Q: np.ndarray, max_iter: int = 20000
) -> np.ndarray:
    """Iterate a contraction until it stops changing in floating point (or ``max_iter``)."""
    for _ in range(max_iter):
        Q2 = backup(Q)
        if np.array_equal(Q2, Q):
            return Q2
        Q = Q2
    return Q


def _qmdp_backup(p: FinitePOMDP, T: np.ndarray, Q: np.ndarray) -> np.ndarray:
    return p.R + p.gamma * np.einsum("ast,t->sa", T, Q.max(axis=1))


def _fib_backup(p: FinitePOMDP, T: np.ndarray, Q: np.ndarray) -> np.ndarray:
    # M[a, o, s, a'] = Σ_s' T[a, s, s'] O[a, s', o] Q[s', a']
    M = np.einsum("ast,ato,tb->aosb", T, p.O, Q, optimize=True)
    return p.R + p.gamma * M.max(axis=3).sum(axis=1).T


class _Layered:
    """``Q_t`` of a backup over time layers: the stationary fixed point of the last layer, backed up to ``t``."""

    def __init__(
        self, p: FinitePOMDP, backup: Callable[[FinitePOMDP, np.ndarray, np.ndarray], np.ndarray]
    ) -> None:
        self.p = p
        self.backup = backup
        last = p.n_layers - 1
        T_last = p.transition(last)
        # layers from `stationary_from` on equal the last one: their Q is its fixed point
        self.stationary_from = last
        while self.stationary_from > 0 and np.array_equal(p.transition(self.stationary_from - 1), T_last):
            self.stationary_from -= 1
        Q0 = np.zeros((p.n_states, p.n_actions))
        self.cache = {last: _fixed_point(lambda Q: backup(p, T_last, Q), Q0)}

    def __call__(self, t: int) -> np.ndarray:
        t = max(t, 0)
        if t >= self.stationary_from:
            return self.cache[self.p.n_layers - 1]
        if t not in self.cache:
            self.cache[t] = self.backup(self.p, self.p.transition(t), self(t + 1))
        return self.cache[t]


class ExplicitScenarioModel:
    """A :class:`FinitePOMDP` as DESPOT's simulative model.

    Step: inverse-CDF draws of ``s' ~ T_t(s, a, ·)`` and ``o ~ O(a, s', ·)`` from the scenario's two
    numbers. Upper bound: the fast informed bound (per time layer, backed up from the stationary
    bound of the last layer). Lower bound: rollouts of the default policy on the scenarios to depth
    ``D`` (``rollout_depth`` caps it): the QMDP-greedy action on a belief tracked along the rollout
    from the node's particle belief.
    """

    def __init__(self, pomdp: FinitePOMDP, rollout_depth: int | None = None) -> None:
        self.p = pomdp
        self.gamma = pomdp.gamma
        self.rollout_depth = rollout_depth
        self.upper = _Layered(pomdp, _fib_backup)
        self.qmdp = _Layered(pomdp, _qmdp_backup)
        self._all = np.arange(pomdp.n_actions)
        self._layer_tables: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._cumO = np.cumsum(pomdp.O, axis=2).reshape(-1, pomdp.n_obs)  # row a·S + s'
        self._O_rows = np.transpose(pomdp.O, (0, 2, 1)).reshape(-1, pomdp.n_states)  # row a·Z + o
        self._R_flat = pomdp.R.T.ravel()  # a·S + s

    def actions(self, depth: int) -> np.ndarray:
        return self._all

    def _tables(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per layer: ``T`` as (A,S,S), its row CDFs flat (A·S, S), and ``Q_MDP`` (S, A)."""
        t = min(max(t, 0), self.p.n_layers - 1)
        tab = self._layer_tables.get(t)
        if tab is None:
            T = self.p.transition(t)
            tab = (T, np.cumsum(T, axis=2).reshape(-1, self.p.n_states), self.qmdp(t))
            self._layer_tables[t] = tab
        return tab

    def step(
        self, states: np.ndarray, t: int, action: int, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = self.p
        S = p.n_states
        cumT = self._tables(t)[1]
        ns = np.minimum((cumT[action * S + states] < u[:, :1]).sum(axis=1), S - 1)
        obs = np.minimum((self._cumO[action * S + ns] < u[:, 1:2]).sum(axis=1), p.n_obs - 1)
        return ns, p.R[states, action], obs

    def step_actions(
        self, states: np.ndarray, t: int, actions: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step` of every action in ``actions`` at once, stacked ``(len(actions), n)``."""
        p = self.p
        S = p.n_states
        cumT = self._tables(t)[1]
        rows = actions[:, None] * S + states[None, :]  # (A', n)
        ns = np.minimum((cumT[rows] < u[None, :, :1]).sum(axis=2), S - 1)
        obs = np.minimum((self._cumO[actions[:, None] * S + ns] < u[None, :, 1:2]).sum(axis=2), p.n_obs - 1)
        return ns, p.R[states[None, :], actions[:, None]], obs

    def bounds(
        self, states: np.ndarray, t: int, u: np.ndarray, groups: np.ndarray, n_groups: int
    ) -> tuple[np.ndarray, np.ndarray]:
        p = self.p
        S = p.n_states
        hist = np.zeros((n_groups, S))
        np.add.at(hist, (groups, states), 1.0)
        hist /= hist.sum(axis=1, keepdims=True)
        upper = (hist @ self.upper(t)).max(axis=1)
        steps = u.shape[1] - 1 if self.rollout_depth is None else min(self.rollout_depth, u.shape[1] - 1)
        values = self._rollout(states, hist[groups], t, u[:, :steps])
        counts = np.bincount(groups, minlength=n_groups)
        lower = np.bincount(groups, weights=values, minlength=n_groups) / counts
        return upper, lower

    def _rollout(self, s: np.ndarray, B: np.ndarray, t: int, u: np.ndarray) -> np.ndarray:
        """Discounted returns of the QMDP-greedy default policy on each scenario (belief tracked)."""
        p = self.p
        S, Z = p.n_states, p.n_obs
        total = np.zeros(s.size)
        disc = 1.0
        for k in range(u.shape[1]):
            T, cumT, Q = self._tables(t + k)
            a = np.argmax(B @ Q, axis=1)
            row = a * S + s
            total += disc * self._R_flat[row]
            ns = np.minimum((cumT[row] < u[:, k, :1]).sum(axis=1), S - 1)
            o = np.minimum((self._cumO[a * S + ns] < u[:, k, 1:2]).sum(axis=1), Z - 1)
            B = np.einsum("ns,nst->nt", B, T[a]) * self._O_rows[a * Z + o]
            B /= B.sum(axis=1, keepdims=True)
            s = ns
            disc *= p.gamma
        return total
