"""The paper's disturbance as a pure process: per period, nominal with probability ``T_t``, otherwise a
course deviation θ ~ N(0, σ²) clipped to ±clip, held for the whole period.

Mission time ``t`` starts at the first arming; period ``k`` covers ``[k P, (k+1) P)``. The draw for
period ``k`` depends only on ``(seed, k, T(k P), σ, clip)``: each period has its own random stream
(``SeedSequence([seed, STREAM, k])``) and always consumes one uniform and one normal, so changing the
schedule never shifts any other period's draw. θ is in radians, positive clockwise seen from above
(course over ground = heading + θ, compass convention).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

STREAM_DISTURBANCE = 0x64697374  # "dist": keeps this stream apart from the GPS-noise and fault streams


@dataclass(frozen=True, slots=True)
class DeviationSpec:
    """θ ~ N(0, sigma²) clipped to ±clip (radians)."""

    sigma_rad: float
    clip_rad: float


@dataclass(frozen=True, slots=True)
class PeriodDraw:
    """One disturbance period: its index, start (s of mission time), the true ``T`` and θ (rad)."""

    index: int
    start_s: float
    true_t: float
    theta_rad: float

    @property
    def deviated(self) -> bool:
        return self.theta_rad != 0.0


def draw_deviation(rng: np.random.Generator, true_t: float, spec: DeviationSpec) -> float:
    """One period's deviation (rad): 0.0 with probability ``true_t``, else a clipped Gaussian draw.

    Both variates are always drawn so the stream's consumption is independent of the outcome."""
    u = float(rng.random())
    z = float(rng.standard_normal())
    if u < true_t:
        return 0.0
    theta = min(max(z * spec.sigma_rad, -spec.clip_rad), spec.clip_rad)
    # an exact 0.0 would read as "nominal"; nudge it to the smallest representable deviation
    return theta if theta != 0.0 else math.copysign(5e-324, z)


def period_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, STREAM_DISTURBANCE, index])))


def draw_period(seed: int, index: int, period_s: float, true_t: float, spec: DeviationSpec) -> PeriodDraw:
    """The draw of period ``index`` (pure in its arguments)."""
    return PeriodDraw(index, index * period_s, true_t, draw_deviation(period_rng(seed, index), true_t, spec))


class DisturbanceProcess:
    """Current period's draw as a function of mission time; ``T`` comes from ``schedule(t_start)``.

    ``t_override`` in [0, 1] replaces the schedule by a constant (SIM_DIST_T_OVR); ``enabled`` False
    makes every period nominal while keeping ``TRUE_T`` reporting the schedule."""

    def __init__(
        self,
        seed: int,
        schedule: Callable[[float], float],
        period_s: float,
        spec: DeviationSpec,
        *,
        enabled: bool = True,
        t_override: float | None = None,
    ) -> None:
        self.seed = seed
        self.schedule = schedule
        self.period_s = period_s
        self.spec = spec
        self.enabled = enabled
        self.t_override = t_override
        self._current: PeriodDraw | None = None

    def true_t(self, t_s: float) -> float:
        if self.t_override is not None and 0.0 <= self.t_override <= 1.0:
            return self.t_override
        return float(self.schedule(max(t_s, 0.0)))

    def index_at(self, t_s: float) -> int:
        return max(0, int(math.floor(t_s / self.period_s + 1e-9)))

    def at(self, t_s: float) -> PeriodDraw:
        """The draw in force at mission time ``t_s`` (before arming pass 0: period 0's T, nominal)."""
        k = self.index_at(t_s)
        cur = self._current
        if cur is not None and cur.index == k:
            return cur
        t0 = k * self.period_s
        tt = self.true_t(t0)
        if self.enabled:
            cur = draw_period(self.seed, k, self.period_s, tt, self.spec)
        else:
            cur = PeriodDraw(k, t0, tt, 0.0)
        self._current = cur
        return cur

    def reconfigure(self, *, period_s: float | None = None, spec: DeviationSpec | None = None,
                    enabled: bool | None = None, t_override: float | None = None) -> None:
        """Change settings at run time (SIM_DIST_*); the current period is re-drawn from its own stream."""
        if period_s is not None and period_s > 0:
            self.period_s = period_s
        if spec is not None:
            self.spec = spec
        if enabled is not None:
            self.enabled = enabled
        self.t_override = t_override
        self._current = None
