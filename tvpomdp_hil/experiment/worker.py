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
    """One attempt in its own process group; kills the group on any way out.

    In-process runs (the default transport) fork from a server that has imported the controller,
    the planners and the SITL once (:data:`PRELOAD`; ~1.9 s of CPU per run otherwise); a run that
    names its ``python``, the ``process`` transport, or a host that cannot fork such a server
    (a daemonic Dask worker) starts a fresh interpreter.
    """
    if python is None and os.name == "posix" and transport_choice() == "inproc":
        try:
            return _attempt_forked(spec)
        except _NoForkServer:
            pass
    return _attempt_spawned(spec, python)


PRELOAD = ("tvpomdp_hil.session", "tvpomdp_hil.controller", "tvpomdp_hil.automission", "tvpomdp_hil.replay",
           "tvpomdp_hil.planning", "sitl.cli", "sitl.server")
"""Imported once by the fork server, so each forked run starts with them loaded."""

_fork_lock = threading.Lock()
_fork_ctx: Any = None


class _NoForkServer(Exception):
    """This process cannot start forked runs (use a fresh interpreter)."""


def _fork_context() -> Any:
    """The forkserver context, its server started with ``PYTHONHASHSEED=0`` as the spawned workers get."""
    global _fork_ctx
    import multiprocessing
    from multiprocessing import forkserver

    with _fork_lock:
        if _fork_ctx is not None:
            return _fork_ctx
        if multiprocessing.current_process().daemon:
            raise _NoForkServer("a daemonic process cannot have children")
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
        saved = os.environ.get("PYTHONHASHSEED")
        os.environ["PYTHONHASHSEED"] = "0"  # hashing is fixed when the server's interpreter starts
        try:
            forkserver.ensure_running()
        except Exception as exc:
            raise _NoForkServer(str(exc)) from exc
        finally:
            if saved is None:
                os.environ.pop("PYTHONHASHSEED", None)
            else:
                os.environ["PYTHONHASHSEED"] = saved
        _fork_ctx = ctx
        return ctx


def _forked_main(spec_dict: dict[str, Any], conn: Any, log_path: str) -> None:
    """A forked run: its own process group and output file, the row sent back as JSON."""
    os.setsid()  # as the spawned worker's start_new_session: the launcher kills the whole group
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    row = run_one(RunSpec.from_dict(spec_dict))
    conn.send(json.dumps(row, default=str))
    conn.close()


class _ForkedRun:
    """What :func:`_kill_group` and :func:`kill_all_live` need of a forked run (``pid``, ``poll``, ``wait``)."""

    def __init__(self, proc: Any) -> None:
        self.proc = proc
        self.pid = proc.pid

    def poll(self) -> int | None:
        return self.proc.exitcode

    def wait(self, timeout_s: float | None = None) -> int | None:
        self.proc.join(timeout_s)
        return self.proc.exitcode


def _attempt_forked(spec: RunSpec) -> dict[str, Any]:
    t0 = time.monotonic()
    ctx = _fork_context()
    with tempfile.TemporaryDirectory(prefix="tvpomdp-worker-") as tmp:
        log_path = str(Path(tmp) / "output.txt")
        receiver, sender = ctx.Pipe(duplex=False)
        try:
            proc = ctx.Process(target=_forked_main, args=(spec.to_dict(), sender, log_path), daemon=False)
            proc.start()
        except Exception as exc:
            receiver.close()
            sender.close()
            raise _NoForkServer(str(exc)) from exc
        sender.close()
        run = _ForkedRun(proc)
        with _live_lock:
            _live.add(run)  # type: ignore[arg-type]
        try:
            deadline = t0 + spec.wall_limit_s + GRACE_S
            text = None
            while text is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    _kill_group(run)  # type: ignore[arg-type]
                    return failed_row(spec, f"killed: no result within the wall-time limit "
                                            f"({spec.wall_limit_s:g} s) + {GRACE_S:g} s", time.monotonic() - t0)
                if receiver.poll(min(remaining, 1.0)):
                    try:
                        text = receiver.recv()
                    except (EOFError, OSError):  # the run died before sending its row
                        break
                elif proc.exitcode is not None:
                    break
            if text is not None:
                run.wait(5)
                return json.loads(text)
            _kill_group(run)  # type: ignore[arg-type]
            out = Path(log_path).read_text(encoding="utf-8", errors="replace") if Path(log_path).exists() else ""
            tail = out.strip().splitlines()[-5:]
            return failed_row(spec, f"worker exited {proc.exitcode} without a result: " + " | ".join(tail),
                              time.monotonic() - t0)
        finally:
            receiver.close()
            if proc.exitcode is None:
                _kill_group(run)  # type: ignore[arg-type]
            with _live_lock:
                _live.discard(run)  # type: ignore[arg-type]


def _attempt_spawned(spec: RunSpec, python: str | None) -> dict[str, Any]:
    """One attempt as a fresh interpreter (``python -m tvpomdp_hil.experiment.worker``)."""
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
        try:  # a forked run killed before its setsid(): no group of its own yet
            os.kill(proc.pid, signal.SIGKILL)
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
