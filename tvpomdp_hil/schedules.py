"""Schedules of the time-varying transition probability ``T_t``, defined as data.

A schedule is a piecewise function of time built from named forms, so the paper's five scenarios
and ones nobody has written yet are TOML, not code::

    [schedule]
    time_unit_s = 40.0     # one unit of the formula's t is 40 s of mission time
    delta_max = 0.02       # known bound on |T_t - T_{t-1}| per decision step

    [[schedule.piece]]     # pieces cover [start, end) in formula units
    form = "sigmoid"
    start = 0.0
    end = 10.0
    center = 5.0
    rate = 1.0

Forms (``u`` is time in formula units, ``u = t_s / time_unit_s``):

- ``constant``: ``value``
- ``linear``: ``intercept + slope * (u - t0)``
- ``exponential``: ``offset + scale * exp(rate * (u - t0))``
- ``sigmoid``: ``low + (high - low) / (1 + exp(-rate * (u - center)))``
- ``gaussian``: ``offset + amplitude * exp(-(u - center)**2 / (2 * width**2))``
- ``sinusoid``: ``offset + amplitude * sin(2 pi (u - t0) / period + phase)``

Before the first piece the first piece's value at its start holds, after the last piece its value
at its end holds; gaps between pieces are not allowed. Values are clipped to ``[lo, hi]``
(default ``[0, 1]``) because ``T_t`` is a probability. Pure: no I/O beyond reading a TOML table
handed in, no clocks.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .config import Table, load_toml
from .errors import ConfigError

# name -> (parameter names with defaults (None = required), function of (u, params))
_FormFn = Callable[[np.ndarray, Mapping[str, float]], np.ndarray]

_FORMS: dict[str, tuple[dict[str, float | None], _FormFn]] = {
    "constant": ({"value": None}, lambda u, p: np.full_like(u, p["value"])),
    "linear": (
        {"intercept": None, "slope": None, "t0": 0.0},
        lambda u, p: p["intercept"] + p["slope"] * (u - p["t0"]),
    ),
    "exponential": (
        {"scale": None, "rate": None, "t0": 0.0, "offset": 0.0},
        lambda u, p: p["offset"] + p["scale"] * np.exp(p["rate"] * (u - p["t0"])),
    ),
    "sigmoid": (
        {"center": None, "rate": 1.0, "low": 0.0, "high": 1.0},
        lambda u, p: p["low"] + (p["high"] - p["low"]) / (1.0 + np.exp(-p["rate"] * (u - p["center"]))),
    ),
    "gaussian": (
        {"center": None, "width": 1.0, "amplitude": 1.0, "offset": 0.0},
        lambda u, p: p["offset"] + p["amplitude"] * np.exp(-((u - p["center"]) ** 2) / (2.0 * p["width"] ** 2)),
    ),
    "sinusoid": (
        {"amplitude": None, "period": None, "offset": 0.0, "phase": 0.0, "t0": 0.0},
        lambda u, p: p["offset"] + p["amplitude"] * np.sin(2.0 * math.pi * (u - p["t0"]) / p["period"] + p["phase"]),
    ),
}

FORMS: tuple[str, ...] = tuple(_FORMS)


@dataclass(frozen=True)
class Piece:
    """One form on ``[start, end)`` in formula units."""

    form: str
    start: float
    end: float
    params: Mapping[str, float] = field(default_factory=dict)

    def evaluate(self, u: np.ndarray) -> np.ndarray:
        return _FORMS[self.form][1](u, self.params)


@dataclass(frozen=True)
class Schedule:
    """A piecewise ``T_t`` schedule; call it with time in seconds.

    ``delta_max`` is the known bound on the change of ``T`` per decision step, which the estimators
    use; it is a property of the problem statement, not of the formula, and may be violated by a
    schedule on purpose (abrupt switches), which :meth:`max_step_change` reports.
    """

    pieces: tuple[Piece, ...]
    time_unit_s: float = 1.0
    delta_max: float = 0.02
    lo: float = 0.0
    hi: float = 1.0
    name: str = ""

    def __post_init__(self) -> None:
        if not self.pieces:
            raise ValueError("a schedule needs at least one piece")
        for a, b in zip(self.pieces, self.pieces[1:], strict=False):
            if not math.isclose(a.end, b.start, abs_tol=1e-12):
                raise ValueError(f"pieces must be contiguous: one ends at {a.end}, the next starts at {b.start}")

    @property
    def start_s(self) -> float:
        return self.pieces[0].start * self.time_unit_s

    @property
    def end_s(self) -> float:
        return self.pieces[-1].end * self.time_unit_s

    def values(self, t_s: np.ndarray | float) -> np.ndarray:
        """``T`` at times ``t_s`` (seconds since mission start), vectorised."""
        u = np.atleast_1d(np.asarray(t_s, dtype=float)) / self.time_unit_s
        out = np.empty_like(u)
        first, last = self.pieces[0], self.pieces[-1]
        u_clamped = np.clip(u, first.start, last.end)
        for i, piece in enumerate(self.pieces):
            is_last = i == len(self.pieces) - 1
            mask = (u_clamped >= piece.start) & ((u_clamped <= piece.end) if is_last else (u_clamped < piece.end))
            if mask.any():
                out[mask] = piece.evaluate(u_clamped[mask])
        return np.clip(out, self.lo, self.hi)

    def __call__(self, t_s: float) -> float:
        return float(self.values(t_s)[0])

    def stretched(self, duration_s: float) -> Schedule:
        """The same schedule with its time unit chosen so its pieces span ``duration_s`` seconds."""
        span = self.pieces[-1].end - self.pieces[0].start
        return Schedule(self.pieces, duration_s / span, self.delta_max, self.lo, self.hi, self.name)

    def max_step_change(self, step_s: float) -> float:
        """Largest ``|T(t+step) - T(t)|`` over the schedule's span, sampled on a fine grid."""
        t = np.arange(self.start_s, self.end_s + step_s, step_s / 20.0)
        v = self.values(t)
        w = self.values(t + step_s)
        return float(np.max(np.abs(w - v)))


def schedule_from_table(tbl: Table, name: str = "") -> Schedule:
    """Build and validate a schedule from a ``[schedule]`` TOML table (errors name the key)."""
    tbl.reject_unknown(["time_unit_s", "delta_max", "clip", "piece", "name"])
    time_unit = tbl.number("time_unit_s", 1.0, lo=0.0, lo_open=True)
    delta_max = tbl.number("delta_max", 0.02, lo=0.0, hi=1.0)
    lo, hi = tbl.numbers("clip", [0.0, 1.0], length=2)
    if not (0.0 <= lo < hi <= 1.0):
        raise tbl.error("clip", f"must satisfy 0 <= lo < hi <= 1, got {[lo, hi]}")
    pieces: list[Piece] = []
    for ptbl in tbl.tables("piece"):
        form = ptbl.string("form", choices=FORMS)
        spec, _ = _FORMS[form]
        ptbl.reject_unknown(["form", "start", "end", *spec])
        start = ptbl.number("start")
        end = ptbl.number("end")
        if end <= start:
            raise ptbl.error("end", f"must be greater than start ({start}), got {end}")
        params: dict[str, float] = {}
        for key, default in spec.items():
            params[key] = ptbl.number(key) if default is None else ptbl.number(key, default)
        if form == "sinusoid" and params["period"] == 0:
            raise ptbl.error("period", "must be non-zero")
        if form == "gaussian" and params["width"] == 0:
            raise ptbl.error("width", "must be non-zero")
        if pieces and not math.isclose(pieces[-1].end, start, abs_tol=1e-12):
            raise ptbl.error("start", f"must equal the previous piece's end ({pieces[-1].end}), got {start}")
        pieces.append(Piece(form, start, end, params))
    if not pieces:
        raise tbl.error("piece", "at least one [[schedule.piece]] is required")
    return Schedule(tuple(pieces), time_unit, delta_max, lo, hi, tbl.data.get("name", name) or name)


def load_schedule(path: str) -> Schedule:
    """Load a schedule from a TOML file holding a ``[schedule]`` table (a scenario file works)."""
    data = load_toml(path)
    if "schedule" not in data:
        raise ConfigError("no [schedule] table", source=path)
    return schedule_from_table(Table(data["schedule"], path, "schedule"), name=path)


def schedule_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Schedule:
    """Build a schedule from an already-parsed ``[schedule]`` mapping."""
    return schedule_from_table(Table(data, source, "schedule"))
