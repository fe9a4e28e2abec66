"""MPSE: Memory Prioritized State Estimation of a drifting outcome distribution ``p_t`` (``T_t = p_t[0]``).

The paper's rule, one decision step at a time (time ``t`` in s, likelihood vector ``l`` and score
``z``, see :mod:`tvpomdp_hil.estimation.base`):

1. keep the window of the last ``window`` steps;
2. score each window sample ``i`` at the current time ``t`` (the newest sample is at ``t``):

   * autocorrelation ``A_i = rho(n - 1 - i)``: the sample autocorrelation of the window's ``z`` series at
     the sample's lag in observations, ``rho(m) = acov(m) / acov(0)`` with the window mean removed
     (the paper's formula), all lags at once by one ``np.correlate``;
   * recency ``R_i = 1 / (age_i + eps)``, ``age_i`` in decision steps (``(t - t_i) / step_dt``);
   * deviation ``D_i = |z_i - mean(z)|`` over the window;

3. combine ``w_i = w_a A_i + w_r R_i + w_d D_i`` (each term normalised over the window, all ``>= 0``);
4. ``p_t = argmax sum_i w_i log(l_i . p) + pseudo-counts`` over the simplex within
   ``|p - p_{t-1}| <= delta_max * steps`` around the previous *estimate* (``steps`` = decision steps
   since the last update, :func:`elapsed_steps`), by EM whose M-step is the exact solver
   (:mod:`tvpomdp_hil.estimation.em`), warm-started at ``p_{t-1}``. The first ``warmup`` (5) updates
   have no box, so after them every reported estimate keeps ``|T_t - T_{t-1}| <= delta_max * steps``
   (``tests/test_estimators.py`` proves it over random evidence with hypothesis).

The rate-bounded *path* fit of the window (Ornik & Topcu) is a different estimator, ``rb-path``
(:class:`~tvpomdp_hil.estimation.joint.RBPath`): its newest point is not bounded by ``delta_max``
between updates.

Decisions and their measured effect. Evidence: the pure-model GPS bench of ``tvpomdp-hil estimate``
(USV 10 s steps, rover 30 s), run by ``bench/bench_ablation.py``. Defaults chosen on tuning seeds
0..19 (``--sections tune``), reported on seeds 100..129 (``--sections table,heldout``). Figures are
the mean MAE over the five paper scenarios (usv-s1, usv-s2, rover-s1, rover-s2, rover-s3) unless a
scenario is named:

* **Negative autocorrelations** would give negative weights, which make the objective non-concave and
  unbounded where a box touches 0, so the literal formula cannot be run as written.
  ``negative="shift"`` (default) uses ``(1 + rho) / 2``; ``"clip"`` uses ``max(rho, 0)``, ``"abs"``
  ``|rho|``. Clip gives the newest sample ``rho(0) = 1`` and the others their (noisy) positive
  correlations; shift keeps every weight near 1/2 where ``z`` is uncorrelated and lowers the
  samples at lags of negative correlation.
  Shipped settings with clip: mean 0.2037; with shift: 0.1919.
* **Scaling.** The estimate does not change when all weights are scaled together, so only the
  relative size of the three terms matters. ``normalise="sum"`` (default) divides each term by its
  window sum, so ``w_a : w_r : w_d`` is each term's share of the total weight; ``"none"`` is the
  paper's formula as written, where the raw sizes of the terms set their shares.
* **Warm-up and pseudo-counts (our additions; the paper has neither).** The rate bound limits how
  fast the true ``T_t`` moves, not how wrong the prior guess is: from a 0.5 prior a bounded estimate
  needs 25 steps to reach 1.0. ``warmup=5`` leaves the first 5 updates unbounded; alone it hurts
  (0.1993 -> 0.2143: 5 soft observations put the estimate near a vertex, which the box then keeps for
  many steps). ``prior_strength=2`` (the same Beta(1,1) the baselines get) fixes that (0.1952).
* **Defaults** (one set for every vehicle and schedule, not tuned per scenario): window 30,
  ``w_a=0.5`` (shift), ``w_r=1``, ``eps=3`` steps, ``w_d=0.3``, warm-up 5, pseudo-counts 2. Chosen
  from 193 settings (window 20..80, eps 1..30 steps, ``w_a`` 0/0.5/1 clip or shift, ``w_d`` 0..0.5)
  by the largest regret against the target (the classical MLE on a constant schedule, the best
  other estimator on a drifting one); the brief asks for all three scores to be non-zero, and the
  best setting with ``w_a = 0`` (window 40, eps 3, ``w_d=0.2``: largest regret 0.037) was within
  noise of the chosen one (0.043) on the tuning seeds.
* **Ablation** on the reporting seeds, one change at a time from the shipped default (mean MAE):
  shipped 0.1919; without autocorrelation 0.1910; without recency 0.1995; without deviation 0.1981;
  equal weights 0.1966; window 80 0.1959; without the rate box (``delta_max = 1``, so consecutive
  estimates moved by up to 0.33 per step) 0.1812. References: rb-path 0.1810, window 0.1835,
  discounted 0.1854, bocpd 0.1991, classical 0.2021, adwin 0.2021.
* **The rate box costs more than the scores buy.** Lifting it improves usv-s2 0.1731 -> 0.1504 and
  rover-s3 0.3885 -> 0.3404 (mean 0.1919 -> 0.1812, held-out 0.1513 -> 0.1499): anchored on the
  previous *estimate*, it can only creep ``delta_max`` per step towards a noisy target, so it lags a
  ``T`` that moves at close to ``delta_max`` and cannot follow one that moves faster. It is kept
  because it is the paper's constraint and the brief's property; ``rb-path`` puts the same bound
  on the path instead and reaches 0.1810.
* **What the scores do.** Deviation ``|z_i - mean z|`` upweights the minority outcome, pulling the
  estimate towards 0.5: it helps where ``T`` falls (usv-s2 0.1945 -> 0.1731) and costs where ``T`` is
  high and constant (rover-s1 0.1365 -> 0.1708), and on the held-out schedules (mean 0.1478 without
  it, 0.1513 with it). Removing recency (autocorrelation and deviation left) costs on usv-s1
  (+0.025) and rover-s1 (+0.055) and helps on rover-s2 (-0.016). The autocorrelation of ``z`` is
  noise at these window lengths (``--sections acf``): in 30-step windows ``rho(1)`` has mean
  -0.023 and sd 0.18 on usv-s2's drift, 0.010 and 0.20 on usv-s1's constant ``T``; only rover-s3's
  fast rise and fall shows some (0.157, sd 0.21). So it cannot tell a drifting ``T`` from a constant
  one, and removing it changes the mean MAE by less than the seed noise (0.1919 -> 0.1910).
* **Goal not reached.** With one set of defaults MPSE is not within 0.01 MAE of the classical MLE on
  the constant schedules (usv-s1 +0.011, rover-s1 +0.042) nor of the best other estimator on the
  drifting ones (usv-s2 +0.029 vs rb-path, rover-s2 +0.003 vs bocpd, rover-s3 +0.053 vs rb-path).
  Why: constant ``T`` wants the longest memory and drift a short one, and none of the three scores
  detects which case holds (see above); the box around the previous estimate adds lag when ``T``
  moves at close to ``delta_max`` per step, and cannot follow rover-s3's fall, which is faster than
  ``delta_max``: its truth moves by up to 0.254 per step, so even an estimate that knew ``T_t`` and kept
  the bound after 5 free updates would have MAE >= 0.190 there (``bench/bench_ablation.py --sections
  bound``; usv-step 0.036 and rover-step 0.043, every other schedule <= 0.0002). No grid setting came
  within 0.03 on every scenario on the tuning seeds.
* **Held-out schedules** (written after the defaults were chosen, ``HELDOUT`` in ``bench/bench_ablation.py``:
  USV sinusoid, USV ramp up then hold, USV step down, rover half sinusoid, rover ramp down then
  hold, rover step up; seeds 100..129), mean MAE: mpse 0.1513, window 0.1370, discounted 0.1391,
  rb-path 0.1418, bocpd 0.1466, classical 0.1608, adwin 0.1608. MPSE is best on none of the six;
  its gap to the best is 0.010 (rover-ramp-hold) to 0.053 (rover-step, which moves faster than
  ``delta_max``).
* **Synthetic bench** (``bench/bench_mpse.py --sections table --seeds 40``: the paper's schedules as
  synthetic course residuals, 75 steps, 2 and 4 deg sensor noise, seeds 100..139), mean MAE over the
  ten cells (over the six drifting ones): mpse 0.209 (0.236), rb-path 0.201 (0.228), window 0.201
  (0.231), discounted 0.204 (0.237), classical 0.216 (0.278), adwin 0.216 (0.278), bocpd 0.227 (0.241).
* **Update time** (``bench/bench_mpse.py --sections timing``, machine load ~13 on 2 cores): shipped
  defaults 127 us CPU median, p90 213 us (EM); ``method="newton"`` 91 us.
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

__all__ = ["MPSE", "MPSEParams", "elapsed_steps", "mpse_weights"]

_NEGATIVE = ("clip", "abs", "shift")
_NORMALISE = ("sum", "max", "none")


@dataclass(frozen=True)
class MPSEParams:
    """MPSE settings (defaults: the shipped ones, chosen on tuning seeds; module docstring).

    Attributes:
        delta_max: bound on ``|p_t - p_{t-1}|`` per decision step (probability units).
        window: number of recent decision steps kept.
        w_a, w_r, w_d: mixing weights of the autocorrelation, recency and deviation scores (>= 0).
        eps: recency offset in decision steps (``R = 1/(age_i + eps)``, ``age_i = (t - t_i) / step_dt``,
            or the number of updates back without ``step_dt``); with ``normalise="sum"`` it sets
            how fast recency decays relative to the newest sample (half weight at ``age_i = eps``).
        negative: treatment of negative autocorrelations: ``"clip"``, ``"abs"`` or ``"shift"``.
        normalise: per-term scaling before mixing: ``"sum"``, ``"max"`` or ``"none"`` (the paper's).
        step_dt: decision step in s used to count elapsed steps (None: each update is one step).
        em_iters, em_tol: EM iteration cap and tolerance per update (warm-started).
        method: ``"em"`` or ``"newton"`` (``k = 2``: same optimum, found by 1-D Newton).
        warmup: number of first updates without the rate box. The bound constrains how fast the
            true ``T_t`` moves, not how wrong the prior guess may be; 0 is the paper's scheme.
        prior_strength: Dirichlet pseudo-counts ``prior_strength * prior`` added to the expected
            counts (the weights are rescaled to sum to the window length first); 0 is the paper's.
    """

    delta_max: float = 0.02
    window: int = 30
    w_a: float = 0.5
    w_r: float = 1.0
    w_d: float = 0.3
    eps: float = 3.0
    negative: str = "shift"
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
            raise bad("eps", "must be a finite number > 0 (decision steps)")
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


def elapsed_steps(t: float, t_last: float | None, step_dt: float | None) -> int:
    """Decision steps between two updates: ``max(1, round((t - t_last) / step_dt))``; 1 without ``step_dt``."""
    if step_dt is None or t_last is None:
        return 1
    return max(1, int(round((t - t_last) / step_dt)))


def mpse_weights(t: float, ts: np.ndarray, z: np.ndarray, params: MPSEParams) -> np.ndarray:
    """Combined MPSE weights ``w_a A + w_r R + w_d D`` of the window samples at current time ``t`` (s)."""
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
    if params.w_r > 0.0:
        age = (t - ts) / params.step_dt if params.step_dt is not None else np.arange(n - 1, -1, -1, dtype=float)
        r = 1.0 / (age + params.eps)
    else:
        r = None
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
    """Memory Prioritized State Estimation (module docstring): the score-weighted window MLE in the
    box ``|p_t - p_{t-1}| <= delta_max * steps`` around the previous estimate."""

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

    @property
    def bounded(self) -> bool:
        """True once the warm-up is over: from the next update on, the rate box applies."""
        return self._n_updates >= self.params.warmup

    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        prm = self.params
        steps = elapsed_steps(t, self._t_last, prm.step_dt)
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
