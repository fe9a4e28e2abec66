"""Estimation core: the exact rate-bounded MLE, MPSE and baseline estimators (pure, no I/O)."""

from __future__ import annotations

from tvpomdp_hil.estimation.errors import EstimationInputError
from tvpomdp_hil.estimation.mle import (
    CoupledSolution,
    KKTSolution,
    constrained_weighted_mle,
    constrained_weighted_mle_kkt,
    coupled_weighted_mle_osqp,
    log_likelihood,
    mle2,
)

__all__ = [
    "CoupledSolution",
    "EstimationInputError",
    "KKTSolution",
    "constrained_weighted_mle",
    "constrained_weighted_mle_kkt",
    "coupled_weighted_mle_osqp",
    "log_likelihood",
    "mle2",
]
