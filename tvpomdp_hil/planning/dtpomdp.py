"""DT-POMDP: a discrete-time POMDP with time-layered states over a fixed horizon, by exact backups.

The paper's DT-POMDP baseline puts time into the state: ``(s, t)`` for ``t = 0..H``, the transition
from layer ``t`` to ``t + 1`` under ``T_t`` and an absorbing, reward-free last layer
(:func:`layered_pomdp` builds that model explicitly, ``S·(H+1)`` states). On such a model value
iteration *is* finite-horizon backward induction, so :func:`solve_finite_horizon` works layer by
layer: exact alpha-vector backups (projection, cross-sum over observations with incremental
pruning, union over actions) with Lark-style LP pruning (one LP per surviving candidate). Exact and
exponential in the worst case — for small problems only (Tiger: horizon 5 in ~0.6 s, 10 in ~4 s on
this machine); the vehicle planner uses a QMDP backup over the layered states instead
(:mod:`tvpomdp_hil.planning.baselines`).

Its weakness is the one the paper names: a fixed horizon and a fixed discretisation of time,
with ``T`` estimated by the classical cumulative MLE (the vehicle loop passes that estimate).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from .pbvi import AlphaSet
from .tiger import FinitePOMDP

__all__ = ["layered_pomdp", "prune", "solve_finite_horizon"]


def layered_pomdp(pomdp: FinitePOMDP, horizon: int, t0: int = 0) -> FinitePOMDP:
    """The time-layered model: state ``t·S + s`` for ``t = 0..H``; layer ``H`` absorbs with reward 0."""
    S, A, Z = pomdp.n_states, pomdp.n_actions, pomdp.n_obs
    n = S * (horizon + 1)
    T = np.zeros((A, n, n))
    O = np.zeros((A, n, Z))  # noqa: E741
    R = np.zeros((n, A))
    for t in range(horizon):
        rows = slice(t * S, (t + 1) * S)
        T[:, rows, (t + 1) * S : (t + 2) * S] = pomdp.transition(t0 + t)
        R[rows] = pomdp.R
    last = slice(horizon * S, n)
    T[:, last, last] = np.eye(S)[None]
    for t in range(horizon + 1):
        O[:, t * S : (t + 1) * S] = pomdp.O
    b0 = np.zeros(n)
    b0[:S] = pomdp.b0
    return FinitePOMDP(T, O, R, pomdp.gamma, b0)


def _dominated_pointwise(V: np.ndarray, eps: float) -> np.ndarray:
    """Mask of rows weakly dominated by another row (duplicates keep their first copy)."""
    n = V.shape[0]
    ge = np.all(V[None, :, :] >= V[:, None, :] - eps, axis=2)  # ge[i, j]: j >= i everywhere
    np.fill_diagonal(ge, False)
    strictly = ge & np.any(V[None, :, :] > V[:, None, :] + eps, axis=2)
    dup = ge & ~strictly
    earlier = np.tril(np.ones((n, n), bool), -1)  # j < i
    return strictly.any(axis=1) | (dup & earlier).any(axis=1)


def _witness(v: np.ndarray, others: np.ndarray) -> np.ndarray | None:
    """A belief where ``v`` beats every row of ``others`` by a margin > 0 (LP), or ``None``."""
    S = v.size
    if others.shape[0] == 0:
        return np.full(S, 1.0 / S)
    # variables (b, δ): max δ  s.t.  b·(others_k − v) + δ ≤ 0,  Σ b = 1,  b ≥ 0
    c = np.zeros(S + 1)
    c[-1] = -1.0
    A_ub = np.hstack([others - v[None, :], np.ones((others.shape[0], 1))])
    A_eq = np.hstack([np.ones((1, S)), np.zeros((1, 1))])
    res = linprog(
        c,
        A_ub=A_ub,
        b_ub=np.zeros(others.shape[0]),
        A_eq=A_eq,
        b_eq=[1.0],
        bounds=[(0, None)] * S + [(None, None)],
        method="highs",
    )
    if res.status != 0 or -res.fun <= 1e-9:
        return None
    return res.x[:S]


def prune(V: np.ndarray, tags: np.ndarray | None = None, eps: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """The parsimonious subset of vectors ``V`` (rows), with their ``tags`` (Lark's filter)."""
    tags = np.zeros(V.shape[0], np.int64) if tags is None else tags
    keep = ~_dominated_pointwise(V, eps)
    V, tags = V[keep], tags[keep]
    if V.shape[0] <= 1:
        return V, tags
    todo = list(range(V.shape[0]))
    chosen: list[int] = []
    while todo:
        i = todo[0]
        b = _witness(V[i], V[chosen])
        if b is None:
            todo.pop(0)
            continue
        # the best remaining vector at that belief is in the envelope
        rest = np.array(todo)
        j = int(rest[np.argmax(V[rest] @ b)])
        chosen.append(j)
        todo.remove(j)
    return V[chosen], tags[chosen]


def _cross_sum(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return (A[:, None, :] + B[None, :, :]).reshape(-1, A.shape[1])


def exact_backup(pomdp: FinitePOMDP, alphas: AlphaSet, t: int = 0) -> AlphaSet:
    """All useful vectors of ``V_t`` from those of ``V_{t+1}`` under ``T_t`` (incremental pruning)."""
    T = pomdp.transition(t)
    out_v, out_a = [], []
    for a in range(pomdp.n_actions):
        acc: np.ndarray | None = None
        for o in range(pomdp.n_obs):
            g = pomdp.gamma * (alphas.vectors * pomdp.O[a, :, o][None, :]) @ T[a].T
            g, _ = prune(g)
            acc = g if acc is None else prune(_cross_sum(acc, g))[0]
        assert acc is not None
        vecs = pomdp.R[:, a][None, :] + acc
        out_v.append(vecs)
        out_a.append(np.full(vecs.shape[0], a))
    V, tags = prune(np.vstack(out_v), np.concatenate(out_a))
    return AlphaSet(V, tags)


def solve_finite_horizon(
    pomdp: FinitePOMDP, horizon: int, terminal: AlphaSet | None = None, t0: int = 0
) -> list[AlphaSet]:
    """Exact ``V_t`` for ``t = 0..H`` of the time-layered model (``layers[H]`` is ``terminal``, default 0).

    ``layers[t]`` values a belief at layer ``t``; step ``t`` uses ``T_{t0+t}``.
    """
    term = terminal or AlphaSet(np.zeros((1, pomdp.n_states)), np.zeros(1, np.int64))
    layers = [term]
    for k in range(horizon - 1, -1, -1):
        layers.append(exact_backup(pomdp, layers[-1], t0 + k))
    layers.reverse()
    return layers
