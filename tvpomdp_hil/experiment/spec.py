"""What a sweep is made of: the paper's tables, planner names, and one :class:`RunSpec` per run.

A sweep is the product scenario × planner × seed. The paper's two tables name their scenarios
(:data:`TABLES`); a user's scenario file gets a section of its own, scored on the task metric of
its vehicle kind (waypoints followed for a USV, cost incurred for a rover). Seed ``k`` seeds both
the SITL (disturbance, GPS noise) and the controller's random stream, so every planner meets the
same draws for the same seed (common random numbers) and a lockstep run is a pure function of
its spec.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..controller import ESTIMATOR_FOR_PLANNER
from ..errors import ConfigError
from ..profiles import load_profile
from ..scenarios import load_scenario

PLANNERS: tuple[str, ...] = ("mpse", "dt-pomdp", "ta-despot", "ta-pbvi")
"""Every planner the harness knows, in the paper's row order."""

PLANNER_LABELS = {"mpse": "MPSE", "dt-pomdp": "DT-POMDP", "ta-despot": "TA-DESPOT", "ta-pbvi": "TA-PBVI",
                  "oracle": "oracle (true T_t)", "nominal": "nominal (T̂ = prior)", "autopilot-auto": "autopilot AUTO"}

AUTO_PLANNER = "autopilot-auto"
"""Not a planner of ours: the scenario's mission uploaded and flown in the autopilot's AUTO mode
(:mod:`tvpomdp_hil.automission`), under the same disturbance draws."""

REFERENCE_ROWS: tuple[str, ...] = ("oracle", "nominal", AUTO_PLANNER)
"""Labelled reference rows, selectable with ``--planners`` but not run by default: ``oracle`` (the MPSE
planner on the SITL's true ``T_t``), ``nominal`` (``T̂`` fixed at the prior) and the autopilot's AUTO."""

TABLES: dict[str, tuple[str, ...]] = {"usv": ("usv-s1", "usv-s2"), "rover": ("rover-s1", "rover-s2", "rover-s3")}
"""The paper's Table I (USV) and Table II (rover) and their scenarios, in column order."""

TASK_METRIC: dict[str, tuple[str, str]] = {"usv": ("waypoints_reached", "waypoints followed"),
                                            "rover": ("cost", "cost incurred")}
"""Per vehicle kind: the summary key of the task metric and its name in the paper's tables."""

PAPER: dict[tuple[str, str], tuple[float, float]] = {
    ("usv-s1", "mpse"): (0.166, 121), ("usv-s2", "mpse"): (0.228, 117),
    ("usv-s1", "dt-pomdp"): (0.195, 110), ("usv-s2", "dt-pomdp"): (0.259, 103),
    ("usv-s1", "ta-despot"): (0.142, 129), ("usv-s2", "ta-despot"): (0.270, 99),
    ("usv-s1", "ta-pbvi"): (0.161, 123), ("usv-s2", "ta-pbvi"): (0.296, 99),
    ("rover-s1", "mpse"): (0.097, -34), ("rover-s2", "mpse"): (0.142, -45), ("rover-s3", "mpse"): (0.182, -61),
    ("rover-s1", "dt-pomdp"): (0.115, -56), ("rover-s2", "dt-pomdp"): (0.186, -62),
    ("rover-s3", "dt-pomdp"): (0.304, -84),
    ("rover-s1", "ta-despot"): (0.072, -31), ("rover-s2", "ta-despot"): (0.237, -81),
    ("rover-s3", "ta-despot"): (0.395, -86),
    ("rover-s1", "ta-pbvi"): (0.100, -43), ("rover-s2", "ta-pbvi"): (0.275, -96),
    ("rover-s3", "ta-pbvi"): (0.417, -102),
}
"""The paper's (MAE, task metric) per (scenario, planner): DESIGN.md §3, Tables I and II."""

GRACE_S = 30.0
"""Extra wall time the launcher allows past a run's limit (the run stops itself at the limit)."""


@dataclass(frozen=True)
class RunSpec:
    """One mission of a sweep; JSON-ready (it crosses process and machine boundaries as a dict)."""

    run_id: str
    table: str  # "usv", "rover" or "user"
    scenario: str  # the scenario's name
    scenario_source: str  # its TOML path
    vehicle: str
    kind: str  # "usv" | "rover": which task metric scores it
    planner: str
    estimator: str
    seed: int
    duration_s: float
    wall_limit_s: float
    log_path: str
    planner_options: dict[str, Any] = field(default_factory=dict)
    scenario_toml: str = ""  # the scenario's and the vehicle profile's TOML text: a worker on another
    profile_toml: str = ""  # machine needs neither our paths nor our files
    retries: int = 1  # further attempts after a transient failure (see worker.execute)
    series: bool = True  # replay the log in the worker for the plots' series (about 15 % of a run's CPU)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunSpec:
        return cls(**d)


@dataclass(frozen=True)
class ScenarioEntry:
    """A scenario of the sweep and the table section it belongs to."""

    table: str
    name: str
    source: str
    vehicle: str
    kind: str
    duration_s: float
    profile_source: str


def scenario_entry(name_or_path: str, table: str) -> ScenarioEntry:
    sc = load_scenario(name_or_path)
    profile = load_profile(sc.vehicle)
    return ScenarioEntry(table, sc.name, str(Path(sc.source).resolve()), profile.name, profile.kind, sc.duration_s,
                         str(Path(profile.source).resolve()))


def select_scenarios(table: str | None, user_files: list[str]) -> list[ScenarioEntry]:
    """The paper's scenarios of ``table`` (``usv``, ``rover``, ``all`` or None), then ``user_files``.

    A ``user_files`` entry that names a paper scenario (``usv-s2``) joins that scenario's table;
    any other must be a scenario TOML file and gets a section of its own (table ``"user"``).
    """
    names: list[tuple[str, str]] = []
    if table is not None:
        if table not in (*TABLES, "all"):
            raise ConfigError(f"unknown table {table!r} (usv, rover or all)")
        for t in TABLES if table == "all" else (table,):
            names += [(t, n) for n in TABLES[t]]
    entries = [scenario_entry(n, t) for t, n in names]
    for arg in user_files:
        paper_table = next((t for t, ns in TABLES.items() if arg in ns), None)
        if paper_table is not None and not Path(arg).exists():  # a paper scenario by name: its own table
            entries.append(scenario_entry(arg, paper_table))
            continue
        if not Path(arg).is_file():
            raise ConfigError(f"--scenario {arg}: no such file (or one of {', '.join(n for ns in TABLES.values() for n in ns)})")
        entries.append(scenario_entry(arg, "user"))
    seen: set[str] = set()
    for e in entries:
        if e.name in seen:
            raise ConfigError(f"scenario name {e.name!r} appears twice in the sweep")
        seen.add(e.name)
    if not entries:
        raise ConfigError("nothing to run: give --table and/or --scenario")
    return entries


class WallClock(str):
    """``time.perf_counter`` as a planner's ``clock`` option that is also a string.

    A wall-time budget (``time_budget_s``) needs a clock; the options travel as JSON (specs, the
    log's settings metadata), so the clock is a ``str`` — logged as its name — that can be called.
    """

    def __new__(cls) -> WallClock:
        return super().__new__(cls, "time.perf_counter")

    def __call__(self) -> float:
        return time.perf_counter()

    def __deepcopy__(self, memo: dict[int, Any]) -> WallClock:
        return self

    def __reduce__(self) -> tuple[type, tuple[()]]:
        return (WallClock, ())


def with_clock(options: dict[str, Any] | None) -> dict[str, Any]:
    """``options`` plus ``clock`` when they set a wall-time budget (``time_budget_s``) and no clock."""
    out = dict(options or {})
    if out.get("time_budget_s") is not None and "clock" not in out:
        out["clock"] = WallClock()
    return out


def planner_status(name: str, options: dict[str, Any] | None = None) -> str | None:
    """``None`` if ``make_planner(name, **options)`` builds a planner here, else the reason it does not."""
    from ..planning import make_planner

    if name == AUTO_PLANNER:
        return None if not options else f"{AUTO_PLANNER} takes no options (got {sorted(options)})"

    try:
        make_planner(name, **with_clock(options))
    except (ValueError, TypeError, ImportError) as exc:
        return str(exc)
    return None


def choose_planners(requested: list[str] | None, options: dict[str, dict[str, Any]]) -> tuple[list[str], dict[str, str]]:
    """The planners to run and the ones skipped (name → reason).

    Explicit ``requested`` names are all run (an unavailable one fails its runs, each recorded with
    the error); without them every planner of :data:`PLANNERS` that builds here is run and the
    others are skipped with a note.
    """
    if requested:
        return list(dict.fromkeys(requested)), {}
    run, skipped = [], {}
    for name in PLANNERS:
        why = planner_status(name, options.get(name))
        if why is None:
            run.append(name)
        else:
            skipped[name] = why
    return run, skipped


def load_planner_options(path: str | None) -> dict[str, dict[str, Any]]:
    """``--planner-options FILE``: a TOML table per planner name, e.g. ``["ta-despot"] max_trials = 200``."""
    if not path:
        return {}
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"--planner-options {path}: {exc}") from exc
    for k, v in data.items():
        if not isinstance(v, dict):
            raise ConfigError(f"--planner-options {path}: {k!r} must be a table of options for planner {k!r}")
    return data


def default_wall_limit(duration_s: float) -> float:
    """A run may take at most its mission time in wall time plus two minutes (lockstep runs ~10-40x faster)."""
    return 120.0 + duration_s


def plan_runs(
    scenarios: list[ScenarioEntry],
    planners: list[str],
    seeds: list[int],
    out_dir: Path,
    *,
    duration_s: float | None = None,
    wall_limit_s: float | None = None,
    planner_options: dict[str, dict[str, Any]] | None = None,
    series: bool = True,
    retries: int = 1,
) -> list[RunSpec]:
    """Every scenario × planner × seed, in a fixed order; logs go to ``out_dir/logs/<run_id>.mcap``."""
    logs = out_dir.resolve() / "logs"
    specs = []
    for sc in scenarios:
        scenario_toml = Path(sc.source).read_text(encoding="utf-8")
        profile_toml = Path(sc.profile_source).read_text(encoding="utf-8")
        duration = float(duration_s or sc.duration_s)
        limit = float(wall_limit_s) if wall_limit_s else default_wall_limit(duration)
        if not (math.isfinite(limit) and limit > 0):
            raise ConfigError(f"wall-time limit must be > 0, got {limit}")
        for planner in planners:
            for seed in seeds:
                run_id = f"{sc.name}-{planner}-seed{seed}"
                specs.append(RunSpec(
                    run_id=run_id, table=sc.table, scenario=sc.name, scenario_source=sc.source, vehicle=sc.vehicle,
                    kind=sc.kind, planner=planner, seed=seed,
                    estimator="none" if planner == AUTO_PLANNER else ESTIMATOR_FOR_PLANNER.get(planner, "mpse"),
                    duration_s=duration, wall_limit_s=limit, log_path=str(logs / f"{run_id}.mcap"),
                    planner_options=dict((planner_options or {}).get(planner, {})),
                    scenario_toml=scenario_toml, profile_toml=profile_toml, series=series,
                    retries=retries,
                ))
    return specs


def options_json(options: dict[str, Any]) -> str:
    return json.dumps(options, sort_keys=True)
