"""Explicit finite POMDPs (arrays) and the Tiger problem, the known-answer check of the baseline solvers.

A :class:`FinitePOMDP` holds ``T[a, s, s']``, ``O[a, s', o]``, ``R[s, a]``, ``γ`` and ``b0``. A
*time-varying* one holds transition layers ``T[t, a, s, s']``: step ``t`` uses layer
``min(t, L − 1)`` (the last layer holds beyond the given ones), which is how TA-PBVI, TA-DESPOT and
DT-POMDP see ``T_t``. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "FinitePOMDP",
    "PooledPolicy",
    "TIGER_OPTIMUM",
    "discounted_returns",
    "mean_ci",
    "tiger",
    "tiger_with_drift",
]

TIGER_OPTIMUM = 19.371  # V*(uniform), γ = 0.95 (SARSOP brackets it at 19.3711–19.3721)


@dataclass(frozen=True)
class FinitePOMDP:
    """A discrete POMDP: ``T`` (A,S,S) or time layers (L,A,S,S), ``O`` (A,S,Z), ``R`` (S,A), ``γ``, ``b0`` (S,)."""

    T: np.ndarray
    O: np.ndarray  # noqa: E741 (the POMDP literature's name)
    R: np.ndarray
    gamma: float
    b0: np.ndarray

    def __post_init__(self) -> None:
        T = np.asarray(self.T, float)
        layers = T if T.ndim == 4 else T[None]
        if layers.ndim != 4 or layers.shape[2] != layers.shape[3]:
            raise ValueError(f"T must be (A,S,S) or (L,A,S,S), got {T.shape}")
        _, A, S, _ = layers.shape
        if self.O.shape[:2] != (A, S) or self.R.shape != (S, A) or self.b0.shape != (S,):
            raise ValueError("O must be (A,S,Z), R (S,A), b0 (S,)")
        if not np.allclose(layers.sum(-1), 1.0) or not np.allclose(self.O.sum(-1), 1.0):
            raise ValueError("T and O rows must sum to one")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"need 0 <= gamma < 1, got {self.gamma}")
        object.__setattr__(self, "_layers", layers)

    @property
    def n_states(self) -> int:
        return int(self.R.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.R.shape[1])

    @property
    def n_obs(self) -> int:
        return int(self.O.shape[2])

    @property
    def n_layers(self) -> int:
        """Transition layers given (1 for a stationary model)."""
        return int(self._layers.shape[0])  # type: ignore[attr-defined]

    @property
    def time_varying(self) -> bool:
        return self.n_layers > 1

    def transition(self, t: int = 0) -> np.ndarray:
        """``T_t`` as (A,S,S); the last layer holds for ``t ≥ L − 1``."""
        layers: np.ndarray = self._layers  # type: ignore[attr-defined]
        return layers[min(max(int(t), 0), layers.shape[0] - 1)]

    def frozen(self, t: int) -> FinitePOMDP:
        """The stationary model with ``T_t`` held for ever."""
        return FinitePOMDP(self.transition(t).copy(), self.O, self.R, self.gamma, self.b0)

    def with_layers(self, layers: np.ndarray) -> FinitePOMDP:
        """The same POMDP with transition layers ``(L,A,S,S)``."""
        return FinitePOMDP(np.asarray(layers, float), self.O, self.R, self.gamma, self.b0)

    def belief_update(self, b: np.ndarray, a: int, o: int, t: int = 0) -> tuple[np.ndarray, float]:
        """``(b', P(o | b, a))`` with ``b'(s') ∝ O(o|s',a) Σ_s T_t(s'|s,a) b(s)``."""
        pred = b @ self.transition(t)[a]
        post = pred * self.O[a, :, o]
        p = float(post.sum())
        return (post / p if p > 0 else pred), p


def tiger(accuracy: float = 0.85, gamma: float = 0.95) -> FinitePOMDP:
    """Tiger: states (tiger-left, tiger-right); actions (listen, open-left, open-right); obs (hear-left, hear-right).

    Listening costs 1 and hears the tiger's side with probability ``accuracy``; opening the tiger's
    door costs 100, the other door pays 10; opening resets the tiger uniformly (and observes nothing).
    """
    S, A = 2, 3
    T = np.zeros((A, S, S))
    T[0] = np.eye(S)
    T[1:] = 0.5
    O = np.full((A, S, 2), 0.5)  # noqa: E741
    O[0] = [[accuracy, 1 - accuracy], [1 - accuracy, accuracy]]
    R = np.array([[-1.0, -100.0, 10.0], [-1.0, 10.0, -100.0]])
    return FinitePOMDP(T, O, R, gamma, np.full(S, 0.5))


def tiger_with_drift(moves: np.ndarray, accuracy: float = 0.85, gamma: float = 0.95) -> FinitePOMDP:
    """Tiger whose tiger switches doors while the agent listens with probability ``moves[t]`` at step ``t``.

    A time-varying model (layers ``L = len(moves)``) for the time-aware solvers; ``moves = [0]`` is Tiger.
    """
    base = tiger(accuracy, gamma)
    layers = np.repeat(base.transition()[None], len(moves), axis=0).copy()
    for t, m in enumerate(np.asarray(moves, float)):
        layers[t, 0] = [[1 - m, m], [m, 1 - m]]
    return base.with_layers(layers)


# ------------------------------------------------------------------------------------ evaluation

Policy = Callable[[np.ndarray, int, np.random.Generator], int]


def discounted_returns(
    pomdp: FinitePOMDP, policy: Policy, episodes: int, steps: int, rng: np.random.Generator
) -> np.ndarray:
    """Discounted return of each of ``episodes`` simulated runs of ``steps`` steps (exact belief tracking).

    The true state starts from ``b0``; ``policy(belief, t, rng)`` acts; rewards are ``R(s, a)``.
    Truncation costs at most ``γ^steps · max|V|``.
    """
    out = np.zeros(episodes)
    S, Z = pomdp.n_states, pomdp.n_obs
    for e in range(episodes):
        s = int(rng.choice(S, p=pomdp.b0))
        b = pomdp.b0.copy()
        g = 1.0
        for t in range(steps):
            a = int(policy(b, t, rng))
            out[e] += g * pomdp.R[s, a]
            s = int(rng.choice(S, p=pomdp.transition(t)[a, s]))
            o = int(rng.choice(Z, p=pomdp.O[a, s]))
            b = pomdp.belief_update(b, a, o, t)[0]
            g *= pomdp.gamma
    return out


def mean_ci(x: np.ndarray, z: float = 1.96) -> tuple[float, float]:
    """Mean and half-width of its normal ``z`` confidence interval."""
    x = np.asarray(x, float)
    return float(x.mean()), float(z * x.std(ddof=1) / np.sqrt(x.size))


@dataclass
class PooledPolicy:
    """Plans afresh on the first ``pool_size`` visits of each belief, then replays a uniformly drawn one.

    For evaluating a stochastic online planner on a problem whose beliefs recur (Tiger): the
    replayed decisions are draws from the planner's own empirical decision distribution at that
    belief, which makes thousands of long episodes affordable. ``pool_size=0`` plans every step.
    """

    plan: Policy
    pool_size: int = 0
    pools: dict[tuple, list[int]] = field(default_factory=dict)
    planned: int = 0

    def __call__(self, b: np.ndarray, t: int, rng: np.random.Generator) -> int:
        if self.pool_size <= 0:
            self.planned += 1
            return self.plan(b, t, rng)
        key = tuple(np.round(b, 9).tolist())
        pool = self.pools.setdefault(key, [])
        if len(pool) < self.pool_size:
            pool.append(int(self.plan(b, t, rng)))
            self.planned += 1
            return pool[-1]
        return pool[int(rng.integers(len(pool)))]
