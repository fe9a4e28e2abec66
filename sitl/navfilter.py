"""The autopilot's own position estimate (what GLOBAL_POSITION_INT / LOCAL_POSITION_NED report).

An EKF-like complementary filter. Between fixes it dead-reckons with what the autopilot itself
measures — the heading (compass) and the speed along the hull (water-speed sensor / wheel odometry)
— plus a learned drift velocity (current, slip). At each usable fix it blends position with gain
``alpha`` and learns the drift from the GPS velocity with gain ``gamma``. A course deviation is
therefore only seen through GPS, as on the real vehicle: the estimate follows it with a lag of a
few seconds (position) and ~``1/(gamma × fix rate)`` seconds (velocity). An innovation gate
(``gate_m``) rejects glitches; if fixes stay outside it for ``reset_s`` the filter resets to GPS,
as an EKF position reset would. Less noisy than GPS (≈ 0.23 σ at the defaults) but never the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class NavFilter:
    alpha: float = 0.1
    gamma: float = 0.003
    gate_m: float = 10.0
    reset_s: float = 5.0
    north_m: float = 0.0
    east_m: float = 0.0
    vn_mps: float = 0.0
    ve_mps: float = 0.0
    drift_n_mps: float = 0.0
    drift_e_mps: float = 0.0
    initialised: bool = False
    _gated_since_s: float | None = None

    def predict(self, dt: float, body_vn: float, body_ve: float) -> None:
        """Dead-reckon ``dt`` seconds with the vehicle's own velocity along its heading (m/s)."""
        self.vn_mps = body_vn + self.drift_n_mps
        self.ve_mps = body_ve + self.drift_e_mps
        self.north_m += self.vn_mps * dt
        self.east_m += self.ve_mps * dt

    def correct(self, t_s: float, north_m: float, east_m: float, vn: float, ve: float) -> None:
        """Fuse one usable fix taken at ``t_s`` (position m, velocity m/s)."""
        if not self.initialised:
            self.north_m, self.east_m = north_m, east_m
            self.initialised = True
            return
        dn, de = north_m - self.north_m, east_m - self.east_m
        if math.hypot(dn, de) > self.gate_m:
            if self._gated_since_s is None:
                self._gated_since_s = t_s
            if t_s - self._gated_since_s < self.reset_s:
                return
            self.north_m, self.east_m = north_m, east_m  # position reset
            self._gated_since_s = None
            return
        self._gated_since_s = None
        self.north_m += self.alpha * dn
        self.east_m += self.alpha * de
        self.drift_n_mps += self.gamma * (vn - self.vn_mps)
        self.drift_e_mps += self.gamma * (ve - self.ve_mps)
