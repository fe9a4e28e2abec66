"""One mission run, assembled from names and paths: link, vehicle, log, brain, controller.

This is what ``tvpomdp-hil run`` and ``demo`` (and the experiment harness) call; each CLI verb is a
thin shell over :func:`run_mission`. The log is self-describing: its metadata carries the vehicle
profile's TOML text, the mission geometry and the run's settings, so ``replay`` needs nothing else.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from . import __version__
from .controller import BrainSettings, MissionBrain, MissionController, RunResult
from .errors import ConfigError
from .mav.link import connect
from .mav.vehicle import Vehicle
from .mcaplog.writer import LogWriter
from .metrics import mission_from_metadata, mission_to_metadata
from .missionfiles import load_mission_file
from .missions import Mission
from .profiles import VehicleProfile

DEFAULT_LOG_DIR = Path("logs")


@dataclass(frozen=True)
class RunOptions:
    """Everything a run needs besides the vehicle profile and the mission."""

    connect_url: str
    duration_s: float
    brain: BrainSettings = field(default_factory=BrainSettings)
    lockstep: bool = False
    speedup: float = 1.0
    truth: bool = True
    gcs_sysid: int = 255
    signing_key: bytes | None = None
    log_path: Path | None = None
    scenario: str = ""
    mission_file: str | None = None
    wait_timeout_s: float = 60.0
    extra_metadata: dict[str, Any] = field(default_factory=dict)
    #: extra record sinks ``sink(record, t_ns)`` (:mod:`tvpomdp_hil.records`), e.g. the live view
    #: (:class:`~tvpomdp_hil.live.LiveView`)
    sinks: tuple[Callable[[Any, int], None], ...] = ()


def default_log_path(vehicle: str, scenario: str, planner: str, seed: int, directory: Path = DEFAULT_LOG_DIR) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
    parts = [stamp, vehicle, scenario or "mission", planner, f"seed{seed}"]
    return directory / ("-".join(p for p in parts if p) + ".mcap")


def run_mission(
    profile: VehicleProfile,
    mission: Mission,
    options: RunOptions,
    *,
    on_tick: Callable[[float, MissionController], None] | None = None,
    on_ready: Callable[[dict[str, Any]], None] | None = None,
) -> RunResult:
    """Connect, fly the mission under the MPSE (or a baseline) planner, log it; return the metrics.

    ``on_ready(safety_summary)`` is called after the vehicle, GPS and home are confirmed and before
    arming; raising from it (e.g. the operator declined) aborts before anything moves.
    """
    s = options.brain
    log_path = options.log_path or default_log_path(profile.name, options.scenario, s.planner, s.seed)
    profile_text = Path(profile.source).read_text(encoding="utf-8") if Path(profile.source).exists() else ""
    metadata = {
        "vehicle": profile.name,
        "scenario": options.scenario,
        "planner": s.planner,
        "estimator": s.estimator_name,
        "seed": s.seed,
        "connect": options.connect_url,
        "lockstep": options.lockstep,
        "speedup": options.speedup,
        "duration_limit_s": options.duration_s,
        "started_utc": datetime.now(UTC).isoformat(),
        "tvpomdp_hil": __version__,
        "profile_toml": profile_text,
        "profile_source": profile.source,
        "settings": json.dumps(asdict(s)),
        "mission_file": options.mission_file or "",
        # a built-in mission is known before connecting: a run killed during set-up still replays
        # (a mission file, relative to home, is written once home is known)
        **({} if options.mission_file else {"mission": mission_to_metadata(mission)}),
        **options.extra_metadata,
    }
    # the brain first: a mission its planner cannot fly is refused before any link or log is opened,
    # and the planner's set-up (numba's kernels, ~0.5 s, ~10 s on a fresh install) falls before the
    # log exists, not as a silent gap at the start of it
    brain = MissionBrain(profile, mission, s)
    link = connect(options.connect_url, source_system=options.gcs_sysid, signing_key=options.signing_key,
                   tcp_retries=20)
    k = max(1.0, float(options.speedup)) if not options.lockstep else 1.0
    t_start = time.monotonic()

    def vehicle_clock() -> float:  # vehicle seconds when the SITL runs K times faster than the wall
        return (time.monotonic() - t_start) * k

    # the vehicle's timers run on vehicle time, but a command's round trip is wall time: at K times
    # real time a 3 s ACK timeout would be 3/K s of wall time, too short for a slow radio link
    vehicle = Vehicle(link, clock=vehicle_clock, lockstep=options.lockstep,
                      command_timeout_s=3.0 * k, command_retry_s=1.0 * k)
    try:
        log = LogWriter(log_path, metadata=metadata)
    except Exception:
        link.close()
        raise
    controller = MissionController(
        vehicle, brain, log, duration_s=options.duration_s, lockstep=options.lockstep, on_tick=on_tick,
        on_ready=on_ready, truth=options.truth,
        mission_loader=(lambda origin: load_mission_file(options.mission_file, origin)) if options.mission_file else None, wait_timeout_s=options.wait_timeout_s, log_path=str(log_path),
        sinks=options.sinks,
    )
    try:
        return controller.run()
    finally:
        vehicle.close()


def parse_signing_key(value: str | None) -> bytes | None:
    """``--signing-key FILE``: 32 raw bytes, 64 hex characters, or a passphrase (sha256, as MAVProxy)."""
    if not value:
        return None
    try:
        from .signing import load_signing_key
    except ImportError:  # pragma: no cover - signing module not built
        raise ConfigError("signing is not available in this build") from None
    return load_signing_key(value)


__all__ = ["RunOptions", "default_log_path", "mission_from_metadata", "mission_to_metadata",
           "run_mission"]
