"""MPSE: Memory Prioritized State Estimation of a drifting outcome distribution ``p_t`` (``T_t = p_t[0]``).

One decision step at a time (time ``t`` in s, likelihood vector ``l`` and score ``z``, see
:mod:`tvpomdp_hil.estimation.base`):

1. keep the window of the last ``window`` steps;
2. score each window sample ``i`` at the current time ``t`` (the newest sample is at ``t``):

   * autocorrelation ``A_i = rho(n - 1 - i)``: the sample autocorrelation of the window's ``z`` series at
     the sample's lag *in decision steps* (number of observations back), ``rho(m) = acov(m) / acov(0)``
     with the window mean removed, computed for all lags at once by one ``np.correlate``;
   * recency ``R_i = 1 / (t - t_i + eps)`` with ``t - t_i`` in s;
   * deviation ``D_i = |z_i - mean(z)|`` over the window;

3. combine ``w_i = w_a A_i + w_r R_i + w_d D_i`` (each term normalised, all ``>= 0``; all three
   mixing weights 0 means equal weights);
4. estimate, in one of two modes (``MPSEParams.mode``):

   * ``"joint"`` (default, ``mpse``): the paper's constraint is on the *true* ``T``,
     ``|T_t - T_{t-1}| <= delta_max``. So estimate the window's whole path jointly (Ornik & Topcu's
     rate-bounded MLE with MPSE's weights): ``max sum_i w_i log(T_i l_i0 + (1 - T_i) l_i1)`` subject to
     ``|T_{i+1} - T_i| <= delta_max * (steps between i and i+1)`` and ``0 <= T_i <= 1``, and report
     ``T_t`` = the newest point of the optimal path. Concave; solved exactly by a primal-dual interior
     point on the tridiagonal KKT system (:mod:`tvpomdp_hil.estimation.joint`), warm-started from the
     previous path shifted by one. Pseudo-counts are spread over the steps in proportion to ``w``
     (so ``delta_max = 0`` gives the anchored form's unbounded weighted MLE of the window). No
     warm-up is needed (there is no anchor at the prior). ``k > 2`` falls back to ``"anchored"``.
   * ``"anchored"`` (``mpse-anchored``, the paper's literal one-step form): ``p_t = argmax sum_i w_i
     log(l_i . p)`` over the simplex within ``|p - p_{t-1}| <= delta_max * steps`` around the
     previous *estimate* (``steps`` = decision steps elapsed since the last update, from ``step_dt``;
     1 if ``step_dt`` is None), by EM whose M-step is the exact solver
     (:mod:`tvpomdp_hil.estimation.em`), warm-started at ``p_{t-1}``.

Joint mode: why and what it buys (measured 2026-12-12). Anchoring the box on the previous
estimate adds lag on noisy evidence: the estimate can only creep ``delta_max`` per step towards a
noisy target, so it trails a drifting ``T`` (and a window MLE trails by ~``window/2 x slope``). The
joint path removes both lags: the path may bend at up to ``delta_max`` per step, and its newest
point is fitted to the newest evidence. The price is variance at the path's end (the last few
points are fitted to few steps), which shows on constant schedules.

* Defaults (one set, every vehicle and schedule, not tuned per scenario): the best mean MAE over
  the ten synthetic cells of a grid on tuning seeds 0..19 (``bench/bench_mpse.py --sections
  gridjoint``: window 10/20/40/75 x weights (0,0,0), (0,1,0), (0,1,0.5), (1,1,1) x eps 2/8 s):
  window 20 with equal weights, all 0.199 / tv 0.218. Windows 40 and 75 tie (0.199); recency
  ``w_r=1, eps=8`` is within noise (0.201); ``eps=2`` recency 0.206; the deviation score (0.218-0.225)
  and all three scores (0.238-0.250) are worse: concentrated weight makes the path's end noisier.
  So on this evidence the memory prioritisation adds nothing on top of the joint rate-bounded fit.
* Synthetic table, 40 reporting seeds 100..139 (``bench/bench_mpse.py --sections table``), mean MAE
  all / tv: mpse (joint) 0.201 / 0.228, mpse-anchored 0.205 / 0.245, window 0.201 / 0.231,
  discounted 0.204 / 0.237, bocpd 0.227 / 0.241, classical 0.216 / 0.278.
* Pure-model GPS bench, 30 seeds each (``tvpomdp-hil estimate --vehicle V --schedule S --seeds 30``),
  MAE: usv-s1 mpse 0.118 (anchored 0.136, classical 0.073, window 0.086); usv-s2 mpse 0.141
  (anchored 0.283, window 0.152, bocpd 0.159); rover-s1 mpse 0.125 (anchored 0.103, classical
  0.124); rover-s2 mpse 0.160 (anchored 0.252, bocpd 0.130, discounted 0.137, window 0.138); rover-s3
  mpse 0.328 (anchored 0.411, discounted 0.356). Mean over the five: mpse 0.174, window 0.179,
  discounted 0.179, bocpd 0.192, classical 0.198, anchored 0.237.
* Where MPSE (joint) wins: schedules that move fast, at up to ``delta_max`` per step -- usv-s2's
  linear drift (best of all on the GPS bench; on the synthetic one window is 0.005-0.012 better),
  rover-s3's sigmoid rise and sharp fall (best by 0.02-0.08 on both benches), the rising and
  sinusoid controls (tied best with window). It beats the anchored
  form on every drifting schedule except synthetic rover-s2.
* Where it loses: constant ``T`` (usv-s1, rover-s1): the cumulative/classical MLE and the
  discounted one average far more steps; the joint path's free end costs 0.02-0.04 MAE, and the
  anchored form (which barely moves once settled) is better there too. The exponential decay
  ``T = 0.9 exp(-0.05 t)`` (rover-s2): steep early then flat; bocpd, discounted and window are
  better by 0.02-0.03. MPSE never uses anything but ``delta_max`` to smooth; when ``T`` moves
  slower than the bound, a method with a longer memory wins.

Update time (``bench/bench_mpse.py --sections timing``, machine under load 6-9 on 2 cores, so CPU
thread time is the meaningful figure; wall time p90 was 2.5-20 ms from preemption): joint mode
0.75-1.2 ms CPU median, p90 1.1-1.9 ms, with a 20- or 50-step window (about 10 interior-point
iterations, each one tridiagonal factorisation and two solves); anchored mode 45-75 us wall median,
p90 <= 132 us, with a 200-step window. One update per 10-30 s decision step either way.

Anchored mode: decisions (measured before the joint mode existed; these are ``mpse-anchored``'s
settings, :data:`ANCHORED_DEFAULTS`). Measured with ``bench/bench_mpse.py``: synthetic evidence from the paper's five
scenarios at 2 and 4 deg sensor noise, 75 steps over 20 s. Figures are mean MAE over the ten cells
("all") and over the six drifting cells ("tv"), 40 seeds not used for selection:

* **Negative autocorrelations** would give negative weights. Those make the objective non-concave,
  and unbounded where a box touches 0. ``negative="clip"`` (default) uses ``max(rho, 0)``; ``"abs"``
  uses ``|rho|``; ``"shift"`` uses ``(1 + rho) / 2``. All three keep every weight >= 0. Measured with
  all three scores on (``w=(1,1,1)``), all / tv: clip 0.218 / 0.233, abs 0.220 / 0.222, shift
  0.221 / 0.221. The differences are within noise overall; ``abs`` and ``shift`` trade the constant
  cells for the drifting ones. With the shipped weights (``w_a=0``) the choice has no effect.
* **Scaling.** The estimate does not change when all weights are scaled together, so only the
  *relative* size of the three terms matters. ``normalise="sum"`` (default) divides each term by its
  window sum before mixing, so ``w_a : w_r : w_d`` is each term's share of the total weight.
  ``"max"`` divides by the window maximum. ``"none"`` is the paper's formula as written. With
  ``eps = 1e-3`` the raw ``R`` of the newest sample (``1/eps``) swamps everything else: all 0.282,
  tv 0.375, against 0.218 / 0.233 sum-normalised. With ``eps = 2 s`` the raw terms happen to have
  similar sizes, and raw does as well as normalised (0.212 / 0.227; max: 0.217 / 0.222). Sum
  normalisation is shipped because it makes ``w_a : w_r : w_d`` mean the same thing whatever
  ``eps`` and the units of ``z`` are.
* **Why the weights must stay spread.** Once the box binds, the estimate moves by at most
  ``delta_max`` towards the weighted-MLE target each step. It therefore follows the target's
  *median* with a gain of about ``delta_max / sd(target)``. A target that a few samples dominate is
  noisy, and the estimate then lags and random-walks. This is why concentrating the weight hurts:
  raw recency, or autocorrelation alone (``w=(1,0,0)``: all 0.258 vs 0.205).
* **Deviation score.** ``|z_i - mean(z)|`` upweights the minority outcome, which pulls the estimate
  towards 0.5. That helps on the drifting schedules, where the estimate lags a falling ``T``
  (``w=(0,1,0.5)``: tv 0.219 vs 0.245). It costs on the constant ones (all 0.219 vs 0.205).
* **Warm-up and pseudo-counts (our additions; the paper has neither).** The rate bound limits how
  fast the true ``T_t`` moves, not how wrong the prior guess is. From a 0.5 prior, a bounded
  estimate needs 25 steps to reach a true 1.0. ``warmup=5`` leaves the first 5 updates unbounded.
  ``prior_strength=2`` adds Dirichlet pseudo-counts (the same Beta(1,1) the baselines get), so that a
  few soft observations do not put the target on a vertex. The paper's scheme (both off) gives all
  0.234, tv 0.300, worse than the classical MLE's tv 0.278. The shipped settings give 0.205 / 0.245.
* **Defaults** (now :data:`ANCHORED_DEFAULTS`), one set for every vehicle and schedule. They are the best by
  mean MAE over the ten cells of a grid on 20 separate tuning seeds (window, three weights, eps,
  warm-up, pseudo-counts): window 20, recency only (``w_r=1, w_a=w_d=0``), eps 2 s, warm-up 5,
  pseudo-counts 2. They were not tuned per scenario. Uniform weights within the same box come
  within noise of them (all 0.206): on this evidence the memory prioritisation adds little beyond
  the window and the rate bound.
* **EM vs exact optimum.** With 10 warm-started EM iterations the MAE matches that of the exact 1-D
  Newton optimum (``method="newton"``) to the third decimal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from tvpomdp_hil.estimation.base import Estimator, WindowBuffer
from tvpomdp_hil.estimation.em import maximise_weighted_mixture
from tvpomdp_hil.estimation.errors import EstimationInputError
from tvpomdp_hil.estimation.joint import _solve as _joint_solve

__all__ = ["ANCHORED_DEFAULTS", "MPSE", "MPSEAnchored", "MPSEParams", "mpse_weights"]

_MODES = ("joint", "anchored")

_NEGATIVE = ("clip", "abs", "shift")
_NORMALISE = ("sum", "max", "none")


@dataclass(frozen=True)
class MPSEParams:
    """MPSE settings.

    Attributes:
        mode: ``"joint"`` -- maximise the weighted likelihood over the window's whole path
            ``T_i`` under ``|T_{i+1} - T_i| <= delta_max * steps`` and report its newest point
            (:mod:`tvpomdp_hil.estimation.joint`); ``"anchored"`` -- the paper's one-step form, the box
            ``|p_t - p_{t-1}| <= delta_max * steps`` around the previous *estimate*. ``k > 2`` always
            runs ``"anchored"`` (the path solver is for ``k = 2``).
        delta_max: bound on ``|p_t - p_{t-1}|`` per decision step (probability units).
        window: number of recent decision steps kept.
        w_a, w_r, w_d: mixing weights of the autocorrelation, recency and deviation scores (>= 0).
        eps: recency offset in s (``R = 1/(t - t_i + eps)``); with ``normalise="sum"`` it sets how
            fast recency decays relative to the newest sample (half weight at ``t - t_i = eps``).
        negative: treatment of negative autocorrelations: ``"clip"``, ``"abs"`` or ``"shift"``.
        normalise: per-term scaling before mixing: ``"sum"``, ``"max"`` or ``"none"``.
        step_dt: decision step in s used to count elapsed steps (None: each update is one step).
        em_iters, em_tol: EM iteration cap and tolerance per update (warm-started).
        method: ``"em"`` or ``"newton"`` (``k = 2``: same optimum, found by 1-D Newton).
        joint_tol: interior-point tolerance of the joint mode (duality gap per constraint); 1e-11
            puts the path within ~1e-6 of the exact optimum (see :mod:`~tvpomdp_hil.estimation.joint`).
        warmup: number of first updates without the rate box (anchored mode only: the joint path
            has no anchor at the prior, so it needs no warm-up). The bound constrains how fast the
            true ``T_t`` moves, not how wrong the prior guess may be; 0 is the paper's scheme.
        prior_strength: Dirichlet pseudo-counts ``prior_strength * prior`` added to the expected
            counts (the weights are rescaled to sum to the window length first); 0 is the paper's.
    """

    delta_max: float = 0.02
    mode: str = "joint"
    window: int = 20
    w_a: float = 0.0
    w_r: float = 0.0
    w_d: float = 0.0
    eps: float = 2.0
    negative: str = "clip"
    normalise: str = "sum"
    step_dt: float | None = None
    em_iters: int = 10
    em_tol: float = 1e-9
    method: str = "em"
    warmup: int = 5
    prior_strength: float = 2.0
    joint_tol: float = 1e-11

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> EstimationInputError:
            return EstimationInputError(f"{name} {why}, got {getattr(self, name)!r}")

        for name in ("delta_max", "w_a", "w_r", "w_d", "prior_strength"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise bad(name, "must be a finite number >= 0")
        if not (isinstance(self.eps, int | float) and math.isfinite(self.eps) and self.eps > 0.0):
            raise bad("eps", "must be a finite number > 0 (s)")
        if not (isinstance(self.window, int) and self.window >= 2):
            raise bad("window", "must be an integer >= 2")
        if self.negative not in _NEGATIVE:
            raise bad("negative", f"must be one of {_NEGATIVE}")
        if self.normalise not in _NORMALISE:
            raise bad("normalise", f"must be one of {_NORMALISE}")
        if self.step_dt is not None and not (math.isfinite(self.step_dt) and self.step_dt > 0.0):
            raise bad("step_dt", "must be None or a finite number > 0 (s)")
        if not (isinstance(self.em_iters, int) and self.em_iters >= 1):
            raise bad("em_iters", "must be an integer >= 1")
        if not (math.isfinite(self.em_tol) and self.em_tol > 0.0):
            raise bad("em_tol", "must be a finite number > 0")
        if not (isinstance(self.warmup, int) and self.warmup >= 0):
            raise bad("warmup", "must be an integer >= 0")
        if self.method not in ("em", "newton"):
            raise bad("method", "must be 'em' or 'newton'")
        if self.mode not in _MODES:
            raise bad("mode", f"must be one of {_MODES}")
        if not (isinstance(self.joint_tol, int | float) and math.isfinite(self.joint_tol) and self.joint_tol > 0.0):
            raise bad("joint_tol", "must be a finite number > 0")


#: The anchored (paper's literal one-step) form with the settings tuned for it (registry ``mpse-anchored``).
ANCHORED_DEFAULTS: dict[str, object] = {"mode": "anchored", "window": 20, "w_a": 0.0, "w_r": 1.0, "w_d": 0.0,
                                        "eps": 2.0, "warmup": 5, "prior_strength": 2.0}


def mpse_weights(t: float, ts: np.ndarray, z: np.ndarray, params: MPSEParams) -> np.ndarray:
    """Combined MPSE weights ``w_a A + w_r R + w_d D`` of the window samples at current time ``t``."""
    n = z.size
    zc = z - z.mean()
    var = float(zc @ zc)
    if params.w_a > 0.0:
        if var > 1e-300 and n > 1:
            acov = np.correlate(zc, zc, mode="full")[n - 1 :]
            a = acov[::-1] / var  # sample i sits at lag n - 1 - i
        else:
            a = np.zeros(n)
            a[-1] = 1.0
        if params.negative == "clip":
            np.maximum(a, 0.0, out=a)
        elif params.negative == "abs":
            np.abs(a, out=a)
        else:
            a = 0.5 * (1.0 + a)
    else:
        a = None
    r = 1.0 / (t - ts + params.eps) if params.w_r > 0.0 else None
    d = np.abs(zc) if params.w_d > 0.0 else None
    w = np.zeros(n)
    for term, coef in ((a, params.w_a), (r, params.w_r), (d, params.w_d)):
        if term is None:
            continue
        if params.normalise == "sum":
            s = float(term.sum())
            if s > 0.0:
                w += (coef / s) * term
        elif params.normalise == "max":
            m = float(term.max())
            if m > 0.0:
                w += (coef / m) * term
        else:
            w += coef * term
    if not float(w.sum()) > 0.0:
        w = np.ones(n)
    return w


class MPSE(Estimator):
    """Memory Prioritized State Estimation (module docstring): weighted window MLE under a rate bound."""

    name: ClassVar[str] = "mpse"
    _base: ClassVar[dict[str, object]] = {}

    def __init__(self, prior: object = (0.5, 0.5), params: MPSEParams | None = None, **overrides: object) -> None:
        base = params if params is not None else MPSEParams(**self._base)  # type: ignore[arg-type]
        try:
            self.params = replace(base, **overrides)  # type: ignore[arg-type]
        except TypeError as exc:
            raise EstimationInputError(f"unknown MPSE parameter: {exc}") from exc
        super().__init__(prior)

    def _reset(self) -> None:
        self._buf = WindowBuffer(self.k, self.params.window)
        self.last_weights = np.zeros(0)
        self._n_updates = 0
        self._pseudo = self.params.prior_strength * self._prior if self.params.prior_strength > 0 else None
        self._path = np.zeros(0)  # joint mode: the last optimal path (oldest first)
        self.last_path = np.zeros(0)

    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        prm = self.params
        steps = 1
        if prm.step_dt is not None and self._t_last is not None:
            steps = max(1, int(round((t - self._t_last) / prm.step_dt)))
        self._buf.append(t, ell, z)
        w = mpse_weights(t, self._buf.t, self._buf.z, prm)
        self.last_weights = w
        if self._pseudo is not None:
            w = w * (w.size / float(w.sum()))
        self._n_updates += 1
        if prm.mode == "joint" and self.k == 2:
            return self._joint(w)
        delta = prm.delta_max * steps if self._n_updates > prm.warmup else math.inf
        return maximise_weighted_mixture(
            self._buf.likelihood,
            w,
            self._estimate,
            delta,
            pseudo_counts=self._pseudo,
            iters=prm.em_iters,
            tol=prm.em_tol,
            method=prm.method,
        )

    def _joint(self, w: np.ndarray) -> np.ndarray:
        prm = self.params
        lk = self._buf.likelihood
        n = w.size
        ts = self._buf.t
        if prm.step_dt is not None:
            gaps = np.maximum(1.0, np.round(np.diff(ts) / prm.step_dt))
        else:
            gaps = np.ones(n - 1)
        d = prm.delta_max * gaps
        if self._pseudo is not None:
            share = w / float(w.sum())
            c0, c1 = self._pseudo[0] * share, self._pseudo[1] * share
        else:
            c0 = c1 = np.zeros(n)
        # warm start / tie-break: the previous path shifted by one, the new step at its newest value
        prev = self._path  # n - 1 <= prev.size <= n: its last n - 1 steps are this window's first ones
        xr = np.empty(n)
        if prev.size == 0:
            xr[:] = self._prior[0]
        else:
            xr[: n - 1] = prev[prev.size - (n - 1) :]
            xr[n - 1] = prev[-1]
        sol = _joint_solve(np.ascontiguousarray(lk[:, 0]), np.ascontiguousarray(lk[:, 1]), w, d, c0, c1, xr,
                           prm.joint_tol, 100)
        self._path = sol.x
        self.last_path = sol.x
        p0 = float(sol.x[-1])
        return np.array([p0, 1.0 - p0])


class MPSEAnchored(MPSE):
    """MPSE in the paper's literal one-step form (``mode="anchored"``) with its own tuned defaults."""

    name: ClassVar[str] = "mpse-anchored"
    _base: ClassVar[dict[str, object]] = ANCHORED_DEFAULTS
