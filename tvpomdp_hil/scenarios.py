"""Scenarios as data: the schedule of ``T_t`` plus GPS noise, disturbance period, home and mission.

The paper's five (``usv-s1``, ``usv-s2``, ``rover-s1``, ``rover-s2``, ``rover-s3``) ship as package
data (``tvpomdp_hil/data/scenarios/*.toml``, which the checkout's ``scenarios/`` links to), read
through :mod:`importlib.resources` so an installed wheel finds them; a user's own is a TOML file of
the same shape, loaded by path. Both the SITL (which
realises the disturbance) and the controller's offline tools read them; the controller's estimators
never see the schedule, only its ``delta_max``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.resources import as_file, files
from pathlib import Path

from .config import Table, load_toml
from .errors import ConfigError
from .missions import Mission, mission_from_table
from .schedules import Schedule, schedule_from_table

#: the bundled scenarios (a Traversable; a plain directory in every pip install)
SCENARIOS_DIR = files("tvpomdp_hil") / "data" / "scenarios"


@dataclass(frozen=True)
class Home:
    lat_deg: float
    lon_deg: float
    alt_m: float
    heading_deg: float


@dataclass(frozen=True)
class Scenario:
    name: str
    vehicle: str
    description: str
    schedule: Schedule
    disturbance_period_s: float | None  # None: the vehicle's decision step
    gps_sigma_m: float | None  # None: the vehicle profile's
    gps_rate_hz: float | None
    home: Home
    mission: Mission
    duration_s: float  # mission time limit; the schedule is defined over it
    source: str


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a bundled scenario by name or a scenario TOML by path; errors name file, key and value."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return scenario_from_dict(load_toml(p), str(p))
    if str(name_or_path) not in scenario_names():
        raise ConfigError(f"unknown scenario {str(name_or_path)!r} (known: {', '.join(scenario_names())})")
    with as_file(SCENARIOS_DIR / f"{name_or_path}.toml") as bundled:
        return scenario_from_dict(load_toml(bundled), str(bundled))


def scenario_names() -> list[str]:
    """Names of the bundled scenarios (``rover-s1`` ... ``usv-s2``)."""
    return sorted(q.name.removesuffix(".toml") for q in SCENARIOS_DIR.iterdir() if q.name.endswith(".toml"))


def scenario_from_dict(data: dict, source: str) -> Scenario:
    root = Table(data, source)
    root.reject_unknown(["scenario", "schedule", "disturbance", "gps", "home", "mission"])
    s = root.table("scenario")
    s.reject_unknown(["name", "vehicle", "description", "duration_s"])
    name = s.string("name")
    d = root.table("disturbance", {})
    d.reject_unknown(["period_s"])
    g = root.table("gps", {})
    g.reject_unknown(["sigma_m", "rate_hz"])
    h = root.table("home", {})
    h.reject_unknown(["lat", "lon", "alt_m", "heading_deg"])
    home = Home(
        h.number("lat", -35.363261, lo=-90.0, hi=90.0),
        h.number("lon", 149.165230, lo=-180.0, hi=180.0),
        h.number("alt_m", 584.0),
        h.number("heading_deg", 0.0, lo=-360.0, hi=360.0),
    )
    return Scenario(
        name=name,
        vehicle=s.string("vehicle"),
        description=s.string("description", ""),
        schedule=schedule_from_table(root.table("schedule"), name=name),
        disturbance_period_s=d.number("period_s", lo=0.1, hi=3600.0) if d.has("period_s") else None,
        gps_sigma_m=g.number("sigma_m", lo=0.0) if g.has("sigma_m") else None,
        gps_rate_hz=g.number("rate_hz", lo=0.1, hi=50.0) if g.has("rate_hz") else None,
        home=home,
        mission=mission_from_table(root.table("mission")),
        duration_s=s.number("duration_s", lo=1.0, hi=1e6),
        source=source,
    )
