"""Where a closed-loop run's time goes: py-spy over the controller and the SITL, and the MAVLink codec's cost.

    .venv/bin/python bench/profile_loop.py run [--scenario usv-s2] [--out /tmp/prof] [-- extra demo args]
    .venv/bin/python bench/profile_loop.py report RAW.txt
    .venv/bin/python bench/profile_loop.py codec [--frames 20000]
    .venv/bin/python bench/profile_loop.py speed [--scenarios usv-s2 rover-s2] [--transports process inproc]
    PYTHONHASHSEED=0 .venv/bin/python bench/profile_loop.py sweep-run [--scenario usv-s2] [--planner mpse] [--seed 0] [--preload]

``run`` records ``tvpomdp-hil demo --scenario S`` (lockstep, its own SITL process) with ``py-spy record
--subprocesses --idle --format raw`` at 100 Hz (py-spy must be installed: ``.venv/bin/pip install
py-spy``), prints the demo's summary, the closed-loop speed-up (simulated s of the summary's
``duration_s`` per wall s of the whole command, start-up included) and the ``report``. ``report``
splits each process's main-thread samples into exclusive categories (first match from the top of
:data:`CONTROLLER` / :data:`SITL`): waits (idle leaf frames), start-up, decision, estimator, logging,
codec...; ``% of wall`` is the share of the thread's samples (with ``--idle`` every thread is sampled
at every tick, so the main thread's samples are its wall time), ``% of busy`` the share of its non-wait
samples. ``codec`` times pymavlink packing and parsing of the loop's frames with and without MAVLink 2
signing (CPU thread time per frame). ``speed`` runs ``demo`` (lockstep, seed 0, no py-spy) for each
scenario in each transport (``--transport process``: the SITL in its own process over loopback TCP;
``inproc``: in the controller's process over in-memory pipes) and prints simulated s per wall s
(whole command, start-up included) and per CPU s (user + system of the demo and its SITL child).
With ``-- --transport inproc`` after ``run`` everything is one process, and the SITL's share shows
under ``sitl (in-process)`` categories of the controller. ``sweep-run`` flies one run of the
experiment sweep in this process (``experiment.worker.run_one``: the in-process SITL, the mission, the
replay re-check of its log) and prints its CPU time with its metrics, to compare two trees with
``PYTHONPATH=<tree>`` (imports included; ``--preload`` first imports what the sweep's fork server
imports once, :data:`~tvpomdp_hil.experiment.worker.PRELOAD`, so the CPU is a forked run's). Figures only.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

Rule = tuple[str, Callable[[str, str], bool]]

IDLE_LEAVES = (
    "Link._wait_readable",
    "EpollSelector.select",
    "select ",
    "Condition.wait",
    "Event.wait",
    "sleep",
)


def _idle(leaf: str) -> bool:
    return leaf.startswith(IDLE_LEAVES)


CONTROLLER: list[Rule] = [
    # --transport inproc: the SITL runs inside the controller's waits (SitlServer.pump)
    ("sitl (in-process): physics + autopilot", lambda st, leaf: "SitlServer.pump" in st and "VehicleSim.tick" in st),
    (
        "sitl (in-process): telemetry + MAVLink encode",
        lambda st, leaf: "SitlServer.pump" in st and ("_streams" in st or "SitlServer.send" in st or "_pack" in st),
    ),
    ("sitl (in-process): MAVLink decode", lambda st, leaf: "SitlServer.pump" in st and "parse" in st),
    ("sitl (in-process): other", lambda st, leaf: "SitlServer.pump" in st),
    ("wait: pipe (nothing to read after the SITL ran)", lambda st, leaf: "PipeEnd.wait_readable" in st
     and leaf.startswith("sleep")),
    (
        "wait: select on the link (the SITL's turn)",
        lambda st, leaf: leaf.startswith(("Link._wait_readable", "select ")),
    ),
    ("wait: socket send (the kernel runs the SITL)", lambda st, leaf: leaf.startswith("mavtcp.write")),
    ("wait: the SITL's boot (start-up)", lambda st, leaf: "SitlProcess.__enter__" in st),
    ("start-up: in-process SITL", lambda st, leaf: "InprocSitl.__enter__" in st),
    ("wait: other", lambda st, leaf: _idle(leaf)),
    ("start-up: imports", lambda st, leaf: "_find_and_load" in st),
    ("decision (MissionBrain.decide)", lambda st, leaf: "MissionBrain.decide" in st),
    ("log: MCAP writer", lambda st, leaf: "LogWriter" in st or "mcap/" in st),
    (
        "fix: estimator (MissionBrain.on_fix: KF, evidence, MPSE)",
        lambda st, leaf: "MissionBrain.on_fix" in st,
    ),
    ("fix: geodesy (to_enu)", lambda st, leaf: "to_enu" in st or "pymap3d" in st),
    ("MAVLink decode (parse_char, decode)", lambda st, leaf: "parse_char" in st or "MAVLink.decode" in st),
    ("MAVLink encode (Link.send)", lambda st, leaf: "Link.send" in st or "_pack" in st),
    ("loop: other (Vehicle.step bookkeeping, handlers)", lambda st, leaf: "MissionController._loop" in st),
    (
        "start-up: connect, arm, set-up",
        lambda st, leaf: "run_mission" in st and "MissionController.run" not in st,
    ),
    (
        "teardown (summary, SITL stop)",
        lambda st, leaf: "SitlProcess.__exit__" in st or "InprocSitl.__exit__" in st or "MissionController.run" in st,
    ),
    ("other (cli)", lambda st, leaf: True),
]

SITL: list[Rule] = [
    (
        "wait: epoll (the controller's turn)",
        lambda st, leaf: leaf.startswith(("EpollSelector.select", "select ")),
    ),
    ("wait: other", lambda st, leaf: _idle(leaf)),
    ("start-up: imports", lambda st, leaf: "_find_and_load" in st),
    ("socket send (TcpInEndpoint.flush)", lambda st, leaf: "TcpInEndpoint.flush" in st),
    ("physics + autopilot (VehicleSim.tick)", lambda st, leaf: "VehicleSim.tick" in st),
    (
        "telemetry + MAVLink encode",
        lambda st, leaf: "_streams" in st or "SitlServer.send" in st or "_pack" in st,
    ),
    ("MAVLink decode (Channel.parse)", lambda st, leaf: "Channel.parse" in st or "parse_char" in st),
    ("handlers (TIMESYNC, setpoints, commands)", lambda st, leaf: "MessageHandlers" in st),
    ("other", lambda st, leaf: True),
]


def categorise(raw: Path) -> dict[str, collections.Counter[str]]:
    """Samples per category per process (``controller``, ``sitl``) of the main threads in a py-spy raw file."""
    out: dict[str, collections.Counter[str]] = {
        "controller": collections.Counter(),
        "sitl": collections.Counter(),
    }
    for line in raw.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        if not n.isdigit():
            continue
        frames = stack.split(";")
        tops = [i for i, f in enumerate(frames) if f.startswith("process ")]
        if tops:  # recorded with --subprocesses: the frame names the process
            proc = "sitl" if "-m sitl" in frames[tops[-1]] else "controller"
            frames = frames[tops[-1] + 1 :]
        else:
            proc = "controller"
        if not frames or "Thread._bootstrap" in frames[0]:
            continue  # background threads (the SITL launcher's stdout reader)
        st, leaf = ";".join(frames), frames[-1]
        for name, match in CONTROLLER if proc == "controller" else SITL:
            if match(st, leaf):
                out[proc][name] += int(n)
                break
    return out


def report(raw: Path, rate_hz: float = 100.0) -> None:
    for proc, cats in categorise(raw).items():
        total = sum(cats.values())
        busy = sum(c for k, c in cats.items() if not k.startswith("wait"))
        if not total:
            continue
        print(
            f"{proc} main thread: {total / rate_hz:.2f} s wall, busy {busy / rate_hz:.2f} s ({100 * busy / total:.0f}%)"
        )
        for name, c in cats.most_common():
            share = "" if name.startswith("wait") else f"{100 * c / max(busy, 1):5.1f}% of busy"
            print(f"  {100 * c / total:5.1f}% of wall {share:>16s} {c / rate_hz:7.2f} s  {name}")


def run(scenario: str, out: Path, extra: list[str]) -> None:
    spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
    if not Path(spy).exists():
        raise SystemExit("py-spy not found: .venv/bin/pip install py-spy")
    cli = str(Path(sys.executable).parent / "tvpomdp-hil")
    out.mkdir(parents=True, exist_ok=True)
    raw = out / f"{scenario}.raw.txt"
    cmd = [
        spy,
        "record",
        "--subprocesses",
        "--idle",
        "--format",
        "raw",
        "-r",
        "100",
        "-o",
        str(raw),
        "--",
        cli,
        "demo",
        "--scenario",
        scenario,
        "--no-progress",
        "--json",
        "--log",
        str(out / f"{scenario}.mcap"),
        *extra,
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    summary = next((json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")), None)
    if summary is None:
        raise SystemExit(f"demo failed:\n{proc.stdout}\n{proc.stderr}")
    sim = float(summary["duration_s"])
    load = os.getloadavg()[0]
    print(
        f"{scenario}: {sim:.1f} simulated s in {wall:.1f} wall s = {sim / wall:.1f}x real time "
        f"(under py-spy, load {load:.1f} on {os.cpu_count()} CPUs); {summary['fixes']} fixes, "
        f"{summary['decisions']} decisions; raw stacks {raw}"
    )
    report(raw)


def speed(scenarios: list[str], transports: list[str], extra: list[str]) -> None:
    """Closed-loop speed of ``demo`` per scenario and transport: simulated s per wall s and per CPU s."""
    import resource

    cli = str(Path(sys.executable).parent / "tvpomdp-hil")
    print(f"{'scenario':10s} {'transport':9s} {'sim s':>8s} {'wall s':>7s} {'CPU s':>7s} {'x wall':>7s} {'x CPU':>7s}"
          f"  load   (demo, lockstep, seed 0; wall and CPU of the whole command, start-up included)")
    for scenario in scenarios:
        for transport in transports:
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            proc = subprocess.run([cli, "demo", "--scenario", scenario, "--transport", transport, "--no-progress",
                                   "--json", "--log", f"/tmp/tvpomdp-speed-{scenario}-{transport}.mcap", *extra],
                                  capture_output=True, text=True, check=False)
            wall = time.perf_counter() - t0
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            summary = next((json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")), None)
            if summary is None:
                raise SystemExit(f"demo failed:\n{proc.stdout}\n{proc.stderr}")
            sim = float(summary["duration_s"])
            print(f"{scenario:10s} {transport:9s} {sim:8.1f} {wall:7.1f} {cpu:7.1f} {sim / wall:7.1f} {sim / cpu:7.1f}"
                  f"  {os.getloadavg()[0]:.1f}")


def codec(frames: int) -> None:
    """CPU µs per frame to pack and to parse the loop's traffic, unsigned and signed (pymavlink)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import ardupilotmega as mav

    def make(sign: bool) -> mav.MAVLink:
        m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        m.robust_parsing = True
        if sign:
            m.signing.secret_key = bytes(range(32))
            m.signing.sign_outgoing = True
            m.signing.link_id = 1
            m.signing.timestamp = 1
        return m

    msgs = [
        lambda m: m.gps_raw_int_encode(1_000_000, 3, 401234567, -881234567, 2000, 120, 120, 250, 9000, 12),
        lambda m: m.global_position_int_encode(1000, 401234567, -881234567, 2000, 1000, 25, 3, 0, 9000),
        lambda m: m.timesync_encode(0, 123456789),
        lambda m: m.set_position_target_local_ned_encode(
            1000, 1, 1, 1, 0b0000_1100_1110_0111, 0, 0, 0, 2.5, 0.1, 0, 0, 0, 0, 0.3, 0
        ),
        lambda m: m.heartbeat_encode(6, 8, 0, 0, 0),
    ]
    print(f"{'':10s} {'pack µs/frame':>14s} {'parse µs/frame':>15s}  ({frames} frames, CPU thread time)")
    for sign in (False, True):
        tx, rx = make(sign), make(sign)
        c0 = time.thread_time()
        bufs = [bytes(msgs[i % len(msgs)](tx).pack(tx)) for i in range(frames)]
        pack_us = (time.thread_time() - c0) / frames * 1e6
        data = b"".join(bufs)
        c0 = time.thread_time()
        n = len(rx.parse_buffer(data) or [])
        parse_us = (time.thread_time() - c0) / frames * 1e6
        assert n == frames, (n, frames)
        print(f"{'signed' if sign else 'unsigned':10s} {pack_us:14.1f} {parse_us:15.1f}")


def sweep_run(scenario: str, planner: str, seed: int, out: Path, duration_s: float | None = None,
              preload: bool = False) -> None:
    import importlib

    from tvpomdp_hil.experiment.spec import plan_runs, select_scenarios
    from tvpomdp_hil.experiment.worker import PRELOAD, run_one

    if preload:  # as the sweep's fork server: these imports are not a forked run's cost
        for name in PRELOAD:
            importlib.import_module(name)

    entries = [s for s in select_scenarios("all", []) if s.name == scenario]
    if not entries:
        raise SystemExit(f"sweep-run: no paper scenario {scenario!r}")
    spec = plan_runs(entries, [planner], [seed], out, duration_s=duration_s)[0]
    c0 = time.process_time()
    row = run_one(spec)
    cpu = time.process_time() - c0
    keys = ("status", "mae", "waypoints_reached", "cost", "fixes", "decisions", "replay_matches", "duration_s")
    print(json.dumps({"run": spec.run_id, "cpu_s": round(cpu, 2), **{k: row.get(k) for k in keys},
                      "preloaded": preload, "load": round(os.getloadavg()[0], 2)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("run")
    r.add_argument("--scenario", default="usv-s2")
    r.add_argument("--out", type=Path, default=Path("/tmp/tvpomdp-profile"))
    r.add_argument("extra", nargs="*", help="more demo arguments (after --)")
    rp = sub.add_parser("report")
    rp.add_argument("raw", type=Path)
    c = sub.add_parser("codec")
    c.add_argument("--frames", type=int, default=20000)
    sp = sub.add_parser("speed")
    sp.add_argument("--scenarios", nargs="+", default=["usv-s2", "rover-s2"])
    sp.add_argument("--transports", nargs="+", choices=("process", "inproc"), default=["process", "inproc"])
    sp.add_argument("extra", nargs="*", help="more demo arguments (after --)")
    sw = sub.add_parser("sweep-run")
    sw.add_argument("--scenario", default="usv-s2")
    sw.add_argument("--planner", default="mpse")
    sw.add_argument("--seed", type=int, default=0)
    sw.add_argument("--out", type=Path, default=Path("/tmp/tvpomdp-sweep-run"))
    sw.add_argument("--duration", type=float, help="mission time limit in s (default: the scenario's)")
    sw.add_argument("--preload", action="store_true",
                    help="import the sweep fork server's modules (worker.PRELOAD) before the clock starts")
    args = ap.parse_args()
    if args.verb == "sweep-run":
        sweep_run(args.scenario, args.planner, args.seed, args.out, args.duration, args.preload)
    elif args.verb == "run":
        run(args.scenario, args.out, args.extra)
    elif args.verb == "report":
        report(args.raw)
    elif args.verb == "speed":
        speed(args.scenarios, args.transports, args.extra)
    else:
        codec(args.frames)


if __name__ == "__main__":
    main()
