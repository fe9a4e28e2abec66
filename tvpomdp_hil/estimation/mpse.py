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

3. combine ``w_i = w_a A_i + w_r R_i + w_d D_i``;
4. estimate ``p_t = argmax sum_i w_i log(l_i . p)`` over the simplex within
   ``|p - p_{t-1}| <= delta_max * steps`` (``steps`` = decision steps elapsed since the last update,
   from ``step_dt``; 1 if ``step_dt`` is None), by EM whose M-step is the exact solver
   (:mod:`tvpomdp_hil.estimation.em`), warm-started at ``p_{t-1}``.

Decisions. Measured with ``bench/bench_mpse.py``: synthetic evidence from the paper's five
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
* **Defaults**, one set for every vehicle and schedule (:class:`MPSEParams`). They are the best by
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

__all__ = ["MPSE", "MPSEParams", "mpse_weights"]

_NEGATIVE = ("clip", "abs", "shift")
_NORMALISE = ("sum", "max", "none")


@dataclass(frozen=True)
class MPSEParams:
    """MPSE settings.

    Attributes:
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
        warmup: number of first updates without the rate box. The bound constrains how fast the
            true ``T_t`` moves, not how wrong the prior guess may be; 0 is the paper's scheme.
        prior_strength: Dirichlet pseudo-counts ``prior_strength * prior`` added to the expected
            counts (the weights are rescaled to sum to the window length first); 0 is the paper's.
    """

    delta_max: float = 0.02
    window: int = 20
    w_a: float = 0.0
    w_r: float = 1.0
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

    def __init__(self, prior: object = (0.5, 0.5), params: MPSEParams | None = None, **overrides: object) -> None:
        base = params if params is not None else MPSEParams()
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
