"""Baseline estimators behind the same interface as MPSE (none has a rate bound).

* :class:`ClassicalMLE` -- DT-POMDP's estimator: the MLE of all evidence of the run (cumulative
  expected counts), refreshed by warm-started EM each step so responsibilities use the current estimate.
* :class:`WindowMLE` -- the MLE of the most recent ``window`` steps (what the paper's time-augmented
  baselines rely on).
* :class:`DiscountedMLE` -- exponential forgetting: step ``i`` has weight ``gamma^(age_i)`` (memory
  ``1/(1-gamma)`` steps), EM over the steps whose weight is still above ``1e-4``.
* :class:`BOCPD` -- Adams & MacKay (2007) Bayesian online change-point detection with a
  Dirichlet-categorical segment model and a constant hazard.
* :class:`ADWINMLE` -- the MLE of the adaptive window that river's ``ADWIN`` (Bifet & Gavalda 2007)
  keeps on the evidence series ``z``: the samples since its last detected change.

The count-based ones add Dirichlet pseudo-counts ``prior_strength * prior`` (default 2, i.e. Beta(1,1)
for a uniform prior): a single soft observation otherwise puts the MLE on a vertex of the simplex.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from tvpomdp_hil.estimation.base import Estimator, WindowBuffer
from tvpomdp_hil.estimation.em import maximise_weighted_mixture
from tvpomdp_hil.estimation.errors import EstimationInputError

__all__ = ["ADWINMLE", "BOCPD", "ClassicalMLE", "DiscountedMLE", "WindowMLE"]


def _check_number(name: str, value: object, lo: float, hi: float = math.inf, *, open_lo: bool = False,
                  open_hi: bool = False) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise EstimationInputError(f"{name} must be a number, got {value!r}") from exc
    ok = math.isfinite(v) and (v > lo if open_lo else v >= lo) and (v < hi if open_hi else v <= hi)
    if not ok:
        lo_s = "(" if open_lo else "["
        hi_s = ")" if open_hi else "]"
        raise EstimationInputError(f"{name} must be in {lo_s}{lo}, {hi}{hi_s}, got {value!r}")
    return v


class _EMEstimator(Estimator):
    """Shared machinery: a buffer of evidence, per-sample weights, warm-started EM without a box."""

    def __init__(self, prior: object, capacity: int | None, prior_strength: float, em_iters: int,
                 em_tol: float) -> None:
        self._capacity = capacity
        self._strength = _check_number("prior_strength", prior_strength, 0.0)
        if not (isinstance(em_iters, int) and em_iters >= 1):
            raise EstimationInputError(f"em_iters must be an integer >= 1, got {em_iters!r}")
        self._em_iters = em_iters
        self._em_tol = _check_number("em_tol", em_tol, 0.0, open_lo=True)
        super().__init__(prior)

    def _reset(self) -> None:
        self._buf = WindowBuffer(self.k, self._capacity)

    def _weights(self, n: int) -> np.ndarray:
        return np.ones(n)

    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        self._buf.append(t, ell, z)
        w = self._weights(len(self._buf))
        return maximise_weighted_mixture(
            self._buf.likelihood,
            w,
            self._prior,
            math.inf,
            start=self._estimate,
            pseudo_counts=self._strength * self._prior,
            iters=self._em_iters,
            tol=self._em_tol,
        )


class ClassicalMLE(_EMEstimator):
    """Cumulative MLE over the whole run (DT-POMDP's classical estimator); memory grows with the run."""

    name: ClassVar[str] = "classical"

    def __init__(self, prior: object = (0.5, 0.5), *, prior_strength: float = 2.0, em_iters: int = 50,
                 em_tol: float = 1e-9) -> None:
        super().__init__(prior, None, prior_strength, em_iters, em_tol)


class WindowMLE(_EMEstimator):
    """MLE of the most recent ``window`` decision steps (uniform weights)."""

    name: ClassVar[str] = "window"

    def __init__(self, prior: object = (0.5, 0.5), *, window: int = 20, prior_strength: float = 2.0,
                 em_iters: int = 50, em_tol: float = 1e-9) -> None:
        if not (isinstance(window, int) and window >= 1):
            raise EstimationInputError(f"window must be an integer >= 1, got {window!r}")
        self.window = window
        super().__init__(prior, window, prior_strength, em_iters, em_tol)


class DiscountedMLE(_EMEstimator):
    """Exponential forgetting: weight ``gamma^age`` per step (``age`` in decision steps, 0 = newest)."""

    name: ClassVar[str] = "discounted"

    def __init__(self, prior: object = (0.5, 0.5), *, gamma: float = 0.95, prior_strength: float = 2.0,
                 em_iters: int = 50, em_tol: float = 1e-9) -> None:
        self.gamma = _check_number("gamma", gamma, 0.0, 1.0, open_lo=True, open_hi=True)
        memory = int(math.ceil(math.log(1e-4) / math.log(self.gamma))) + 1
        self._decay = self.gamma ** np.arange(memory - 1, -1, -1, dtype=float)
        super().__init__(prior, memory, prior_strength, em_iters, em_tol)

    def _weights(self, n: int) -> np.ndarray:
        return self._decay[-n:]


class ADWINMLE(_EMEstimator):
    """Window MLE over ADWIN's adaptive window (``river.drift.ADWIN``, not re-implemented here).

    Each step's ``z`` is fed to ADWIN; ADWIN drops its oldest samples whenever two sub-windows have
    means that differ by more than its Hoeffding-style bound at confidence ``delta``, so its width is
    the number of recent samples since the last detected change. The estimate is the same EM/exact
    M-step MLE as :class:`WindowMLE` on those ``min(width, max_window)`` newest steps. ``clock=1``
    checks for a change at every step (river's default 32 is for long streams; runs here have
    ~70 steps). river is imported when the first estimator is built, not with this module.
    """

    name: ClassVar[str] = "adwin"

    def __init__(self, prior: object = (0.5, 0.5), *, delta: float = 0.002, max_window: int = 500,
                 min_window_length: int = 5, grace_period: int = 10, prior_strength: float = 2.0,
                 em_iters: int = 50, em_tol: float = 1e-9) -> None:
        self.delta = _check_number("delta", delta, 0.0, 1.0, open_lo=True, open_hi=True)
        for label, v in (("max_window", max_window), ("min_window_length", min_window_length),
                         ("grace_period", grace_period)):
            if not (isinstance(v, int) and v >= 1):
                raise EstimationInputError(f"{label} must be an integer >= 1, got {v!r}")
        self.min_window_length = min_window_length
        self.grace_period = grace_period
        super().__init__(prior, max_window, prior_strength, em_iters, em_tol)

    def _reset(self) -> None:
        from river.drift import ADWIN  # heavy import (~1.5 s), only when an ADWIN estimator is built

        super()._reset()
        self._adwin = ADWIN(delta=self.delta, clock=1, min_window_length=self.min_window_length,
                            grace_period=self.grace_period)
        self.changes = 0

    @property
    def width(self) -> int:
        """Number of newest steps the estimate uses (ADWIN's window, capped by ``max_window``)."""
        return max(1, min(int(self._adwin.width), len(self._buf)))

    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        self._buf.append(t, ell, z)
        self._adwin.update(z)
        if self._adwin.drift_detected:
            self.changes += 1
        n = self.width
        return maximise_weighted_mixture(
            self._buf.likelihood[-n:],
            np.ones(n),
            self._prior,
            math.inf,
            start=self._estimate,
            pseudo_counts=self._strength * self._prior,
            iters=self._em_iters,
            tol=self._em_tol,
        )


class BOCPD(Estimator):
    """Bayesian online change-point detection (Adams & MacKay 2007), Dirichlet-categorical segments.

    State: a posterior over the run length ``r`` (steps since the last change, the current one
    included) with, per run length, Dirichlet parameters ``alpha_r``. For the evidence ``l`` of a step:

    * predictive of the step under run ``r``: ``m_r = sum_j pi_rj l_j`` with ``pi_r = alpha_r / sum alpha_r``;
    * growth ``P(r + 1) ~ P(r) m_r (1 - H)``; change ``P(1) ~ H m_0`` (the change happens before
      this step, which is then scored under the prior ``pi_0``);
    * Dirichlet update with the responsibilities ``alpha_{r+1} = alpha_r + pi_r * l / m_r``.

    With a one-hot ``l`` this is the exact conjugate recursion. With soft evidence the exact segment
    posterior is a mixture of Dirichlets; adding the expected counts keeps one Dirichlet per run length
    (a moment-free, assumed-density approximation). Run lengths are pruned to the ``max_runs`` most
    probable and those below ``prune`` mass, so the cost per step is bounded. The estimate is the
    posterior predictive ``sum_r P(r) pi_r``.
    """

    name: ClassVar[str] = "bocpd"

    def __init__(self, prior: object = (0.5, 0.5), *, hazard: float = 1.0 / 50.0, prior_strength: float = 2.0,
                 max_runs: int = 100, prune: float = 1e-10) -> None:
        self.hazard = _check_number("hazard", hazard, 0.0, 1.0, open_lo=True, open_hi=True)
        self._strength = _check_number("prior_strength", prior_strength, 0.0, open_lo=True)
        if not (isinstance(max_runs, int) and max_runs >= 1):
            raise EstimationInputError(f"max_runs must be an integer >= 1, got {max_runs!r}")
        self.max_runs = max_runs
        self.prune = _check_number("prune", prune, 0.0, 1.0, open_hi=True)
        super().__init__(prior)

    def _reset(self) -> None:
        self._alpha0 = self._strength * self._prior
        self._probs = np.ones(1)
        self._alpha = self._alpha0[None, :].copy()
        self._runs = np.zeros(1, dtype=int)

    @property
    def run_length_posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """``(run_lengths, probabilities)`` of the current hypotheses (copies)."""
        return self._runs.copy(), self._probs.copy()

    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        h = self.hazard
        pi = self._alpha / self._alpha.sum(axis=1, keepdims=True)
        m = pi @ ell
        pi0 = self._alpha0 / self._alpha0.sum()
        m0 = float(pi0 @ ell)
        grow = self._probs * m * (1.0 - h)
        change = h * float(self._probs.sum()) * m0
        probs = np.concatenate(([change], grow))
        total = float(probs.sum())
        if not total > 0.0:  # evidence impossible under every hypothesis: restart from the prior
            probs = np.zeros_like(probs)
            probs[0] = 1.0
            total = 1.0
        probs /= total
        resp = pi * ell / np.maximum(m, 1e-300)[:, None]
        alpha = np.vstack((self._alpha0 + pi0 * ell / max(m0, 1e-300), self._alpha + resp))
        runs = np.concatenate(([1], self._runs + 1))
        keep = probs >= self.prune
        if keep.sum() > self.max_runs:
            keep = np.zeros(probs.size, dtype=bool)
            keep[np.argpartition(-probs, self.max_runs - 1)[: self.max_runs]] = True
        if not keep.any():
            keep[int(np.argmax(probs))] = True
        self._probs = probs[keep] / probs[keep].sum()
        self._alpha = alpha[keep]
        self._runs = runs[keep]
        pred = self._alpha / self._alpha.sum(axis=1, keepdims=True)
        return self._probs @ pred
