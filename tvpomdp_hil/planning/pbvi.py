"""Point-based value iteration (Pineau, Gordon & Thrun 2003) and its time-aware variant TA-PBVI.

PBVI keeps a finite set ``B`` of reachable beliefs and a set ``Γ`` of alpha vectors (a piecewise
linear lower bound on ``V*``). One *point backup* gives each ``b ∈ B`` its best vector::

    α_{a,b} = R(·, a) + γ Σ_o argmax_{g ∈ G_{a,o}} b·g,     G_{a,o} = { T_a diag(O_{a,·,o}) α : α ∈ Γ }

and keeps the best ``α_{a,b}`` over ``a``. Backups repeat until the values on ``B`` move less than
``tol``; then ``B`` grows by *stochastic simulation with explorative action* (for each point and
action, one simulated successor; the one farthest, in L1, from the set is kept) and backups resume.
``Γ`` starts from the blind lower bound ``min R / (1 − γ)``, so every vector is the value of some
conditional plan (a lower bound). Cost per backup: ``O(|A|·|Z|·|Γ|·S²)`` for the projections and
``O(|B|·|A|·|Z|·|Γ|·S)`` for the argmaxes.

TA-PBVI adds time to the belief points: points ``(b, t)`` for ``t = 0..H``, one alpha set per time
layer. ``B_{t+1}`` holds the successors ``b^{a,o}`` of ``B_t`` under ``T_t`` (all of them while they
fit in ``max_points_per_layer``, else the most probable and farthest); ``Γ_H`` is the stationary
PBVI solution of the model with ``T_H`` held (the *tail*), and ``Γ_t = backup(B_t, Γ_{t+1}; T_t)``
layer by layer, finite-horizon style. With a constant ``T`` the layers reproduce the stationary
values (the tail is a fixed point of the backup on its points, which contain every layer's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tiger import FinitePOMDP

__all__ = [
    "AlphaSet",
    "PBVIResult",
    "TAPBVIResult",
    "expand_beliefs",
    "point_backup",
    "solve_pbvi",
    "solve_ta_pbvi",
    "successor_beliefs",
]


@dataclass(frozen=True)
class AlphaSet:
    """Alpha vectors ``(K, S)`` and the action heading each; ``V(b) = max_k b·α_k``."""

    vectors: np.ndarray
    actions: np.ndarray

    def values(self, beliefs: np.ndarray) -> np.ndarray:
        """``V(b)`` for beliefs ``(N, S)`` (or one ``(S,)``)."""
        return np.max(np.atleast_2d(beliefs) @ self.vectors.T, axis=1)

    def value(self, belief: np.ndarray) -> float:
        return float(self.values(belief)[0])

    def action(self, belief: np.ndarray) -> int:
        return int(self.actions[int(np.argmax(self.vectors @ np.asarray(belief, float)))])

    def __len__(self) -> int:
        return int(self.vectors.shape[0])


def blind_lower_bound(pomdp: FinitePOMDP) -> AlphaSet:
    """One vector ``min R / (1 − γ)``: the worst case of any policy."""
    v = np.full((1, pomdp.n_states), float(pomdp.R.min()) / (1.0 - pomdp.gamma))
    return AlphaSet(v, np.zeros(1, np.int64))


def _projections(pomdp: FinitePOMDP, vectors: np.ndarray, t: int) -> np.ndarray:
    """``G[a, o, k, s] = Σ_s' T_t[a, s, s'] O[a, s', o] α_k(s')`` as one batched matmul ``(A, Z, K, S)``.

    A matmul over ``(a, o)`` instead of ``einsum(..., optimize=True)``: the same ``A·Z·K·S²`` products
    without einsum's path search, which cost more than the contraction itself on small models.
    """
    T = pomdp.transition(t)
    weighted = np.transpose(pomdp.O, (0, 2, 1))[:, :, None, :] * vectors[None, None]  # (A, Z, K, S')
    return np.matmul(weighted, np.transpose(T, (0, 2, 1))[:, None])


def _first_unique_rows(x: np.ndarray) -> np.ndarray:
    """Indices of the first occurrence of each distinct row of ``x``, ascending (``np.unique(axis=0)``'s
    ``return_index``, sorted; a stable lexsort does it without the structured-view copy)."""
    if x.shape[0] <= 1:
        return np.arange(x.shape[0])
    order = np.lexsort(x.T[::-1])
    xs = x[order]
    new = np.empty(xs.shape[0], bool)
    new[0] = True
    np.any(xs[1:] != xs[:-1], axis=1, out=new[1:])
    return np.sort(order[new])


def point_backup(pomdp: FinitePOMDP, beliefs: np.ndarray, alphas: AlphaSet, t: int = 0) -> AlphaSet:
    """One point-based backup of ``alphas`` (the values at ``t + 1``) at ``beliefs`` ``(N, S)`` under ``T_t``."""
    B = np.atleast_2d(beliefs)
    G = _projections(pomdp, alphas.vectors, t)  # (A, Z, K, S)
    A, Z = G.shape[:2]
    best = np.argmax(np.matmul(G, B.T), axis=2)  # (A, Z, N): the best projected vector per point
    a_idx = np.arange(A)[:, None, None]
    o_idx = np.arange(Z)[None, :, None]
    chosen = G[a_idx, o_idx, best].sum(axis=1)  # (A, N, S)
    cand = pomdp.R.T[:, None, :] + pomdp.gamma * chosen  # (A, N, S)
    vals = np.sum(cand * B[None], axis=2)  # (A, N)
    a_best = np.argmax(vals, axis=0)
    vectors = cand[a_best, np.arange(B.shape[0])]
    first = _first_unique_rows(np.round(vectors, 12))
    return AlphaSet(vectors[first], a_best[first].astype(np.int64))


def _simulate_successor(
    pomdp: FinitePOMDP, b: np.ndarray, a: int, t: int, rng: np.random.Generator
) -> np.ndarray:
    s = rng.choice(pomdp.n_states, p=b)
    s2 = rng.choice(pomdp.n_states, p=pomdp.transition(t)[a, s])
    o = rng.choice(pomdp.n_obs, p=pomdp.O[a, s2])
    return pomdp.belief_update(b, a, int(o), t)[0]


def _l1_to_set(points: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(points[:, None, :] - ref[None, :, :]).sum(-1).min(axis=1)


def expand_beliefs(
    pomdp: FinitePOMDP, beliefs: np.ndarray, rng: np.random.Generator, t: int = 0, min_distance: float = 1e-6
) -> np.ndarray:
    """PBVI's expansion: for each point, one simulated successor per action; add the farthest (L1) if new."""
    out = [np.asarray(b, float) for b in beliefs]
    for b in np.atleast_2d(beliefs):
        succ = np.array([_simulate_successor(pomdp, b, a, t, rng) for a in range(pomdp.n_actions)])
        d = _l1_to_set(succ, np.array(out))
        k = int(np.argmax(d))
        if d[k] > min_distance:
            out.append(succ[k])
    return np.array(out)


@dataclass(frozen=True)
class PBVIResult:
    alphas: AlphaSet
    beliefs: np.ndarray
    backups: int
    converged: bool

    def value(self, belief: np.ndarray | None = None) -> float:
        return self.alphas.value(self.beliefs[0] if belief is None else belief)


def _converge(
    pomdp: FinitePOMDP, B: np.ndarray, alphas: AlphaSet, tol: float, max_backups: int
) -> tuple[AlphaSet, int, bool]:
    v = alphas.values(B)
    for k in range(1, max_backups + 1):
        alphas = point_backup(pomdp, B, alphas)
        v_new = alphas.values(B)
        if np.max(np.abs(v_new - v)) < tol:
            return alphas, k, True
        v = v_new
    return alphas, max_backups, False


def solve_pbvi(
    pomdp: FinitePOMDP,
    rng: np.random.Generator,
    *,
    expansions: int = 8,
    max_points: int = 256,
    tol: float = 1e-7,
    max_backups: int = 2000,
    beliefs: np.ndarray | None = None,
    initial: AlphaSet | None = None,
) -> PBVIResult:
    """PBVI on a stationary model (``T_0``): ``expansions`` rounds of expand-then-converge from ``{b0}``.

    ``beliefs`` seeds the point set (``b0`` is always first); ``initial`` the alpha set (default the
    blind lower bound).
    """
    B = np.atleast_2d(pomdp.b0 if beliefs is None else np.vstack([pomdp.b0, beliefs]))
    alphas = initial or blind_lower_bound(pomdp)
    total = 0
    alphas, k, ok = _converge(pomdp, B, alphas, tol, max_backups)
    total += k
    for _ in range(expansions):
        if len(B) >= max_points:
            break
        grown = expand_beliefs(pomdp, B, rng)[:max_points]
        if len(grown) == len(B):
            break
        B = grown
        alphas, k, ok = _converge(pomdp, B, alphas, tol, max_backups)
        total += k
    return PBVIResult(alphas, B, total, ok)


# ------------------------------------------------------------------------------------------ TA-PBVI


def successor_beliefs(pomdp: FinitePOMDP, b: np.ndarray, t: int) -> tuple[np.ndarray, np.ndarray]:
    """Every successor ``b^{a,o}`` of ``b`` under ``T_t`` with ``P(o | b, a) > 0``, and that probability."""
    pts, probs = [], []
    for a in range(pomdp.n_actions):
        for o in range(pomdp.n_obs):
            post, p = pomdp.belief_update(b, a, o, t)
            if p > 1e-12:
                pts.append(post)
                probs.append(p)
    return np.array(pts), np.array(probs)


def _dedupe(points: np.ndarray, weights: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    keys = np.round(points / tol).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    w = np.bincount(inv, weights=weights)
    first = np.array([np.flatnonzero(inv == k)[0] for k in range(w.size)])
    order = np.argsort(first)
    return points[first[order]], w[order]


def _select_points(points: np.ndarray, weights: np.ndarray, cap: int) -> np.ndarray:
    """Up to ``cap`` points: the most probable first, then farthest-first (L1) from those kept."""
    if len(points) <= cap:
        return points
    keep = [int(np.argmax(weights))]
    for _ in range(cap - 1):
        d = _l1_to_set(points, points[keep])
        d[keep] = -1.0
        keep.append(int(np.argmax(d)))
    return points[keep]


@dataclass(frozen=True)
class TAPBVIResult:
    """Alpha sets per time layer (``layers[t]`` values beliefs at time ``t``; ``layers[H]`` is the tail)."""

    layers: list[AlphaSet]
    beliefs: list[np.ndarray]
    tail: PBVIResult

    @property
    def horizon(self) -> int:
        return len(self.layers) - 1

    def value(self, belief: np.ndarray | None = None, t: int = 0) -> float:
        b = self.beliefs[0][0] if belief is None else belief
        return self.layers[min(t, self.horizon)].value(b)

    def action(self, belief: np.ndarray, t: int = 0) -> int:
        return self.layers[min(t, self.horizon)].action(belief)


def solve_ta_pbvi(
    pomdp: FinitePOMDP,
    horizon: int,
    rng: np.random.Generator,
    *,
    max_points_per_layer: int = 64,
    tail_expansions: int = 8,
    tol: float = 1e-7,
    t0: int = 0,
    tail: AlphaSet | None = None,
) -> TAPBVIResult:
    """TA-PBVI from ``(b0, t0)`` over ``horizon`` time layers of the model ``T_{t0+k}``.

    ``tail`` replaces the stationary PBVI solution at layer ``H`` (e.g. a zero vector: a finite
    horizon problem; with every successor kept the layers are then exact).

    Cost: the tail's PBVI, plus ``horizon`` point backups over at most ``max_points_per_layer``
    points each, plus building the layers (``|A|·|Z|`` belief updates per point).
    """
    layer_points = [np.atleast_2d(pomdp.b0)]
    for k in range(horizon):
        succ, prob = [], []
        for b in layer_points[-1]:
            s, p = successor_beliefs(pomdp, b, t0 + k)
            succ.append(s)
            prob.append(p)
        pts, w = _dedupe(np.vstack(succ), np.concatenate(prob))
        layer_points.append(_select_points(pts, w, max_points_per_layer))
    seeds = np.vstack(layer_points)
    if tail is None:
        tail_result = solve_pbvi(
            pomdp.frozen(t0 + horizon),
            rng,
            expansions=tail_expansions,
            beliefs=seeds,
            tol=tol,
            max_points=len(seeds) + 256,
        )
    else:
        tail_result = PBVIResult(tail, seeds, 0, True)
    layers: list[AlphaSet] = [tail_result.alphas]
    for k in range(horizon - 1, -1, -1):
        layers.append(point_backup(pomdp, layer_points[k], layers[-1], t0 + k))
    layers.reverse()
    return TAPBVIResult(layers, layer_points, tail_result)
