"""One run of a sweep, in a process of its own: the lockstep SITL and the controller both in it
(``inproc``, the default) or the SITL as its child process over loopback TCP (``process``).

The transport is read from the environment variable :data:`TRANSPORT_ENV` (``inproc`` or
``process``; ``experiment --transport`` sets it for the local pool). Both give the same logs for
the same spec (tests/test_inproc.py); ``inproc`` hands the MAVLink bytes over in memory.

:func:`execute` is what a scheduler calls (a local pool thread or a Dask task): it starts
``python -m tvpomdp_hil.experiment.worker`` in a new process group, hands it the spec as JSON on
stdin and reads back one result row. The run stops itself at its wall-time limit (checked every
loop tick, the log closed cleanly); if it does not (a planner stuck inside one decision), the whole
process group — controller and SITL — is killed :data:`~.spec.GRACE_S` later. Any failure becomes
a row with ``status = "failed"`` and the error; nothing a run does can end the sweep.

The row also carries the run's plot series (``series``: decision times, ``T̂_t``, ``T_t`` and the
trajectories, from :func:`~tvpomdp_hil.replay.replay_log` of its own log, thinned), so plots need
no second pass over the logs and work when the logs stay on a remote worker.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .spec import GRACE_S, RunSpec, options_json

if TYPE_CHECKING:
    from ..profiles import VehicleProfile
    from ..scenarios import Scenario

ROW_PREFIX = "EXPERIMENT-ROW "
TRANSPORT_ENV = "TVPOMDP_EXPERIMENT_TRANSPORT"
TRANSPORTS = ("inproc", "process")
MAX_TRACK_POINTS = 1500

_live: set[subprocess.Popen[str]] = set()
_live_lock = threading.Lock()


class RunTimeout(Exception):
    """The run used up its wall-time limit."""


def base_row(spec: RunSpec) -> dict[str, Any]:
    return {
        "run_id": spec.run_id, "table": spec.table, "scenario": spec.scenario, "vehicle": spec.vehicle,
        "planner": spec.planner, "estimator": spec.estimator, "seed": spec.seed, "status": "failed",
        "end_reason": "", "error": "", "duration_limit_s": spec.duration_s, "wall_limit_s": spec.wall_limit_s,
        "wall_s": None, "log": spec.log_path, "planner_options": options_json(spec.planner_options),
        "scenario_source": spec.scenario_source,
    }


def failed_row(spec: RunSpec, error: str, wall_s: float | None = None) -> dict[str, Any]:
    return {**base_row(spec), "error": error, "wall_s": wall_s}


def _thin(points: list[tuple[float, float]], n: int = MAX_TRACK_POINTS) -> list[list[float]]:
    step = max(1, -(-len(points) // n))
    return [[round(x, 2), round(y, 2)] for x, y in points[::step]]


def _series_of(log_path: str) -> tuple[dict[str, Any], bool | None]:
    from ..replay import replay_log

    summary, s = replay_log(log_path)
    d = asdict(s)
    d["truth_xy"] = _thin(s.truth_xy)
    d["track_xy"] = _thin(s.track_xy)
    return d, summary.get("matches_logged_summary")


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Fly one mission of the sweep here (the SITL in this process or as its child, :func:`transport_choice`);
    never raises."""
    t0 = time.monotonic()
    row = base_row(spec)
    try:
        row.update(_fly(spec, t0))
        row["status"] = "ok"
        if not spec.series:
            row["wall_s"] = time.monotonic() - t0
            return row
        try:
            row["series"], row["replay_matches"] = _series_of(spec.log_path)
        except Exception as exc:  # the run's figures stand; only the plots lack it
            row["replay_matches"] = None
            row["error"] = f"replay failed: {type(exc).__name__}: {exc}"
    except Exception as exc:
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=8)
    row["wall_s"] = time.monotonic() - t0
    return row


def _fly(spec: RunSpec, t0: float) -> dict[str, Any]:
    from ..errors import ConfigError
    from ..profiles import load_profile
    from ..scenarios import load_scenario
    from .spec import planner_status

    why = planner_status(spec.planner, spec.planner_options)
    if why is not None:  # before any process starts
        raise ConfigError(f"planner {spec.planner!r} is not available: {why}")
    with tempfile.TemporaryDirectory(prefix="tvpomdp-run-") as tmp:
        scenario_path, profile_path = Path(tmp) / "scenario.toml", Path(tmp) / "vehicle.toml"
        scenario_path.write_text(spec.scenario_toml, encoding="utf-8")
        profile_path.write_text(spec.profile_toml, encoding="utf-8")
        return _fly_files(spec, t0, load_scenario(scenario_path), load_profile(profile_path))


def transport_choice() -> str:
    """``inproc`` or ``process`` from :data:`TRANSPORT_ENV` (default ``inproc``); ConfigError if unknown."""
    from ..errors import ConfigError

    value = os.environ.get(TRANSPORT_ENV, "inproc").strip() or "inproc"
    if value not in TRANSPORTS:
        raise ConfigError(f"{TRANSPORT_ENV}={value!r}: must be one of {', '.join(TRANSPORTS)}")
    return value


def _sitl(sitl_args: list[str], transport: str, run_id: str) -> Any:
    if transport == "inproc":
        from sitl.cli import InprocSitl

        return InprocSitl(sitl_args, name=f"run-{os.getpid()}-{abs(hash(run_id)) % 10**8}")
    from sitl.testing import SitlProcess

    return SitlProcess(sitl_args)


def _fly_files(spec: RunSpec, t0: float, scenario: Scenario, profile: VehicleProfile) -> dict[str, Any]:
    from ..controller import BrainSettings
    from ..session import RunOptions, run_mission
    from .spec import AUTO_PLANNER, with_clock

    settings = BrainSettings(planner=spec.planner, estimator=spec.estimator,
                             planner_options=with_clock(spec.planner_options), seed=spec.seed)
    deadline = t0 + spec.wall_limit_s

    def tick(_t: float, _c: object) -> None:
        if time.monotonic() > deadline:
            raise RunTimeout(f"wall-time limit ({spec.wall_limit_s:g} s) reached at mission time {_t:.0f} s")

    Path(spec.log_path).parent.mkdir(parents=True, exist_ok=True)
    sitl_args = ["--vehicle", profile.source, "--scenario", scenario.source, "--seed", str(spec.seed),
                 "--lockstep", "--max-wall-s", str(spec.wall_limit_s + GRACE_S)]
    transport = transport_choice()
    with _sitl(sitl_args, transport, spec.run_id) as sitl:
        options = RunOptions(connect_url=sitl.url if transport == "inproc" else sitl.tcp_url, duration_s=spec.duration_s, brain=settings, lockstep=True,
                             log_path=Path(spec.log_path), scenario=scenario.name,
                             extra_metadata={"experiment_run": spec.run_id})
        if spec.planner == AUTO_PLANNER:  # the autopilot flies the mission itself (no brain runs)
            from ..automission import run_auto_mission

            result = run_auto_mission(profile, scenario.mission, options, on_tick=tick)
        else:
            result = run_mission(profile, scenario.mission, options, on_tick=tick)
    return {**result.summary, "end_reason": result.end_reason, "log": result.log_path or spec.log_path}


# ------------------------------------------------------------------ launcher side


NOT_RETRIED = ("ConfigError", "RunTimeout", "killed")
"""Failures a second attempt cannot fix (a bad name or option) or that already used the run's limit."""


def execute(spec_dict: dict[str, Any], python: str | None = None) -> dict[str, Any]:
    """Run one spec (up to ``1 + spec.retries`` attempts) and return its row, with ``attempts``.

    A lockstep run is a pure function of its spec, so a retry after a transient failure (a step
    reply late on an overloaded machine, a worker that died) gives the same figures a first
    attempt would have; configuration errors and wall-time overruns are not retried.
    """
    spec = RunSpec.from_dict(spec_dict)
    attempt = 0
    while True:
        attempt += 1
        row = _attempt(spec, python)
        row["attempts"] = attempt
        if row["status"] == "ok" or attempt > spec.retries or str(row.get("error", "")).startswith(NOT_RETRIED):
            return row


def _attempt(spec: RunSpec, python: str | None) -> dict[str, Any]:
    """One attempt in its own process group; kills the group on any way out."""
    t0 = time.monotonic()
    cmd = [python or sys.executable, "-m", "tvpomdp_hil.experiment.worker"]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "PYTHONHASHSEED": "0"})
    with _live_lock:
        _live.add(proc)
    try:
        try:
            out, err = proc.communicate(json.dumps(spec.to_dict()), timeout=spec.wall_limit_s + GRACE_S)
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            proc.communicate()
            return failed_row(spec, f"killed: no result within the wall-time limit ({spec.wall_limit_s:g} s) "
                                    f"+ {GRACE_S:g} s", time.monotonic() - t0)
        for line in reversed(out.splitlines()):
            if line.startswith(ROW_PREFIX):
                return json.loads(line[len(ROW_PREFIX):])
        _kill_group(proc)  # a crashed worker may leave its SITL behind (it pins the group id)
        tail = (err or "").strip().splitlines()[-5:]
        return failed_row(spec, f"worker exited {proc.returncode} without a result: " + " | ".join(tail),
                          time.monotonic() - t0)
    finally:
        if proc.poll() is None:
            _kill_group(proc)
        with _live_lock:
            _live.discard(proc)


def _kill_group(proc: subprocess.Popen[str]) -> None:
    """SIGKILL the run's process group (the worker and its SITL), by the worker's own pid."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    if proc.poll() is None:
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass


def kill_all_live() -> None:
    """Kill every run this process has started and not yet collected (Ctrl-C of the sweep)."""
    with _live_lock:
        procs = list(_live)
    for p in procs:
        if p.poll() is None:
            _kill_group(p)


def main() -> int:
    spec = RunSpec.from_dict(json.loads(sys.stdin.read()))
    row = run_one(spec)
    sys.stdout.write(ROW_PREFIX + json.dumps(row, default=str) + "\n")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
