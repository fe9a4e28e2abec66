"""Joint rate-bounded path MLE for ``k = 2`` (Ornik & Topcu's formulation on a window) and ``rb-path``.

Problem (``n`` steps of a window, ``x_i = T_i`` the nominal probability at step ``i``)::

    maximise   f(x) = sum_i w_i log(x_i a_i + (1 - x_i) b_i) + c0_i log x_i + c1_i log(1 - x_i)
    subject to |x_{i+1} - x_i| <= d_i   (i = 0 .. n-2),    0 <= x_i <= 1

with ``a_i = l_i0``, ``b_i = l_i1`` (likelihoods of the step under nominal / deviated, max 1),
weights ``w_i >= 0``, optional pseudo-counts ``c0_i, c1_i >= 0`` and the rate budget ``d_i >= 0``
between consecutive steps. The estimate reported online is ``x_{n-1}`` (the newest step). ``f`` is
concave (a sum of logs of affine functions) and the constraints are linear, so every KKT point is the
global maximum.

Method: primal-dual interior point (Mehrotra predictor-corrector) on ``G x <= h`` with the ``4n - 2``
rows ``-x_i <= 0``, ``x_i <= 1``, ``x_{i+1} - x_i <= d_i``, ``x_i - x_{i+1} <= d_i``. The Hessian of
``-f`` is diagonal and ``G' diag(lam / s) G`` is tridiagonal, so each Newton step is one
tridiagonal solve (:func:`scipy.linalg.solveh_banded`, O(n)). A tiny proximal term
``rho/2 |x - x_ref|^2`` (``rho = 1e-10 * (sum w + sum c)``) makes the optimum unique where ``f`` is
flat in some directions; it moves the optimum by ~``rho / curvature``, far below
the 1e-6 at which the tests compare against CVXOPT. Stops when the duality gap per constraint and
the relative residuals fall below ``tol``.

Accuracy, checked against CVXOPT (``solvers.cp`` at 1e-12 tolerances) on 200 random instances
(``n`` 1..59, ``d`` in {0, 0.01, 0.05, 0.2, 1}, pseudo-counts 0 or 0.05): worst ``max |x - x_cvxopt|``
2.0e-7 at ``tol=1e-12`` (this function's default), 1.2e-6 at 1e-11 (:class:`RBPath`'s ``tol``), 7.8e-5
at 1e-9; median 10-11 iterations, max 33. ``tests/test_joint.py`` asserts 1e-6 on 40 of them.

Edge cases (tested): ``d = 0`` gives a constant path equal to the weighted MLE of the whole window;
``d >= 1`` leaves the steps uncoupled (per-step MLEs); when ``f`` is constant (every step
uninformative or unweighted, no pseudo-counts) every feasible path is optimal and ``x_ref`` is
returned (its mean as a constant path if ``x_ref`` breaks the rate bound).
"""

from __future__ import annotations

import math
from typing import ClassVar, NamedTuple

import numpy as np
from scipy.linalg.lapack import dgttrf, dgttrs, dpttrf, dpttrs

from tvpomdp_hil.estimation.base import Estimator, WindowBuffer
from tvpomdp_hil.estimation.errors import EstimationInputError

__all__ = ["PathSolution", "RBPath", "joint_path_mle2", "path_objective"]


class PathSolution(NamedTuple):
    """Optimal path ``x`` (``x[-1]`` is the newest step), interior-point iterations and the final gap."""

    x: np.ndarray
    iterations: int
    gap: float


def path_objective(a: np.ndarray, b: np.ndarray, w: np.ndarray, x: np.ndarray, c0: np.ndarray | None = None,
                   c1: np.ndarray | None = None) -> float:
    """``f(x)`` of the module docstring (``-inf`` outside the domain; ``0 log 0 = 0``)."""
    m = b + x * (a - b)
    pos = w > 0
    if np.any(m[pos] <= 0.0):
        return -math.inf
    val = float(w[pos] @ np.log(m[pos]))
    for c, v in ((c0, x), (c1, 1.0 - x)):
        if c is None:
            continue
        pc = c > 0
        if np.any(v[pc] <= 0.0):
            return -math.inf
        val += float(c[pc] @ np.log(v[pc]))
    return val


def joint_path_mle2(
    a: object,
    b: object,
    w: object,
    d: object,
    *,
    c0: object = None,
    c1: object = None,
    x_ref: object = None,
    tol: float = 1e-12,
    max_iter: int = 80,
) -> PathSolution:
    """Maximise the rate-bounded path likelihood of the module docstring.

    Args:
        a, b: per-step likelihoods of nominal / deviated (shape ``(n,)``, ``>= 0``, ``a_i + b_i > 0``).
        w: per-step weights ``>= 0``.
        d: rate budgets between consecutive steps, shape ``(n - 1,)`` or a scalar, ``>= 0``.
        c0, c1: optional per-step pseudo-counts ``>= 0`` (scalars broadcast).
        x_ref: proximal reference / tie-break point (default 0.5); e.g. the previous path shifted.
        tol: stopping tolerance on the duality gap per constraint and the relative residuals.
        max_iter: cap on interior-point iterations.
    """
    a_ = np.asarray(a, dtype=float)
    b_ = np.asarray(b, dtype=float)
    w_ = np.asarray(w, dtype=float)
    n = a_.size
    if a_.ndim != 1 or n < 1 or b_.shape != a_.shape or w_.shape != a_.shape:
        raise EstimationInputError(f"a, b, w must be 1-D of the same length >= 1, got {a_.shape}, {b_.shape}, {w_.shape}")
    if not (np.all(np.isfinite(a_)) and np.all(np.isfinite(b_)) and np.all(a_ >= 0) and np.all(b_ >= 0)
            and np.all(a_ + b_ > 0)):
        raise EstimationInputError("a, b must be finite, >= 0 and not both 0 at any step")
    if not (np.all(np.isfinite(w_)) and np.all(w_ >= 0)):
        raise EstimationInputError("w must be finite and >= 0")
    d_ = np.broadcast_to(np.asarray(d, dtype=float), (max(n - 1, 0),)).copy()
    if not (np.all(np.isfinite(d_)) and np.all(d_ >= 0)):
        raise EstimationInputError("d must be finite and >= 0")
    cz = np.zeros(n)
    c0_ = cz if c0 is None else np.broadcast_to(np.asarray(c0, dtype=float), (n,)).copy()
    c1_ = cz if c1 is None else np.broadcast_to(np.asarray(c1, dtype=float), (n,)).copy()
    if not (np.all(np.isfinite(c0_)) and np.all(c0_ >= 0) and np.all(np.isfinite(c1_)) and np.all(c1_ >= 0)):
        raise EstimationInputError("c0, c1 must be finite and >= 0")
    xr = np.full(n, 0.5) if x_ref is None else np.clip(np.asarray(x_ref, dtype=float).reshape(n), 0.0, 1.0)
    return _solve(a_, b_, w_, d_, c0_, c1_, xr, tol, max_iter)


def _norm2(*parts: np.ndarray) -> float:
    return math.sqrt(sum(float(p @ p) for p in parts))


def _max_step(v: np.ndarray, dv: np.ndarray) -> float:
    """Largest ``alpha <= 1`` with ``v + alpha dv >= 0`` (``v > 0``)."""
    r = float((dv / v).min())
    return 1.0 if r >= -1.0 else -1.0 / r


_G_CACHE: dict[int, np.ndarray] = {}


def _g_matrix(n: int) -> np.ndarray:
    """Dense ``G`` (``4n - 2`` rows, see :func:`_solve`); cached per ``n`` (read-only)."""
    g = _G_CACHE.get(n)
    if g is None:
        nd = n - 1
        g = np.zeros((2 * n + 2 * nd, n))
        idx = np.arange(n)
        g[idx, idx] = -1.0
        g[n + idx, idx] = 1.0
        j = np.arange(nd)
        g[2 * n + j, j + 1] = 1.0
        g[2 * n + j, j] = -1.0
        g[2 * n + nd + j, j + 1] = -1.0
        g[2 * n + nd + j, j] = 1.0
        g.setflags(write=False)
        if len(_G_CACHE) < 64:
            _G_CACHE[n] = g
    return g


def _tridiag_solve(diag: np.ndarray, off: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, object]:
    """Factor the SPD tridiagonal ``(diag, off)`` and solve; returns ``(x, factor)`` (LDL' or LU)."""
    if diag.size == 1:
        return rhs / diag, ("one", diag)
    df, ef, info = dpttrf(diag, off)
    if info == 0:
        return dpttrs(df, ef, rhs)[0], ("ldl", df, ef)
    # rounding near the end (lam/s ~ 1e16) can cost positive definiteness: pivoted LU instead
    dl, dd, du, du2, ipiv, _ = dgttrf(off, diag, off)
    return dgttrs(dl, dd, du, du2, ipiv, rhs)[0], ("lu", dl, dd, du, du2, ipiv)


def _tridiag_resolve(factor: tuple, rhs: np.ndarray) -> np.ndarray:
    if factor[0] == "one":
        return rhs / factor[1]
    if factor[0] == "ldl":
        return dpttrs(factor[1], factor[2], rhs)[0]
    return dgttrs(*factor[1:], rhs)[0]


def _solve(a: np.ndarray, b: np.ndarray, w: np.ndarray, d: np.ndarray, c0: np.ndarray, c1: np.ndarray,
           xr: np.ndarray, tol: float, max_iter: int) -> PathSolution:
    """Interior point without input checks (:class:`RBPath` calls this directly).

    Constraint rows ``G x <= h`` in this order: ``-x_i <= 0`` (n), ``x_i <= 1`` (n),
    ``x_{i+1} - x_i <= d_i`` (n-1), ``x_i - x_{i+1} <= d_i`` (n-1).
    """
    n = a.size
    nd = n - 1
    e = a - b
    if not (np.any((w > 0.0) & (e != 0.0)) or np.any(c0 > 0.0) or np.any(c1 > 0.0)):
        # f is constant: every feasible path is optimal; keep x_ref if it is feasible, else its mean
        if n == 1 or np.all(np.abs(np.diff(xr)) <= d + 1e-12):
            return PathSolution(xr.copy(), 0, 0.0)
        return PathSolution(np.full(n, float(xr.mean())), 0, 0.0)
    tot = float(w.sum()) + float(c0.sum()) + float(c1.sum())
    rho = 1e-10 * tot + 1e-14
    d = np.minimum(d, 1.0)  # |x_{i+1} - x_i| <= 1 anyway: d >= 1 means uncoupled
    g = _g_matrix(n)
    gtr = g.T
    m_c = g.shape[0]
    h = np.concatenate((np.zeros(n), np.ones(n), d, d))
    # Start strictly inside the box: x_ref pulled towards 1/2. The box rows then hold exactly (their
    # primal residual is 0 and stays 0), so x stays in (0, 1) while s > 0; rate rows may start
    # infeasible (their slack is floored), which the infeasible-start method handles.
    x = 0.5 + 0.9 * (xr - 0.5)
    s = np.maximum(h - g @ x, 1e-2)
    lam = np.full(m_c, max(1e-4, 0.1 * tot / n))
    scale = 1.0 + float(w.max()) + float(c0.max()) + float(c1.max())
    gap = math.inf
    it = 0
    ia, ib, ic = n, 2 * n, 2 * n + nd
    for it in range(1, max_iter + 1):  # noqa: B007
        m = b + x * e
        wm = w / m
        grad = c1 / (1.0 - x) - c0 / x - wm * e + rho * (x - xr)
        r_dual = grad + gtr @ lam
        r_prim = g @ x + s - h
        gap = float(lam @ s) / m_c
        if gap < tol and float(np.abs(r_dual).max()) < 1e3 * tol * scale and float(np.abs(r_prim).max()) < tol:
            break
        hdiag = wm * e * e / m + c0 / (x * x) + c1 / ((1.0 - x) * (1.0 - x)) + rho
        dd = lam / s
        q = dd[ib:ic] + dd[ic:]
        diag = hdiag + dd[:ia] + dd[ia:ib]
        diag[1:] += q
        diag[:-1] += q
        off = -q
        lr = lam * r_prim
        # predictor (affine scaling: r_cent = lam * s)
        rhs = gtr @ ((lam * s - lr) / s) - r_dual
        dx, factor = _tridiag_solve(diag, off, rhs)
        ds = -r_prim - g @ dx
        dl = (-lam * s - lam * ds) / s
        alpha = min(_max_step(s, ds), _max_step(lam, dl))
        mu = gap
        mu_aff = float((lam + alpha * dl) @ (s + alpha * ds)) / m_c
        sigma = min(1.0, (mu_aff / mu) ** 3)
        # corrector
        r_cent = lam * s + ds * dl - sigma * mu
        rhs = gtr @ ((r_cent - lr) / s) - r_dual
        dx = _tridiag_resolve(factor, rhs)
        ds = -r_prim - g @ dx
        dl = (-r_cent - lam * ds) / s
        alpha = 0.99 * min(_max_step(s, ds), _max_step(lam, dl))
        # Backtrack on the KKT residual at the centring target: the objective is not quadratic, and a
        # full Newton step on log(m) near m = 0 can overshoot.
        target = sigma * mu
        r0 = _norm2(r_dual, r_prim, lam * s - target)
        for _ in range(40):
            xn = x + alpha * dx
            sn = s + alpha * ds
            ln = lam + alpha * dl
            gn = c1 / (1.0 - xn) - c0 / xn - (w / (b + xn * e)) * e + rho * (xn - xr) + gtr @ ln
            if _norm2(gn, (1.0 - alpha) * r_prim, ln * sn - target) <= (1.0 - 0.01 * alpha) * r0:
                break
            alpha *= 0.5
        x, s, lam = xn, sn, ln
    return PathSolution(np.clip(x, 0.0, 1.0), it, gap)


class RBPath(Estimator):
    """``rb-path``: the rate-bounded path MLE of the window (Ornik & Topcu style), its newest point reported.

    Each update solves :func:`joint_path_mle2` over the last ``window`` steps with equal weights,
    ``|T_{i+1} - T_i| <= delta_max * (decision steps between i and i+1)`` (steps from ``step_dt``; one
    per update without it) and pseudo-counts ``prior_strength * prior`` spread evenly over the steps,
    warm-started from the previous path shifted by one, and reports ``T_t`` = the path's newest point.
    The bound holds *within* each path; the path is refitted every step, so consecutive reported
    estimates are NOT bounded by ``delta_max``: they moved by up to 0.29 per decision step on the
    paper's scenarios and 0.33 on the held-out schedules (``bench/bench_ablation.py``, GPS evidence).
    ``k = 2`` only (the path solver's case).
    """

    name: ClassVar[str] = "rb-path"

    def __init__(self, prior: object = (0.5, 0.5), *, delta_max: float = 0.02, window: int = 20,
                 step_dt: float | None = None, prior_strength: float = 2.0, tol: float = 1e-11) -> None:
        for label, v in (("delta_max", delta_max), ("prior_strength", prior_strength)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise EstimationInputError(f"{label} must be a finite number >= 0, got {v!r}")
        if not (isinstance(window, int) and window >= 2):
            raise EstimationInputError(f"window must be an integer >= 2, got {window!r}")
        if step_dt is not None and not (isinstance(step_dt, int | float) and math.isfinite(step_dt) and step_dt > 0):
            raise EstimationInputError(f"step_dt must be None or a finite number > 0 (s), got {step_dt!r}")
        if not (isinstance(tol, int | float) and math.isfinite(tol) and tol > 0.0):
            raise EstimationInputError(f"tol must be a finite number > 0, got {tol!r}")
        self.delta_max = float(delta_max)
        self.window = window
        self.step_dt = step_dt
        self.prior_strength = float(prior_strength)
        self.tol = float(tol)
        super().__init__(prior)
        if self.k != 2:
            raise EstimationInputError(f"rb-path needs a two-outcome prior, got {self.k} outcomes")

    def reset(self, prior: object) -> None:
        super().reset(prior)
        if self.k != 2:
            raise EstimationInputError(f"rb-path needs a two-outcome prior, got {self.k} outcomes")

    def _reset(self) -> None:
        self._buf = WindowBuffer(self.k, self.window)
        self._path = np.zeros(0)
        self.last_path = np.zeros(0)

    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        self._buf.append(t, ell, z)
        lk = self._buf.likelihood
        n = lk.shape[0]
        ts = self._buf.t
        gaps = np.maximum(1.0, np.round(np.diff(ts) / self.step_dt)) if self.step_dt is not None else np.ones(n - 1)
        w = np.ones(n)
        c0 = np.full(n, self.prior_strength * self._prior[0] / n)
        c1 = np.full(n, self.prior_strength * self._prior[1] / n)
        prev = self._path  # its last n - 1 steps are this window's first ones
        xr = np.empty(n)
        if prev.size == 0:
            xr[:] = self._prior[0]
        else:
            xr[: n - 1] = prev[prev.size - (n - 1) :]
            xr[n - 1] = prev[-1]
        sol = _solve(np.ascontiguousarray(lk[:, 0]), np.ascontiguousarray(lk[:, 1]), w, self.delta_max * gaps,
                     c0, c1, xr, self.tol, 100)
        self._path = sol.x
        self.last_path = sol.x
        p0 = float(sol.x[-1])
        return np.array([p0, 1.0 - p0])
