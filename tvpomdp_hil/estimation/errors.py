"""The error the estimation core raises on invalid numeric input."""

from __future__ import annotations

from tvpomdp_hil.errors import TvpomdpError


class EstimationInputError(TvpomdpError, ValueError):
    """An argument of an estimator or solver is invalid; the message names the argument and value.

    A ``ValueError`` (callers may catch that) and a :class:`~tvpomdp_hil.errors.TvpomdpError` (so the
    CLI prints one line instead of a traceback).
    """
