"""Exact rate-bounded weighted categorical MLE (the M-step of every estimator here).

Problem (one context, ``k`` outcomes)::

    maximise   f(p) = sum_j c_j log p_j
    subject to sum_j p_j = 1,  p >= 0,  |p_j - q_j| <= delta

with ``c`` non-negative (weighted, possibly expected) counts and ``q`` the previous estimate.
The box is ``lo_j = max(0, q_j - delta) <= p_j <= hi_j = min(1, q_j + delta)``.

Why a closed form: ``f`` is concave and the constraints affine, so the KKT conditions are necessary
and sufficient. Stationarity with a multiplier ``lam`` for the equality gives, for every counted
outcome, ``p_j = clip(c_j / lam, lo_j, hi_j)`` and, for an uncounted one (``c_j = 0``), ``p_j = lo_j``
whenever ``lam > 0``. ``g(lam) = sum_j p_j(lam)`` is continuous and non-increasing; between two
consecutive breakpoints ``{c_j/hi_j, c_j/lo_j}`` it equals ``S_fixed + C_free / lam``, so sorting the
breakpoints and locating the crossing of ``g = 1`` gives ``lam`` in closed form: O(k log k) and exact
to rounding, no iterative solver. ``k = 2`` (the project's hot path: nominal vs deviated) reduces to
clipping the unconstrained ratio into the box of ``p_0``.

Saturation: if even ``p_j = hi_j`` on every counted outcome leaves mass over (``g(0+) <= 1``), the
optimum is not unique (the uncounted outcomes may share the leftover in any way). We return the
optimum closest to ``q`` in the Euclidean norm, ``clip(q + tau, lo, hi)`` on the uncounted outcomes,
with the scalar ``tau`` found the same exact way (breakpoints of a piecewise-linear function).

Counts on an outcome whose box is ``{0}`` (``q_j = 0`` and ``delta = 0``) cannot be honoured by any
feasible point (``f = -inf`` everywhere); such an outcome is fixed at 0 and its count ignored.

:func:`coupled_weighted_mle_osqp` handles constraint sets that do not separate (several contexts
sharing an L1 rate budget, per-row L1 balls) by sequential quadratic programming with OSQP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from tvpomdp_hil.estimation.errors import EstimationInputError

__all__ = [
    "KKTSolution",
    "CoupledSolution",
    "constrained_weighted_mle",
    "constrained_weighted_mle_kkt",
    "mle2",
    "coupled_weighted_mle_osqp",
    "log_likelihood",
    "PREVIOUS_TOL",
]

#: Tolerance on ``|sum(previous) - 1|`` and on negative entries of ``previous``.
PREVIOUS_TOL = 1e-8


class KKTSolution(NamedTuple):
    """Optimum ``p`` with its equality multiplier ``lam`` (0 in saturation) and the saturation flag."""

    p: np.ndarray
    lam: float
    saturated: bool


def log_likelihood(counts: np.ndarray, p: np.ndarray) -> float:
    """``sum_j c_j log p_j`` with the convention ``0 log 0 = 0`` (``-inf`` if a counted ``p_j`` is 0)."""
    c = np.asarray(counts, dtype=float)
    p = np.asarray(p, dtype=float)
    pos = c > 0
    if np.any(p[pos] <= 0.0):
        return -math.inf
    return float(np.dot(c[pos], np.log(p[pos])))


def _check_delta(delta: float) -> float:
    try:
        d = float(delta)
    except (TypeError, ValueError) as exc:
        raise EstimationInputError(f"delta must be a number, got {delta!r}") from exc
    if math.isnan(d) or d < 0.0:
        raise EstimationInputError(f"delta must be a number >= 0 (+inf allowed), got {delta!r}")
    return d


def _validate(counts: object, previous: object, delta: object) -> tuple[np.ndarray, np.ndarray, float]:
    """Check the inputs; return float arrays (``previous`` renormalised) and ``delta``."""
    try:
        c = np.asarray(counts, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EstimationInputError(f"counts must be a numeric vector, got {counts!r}") from exc
    try:
        q = np.asarray(previous, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EstimationInputError(f"previous must be a numeric vector, got {previous!r}") from exc
    if c.ndim != 1 or c.size < 2:
        raise EstimationInputError(f"counts must be a 1-D vector of length k >= 2, got shape {c.shape}")
    if q.ndim != 1:
        raise EstimationInputError(f"previous must be a 1-D vector, got shape {q.shape}")
    if q.size != c.size:
        raise EstimationInputError(
            f"previous has length {q.size} but counts has length {c.size} (length mismatch)"
        )
    # happy path in four reductions; NaN makes every comparison False and lands in the detailed checks
    qsum = float(q.sum())
    if not (float(c.min()) >= 0.0 and math.isfinite(float(c.sum()))):
        if not np.all(np.isfinite(c)):
            raise EstimationInputError(f"counts must be finite, got {c.tolist()}")
        raise EstimationInputError(f"counts must be non-negative, got {c.tolist()}")
    if not (float(q.min()) >= -PREVIOUS_TOL and abs(qsum - 1.0) <= PREVIOUS_TOL * max(1, q.size)):
        if not np.all(np.isfinite(q)):
            raise EstimationInputError(f"previous must be finite, got {q.tolist()}")
        raise EstimationInputError(
            f"previous must be a probability vector (entries >= 0, sum 1 within {PREVIOUS_TOL}), "
            f"got {q.tolist()} with sum {qsum!r}"
        )
    if float(q.min()) < 0.0:
        q = np.maximum(q, 0.0)
        qsum = float(q.sum())
    if qsum != 1.0:
        q = q / qsum
    return c, q, _check_delta(delta)


def mle2(c0: float, c1: float, prev0: float, delta: float) -> float:
    """Exact ``k = 2`` solution, returned as ``p_0`` (inputs assumed valid; no checks, for hot loops).

    With two outcomes the box of ``p_1 = 1 - p_0`` is the mirror image of that of ``p_0``, so the
    optimum of the concave 1-D problem is the unconstrained ratio clipped into ``p_0``'s box.
    """
    lo = prev0 - delta
    hi = prev0 + delta
    if lo < 0.0:
        lo = 0.0
    if hi > 1.0:
        hi = 1.0
    s = c0 + c1
    if s <= 0.0:
        return prev0
    r = c0 / s
    if r < lo:
        return lo
    if r > hi:
        return hi
    return r


def _fast2(counts: object, previous: object, delta: object) -> np.ndarray | None:
    """The ``k = 2`` hot path with scalar checks; ``None`` sends anything unusual to full validation."""
    try:
        c = np.asarray(counts, dtype=float)
        q = np.asarray(previous, dtype=float)
        if c.shape != (2,) or q.shape != (2,):
            return None
        c0, c1 = c.tolist()
        q0, q1 = q.tolist()
        d = float(delta)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    # every comparison below is False for NaN, so NaN falls through to the full (raising) path
    if not (0.0 <= c0 < math.inf and 0.0 <= c1 < math.inf and d >= 0.0):
        return None
    if not (q0 >= -PREVIOUS_TOL and q1 >= -PREVIOUS_TOL and abs(q0 + q1 - 1.0) <= 2 * PREVIOUS_TOL):
        return None
    q0 = max(q0, 0.0) / (max(q0, 0.0) + max(q1, 0.0))
    p0 = mle2(c0, c1, q0, d)
    return np.array([p0, 1.0 - p0])


#: Up to this many outcomes the solver runs on Python floats (numpy call overhead dominates below).
SMALL_K = 24


def _fast_small(counts: object, previous: object, delta: object) -> KKTSolution | None:
    """Scalar-checked, pure-Python solve for ``k <= SMALL_K``; ``None`` defers to the numpy path.

    Same KKT sweep as :func:`_solve_general`: walk the breakpoints in increasing ``lam`` keeping
    ``S_fixed`` (mass of outcomes at a bound) and ``C_free`` (counts of the free ones); the root is
    ``C_free / (1 - S_fixed)`` in the first interval that contains it.
    """
    try:
        c = np.asarray(counts, dtype=float)
        q = np.asarray(previous, dtype=float)
        if c.ndim != 1 or q.shape != c.shape or not (3 <= c.size <= SMALL_K):
            return None
        cl = c.tolist()
        ql = q.tolist()
        d = float(delta)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    k = len(cl)
    qsum = 0.0
    for cj, qj in zip(cl, ql, strict=True):
        # NaN fails every comparison and drops to the checked path, which raises
        if not (0.0 <= cj < math.inf and qj >= -PREVIOUS_TOL and qj <= 1.0 + PREVIOUS_TOL):
            return None
        qsum += qj
    if not (abs(qsum - 1.0) <= PREVIOUS_TOL * k and d >= 0.0):
        return None
    if qsum != 1.0 or min(ql) < 0.0:
        ql = [max(qj, 0.0) for qj in ql]
        s = sum(ql)
        ql = [qj / s for qj in ql]
    cmax = max(cl)
    if d == 0.0 or cmax <= 0.0:
        return KKTSolution(np.array(ql), 0.0, False)
    if d >= 1.0:
        s = sum(cl)
        return KKTSolution(np.array([cj / s for cj in cl]), s, False)
    lo = [qj - d if qj > d else 0.0 for qj in ql]
    hi = [qj + d if qj + d < 1.0 else 1.0 for qj in ql]
    s_fixed = 0.0
    events: list[tuple[float, int, int]] = []  # (lam, kind 0 = leaves hi / 1 = reaches lo, j)
    for j in range(k):
        cj = cl[j]
        if cj > 0.0:
            s_fixed += hi[j]
            events.append((cj / hi[j], 0, j))
            if lo[j] > 0.0:
                events.append((cj / lo[j], 1, j))
        else:
            s_fixed += lo[j]
    if s_fixed <= 1.0:  # saturation: counted at hi, the rest share the leftover closest to q
        return KKTSolution(np.array(_tiebreak_small(cl, ql, lo, hi)), 0.0, True)
    events.sort()
    c_free = 0.0
    n_free = 0
    lam = events[-1][0]
    n_ev = len(events)
    for e in range(n_ev):
        lam_e, kind, j = events[e]
        if kind == 0:
            s_fixed -= hi[j]
            c_free += cl[j]
            n_free += 1
        else:
            s_fixed += lo[j]
            c_free -= cl[j]
            n_free -= 1
        if n_free == 0:
            c_free = 0.0
            if s_fixed <= 1.0 + 1e-12:  # g reaches 1 exactly here and stays flat
                lam = lam_e
                break
            continue
        if s_fixed < 1.0:
            cand = c_free / (1.0 - s_fixed)
            nxt = events[e + 1][0] if e + 1 < n_ev else math.inf
            if cand <= nxt:
                lam = max(cand, lam_e)
                break
    p = [0.0] * k
    for j in range(k):
        cj = cl[j]
        if cj > 0.0:
            v = cj / lam
            p[j] = lo[j] if v < lo[j] else (hi[j] if v > hi[j] else v)
        else:
            p[j] = lo[j]
    return KKTSolution(np.array(p), lam, False)


def _tiebreak_small(cl: list[float], ql: list[float], lo: list[float], hi: list[float]) -> list[float]:
    """Pure-Python saturation tie-break: counted outcomes at ``hi``, ``clip(q + tau)`` on the others."""
    k = len(cl)
    zero = [j for j in range(k) if cl[j] <= 0.0]
    leftover = 1.0 - sum(hi[j] for j in range(k) if cl[j] > 0.0)
    p = [hi[j] if cl[j] > 0.0 else 0.0 for j in range(k)]
    if not zero:
        return p
    # h(tau) = sum clip(q + tau, lo, hi) rises with slope = number of free outcomes between kinks
    events = sorted([(lo[j] - ql[j], 0) for j in zero] + [(hi[j] - ql[j], 1) for j in zero])
    h = sum(lo[j] for j in zero)
    slope = 0
    tau_prev = events[0][0]
    tau = events[-1][0]
    if h >= leftover:
        tau = tau_prev
    else:
        for tau_e, kind in events:
            h_e = h + slope * (tau_e - tau_prev)
            if slope > 0 and h_e >= leftover:
                tau = tau_prev + (leftover - h) / slope
                break
            h, tau_prev = h_e, tau_e
            slope += 1 if kind == 0 else -1
    for j in zero:
        v = ql[j] + tau
        p[j] = lo[j] if v < lo[j] else (hi[j] if v > hi[j] else v)
    return p


def _saturated_tiebreak(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, mass: float) -> np.ndarray:
    """``clip(q + tau, lo, hi)`` with ``tau`` such that the result sums to ``mass`` (exact, piecewise linear)."""
    if q.size == 0:
        return q.copy()
    # h(tau) = sum clip(q + tau, lo, hi) is non-decreasing, piecewise linear, kinks at lo-q and hi-q.
    kinks = np.unique(np.concatenate((lo - q, hi - q)))
    h = np.clip(q[None, :] + kinks[:, None], lo, hi).sum(axis=1)
    m = int(np.searchsorted(h, mass, side="left"))
    if m >= kinks.size:
        return hi.copy()
    if m == 0 or h[m] == mass:
        return np.clip(q + kinks[m], lo, hi)
    t0, t1, h0, h1 = kinks[m - 1], kinks[m], h[m - 1], h[m]
    tau = t0 + (mass - h0) * (t1 - t0) / (h1 - h0)
    return np.clip(q + tau, lo, hi)


def _solve_general(c: np.ndarray, q: np.ndarray, delta: float) -> KKTSolution:
    """Breakpoint solution of the KKT system for arbitrary ``k`` (inputs validated, ``delta > 0``)."""
    lo = q - delta
    np.maximum(lo, 0.0, out=lo)
    hi = q + delta
    np.minimum(hi, 1.0, out=hi)  # delta > 0 so hi > 0 everywhere
    cmax = float(c.max())
    if cmax <= 0.0:
        return KKTSolution(q.copy(), 0.0, False)
    cs = c / cmax  # scale invariance: p*(kappa c) = p*(c), lam scales with kappa
    pos = cs > 0.0
    if pos.all():
        cp, lp, up, s_zero, zero = cs, lo, hi, 0.0, None
    else:
        zero = ~pos
        cp, lp, up = cs[pos], lo[pos], hi[pos]
        s_zero = float(lo[zero].sum())
    sum_up = float(up.sum())
    if sum_up + s_zero <= 1.0:  # saturation: lam -> 0, counted outcomes at their upper bounds
        p = np.empty_like(q)
        p[pos] = up
        if zero is not None:
            p[zero] = _saturated_tiebreak(q[zero], lo[zero], hi[zero], 1.0 - sum_up)
        return KKTSolution(p, 0.0, True)
    a = cp / up  # for lam <= a_j: p_j = hi_j
    b = cp / np.maximum(lp, 1e-300)  # for lam >= b_j: p_j = lo_j (b_j ~ inf when lo_j = 0; cp <= 1)
    bps = np.concatenate((a, b))
    bps.sort()
    ratio = cp / bps[:, None]
    np.maximum(ratio, lp, out=ratio)
    np.minimum(ratio, up, out=ratio)
    g = ratio.sum(axis=1)
    g += s_zero  # g(bps) is non-increasing
    m = int(np.count_nonzero(g > 1.0))  # the root lies in [bps[m-1], bps[m]]
    if m < bps.size and g[m] == 1.0:
        lam = float(bps[m])
    else:
        left = float(bps[m - 1]) if m > 0 else 0.0
        mid = 0.5 * (left + float(bps[m])) if m < bps.size else 2.0 * left
        at_hi = mid <= a
        at_lo = mid >= b
        free = ~(at_hi | at_lo)
        s_fixed = float(up[at_hi].sum() + lp[at_lo].sum()) + s_zero
        c_free = float(cp[free].sum())
        lam = c_free / (1.0 - s_fixed) if c_free > 0.0 and s_fixed < 1.0 else mid
    pp = cp / lam
    np.maximum(pp, lp, out=pp)
    np.minimum(pp, up, out=pp)
    if zero is None:
        return KKTSolution(pp, lam * cmax, False)
    p = np.empty_like(q)
    p[pos] = pp
    p[zero] = lo[zero]
    return KKTSolution(p, lam * cmax, False)


def constrained_weighted_mle_kkt(counts: object, previous: object, delta: float) -> KKTSolution:
    """Like :func:`constrained_weighted_mle` but also return the multiplier ``lam`` and saturation flag.

    ``lam`` is the equality multiplier (``c_j / p_j = lam`` on outcomes strictly inside their box);
    it is 0 when the problem saturates, and also when no count is positive or ``delta == 0``.
    """
    c, q, d = _validate(counts, previous, delta)
    if d == 0.0 or not np.any(c > 0.0):
        return KKTSolution(q.copy(), 0.0, False)
    if d >= 1.0:
        s = float(c.sum())
        return KKTSolution(c / s, s, False)
    return _solve_general(c, q, d)


def constrained_weighted_mle(counts: object, previous: object, delta: float) -> np.ndarray:
    """Maximise ``sum c_j log p_j`` over the simplex within ``|p - previous| <= delta`` exactly.

    Args:
        counts: non-negative weighted counts, length ``k >= 2``.
        previous: the previous estimate, a probability vector of length ``k``.
        delta: the rate bound (>= 0); ``delta >= 1`` gives the ordinary MLE ``c / sum(c)``.

    Returns:
        The optimum (a fresh array). When it is not unique (saturation, or no positive count) the
        optimum closest to ``previous`` is returned.

    Raises:
        EstimationInputError (a ``ValueError``) naming the offending argument.
    """
    fast = _fast2(counts, previous, delta)
    if fast is not None:
        return fast
    small = _fast_small(counts, previous, delta)
    if small is not None:
        return small.p
    c, q, d = _validate(counts, previous, delta)
    if c.size == 2:
        p0 = mle2(float(c[0]), float(c[1]), float(q[0]), d)
        return np.array([p0, 1.0 - p0])
    if d == 0.0 or not np.any(c > 0.0):
        return q.copy()
    if d >= 1.0:
        return c / c.sum()
    return _solve_general(c, q, d).p


# --------------------------------------------------------------------------------------------------
# Coupled problems: sequential QP with OSQP
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CoupledSolution:
    """Result of :func:`coupled_weighted_mle_osqp`.

    Attributes:
        p: optimum, shape ``(m, k)`` (one probability vector per context/row).
        objective: ``sum_rj c_rj log p_rj`` at ``p``.
        iterations: number of SQP (Newton) steps taken.
        converged: whether the Newton decrement fell below ``tol``.
        max_violation: largest constraint violation of ``p`` (OSQP is first-order: ~its eps).
    """

    p: np.ndarray
    objective: float
    iterations: int
    converged: bool
    max_violation: float


def coupled_weighted_mle_osqp(
    counts: object,
    previous: object,
    delta: float = 1.0,
    *,
    row_l1: float | None = None,
    shared_l1: float | None = None,
    tol: float = 1e-9,
    max_iter: int = 60,
    eps: float = 1e-10,
) -> CoupledSolution:
    """Rate-bounded weighted MLE over several rows coupled by L1 budgets, by SQP with OSQP.

    Maximises ``sum_rj c_rj log p_rj`` over rows ``p_r`` in the simplex subject to the elementwise box
    ``|p_rj - q_rj| <= delta`` and optionally ``||p_r - q_r||_1 <= row_l1`` for every row and
    ``sum_r ||p_r - q_r||_1 <= shared_l1`` (one rate budget shared by all contexts). These do not
    reduce to the 1-D root of :func:`constrained_weighted_mle`.

    Method: damped Newton / sequential QP on the concave log objective. At the iterate ``x`` the
    objective is replaced by its second-order model (gradient ``c/x``, Hessian ``-diag(c/x^2)``) plus
    a tiny proximal term (which keeps uncounted coordinates well posed); OSQP solves that QP over the
    exact linear constraints (auxiliary ``s >= |p - q|`` for the L1 terms), set up once and
    warm-started; a backtracking line search on the true objective keeps ``x > 0`` on counted
    entries. Stops when the Newton decrement ``d' H d`` falls below ``tol`` (objective gap ~ tol/2).

    Args:
        counts: non-negative, shape ``(m, k)`` (a 1-D vector is one row).
        previous: probability rows, same shape; it must satisfy every constraint (it does with 0 change).
        delta: elementwise rate bound (>= 0).
        row_l1, shared_l1: optional L1 budgets (>= 0).
        tol: Newton-decrement tolerance.
        max_iter: cap on SQP steps.
        eps: OSQP ``eps_abs = eps_rel`` per QP.
    """
    import osqp  # local import: only this path needs it

    usable = {
        int(osqp.SolverStatus.OSQP_SOLVED),
        int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
        int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED),
    }

    c = np.asarray(counts, dtype=float)
    q = np.asarray(previous, dtype=float)
    if c.ndim == 1:
        c = c[None, :]
    if q.ndim == 1:
        q = q[None, :]
    if c.ndim != 2 or c.shape[1] < 2:
        raise EstimationInputError(f"counts must have shape (m, k) with k >= 2, got {c.shape}")
    if q.shape != c.shape:
        raise EstimationInputError(f"previous has shape {q.shape} but counts has shape {c.shape}")
    rows = [_validate(c[r], q[r], delta) for r in range(c.shape[0])]
    q = np.vstack([row[1] for row in rows])
    d = rows[0][2]
    for name, val in (("row_l1", row_l1), ("shared_l1", shared_l1)):
        if val is not None and (not math.isfinite(float(val)) or float(val) < 0.0):
            raise EstimationInputError(f"{name} must be a finite number >= 0, got {val!r}")
    if not (tol > 0.0 and math.isfinite(tol)):
        raise EstimationInputError(f"tol must be a positive finite number, got {tol!r}")

    m, k = c.shape
    n = m * k
    cf, qf = c.ravel(), q.ravel()
    lo = np.maximum(qf - d, 0.0)
    hi = np.minimum(qf + d, 1.0)
    use_s = row_l1 is not None or shared_l1 is not None
    nv = 2 * n if use_s else n

    # Constraints on x = [p, s]: box on p, simplex rows, s - p >= -q, s + p >= q, L1 budgets on s.
    blocks: list[sp.spmatrix] = []
    lows: list[np.ndarray] = []
    upps: list[np.ndarray] = []
    eye_n = sp.identity(n, format="csc")
    zeros_nn = sp.csc_matrix((n, n))

    def pad(a: sp.spmatrix, b: sp.spmatrix) -> sp.spmatrix:
        return sp.hstack([a, b], format="csc") if use_s else sp.csc_matrix(a)

    blocks.append(pad(eye_n, zeros_nn))
    lows.append(lo)
    upps.append(hi)
    row_sum = sp.kron(sp.identity(m), np.ones((1, k)), format="csc")
    blocks.append(pad(row_sum, sp.csc_matrix((m, n))))
    lows.append(np.ones(m))
    upps.append(np.ones(m))
    if use_s:
        blocks.append(sp.hstack([-eye_n, eye_n], format="csc"))
        lows.append(-qf)
        upps.append(np.full(n, np.inf))
        blocks.append(sp.hstack([eye_n, eye_n], format="csc"))
        lows.append(qf)
        upps.append(np.full(n, np.inf))
        blocks.append(sp.hstack([zeros_nn, eye_n], format="csc"))
        lows.append(np.zeros(n))
        upps.append(np.full(n, 2.0))
        if row_l1 is not None:
            blocks.append(sp.hstack([sp.csc_matrix((m, n)), row_sum], format="csc"))
            lows.append(np.full(m, -np.inf))
            upps.append(np.full(m, float(row_l1)))
        if shared_l1 is not None:
            blocks.append(sp.hstack([sp.csc_matrix((1, n)), sp.csc_matrix(np.ones((1, n)))], format="csc"))
            lows.append(np.array([-np.inf]))
            upps.append(np.array([float(shared_l1)]))
    A = sp.vstack(blocks, format="csc")
    lA = np.concatenate(lows)
    uA = np.concatenate(upps)

    pos = cf > 0.0

    def objective(p: np.ndarray) -> float:
        pp = p[pos]
        if np.any(pp <= 0.0):
            return -math.inf
        return float(np.dot(cf[pos], np.log(pp)))

    # Strictly positive feasible start: a convex combination of q and the per-row exact solutions
    # (feasible for box + simplex); the L1 budgets bound how far from q it may go.
    target = np.vstack([_solve_general(c[r], q[r], d).p if d > 0 else q[r] for r in range(m)]).ravel()
    if d >= 1.0:
        target = np.vstack([c[r] / c[r].sum() if c[r].sum() > 0 else q[r] for r in range(m)]).ravel()
    dist_row = np.abs(target - qf).reshape(m, k).sum(axis=1)
    eta = 1.0
    if row_l1 is not None and np.any(dist_row > 0):
        eta = min(eta, 0.5 * float(row_l1) / float(dist_row.max()) if dist_row.max() > 0 else 1.0)
    if shared_l1 is not None and dist_row.sum() > 0:
        eta = min(eta, 0.5 * float(shared_l1) / float(dist_row.sum()))
    eta = min(eta, 0.5)  # start strictly between q and the uncoupled optimum: Newton does the rest
    x = (1.0 - eta) * qf + eta * target
    if np.any(x[pos] <= 0.0):
        # counted entries still at 0: only possible when their box is {0}; drop those counts
        bad = pos & (hi <= 0.0)
        cf = np.where(bad, 0.0, cf)
        pos = cf > 0.0
    cf = cf / max(float(cf.max()), 1e-300)  # scale invariance: same optimum, better conditioned QPs

    def hess_diag(p: np.ndarray) -> np.ndarray:
        h = np.zeros(nv)
        h[:n][pos] = cf[pos] / p[pos] ** 2
        # proximal term (a fraction of the typical curvature) on every coordinate: it keeps the QP
        # strongly convex where counts are 0 (otherwise an LP, slow for ADMM at tight eps); the
        # fixed point of the iteration is still a KKT point of the original problem
        mu = 1e-4 * float(np.median(h[:n][pos])) if np.any(pos) else 1.0
        h += mu
        return h

    hdiag = hess_diag(x)
    P = sp.diags(hdiag, format="csc")
    qvec = np.zeros(nv)
    solver = osqp.OSQP()
    solver.setup(
        P=sp.triu(P, format="csc"),
        q=qvec,
        A=A,
        l=lA,
        u=uA,
        verbose=False,
        warm_starting=True,
        polishing=False,
        eps_abs=eps,
        eps_rel=eps,
        max_iter=50000,
        check_termination=10,
    )
    xs = np.zeros(nv)
    xs[:n] = x
    if use_s:
        xs[n:] = np.abs(x - qf)
    f = objective(x)
    converged = False
    it = 0
    y_prev = None
    while it < max_iter:
        it += 1
        hdiag = hess_diag(x)
        grad = np.zeros(nv)
        grad[:n][pos] = cf[pos] / x[pos]
        # minimise 1/2 (x' - x)' H (x' - x) - grad' (x' - x)  <=>  1/2 x'Hx' + (-grad - H x)' x'
        qvec = -grad - hdiag * xs
        solver.update(Px=hdiag, q=qvec)
        if y_prev is not None:
            solver.warm_start(x=xs, y=y_prev)
        # raise_error=False: at eps ~1e-10 OSQP may stop "solved inaccurate" or at max_iter
        # on a QP step; that is still a usable direction (the line search guards the objective),
        # it just cannot certify convergence
        res = solver.solve(raise_error=False)
        if res.info.status_val not in usable or not np.all(np.isfinite(res.x)):
            raise RuntimeError(f"OSQP failed on an SQP step: {res.info.status}")
        inexact = res.info.status_val != int(osqp.SolverStatus.OSQP_SOLVED)
        y_prev = res.y
        step = res.x - xs
        dec = float(np.dot(step[:n] ** 2, hdiag[:n]))
        if dec <= tol and not inexact:
            xs = res.x
            x = xs[:n]
            converged = True
            break
        slope = float(np.dot(grad[:n], step[:n]))
        alpha = 1.0
        while alpha > 1e-12:
            cand = xs + alpha * step
            fc = objective(cand[:n])
            if fc >= f + 1e-4 * alpha * slope:
                break
            alpha *= 0.5
        xs = xs + alpha * step
        x = xs[:n]
        f = objective(x)
    p = np.clip(x, 0.0, None).reshape(m, k)
    p = p / p.sum(axis=1, keepdims=True)
    pf = p.ravel()
    viol = max(
        float(np.max(np.maximum(lo - pf, 0.0))),
        float(np.max(np.maximum(pf - hi, 0.0))),
    )
    dist = np.abs(p - q).sum(axis=1)
    if row_l1 is not None:
        viol = max(viol, float(np.max(dist - row_l1)))
    if shared_l1 is not None:
        viol = max(viol, float(dist.sum() - shared_l1))
    return CoupledSolution(p, log_likelihood(c.ravel(), pf), it, converged, max(viol, 0.0))
