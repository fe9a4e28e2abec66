"""Estimators by name, for the CLI and benches: ``make_estimator("mpse", delta_max=0.02, prior=...)``."""

from __future__ import annotations

import inspect

from tvpomdp_hil.estimation.base import Estimator
from tvpomdp_hil.estimation.baselines import BOCPD, ClassicalMLE, DiscountedMLE, WindowMLE
from tvpomdp_hil.estimation.errors import EstimationInputError
from tvpomdp_hil.estimation.mpse import MPSE, MPSEAnchored, MPSEParams
from tvpomdp_hil.estimation.reference import NominalEstimator, OracleEstimator

__all__ = ["ESTIMATORS", "make_estimator"]

#: name -> class; every class implements :class:`~tvpomdp_hil.estimation.base.Estimator`.
ESTIMATORS: dict[str, type[Estimator]] = {
    "mpse": MPSE,
    "mpse-anchored": MPSEAnchored,
    "classical": ClassicalMLE,
    "window": WindowMLE,
    "discounted": DiscountedMLE,
    "bocpd": BOCPD,
    "oracle": OracleEstimator,  # reference rows: the true T_t (needs ground truth) and the fixed prior
    "nominal": NominalEstimator,
}


def make_estimator(name: str, delta_max: float, prior: object = (0.5, 0.5), **params: object) -> Estimator:
    """Build the estimator ``name`` with its defaults overridden by ``params``.

    ``mpse`` is MPSE at its defaults (:class:`~tvpomdp_hil.estimation.mpse.MPSEParams`), ``mpse-anchored``
    the paper's literal one-step form at the settings tuned for it
    (:data:`~tvpomdp_hil.estimation.mpse.ANCHORED_DEFAULTS`). ``delta_max`` (the known rate bound per
    decision step) is used by MPSE; the baselines have no
    rate bound and ignore it, so one call signature serves every estimator. Unknown names or
    parameters raise :class:`~tvpomdp_hil.estimation.errors.EstimationInputError` naming them.
    """
    if name not in ESTIMATORS:
        raise EstimationInputError(f"name must be one of {sorted(ESTIMATORS)}, got {name!r}")
    cls = ESTIMATORS[name]
    if issubclass(cls, MPSE):
        known = set(MPSEParams.__dataclass_fields__) - {"delta_max"}
        unknown = set(params) - known
        if unknown:
            raise EstimationInputError(f"unknown parameter(s) for {name}: {sorted(unknown)}; known: {sorted(known)}")
        return cls(prior, MPSEParams(**{**cls._base, "delta_max": delta_max, **params}))  # type: ignore[arg-type]
    sig = inspect.signature(cls.__init__)
    known = {p for p in sig.parameters if p not in ("self", "prior")}
    unknown = set(params) - known
    if unknown:
        raise EstimationInputError(f"unknown parameter(s) for {name}: {sorted(unknown)}; known: {sorted(known)}")
    return cls(prior, **params)  # type: ignore[call-arg]
