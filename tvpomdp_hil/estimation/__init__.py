"""Estimation core (pure, no I/O): the exact rate-bounded MLE, MPSE and baseline estimators.

* :func:`constrained_weighted_mle` -- exact KKT solution of ``max sum c log p`` on the simplex within
  ``|p - previous| <= delta``; :func:`coupled_weighted_mle_osqp` for coupled rows (SQP with OSQP).
* :class:`Estimator` -- the one online interface: ``reset(prior)``, ``update(t, likelihood, z)`` ->
  estimate (``estimate[0] = T_t``), ``estimate``, ``name``. Evidence and EM design:
  :mod:`~tvpomdp_hil.estimation.base`, :mod:`~tvpomdp_hil.estimation.em`.
* :func:`joint_path_mle2` -- the rate-bounded path MLE (``k = 2``) behind :class:`RBPath` (``rb-path``).
* :class:`MPSE` (``mpse``, the paper's score-weighted window MLE in a rate box around the previous
  estimate), :class:`RBPath` and the baselines :class:`ClassicalMLE`, :class:`WindowMLE`,
  :class:`DiscountedMLE`, :class:`BOCPD`, :class:`ADWINMLE` (``adwin``); :func:`make_estimator` builds
  any of them by name.
* :mod:`~tvpomdp_hil.estimation.synthetic` -- the paper's scenarios as synthetic evidence.
"""

from __future__ import annotations

from tvpomdp_hil.estimation.base import Estimator, WindowBuffer, nominal_score
from tvpomdp_hil.estimation.baselines import ADWINMLE, BOCPD, ClassicalMLE, DiscountedMLE, WindowMLE
from tvpomdp_hil.estimation.em import maximise_weighted_mixture, weighted_log_likelihood
from tvpomdp_hil.estimation.errors import EstimationInputError
from tvpomdp_hil.estimation.joint import PathSolution, RBPath, joint_path_mle2, path_objective
from tvpomdp_hil.estimation.mle import (
    CoupledSolution,
    KKTSolution,
    constrained_weighted_mle,
    constrained_weighted_mle_kkt,
    coupled_weighted_mle_osqp,
    log_likelihood,
    mle2,
)
from tvpomdp_hil.estimation.mpse import MPSE, MPSEParams, elapsed_steps, mpse_weights
from tvpomdp_hil.estimation.registry import ESTIMATORS, make_estimator, takes_step_dt

__all__ = [
    "ADWINMLE",
    "BOCPD",
    "ClassicalMLE",
    "CoupledSolution",
    "DiscountedMLE",
    "ESTIMATORS",
    "Estimator",
    "EstimationInputError",
    "KKTSolution",
    "MPSE",
    "MPSEParams",
    "PathSolution",
    "RBPath",
    "WindowBuffer",
    "WindowMLE",
    "constrained_weighted_mle",
    "constrained_weighted_mle_kkt",
    "elapsed_steps",
    "coupled_weighted_mle_osqp",
    "joint_path_mle2",
    "log_likelihood",
    "make_estimator",
    "maximise_weighted_mixture",
    "mle2",
    "mpse_weights",
    "nominal_score",
    "path_objective",
    "takes_step_dt",
    "weighted_log_likelihood",
]
