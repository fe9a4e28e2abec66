"""Vehicle profiles: the paper's vehicles as data (TOML), loaded into typed objects.

The bundled profiles are package data (``tvpomdp_hil/data/vehicles/*.toml``, which the checkout's
``vehicles/`` links to), read through :mod:`importlib.resources` so an installed wheel finds them;
a user's own profile is a TOML file of the same shape, loaded by path.

A profile says what the vehicle can do (its discrete action set), how it senses (GPS σ and rate),
how it is disturbed (deviation σ and clip), how often the controller decides, what it is rewarded
for, and what the planner needs (cell size, discount, horizon, the ``Δmax`` prior). Every invalid
value is reported with the file, the dotted key and the value.

Actions are world-frame-free: a course *relative to the current mission leg* (the bearing from the
previous to the next waypoint, or the corridor axis) and a speed. For the USV the paper's
thrust × thrust-direction grid maps to speed through the steady state of quadratic hull drag,
``F = c v²``; for the rover the paper's steering grid is a course offset at the rover's speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib.resources import as_file, files
from pathlib import Path

import numpy as np

from .config import Table, load_toml
from .errors import ConfigError

#: the bundled profiles (a Traversable; a plain directory in every pip install)
VEHICLES_DIR = files("tvpomdp_hil") / "data" / "vehicles"

KINDS = ("usv", "rover")
FRAMES = ("boat", "rover")


@dataclass(frozen=True)
class Action:
    """One discrete action: a speed (m/s) along a course offset (rad) from the mission leg."""

    index: int
    speed_mps: float
    course_offset_rad: float
    label: str
    thrust_n: float | None = None


@dataclass(frozen=True)
class GpsSpec:
    sigma_m: float
    rate_hz: float


@dataclass(frozen=True)
class DisturbanceSpec:
    """With probability ``1 - T_t`` per period the course deviates by θ ~ N(0, σ²) clipped to ±clip."""

    sigma_rad: float
    clip_rad: float


@dataclass(frozen=True)
class DynamicsSpec:
    max_speed_mps: float
    mass_kg: float
    drag_n_s2_per_m2: float
    max_thrust_n: float
    yaw_rate_max_rad_s: float
    accel_time_constant_s: float


@dataclass(frozen=True)
class RewardSpec:
    """Paper rewards. USV: per waypoint in order within ``radius_m`` and at the goal. Rover: per step
    in the safe corridor, per step outside it, and on reaching the goal."""

    waypoint: float
    goal: float
    radius_m: float
    safe_step: float
    unsafe_step: float


@dataclass(frozen=True)
class PlannerSpec:
    cell_m: float
    discount: float
    horizon_steps: int
    delta_max: float
    extent_m: float


@dataclass(frozen=True)
class VehicleProfile:
    name: str
    kind: str
    frame: str
    description: str
    actions: tuple[Action, ...]
    dynamics: DynamicsSpec
    gps: GpsSpec
    disturbance: DisturbanceSpec
    decision_step_s: float
    setpoint_rate_hz: float
    reward: RewardSpec
    planner: PlannerSpec
    source: str

    @property
    def speeds(self) -> np.ndarray:
        return np.array([a.speed_mps for a in self.actions])

    @property
    def course_offsets(self) -> np.ndarray:
        return np.array([a.course_offset_rad for a in self.actions])

    @property
    def mav_type(self) -> int:
        """MAVLink MAV_TYPE the autopilot reports: SURFACE_BOAT 11 or GROUND_ROVER 10."""
        return 11 if self.frame == "boat" else 10


def _grid(tbl: Table, key: str) -> np.ndarray:
    lo, hi, step = tbl.numbers(key, length=3)
    if step <= 0:
        raise tbl.error(key, f"step must be > 0, got {step}")
    if hi < lo:
        raise tbl.error(key, f"max must be >= min, got {[lo, hi, step]}")
    span = (hi - lo) / step
    if not math.isfinite(span) or span > 1000:
        raise tbl.error(key, f"grid has more than 1000 values: {[lo, hi, step]}")
    n = int(round(span)) + 1
    if n > 1000:
        raise tbl.error(key, f"grid has {n} values; at most 1000 allowed")
    return lo + step * np.arange(n)


def _actions(kind: str, tbl: Table, dyn: DynamicsSpec) -> tuple[Action, ...]:
    out: list[Action] = []
    if kind == "usv":
        tbl.reject_unknown(["thrust_n", "direction_deg"])
        thrusts = _grid(tbl, "thrust_n")
        if thrusts.min() < 0:
            raise tbl.error("thrust_n", "thrust must be >= 0")
        dirs = _grid(tbl, "direction_deg")
        for f in thrusts:
            speed = min(math.sqrt(f / dyn.drag_n_s2_per_m2), dyn.max_speed_mps)
            for d in dirs:
                out.append(Action(len(out), speed, math.radians(d), f"thrust={f:g}N dir={d:+g}deg", float(f)))
    else:
        tbl.reject_unknown(["steering_deg", "speed_mps"])
        steer = _grid(tbl, "steering_deg")
        speed = tbl.number("speed_mps", lo=0.0, lo_open=True)
        if speed > dyn.max_speed_mps:
            raise tbl.error("speed_mps", f"exceeds dynamics.max_speed_mps ({dyn.max_speed_mps}), got {speed}")
        for d in steer:
            out.append(Action(len(out), speed, math.radians(d), f"steer={d:+g}deg"))
    return tuple(out)


def vehicle_names() -> list[str]:
    """Names of the bundled profiles (``turtlebot``, ``usv``)."""
    return sorted(q.name.removesuffix(".toml") for q in VEHICLES_DIR.iterdir() if q.name.endswith(".toml"))


def load_profile(name_or_path: str | Path) -> VehicleProfile:
    """Load a bundled profile by name (``usv``, ``turtlebot``) or a profile TOML by path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return profile_from_dict(load_toml(p), str(p))
    if str(name_or_path) not in vehicle_names():
        raise ConfigError(f"unknown vehicle {str(name_or_path)!r} (known: {', '.join(vehicle_names())})")
    with as_file(VEHICLES_DIR / f"{name_or_path}.toml") as bundled:
        return profile_from_dict(load_toml(bundled), str(bundled))


def profile_from_dict(data: dict, source: str) -> VehicleProfile:
    root = Table(data, source)
    root.reject_unknown(["vehicle", "actions", "dynamics", "gps", "disturbance", "decision", "reward", "planner"])
    v = root.table("vehicle")
    v.reject_unknown(["name", "kind", "frame", "description"])
    kind = v.string("kind", choices=KINDS)

    d = root.table("dynamics")
    d.reject_unknown(
        ["max_speed_mps", "mass_kg", "drag_n_s2_per_m2", "max_thrust_n", "yaw_rate_max_dps", "accel_time_constant_s"]
    )
    dyn = DynamicsSpec(
        max_speed_mps=d.number("max_speed_mps", lo=0.0, lo_open=True, hi=50.0),
        mass_kg=d.number("mass_kg", 1.0, lo=0.0, lo_open=True),
        drag_n_s2_per_m2=d.number("drag_n_s2_per_m2", 1.0, lo=0.0, lo_open=True),
        max_thrust_n=d.number("max_thrust_n", 0.0, lo=0.0),
        yaw_rate_max_rad_s=math.radians(d.number("yaw_rate_max_dps", 60.0, lo=0.0, lo_open=True)),
        accel_time_constant_s=d.number("accel_time_constant_s", 1.0, lo=0.0, lo_open=True),
    )
    g = root.table("gps")
    g.reject_unknown(["sigma_m", "rate_hz"])
    gps = GpsSpec(g.number("sigma_m", lo=0.0), g.number("rate_hz", lo=0.0, lo_open=True, hi=50.0))
    dist = root.table("disturbance")
    dist.reject_unknown(["sigma_deg", "clip_deg"])
    disturbance = DisturbanceSpec(
        math.radians(dist.number("sigma_deg", lo=0.0, lo_open=True, hi=90.0)),
        math.radians(dist.number("clip_deg", lo=0.0, lo_open=True, hi=90.0)),
    )
    dec = root.table("decision")
    dec.reject_unknown(["step_s", "setpoint_rate_hz"])
    step = dec.number("step_s", lo=0.0, lo_open=True, hi=600.0)
    sp_rate = dec.number("setpoint_rate_hz", 5.0, lo=1.0, hi=50.0)
    r = root.table("reward")
    r.reject_unknown(["waypoint", "goal", "radius_m", "safe_step", "unsafe_step"])
    reward = RewardSpec(
        waypoint=r.number("waypoint", 0.0),
        goal=r.number("goal", 0.0),
        radius_m=r.number("radius_m", lo=0.0, lo_open=True),
        safe_step=r.number("safe_step", 0.0),
        unsafe_step=r.number("unsafe_step", 0.0),
    )
    pl = root.table("planner")
    pl.reject_unknown(["cell_m", "discount", "horizon_steps", "delta_max", "extent_m"])
    planner = PlannerSpec(
        cell_m=pl.number("cell_m", lo=0.05, hi=100.0),
        discount=pl.number("discount", lo=0.0, hi=1.0),
        horizon_steps=pl.integer("horizon_steps", lo=1, hi=200),
        delta_max=pl.number("delta_max", lo=0.0, hi=1.0),
        extent_m=pl.number("extent_m", lo=1.0, hi=10000.0),
    )
    actions = _actions(kind, root.table("actions"), dyn)
    return VehicleProfile(
        name=v.string("name"),
        kind=kind,
        frame=v.string("frame", choices=FRAMES),
        description=v.string("description", ""),
        actions=actions,
        dynamics=dyn,
        gps=gps,
        disturbance=disturbance,
        decision_step_s=step,
        setpoint_rate_hz=sp_rate,
        reward=reward,
        planner=planner,
        source=source,
    )
