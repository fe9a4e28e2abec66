"""The simulated vehicle without any wire: physics + disturbance + GPS + the autopilot's estimate +
the autopilot, advanced one fixed tick of simulated time at a time.

Simulated time is an integer count of microseconds since power-on (:attr:`VehicleSim.now_us`). Each
tick (20 ms, the Rover loop rate) the physics integrates the previous actuation under the current
disturbance, the IMU-driven estimate is propagated, a GPS fix is taken when one is due, and the
autopilot computes the next actuation. Randomness comes from independent streams derived from the
seed (disturbance per period, GPS noise), so same seed + same inputs → the same trajectory, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tvpomdp_hil.profiles import VehicleProfile
from tvpomdp_hil.scenarios import Home, Scenario

from .autopilot import Autopilot, BootTimeline, NavEstimate, VehicleLimits
from .disturbance import DeviationSpec, DisturbanceProcess, PeriodDraw
from .geo import LocalFrame
from .gps import GpsFaults, GpsFix, sample_fix
from .navfilter import NavFilter
from .params import ParamStore, make_param_store
from .physics import Actuation, BoatParams, Environment, RoverParams, VehicleState, boat_step, rover_step

TICK_US = 20_000
STREAM_GPS = 0x67707331  # "gps1"

GPS_KEYS = {
    "SIM_GPS1_ENABLE", "SIM_GPS_DROP_T", "SIM_GPS_DROP_D", "SIM_GPS_DROP_TYP", "SIM_GPS_GLT_T", "SIM_GPS_GLT_D",
    "SIM_GPS_GLT_N", "SIM_GPS_GLT_E", "SIM_GPS1_GLTCH_X", "SIM_GPS1_GLTCH_Y", "SIM_GPS_BAD_T", "SIM_GPS_BAD_D",
    "SIM_GPS_BAD_KIND", "SIM_GPS_BAD_PCT",
}
DIST_KEYS = {"SIM_DIST_ENABLE", "SIM_DIST_PERIOD", "SIM_DIST_SIGMA", "SIM_DIST_CLIP", "SIM_DIST_T_OVR"}


def vehicle_defaults(profile: VehicleProfile, scenario: Scenario) -> dict[str, float]:
    """Parameter values this vehicle ships with (as a vehicle's own defaults file would set them)."""
    sigma = scenario.gps_sigma_m if scenario.gps_sigma_m is not None else profile.gps.sigma_m
    rate = scenario.gps_rate_hz if scenario.gps_rate_hz is not None else profile.gps.rate_hz
    period = scenario.disturbance_period_s if scenario.disturbance_period_s is not None else profile.decision_step_s
    vmax = profile.dynamics.max_speed_mps
    d = {
        "WP_SPEED": vmax,
        "CRUISE_SPEED": vmax,
        "SIM_GPS1_HZ": round(rate),
        "SIM_GPS1_HSIGMA": sigma,
        # velocity noise equal to differencing two fixes 1 s apart: as informative as the positions
        "SIM_GPS1_VERR_X": sigma * math.sqrt(2.0),
        "SIM_GPS1_VERR_Y": sigma * math.sqrt(2.0),
        "SIM_DIST_PERIOD": period,
        "SIM_DIST_SIGMA": math.degrees(profile.disturbance.sigma_rad),
        "SIM_DIST_CLIP": math.degrees(profile.disturbance.clip_rad),
    }
    if profile.frame == "rover":
        d["WP_RADIUS"] = 1.0
    return d


@dataclass(frozen=True)
class ExtraFaultWindows:
    """Fault windows beyond the one each SIM_* parameter set describes (repeated CLI flags)."""

    gps_drops: tuple[tuple[float, float, bool], ...] = ()
    gps_glitches: tuple[tuple[float, float, float, float], ...] = ()
    gps_bads: tuple[tuple[float, float, int], ...] = ()
    outages: tuple[tuple[float, float], ...] = ()


@dataclass
class SimConfig:
    profile: VehicleProfile
    scenario: Scenario
    seed: int = 0
    home: Home | None = None
    boot: BootTimeline = field(default_factory=BootTimeline)
    param_overrides: dict[str, float] = field(default_factory=dict)
    extra_faults: ExtraFaultWindows = field(default_factory=ExtraFaultWindows)


class VehicleSim:
    """Everything below the MAVLink layer. Read state; call :meth:`tick`."""

    def __init__(self, cfg: SimConfig) -> None:
        prof, scen = cfg.profile, cfg.scenario
        self.cfg = cfg
        self.is_boat = prof.frame == "boat"
        overrides = vehicle_defaults(prof, scen)
        overrides.update(cfg.param_overrides)
        self.params: ParamStore = make_param_store(prof.frame, overrides)
        home = cfg.home or scen.home
        self.home_geo = home
        self.frame = LocalFrame(home.lat_deg, home.lon_deg, home.alt_m)
        dyn = prof.dynamics
        self.boat_params = BoatParams(dyn.mass_kg, dyn.drag_n_s2_per_m2, max(dyn.max_thrust_n, 1e-6), dyn.yaw_rate_max_rad_s)
        self.rover_params = RoverParams(dyn.max_speed_mps, dyn.yaw_rate_max_rad_s, dyn.accel_time_constant_s)
        limits = VehicleLimits(
            self.is_boat, dyn.max_speed_mps, dyn.yaw_rate_max_rad_s, dyn.mass_kg, dyn.drag_n_s2_per_m2,
            max(dyn.max_thrust_n, 1e-6),
        )
        self.state = VehicleState(yaw_rad=math.radians(home.heading_deg) % (2 * math.pi))
        self.autopilot = Autopilot(self.params, limits, cfg.boot)
        self.disturbance = DisturbanceProcess(cfg.seed, scen.schedule, 10.0, DeviationSpec(0.1, 0.1))
        self.gps_rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([cfg.seed, STREAM_GPS])))
        self.nav = NavFilter()
        self.now_us = 0
        self.actuation = Actuation()
        self.fix: GpsFix | None = None  # latest fix (None before the receiver has one)
        self.fix_seq = 0  # increments with every fix produced
        self._next_fix_us = int(cfg.boot.gps_fix_s * 1e6)
        self._last_fix_time_us = 0
        self.period: PeriodDraw | None = None  # current disturbance period (None before arming)
        self.period_seq = 0  # increments at each period start
        self.gps_faults = GpsFaults()
        self._apply_dist_params()
        self._apply_gps_params()
        self.params.subscribe(self._on_param)

    # ------------------------------------------------------------------ parameters
    def _on_param(self, name: str, _value: float) -> None:
        if name in DIST_KEYS:
            self._apply_dist_params()
        elif name in GPS_KEYS:
            self._apply_gps_params()

    def _apply_dist_params(self) -> None:
        p = self.params
        ovr = p["SIM_DIST_T_OVR"]
        self.disturbance.reconfigure(
            period_s=p["SIM_DIST_PERIOD"],
            spec=DeviationSpec(math.radians(max(p["SIM_DIST_SIGMA"], 0.0)), math.radians(max(p["SIM_DIST_CLIP"], 0.0))),
            enabled=p["SIM_DIST_ENABLE"] != 0,
            t_override=ovr if 0.0 <= ovr <= 1.0 else None,
        )

    def _apply_gps_params(self) -> None:
        p = self.params
        x = self.cfg.extra_faults
        self.gps_faults = GpsFaults(
            enabled=p["SIM_GPS1_ENABLE"] != 0,
            drops=((p["SIM_GPS_DROP_T"], p["SIM_GPS_DROP_D"], p["SIM_GPS_DROP_TYP"] == 1), *x.gps_drops),
            glitches=((p["SIM_GPS_GLT_T"], p["SIM_GPS_GLT_D"], p["SIM_GPS_GLT_N"], p["SIM_GPS_GLT_E"]), *x.gps_glitches),
            bads=((p["SIM_GPS_BAD_T"], p["SIM_GPS_BAD_D"], int(p["SIM_GPS_BAD_KIND"])), *x.gps_bads),
            glitch_lat_deg=p["SIM_GPS1_GLTCH_X"], glitch_lon_deg=p["SIM_GPS1_GLTCH_Y"],
            bad_kind=int(p["SIM_GPS_BAD_KIND"]), bad_pct=p["SIM_GPS_BAD_PCT"],
        )

    # ------------------------------------------------------------------ views
    @property
    def now_s(self) -> float:
        return self.now_us * 1e-6

    def mission_time_s(self) -> float | None:
        return self.autopilot.mission_time_s()

    def true_t(self) -> float:
        mt = self.mission_time_s()
        return self.disturbance.true_t(0.0 if mt is None else self.disturbance.index_at(mt) * self.disturbance.period_s)

    def true_deviation_rad(self) -> float:
        return 0.0 if self.period is None else self.period.theta_rad

    def estimate(self) -> NavEstimate:
        s, n = self.state, self.nav
        if not n.initialised:
            return NavEstimate(0.0, 0.0, 0.0, 0.0, s.yaw_rad, s.speed_mps)
        return NavEstimate(n.north_m, n.east_m, n.vn_mps, n.ve_mps, s.yaw_rad, s.speed_mps)

    def environment(self) -> Environment:
        theta = self.true_deviation_rad()
        if self.is_boat and self.autopilot.armed and self.params["SIM_TIDE_SPEED"] > 0:
            d = math.radians(self.params["SIM_TIDE_DIR"])
            v = self.params["SIM_TIDE_SPEED"]
            return Environment(theta, v * math.cos(d), v * math.sin(d))
        return Environment(theta) if theta else _CALM

    # ------------------------------------------------------------------ the tick
    def tick(self) -> None:
        """Advance simulated time by one tick (20 ms)."""
        dt = TICK_US * 1e-6
        self._update_period()
        if self.is_boat:
            new = boat_step(self.state, self.actuation, self.environment(), self.boat_params, dt)
        else:
            new = rover_step(self.state, self.actuation, self.environment(), self.rover_params, dt)
        self.state = new
        if self.nav.initialised:
            self.nav.predict(dt, new.speed_mps * math.cos(new.yaw_rad), new.speed_mps * math.sin(new.yaw_rad))
        self.now_us += TICK_US
        if self.now_us >= self._next_fix_us:
            self._take_fix()
        self.actuation = self.autopilot.update(self.now_s, self.estimate())

    def _update_period(self) -> None:
        mt = self.mission_time_s()
        if mt is None:
            return
        draw = self.disturbance.at(mt)
        if self.period is None or draw.index != self.period.index:
            self.period_seq += 1
        self.period = draw

    def _take_fix(self) -> None:
        p = self.params
        hz = max(1.0, min(50.0, p["SIM_GPS1_HZ"]))
        interval = int(round(1e6 / hz))
        self._next_fix_us += interval
        if self._next_fix_us <= self.now_us:
            self._next_fix_us = self.now_us + interval
        s = self.state
        verr = math.hypot(p["SIM_GPS1_VERR_X"], p["SIM_GPS1_VERR_Y"]) / math.sqrt(2.0)
        fix = sample_fix(
            self.gps_rng, self.now_us, s.north_m, s.east_m, 0.0, s.vn_mps, s.ve_mps, self.frame,
            max(p["SIM_GPS1_HSIGMA"], 0.0), verr, self.gps_faults, self._last_fix_time_us,
        )
        self._last_fix_time_us = fix.time_us
        self.fix = fix
        self.fix_seq += 1
        ap = self.autopilot
        ap.gps_fix_ok = fix.fix_type >= 3
        if fix.usable:
            self.nav.correct(self.now_s, fix.north_m, fix.east_m, fix.vn_mps, fix.ve_mps)


_CALM = Environment()
