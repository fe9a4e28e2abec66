"""The autopilot's own position estimate (what GLOBAL_POSITION_INT / LOCAL_POSITION_NED report).

An EKF-like complementary filter: between fixes it dead-reckons with the IMU (the true
acceleration — the simulated IMU is perfect), at each usable fix it blends position with gain
``alpha`` and velocity with gain ``gamma``. An innovation gate (``gate_m``) rejects glitches; if
fixes stay outside it for ``reset_s`` the filter resets to GPS, as an EKF position reset would.
Less noisy than GPS (σ·sqrt(α/(2−α)) ≈ 0.23 σ at the defaults) but never the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class NavFilter:
    alpha: float = 0.1
    gamma: float = 0.2
    gate_m: float = 10.0
    reset_s: float = 5.0
    north_m: float = 0.0
    east_m: float = 0.0
    vn_mps: float = 0.0
    ve_mps: float = 0.0
    initialised: bool = False
    _gated_since_s: float | None = None

    def predict(self, dt: float, an: float, ae: float) -> None:
        """Dead-reckon ``dt`` seconds with acceleration (m/s², north/east)."""
        self.vn_mps += an * dt
        self.ve_mps += ae * dt
        self.north_m += self.vn_mps * dt
        self.east_m += self.ve_mps * dt

    def correct(self, t_s: float, north_m: float, east_m: float, vn: float, ve: float) -> None:
        """Fuse one usable fix taken at ``t_s``."""
        if not self.initialised:
            self.north_m, self.east_m, self.vn_mps, self.ve_mps = north_m, east_m, vn, ve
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
        self.vn_mps += self.gamma * (vn - self.vn_mps)
        self.ve_mps += self.gamma * (ve - self.ve_mps)
