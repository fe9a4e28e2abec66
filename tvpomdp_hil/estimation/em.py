"""EM for the weighted, rate-bounded likelihood of soft (unobserved-outcome) evidence.

The outcome of a step (nominal / deviated) is never observed; step ``i`` only gives the likelihood
vector ``l_i``. The paper's weighted log-likelihood of the outcome distribution ``p`` is then

    F(p) = sum_i w_i log sum_j p_j l_ij          (w_i >= 0),

to be maximised over the simplex within ``|p - anchor| <= delta``. ``F`` is concave (a non-negative
sum of logs of linear functions), so the constrained maximiser is global. EM maximises it by
alternating

* E-step: responsibilities ``r_ij = p_j l_ij / sum_m p_m l_im`` (posterior of outcome ``j``);
* M-step: expected weighted counts ``c_j = sum_i w_i r_ij`` and ``p <- argmax sum_j c_j log p_j``
  within the same box, i.e. exactly :func:`~tvpomdp_hil.estimation.mle.constrained_weighted_mle`.

The M-step maximises a minorant of ``F`` that touches it at the current ``p`` (Jensen), over the same
convex set, so ``F`` never decreases. EM cannot leave a face where ``p_j = 0`` (``r_ij`` stays 0),
so every run starts from a point pulled a little into the interior (``pull``); from any interior
start it converges to the constrained maximum. With one-hot ``l_i`` one iteration is exact.

For ``k = 2`` :func:`maximise_weighted_mixture` can instead run a safeguarded Newton iteration on the
1-D concave ``F(p_0)`` (``method="newton"``), which reaches the same optimum to ~1e-12 in a handful of
steps where EM's linear rate is slow (weakly informative evidence); see ``bench/bench_mpse.py``.
"""

from __future__ import annotations

import numpy as np

from tvpomdp_hil.estimation.mle import _solve_general, mle2

__all__ = ["maximise_weighted_mixture", "weighted_log_likelihood", "m_step"]

_TINY = 1e-300


def weighted_log_likelihood(likelihood: np.ndarray, weights: np.ndarray, p: np.ndarray) -> float:
    """``F(p) = sum_i w_i log (l_i . p)`` (``-inf`` if a weighted step has zero probability)."""
    mix = likelihood @ p
    pos = weights > 0
    if np.any(mix[pos] <= 0.0):
        return -np.inf
    return float(weights[pos] @ np.log(mix[pos]))


def m_step(counts: np.ndarray, anchor: np.ndarray, delta: float) -> np.ndarray:
    """Exact constrained M-step without input checks (the callers guarantee valid inputs)."""
    if delta <= 0.0 or not np.any(counts > 0.0):
        return anchor.copy()
    if delta >= 1.0:
        return counts / counts.sum()
    if counts.size == 2:
        p0 = mle2(float(counts[0]), float(counts[1]), float(anchor[0]), delta)
        return np.array([p0, 1.0 - p0])
    return _solve_general(counts, anchor, delta).p


def _newton2(l0: np.ndarray, l1: np.ndarray, w: np.ndarray, pseudo: np.ndarray, lo: float, hi: float,
             p0: float, iters: int, tol: float) -> float:
    """Maximise ``sum w log(l1 + p (l0 - l1)) + a0 log p + a1 log(1-p)`` on ``[lo, hi]`` (concave)."""
    dl = l0 - l1
    a0, a1 = float(pseudo[0]), float(pseudo[1])
    # derivative at the ends decides a boundary optimum
    def deriv(p: float) -> tuple[float, float]:
        den = l1 + p * dl
        np.maximum(den, _TINY, out=den)
        u = dl / den
        g = float(w @ u)
        h = -float(w @ (u * u))
        if a0 > 0.0:
            pp = max(p, 1e-150)
            g += a0 / pp
            h -= a0 / (pp * pp)
        if a1 > 0.0:
            qq = max(1.0 - p, 1e-150)
            g -= a1 / qq
            h -= a1 / (qq * qq)
        return g, h

    if hi - lo <= 0.0:
        return lo
    # concave: a non-negative slope at hi (non-positive at lo) puts the maximiser on that bound
    g_hi, _ = deriv(hi)
    if g_hi >= 0.0:
        return hi
    g_lo, _ = deriv(lo)
    if g_lo <= 0.0:
        return lo
    a, b = lo, hi  # bracket: slope > 0 at a, < 0 at b
    p = min(max(p0, lo), hi)
    for _ in range(iters):
        g, h = deriv(p)
        if g > 0.0:
            a = p
        else:
            b = p
        cand = p - g / h if h < 0.0 else 0.5 * (a + b)
        if not (a < cand < b):
            cand = 0.5 * (a + b)
        if abs(cand - p) <= tol or b - a <= tol:
            return cand
        p = cand
    return p


def maximise_weighted_mixture(
    likelihood: np.ndarray,
    weights: np.ndarray,
    anchor: np.ndarray,
    delta: float,
    start: np.ndarray | None = None,
    *,
    pseudo_counts: np.ndarray | None = None,
    iters: int = 10,
    tol: float = 1e-9,
    pull: float = 1e-3,
    method: str = "em",
) -> np.ndarray:
    """Maximise ``sum_i w_i log(l_i . p) + sum_j a_j log p_j`` within ``|p - anchor| <= delta``.

    Args:
        likelihood: ``(n, k)`` evidence rows (each with a positive entry).
        weights: ``(n,)`` non-negative weights.
        anchor: centre of the box (the previous estimate), a probability vector.
        delta: half-width of the box (``>= 1``: no box).
        start: EM start (default ``anchor``); pulled towards uniform by ``pull`` so EM can move.
        pseudo_counts: optional Dirichlet pseudo-counts ``a`` added to the expected counts (MAP).
        iters: cap on EM (or Newton) iterations; warm starts make a few enough in an online loop.
        tol: stop when the estimate moves less than this (max norm).
        method: ``"em"`` (any ``k``) or ``"newton"`` (``k = 2`` only; falls back to EM otherwise).
    """
    k = anchor.size
    p = (anchor if start is None else start).astype(float, copy=True)
    if pull > 0.0:
        p = (1.0 - pull) * p + pull / k
    if likelihood.shape[0] == 0:
        if pseudo_counts is not None and np.any(pseudo_counts > 0):
            return m_step(pseudo_counts.astype(float), anchor, delta)
        return anchor.copy()
    if method == "newton" and k == 2:
        lo = max(float(anchor[0]) - delta, 0.0)
        hi = min(float(anchor[0]) + delta, 1.0)
        pseudo = np.zeros(2) if pseudo_counts is None else pseudo_counts
        p0 = _newton2(likelihood[:, 0], likelihood[:, 1], weights, pseudo, lo, hi, float(p[0]),
                      max(iters, 30), tol)
        return np.array([p0, 1.0 - p0])
    if k == 2:
        l0 = likelihood[:, 0]
        l1 = likelihood[:, 1]
        wsum = float(weights.sum())
        a0 = 0.0 if pseudo_counts is None else float(pseudo_counts[0])
        a1 = 0.0 if pseudo_counts is None else float(pseudo_counts[1])
        q0 = float(anchor[0])
        p0 = float(p[0])
        for _ in range(iters):
            num = p0 * l0
            den = num + (1.0 - p0) * l1
            np.maximum(den, _TINY, out=den)
            c0 = float(weights @ (num / den))
            new = mle2(c0 + a0, wsum - c0 + a1, q0, delta)
            done = abs(new - p0) <= tol
            p0 = new
            if done:
                break
        return np.array([p0, 1.0 - p0])
    for _ in range(iters):
        r = likelihood * p
        r /= np.maximum(r.sum(axis=1, keepdims=True), _TINY)
        c = weights @ r
        if pseudo_counts is not None:
            c = c + pseudo_counts
        new = m_step(c, anchor, delta)
        done = float(np.max(np.abs(new - p))) <= tol
        p = new
        if done:
            break
    return p
