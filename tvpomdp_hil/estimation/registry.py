"""Estimators by name, for the CLI and benches: ``make_estimator("mpse", delta_max=0.02, prior=...)``."""

from __future__ import annotations

import inspect

from tvpomdp_hil.estimation.base import Estimator
from tvpomdp_hil.estimation.baselines import ADWINMLE, BOCPD, ClassicalMLE, DiscountedMLE, WindowMLE
from tvpomdp_hil.estimation.errors import EstimationInputError
from tvpomdp_hil.estimation.joint import RBPath
from tvpomdp_hil.estimation.mpse import MPSE, MPSEParams
from tvpomdp_hil.estimation.reference import NominalEstimator, OracleEstimator

__all__ = ["ESTIMATORS", "make_estimator", "takes_step_dt"]

#: name -> class; every class implements :class:`~tvpomdp_hil.estimation.base.Estimator`.
ESTIMATORS: dict[str, type[Estimator]] = {
    "mpse": MPSE,
    "rb-path": RBPath,
    "classical": ClassicalMLE,
    "window": WindowMLE,
    "discounted": DiscountedMLE,
    "bocpd": BOCPD,
    "adwin": ADWINMLE,
    "oracle": OracleEstimator,  # reference rows: the true T_t (needs ground truth) and the fixed prior
    "nominal": NominalEstimator,
}


def make_estimator(name: str, delta_max: float, prior: object = (0.5, 0.5), **params: object) -> Estimator:
    """Build the estimator ``name`` with its defaults overridden by ``params``.

    ``mpse`` is MPSE at its defaults (:class:`~tvpomdp_hil.estimation.mpse.MPSEParams`), ``rb-path``
    the rate-bounded path MLE (:class:`~tvpomdp_hil.estimation.joint.RBPath`). ``delta_max`` (the known
    rate bound per decision step) is used by those two; the baselines have no rate bound and ignore
    it, so one call signature serves every estimator. Unknown names or parameters raise
    :class:`~tvpomdp_hil.estimation.errors.EstimationInputError` naming them.
    """
    if name not in ESTIMATORS:
        raise EstimationInputError(f"name must be one of {sorted(ESTIMATORS)}, got {name!r}")
    cls = ESTIMATORS[name]
    if issubclass(cls, MPSE):
        known = set(MPSEParams.__dataclass_fields__) - {"delta_max"}
        unknown = set(params) - known
        if unknown:
            raise EstimationInputError(f"unknown parameter(s) for {name}: {sorted(unknown)}; known: {sorted(known)}")
        return cls(prior, MPSEParams(**{"delta_max": delta_max, **params}))  # type: ignore[arg-type]
    sig = inspect.signature(cls.__init__)
    known = {p for p in sig.parameters if p not in ("self", "prior")}
    unknown = set(params) - known - {"delta_max"}
    if unknown:
        raise EstimationInputError(f"unknown parameter(s) for {name}: {sorted(unknown)}; known: {sorted(known)}")
    if "delta_max" in known:
        params = {"delta_max": delta_max, **params}
    return cls(prior, **params)  # type: ignore[call-arg]


def takes_step_dt(name: str) -> bool:
    """Whether estimator ``name`` counts elapsed decision steps (takes ``step_dt``, in s) for its rate bound."""
    cls = ESTIMATORS[name]
    return issubclass(cls, MPSE) or "step_dt" in inspect.signature(cls.__init__).parameters
