"""Crash safety: SIGKILL ``tvpomdp-hil run`` at random points; every log replays, ≤ 1 s of records lost.

20 runs against lockstep SITLs (separate processes, loopback). Each controller is killed a seeded
random 0–4 s after its log file appears (so kills fall in set-up, arming and flight). How "the last
second" is measured: in lockstep the SITL's clock moves only when the controller asks, so its time
is the controller's progress. A passive watcher on a second SITL link timestamps, on the wall
clock, every simulated time it sees (GPS_RAW_INT at 10 Hz, 0.1 s resolution). After the kill the
newest record in the log has vehicle time ``s_last``; the records lost are those the controller made
after it, and their age is ``kill wall time − wall time at which the SITL reached s_last`` (an upper
bound: it also counts time the controller spent thinking without producing records). The SITL's
own final time ``S`` (its exit line) gives the simulated span lost, ``S − s_last``.

Run this file directly (``.venv/bin/python tests/test_crash_safety.py``) for the per-run table.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from sitl.testing import SimWatcher, SitlProcess
from tvpomdp_hil.mcaplog import topics
from tvpomdp_hil.mcaplog.reader import LogReader

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
RUNS = 20
SEED = 20261212
MAX_KILL_DELAY_S = 4.0
MAX_LOST_WALL_S = 1.0
"""The requirement: at most the last second of records is missing."""
@dataclass
class KillRun:
    index: int
    delay_s: float
    """Kill this long after the log file appeared."""
    phase: str
    """How far the controller got: mission time at the kill, or where it was before arming."""
    replay_rc: int
    replay: dict
    messages: int
    truncated: bool
    s_last: float | None
    """Vehicle time of the newest record in the log (s)."""
    sitl_final_s: float | None
    lost_sim_s: float | None
    lost_wall_s: float | None
    lost_records_est: int | None
    replay_error: str
    replay_proc: subprocess.Popen[str] | None = None


def _sitl_final_s(lines: list[str]) -> float | None:
    for line in lines:
        m = re.match(r"sitl: stopped at sim ([0-9.]+) s", line)
        if m:
            return float(m.group(1))
    return None


def kill_run(index: int, delay_s: float, workdir: Path) -> KillRun:
    """One run: lockstep SITL + watcher, ``tvpomdp-hil run``, SIGKILL ``delay_s`` after its log appears."""
    log = workdir / f"kill{index:02d}.mcap"
    proc: subprocess.Popen[bytes] | None = None
    watcher: SimWatcher | None = None
    with SitlProcess(["--scenario", "usv-s2", "--lockstep", "--seed", str(index), "--max-wall-s", "120",
                      "--link", "tcpin:127.0.0.1:0", "--link", "tcpin:127.0.0.1:0"]) as sitl:
        try:
            watcher = SimWatcher(int(sitl.links[1].rsplit(":", 1)[1]))
            proc = subprocess.Popen(
                [CLI, "run", "--connect", sitl.tcp_url, "--scenario", "usv-s2", "--lockstep", "--yes", "--json",
                 "--log", str(log), "--duration", "900", "--seed", str(index)],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
            )
            deadline = time.monotonic() + 60.0
            while not log.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.005)
            assert log.exists(), "the controller never created its log"
            t_log = time.monotonic()
            time.sleep(max(0.0, delay_s))
            assert proc.poll() is None, f"run {index}: the controller ended before its kill"
            os.killpg(proc.pid, signal.SIGKILL)
            t_kill = time.monotonic()
            proc.wait(10)
            time.sleep(0.3)  # the SITL is frozen now (lockstep); let the watcher read what is in flight
        finally:
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
            if watcher is not None:
                watcher.close()
        sitl.stop()
        time.sleep(0.1)
        final = _sitl_final_s(sitl.lines)
    reader = LogReader(log)
    times = [r.log_time_ns for r in reader.records()]
    s_first = min(times) / 1e9 if times else None
    s_last = max(times) / 1e9 if times else None
    lost_sim = lost_wall = None
    lost_records = None
    if final is not None:
        # lost records were all written after the log appeared and after the SITL reached s_last
        ref = s_last if s_last is not None else 0.0
        lost_sim = max(0.0, final - ref)
        w = watcher.wall_at(ref) if (watcher is not None and s_last is not None) else t_log
        lost_wall = max(0.0, t_kill - max(t_log, w)) if w is not None else None
        if times and s_first is not None and s_last is not None and s_last > s_first:
            lost_records = round(len(times) / (s_last - s_first) * lost_sim)
    t0 = None
    for r in LogReader(log, topics=[topics.DECISION]).records():
        t0 = r.log_time_ns / 1e9 - float(r.data["t_s"])
        break
    phase = f"mission t={s_last - t0:.1f} s" if (t0 is not None and s_last is not None) else (
        f"set-up (vehicle t={s_last:.1f} s)" if s_last is not None else "set-up (no records)")
    run = KillRun(index, delay_s, phase, -1, {}, len(times), reader.truncated, s_last, final, lost_sim, lost_wall,
                  lost_records, "")
    # replay in the background (the next run starts meanwhile); collect() waits for it
    run.replay_proc = subprocess.Popen([CLI, "replay", str(log), "--json"], stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True, cwd=ROOT)
    return run


def collect(run: KillRun) -> KillRun:
    """Wait for the run's ``tvpomdp-hil replay --json`` and record its exit code, JSON and error."""
    p = run.replay_proc
    if p is None:
        return run
    try:
        out, err = p.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate(timeout=10)
    run.replay_rc = p.returncode
    try:
        run.replay = json.loads(out.strip().splitlines()[-1]) if p.returncode == 0 else {}
    except (ValueError, IndexError):
        run.replay = {}
    run.replay_error = err.strip()[-500:]
    run.replay_proc = None
    return run


def kill_delays(n: int = RUNS, seed: int = SEED) -> list[float]:
    rng = random.Random(seed)
    return [rng.uniform(0.0, MAX_KILL_DELAY_S) for _ in range(n)]


def table(runs: list[KillRun]) -> str:
    rows = [f"{'run':>3s} {'kill+s':>6s} {'phase':26s} {'replay':>6s} {'msgs':>6s} {'trunc':>5s} {'fixes':>5s} "
            f"{'dec':>4s} {'lost sim s':>10s} {'lost wall s':>11s} {'~records':>8s}"]
    for r in runs:
        f = r.replay
        rows.append(
            f"{r.index:>3d} {r.delay_s:>6.2f} {r.phase:26s} {r.replay_rc:>6d} {r.messages:>6d} {r.truncated!s:>5s} "
            f"{f.get('fixes', '-')!s:>5s} {f.get('decisions', '-')!s:>4s} "
            f"{'n/a' if r.lost_sim_s is None else f'{r.lost_sim_s:.2f}':>10s} "
            f"{'n/a' if r.lost_wall_s is None else f'{r.lost_wall_s:.3f}':>11s} {r.lost_records_est!s:>8s}"
        )
    walls = [r.lost_wall_s for r in runs if r.lost_wall_s is not None]
    if walls:
        worst = max(runs, key=lambda r: r.lost_wall_s or 0.0)
        rows.append(f"worst: run {worst.index}, {worst.lost_wall_s:.3f} s of wall time ({worst.lost_sim_s:.2f} sim-s, "
                    f"~{worst.lost_records_est} records) lost; median {sorted(walls)[len(walls) // 2]:.3f} s")
    return "\n".join(rows)


@pytest.fixture(scope="module")
def kill_runs(tmp_path_factory: pytest.TempPathFactory) -> list[KillRun]:
    workdir = tmp_path_factory.mktemp("kills")
    runs: list[KillRun] = []
    try:
        for i, d in enumerate(kill_delays()):
            runs.append(kill_run(i, d, workdir))
    finally:
        for r in runs:
            collect(r)
    return runs


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_every_sigkilled_log_replays(kill_runs: list[KillRun]) -> None:
    report = table(kill_runs)
    print("\n" + report)
    assert len(kill_runs) == RUNS
    for r in kill_runs:
        assert r.truncated, f"run {r.index}: a killed run's log has a footer?\n{report}"
        assert r.replay_rc == 0, f"run {r.index}: replay failed: {r.replay_error}\n{report}"
        assert r.replay.get("truncated") is True, f"run {r.index}\n{report}"


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_at_most_the_last_second_is_lost(kill_runs: list[KillRun]) -> None:
    report = table(kill_runs)
    for r in kill_runs:
        assert r.lost_wall_s is not None and r.lost_sim_s is not None, f"run {r.index}: not measured\n{report}"
        assert r.lost_wall_s <= MAX_LOST_WALL_S, f"run {r.index}\n{report}"
    assert sum(r.phase.startswith("mission") for r in kill_runs) >= RUNS // 2, report  # most kills in flight


@pytest.mark.timeout(120)
def test_log_killed_during_setup_replays(tmp_path: Path, start_sitl: Callable[[list[str]], SitlProcess]) -> None:
    """Killed while waiting for a GPS fix (the SITL has none): the log exists, replay must open it."""
    log = tmp_path / "setup.mcap"
    sitl = start_sitl(["--scenario", "usv-s2", "--speedup", "1", "--param", "SIM_GPS1_ENABLE=0",
                       "--max-wall-s", "60"])
    p = subprocess.Popen([CLI, "run", "--connect", sitl.tcp_url, "--scenario", "usv-s2", "--yes", "--json",
                          "--log", str(log)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while not log.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(1.5)  # heartbeat seen, waiting (60 s) for a 3D fix that never comes
        assert p.poll() is None
        p.kill()
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    reader = LogReader(log)
    reader.read_all()  # the file itself reads, without a footer
    assert reader.truncated is True and "run" in reader.metadata
    out = subprocess.run([CLI, "replay", str(log), "--json"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["truncated"] is True


@pytest.mark.timeout(120)
def test_log_of_a_run_that_failed_setup_replays(tmp_path: Path,
                                                start_sitl: Callable[[list[str]], SitlProcess]) -> None:
    """No GPS at all: the run gives up after 60 vehicle-s (exit 2, log closed); replay must still open its log."""
    log = tmp_path / "nogps.mcap"
    sitl = start_sitl(["--scenario", "usv-s2", "--lockstep", "--param", "SIM_GPS1_ENABLE=0", "--max-wall-s", "90"])
    run = subprocess.run([CLI, "run", "--connect", sitl.tcp_url, "--scenario", "usv-s2", "--lockstep", "--yes",
                          "--json", "--log", str(log)], capture_output=True, text=True, timeout=90, cwd=ROOT)
    assert run.returncode == 2 and "GPS fix" in run.stderr, run.stderr
    out = subprocess.run([CLI, "replay", str(log), "--json"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["fixes"] == 0


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory(prefix="kills-") as d:
        print(table([collect(kill_run(i, dl, Path(d))) for i, dl in enumerate(kill_delays())]))
