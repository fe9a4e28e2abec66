"""Reference estimators that bracket what learning ``T_t`` is worth: the oracle and the nominal prior.

* :class:`OracleEstimator` (``oracle``) reports the *true* ``T_t`` the simulator publishes as ground
  truth (the SITL's NAMED_VALUE_FLOAT ``TRUE_T``), handed in with :meth:`OracleEstimator.observe_truth`.
  Step evidence is ignored. It is a labelled upper reference, not a controller: on a vehicle that
  sends no truth it has nothing to report, so :meth:`OracleEstimator.update` raises and the
  controller refuses to arm it (``needs_truth``).
* :class:`NominalEstimator` (``nominal``) keeps ``T̂`` at its prior for the whole run (never learns):
  the lower reference of a planner that trusts its nominal model.

The gap of a planner's task metric between the two is the most that a better ``T̂_t`` can buy it.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from tvpomdp_hil.estimation.base import Estimator
from tvpomdp_hil.estimation.errors import EstimationInputError

__all__ = ["NominalEstimator", "OracleEstimator"]


class NominalEstimator(Estimator):
    """``T̂`` fixed at the prior: every update returns the prior unchanged."""

    name: ClassVar[str] = "nominal"

    def _reset(self) -> None:
        pass

    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        return self._prior.copy()


class OracleEstimator(Estimator):
    """The simulator's true ``T_t`` (latest :meth:`observe_truth`), as a two-outcome estimate."""

    name: ClassVar[str] = "oracle"
    needs_truth: ClassVar[bool] = True
    """The controller must feed it ground truth, and refuses to arm without any."""

    def _reset(self) -> None:
        self.truth_seen = False
        self.truth_t_s: float | None = None

    def observe_truth(self, t_s: float, true_T: float) -> np.ndarray:
        """Adopt the ground-truth ``T_t`` published at time ``t_s``; returns the new estimate."""
        try:
            value = float(true_T)
        except (TypeError, ValueError) as exc:
            raise EstimationInputError(f"true_T must be a number, got {true_T!r}") from exc
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise EstimationInputError(f"true_T must be a probability in [0, 1], got {true_T!r}")
        if self.k != 2:
            raise EstimationInputError(f"the oracle reports T_t for two outcomes, the prior has {self.k}")
        self._estimate = np.array([value, 1.0 - value])
        self.truth_seen = True
        self.truth_t_s = float(t_s)
        return self._estimate.copy()

    def _update(self, t: float, ell: np.ndarray, z: float) -> np.ndarray:
        if not self.truth_seen:
            raise EstimationInputError(
                "oracle: no ground-truth T_t received (it needs the simulator's TRUE_T; a real autopilot has none)"
            )
        return self._estimate.copy()
