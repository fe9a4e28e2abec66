"""The one estimator interface, its input checks, and a window buffer.

Evidence per decision step ``i`` (the estimators never see states, only this):

* ``t`` -- the time of the step in s (non-decreasing across calls);
* ``likelihood`` -- ``l_i`` of length ``k``: ``l_ij = p(observations of step i | outcome j)`` on any
  positive scale (outcome 0 = nominal move, 1 = deviated); a one-hot vector is a fully observed
  outcome;
* ``z`` -- a scalar summary of the step (the series MPSE's autocorrelation and deviation scores use);
  in this project the nominal-evidence score ``l_i0 / sum_j l_ij`` in [0, 1] (:func:`nominal_score`).

Every estimator is online and single-run: ``reset(prior)`` then one ``update`` per decision step, each
returning the current estimate ``p_t`` (``p_t[0]`` is ``T_t``). No randomness, no clock, no I/O.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from tvpomdp_hil.estimation.errors import EstimationInputError

__all__ = ["Estimator", "WindowBuffer", "check_probability_vector", "nominal_score"]


def check_probability_vector(value: object, name: str, tol: float = 1e-8) -> np.ndarray:
    """Return ``value`` as a float probability vector of length >= 2 (renormalised) or raise naming it."""
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise EstimationInputError(f"{name} must be a numeric vector, got {value!r}") from exc
    if p.ndim != 1 or p.size < 2:
        raise EstimationInputError(f"{name} must be a 1-D vector of length >= 2, got shape {p.shape}")
    if not np.all(np.isfinite(p)) or np.any(p < -tol) or abs(float(p.sum()) - 1.0) > tol * p.size:
        raise EstimationInputError(f"{name} must be a probability vector (>= 0, sum 1), got {p.tolist()}")
    p = np.clip(p, 0.0, None)
    return p / p.sum()


def nominal_score(likelihood: np.ndarray) -> float:
    """``l_0 / sum_j l_j``: the posterior probability of the nominal outcome under a flat prior."""
    ell = np.asarray(likelihood, dtype=float)
    return float(ell[0] / ell.sum())


class WindowBuffer:
    """Most recent ``capacity`` evidence rows as contiguous views (``capacity=None``: keep everything).

    Backed by arrays twice the capacity: appends are O(1) amortised, and reading the window is a
    slice, not a copy, which keeps a 200-sample MPSE update in tens of microseconds.
    """

    def __init__(self, k: int, capacity: int | None) -> None:
        self.k = k
        self.capacity = capacity
        size = 2 * capacity if capacity is not None else 64
        self._t = np.empty(size)
        self._z = np.empty(size)
        self._ell = np.empty((size, k))
        self._start = 0
        self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    def clear(self) -> None:
        self._start = self._end = 0

    def append(self, t: float, ell: np.ndarray, z: float) -> None:
        if self._end == self._t.size:
            if self.capacity is None:  # grow
                n = self._end - self._start
                size = 2 * self._t.size
                for attr in ("_t", "_z", "_ell"):
                    old = getattr(self, attr)
                    new = np.empty((size,) + old.shape[1:])
                    new[:n] = old[self._start : self._end]
                    setattr(self, attr, new)
            else:  # slide the live window to the front
                n = self._end - self._start
                self._t[:n] = self._t[self._start : self._end]
                self._z[:n] = self._z[self._start : self._end]
                self._ell[:n] = self._ell[self._start : self._end]
            self._start, self._end = 0, n
        self._t[self._end] = t
        self._z[self._end] = z
        self._ell[self._end] = ell
        self._end += 1
        if self.capacity is not None and self._end - self._start > self.capacity:
            self._start += 1

    @property
    def t(self) -> np.ndarray:
        return self._t[self._start : self._end]

    @property
    def z(self) -> np.ndarray:
        return self._z[self._start : self._end]

    @property
    def likelihood(self) -> np.ndarray:
        return self._ell[self._start : self._end]


class Estimator(ABC):
    """Online estimator of a categorical outcome distribution (``p[0] = T_t``) from per-step evidence.

    Subclasses implement :meth:`_reset` and :meth:`_update`; this class checks the inputs, rescales
    each likelihood to a maximum of 1 (any positive scale is allowed) and keeps the estimate.
    """

    name: ClassVar[str] = "estimator"

    def __init__(self, prior: object = (0.5, 0.5)) -> None:
        self._prior = check_probability_vector(prior, "prior")
        self._estimate = self._prior.copy()
        self._t_last: float | None = None
        self._reset()

    @property
    def k(self) -> int:
        """Number of outcomes."""
        return int(self._prior.size)

    @property
    def prior(self) -> np.ndarray:
        return self._prior.copy()

    @property
    def estimate(self) -> np.ndarray:
        """Current estimate (a copy), length ``k``; ``estimate[0]`` is ``T_t``."""
        return self._estimate.copy()

    def reset(self, prior: object) -> None:
        """Forget all evidence and restart from ``prior`` (a probability vector; it fixes ``k``)."""
        self._prior = check_probability_vector(prior, "prior")
        self._estimate = self._prior.copy()
        self._t_last = None
        self._reset()

    def update(self, t: float, likelihood: object, z: float) -> np.ndarray:
        """Absorb the evidence of one decision step at time ``t`` (s); return the new estimate (a copy)."""
        try:
            tf = float(t)
        except (TypeError, ValueError) as exc:
            raise EstimationInputError(f"t must be a number of seconds, got {t!r}") from exc
        if not math.isfinite(tf):
            raise EstimationInputError(f"t must be finite, got {t!r}")
        if self._t_last is not None and tf < self._t_last:
            raise EstimationInputError(f"t must not decrease: got {tf!r} after {self._t_last!r}")
        try:
            ell = np.asarray(likelihood, dtype=float)
        except (TypeError, ValueError) as exc:
            raise EstimationInputError(f"likelihood must be a numeric vector, got {likelihood!r}") from exc
        if ell.shape != (self.k,):
            raise EstimationInputError(f"likelihood must have shape ({self.k},), got {ell.shape}")
        top = float(ell.max())
        if not (top > 0.0 and math.isfinite(float(ell.sum())) and float(ell.min()) >= 0.0):
            raise EstimationInputError(
                f"likelihood must be finite, non-negative and not all zero, got {ell.tolist()}"
            )
        try:
            zf = float(z)
        except (TypeError, ValueError) as exc:
            raise EstimationInputError(f"z must be a number, got {z!r}") from exc
        if not math.isfinite(zf):
            raise EstimationInputError(f"z must be finite, got {z!r}")
        est = self._update(tf, ell / top, zf)
        self._t_last = tf
        self._estimate = est
        return est.copy()

    @abstractmethod
    def _reset(self) -> None:
        """Clear the subclass state (``self._prior`` is already set)."""

    @abstractmethod
    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        """Return the new estimate from validated evidence (``ell`` scaled to max 1)."""
