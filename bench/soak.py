"""Soak: one long USV mission (default 6 simulated hours) against a lockstep SITL; RSS and latency over time.

    .venv/bin/python bench/soak.py                       # 6 sim-h, ~20-30 min of wall time
    .venv/bin/python bench/soak.py --hours 0.5 --json out/soak.json

The controller (``tvpomdp-hil run --lockstep``) and the SITL are separate processes on loopback. A
scenario TOML written to a temporary directory stretches usv-s2 over the whole soak: a sinusoidal
``T_t`` (period 2 h, within ``delta_max``), a sinuous track long enough that the goal is not
reached before the time limit, and ``duration_s`` = the soak. While it runs, this script samples the
controller's resident memory (``VmRSS`` from ``/proc/PID/status``; psutil is not needed) every
``--sample-s`` wall seconds, stamped with the SITL's simulated time read by a passive watcher on a
second SITL link (max ``time_boot_ms`` seen). After the run it reads the log's ``/decision`` records
(mission time, latency) and prints, per simulated hour: RSS at the end of the hour, its peak, the
decisions and their latency p50/p99, and the wall time the hour took — then start vs end, growth
figures and the verdict against the stated bounds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


from sitl.testing import SimWatcher, SitlProcess  # noqa: E402
from tvpomdp_hil.mcaplog import topics  # noqa: E402
from tvpomdp_hil.mcaplog.reader import LogReader  # noqa: E402

CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
USV_MAX_SPEED_MPS = 2.5

#: the bounds the soak is judged by (generous: a slow leak shows, scheduler noise does not)
RSS_GROWTH_MAX_MIB = 64.0
"""RSS at the end minus RSS at the end of the first tenth of the run."""
LATENCY_P50_DRIFT_MAX = 1.5
"""Latency p50 of the last tenth / p50 of the first tenth (after warm-up)."""


def soak_scenario_toml(hours: float, *, spacing_m: float = 20.0) -> str:
    """usv-s2 stretched to ``hours``: sinusoidal T_t (2 h period), a track the USV cannot finish."""
    duration_s = hours * 3600.0
    waypoints = min(10_000, int(math.ceil(duration_s * USV_MAX_SPEED_MPS * 1.25 / spacing_m)) + 10)
    # T = 0.5 + 0.4 sin(2π u / 12), u = t / 600 s: slope ≤ 3.5e-4 /s → 0.0035 per 10 s step ≤ delta_max 0.02
    return f"""# soak scenario written by bench/soak.py
[scenario]
name = "usv-soak"
vehicle = "usv"
description = "USV soak: {hours:g} h, sinusoidal T_t"
duration_s = {duration_s:.1f}

[schedule]
time_unit_s = 600.0
delta_max = 0.02

[[schedule.piece]]
form = "sinusoid"
start = 0.0
end = {duration_s / 600.0 + 1.0:.3f}
offset = 0.5
amplitude = 0.4
period = 12.0

[disturbance]
period_s = 10.0

[gps]
sigma_m = 1.5
rate_hz = 10.0

[home]
lat = -35.363261
lon = 149.165230
alt_m = 584.0
heading_deg = 90.0

[mission]
kind = "track"
waypoints = {waypoints}
spacing_m = {spacing_m}
amplitude_m = 20.0
wavelength_m = 400.0
"""


def rss_kib(pid: int) -> int | None:
    """Resident set size of ``pid`` in KiB (``VmRSS``), None once the process is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        return None
    return None


@dataclass
class Sample:
    wall_s: float
    sim_s: float
    rss_kib: int


@dataclass
class SoakResult:
    hours: float
    wall_s: float
    returncode: int | None
    summary: dict[str, Any]
    stderr_tail: str
    samples: list[Sample] = field(default_factory=list)
    decisions: list[tuple[float, float]] = field(default_factory=list)
    """(mission time s, latency ms) per decision."""
    t0_boot_s: float = 0.0
    log_bytes: int = 0


def _mission_start_boot_s(log: Path) -> float:
    for r in LogReader(log, topics=[topics.EVENT]).records():
        if r.data.get("kind") == "mission_start":
            return r.log_time_ns / 1e9
    return 0.0


def run_soak(hours: float, workdir: Path, *, sample_s: float = 5.0, seed: int = 1,
             max_wall_s: float | None = None, progress: bool = True) -> SoakResult:
    """Fly the soak mission; sample RSS; return samples, decision latencies and the run's summary."""
    scenario = workdir / "usv-soak.toml"
    scenario.write_text(soak_scenario_toml(hours), encoding="utf-8")
    log = workdir / "soak.mcap"
    duration = hours * 3600.0
    wall_limit = max_wall_s if max_wall_s is not None else max(600.0, duration / 3.0)
    sitl_args = ["--vehicle", "usv", "--scenario", str(scenario), "--lockstep", "--seed", str(seed),
                 "--max-wall-s", str(wall_limit + 60), "--link", "tcpin:127.0.0.1:0", "--link", "tcpin:127.0.0.1:0"]
    samples: list[Sample] = []
    proc: subprocess.Popen[str] | None = None
    watcher: SimWatcher | None = None
    err_path = workdir / "controller.stderr"
    with SitlProcess(sitl_args) as sitl, open(err_path, "w+", encoding="utf-8") as err:
        try:
            watch_port = int(sitl.links[1].rsplit(":", 1)[1])
            watcher = SimWatcher(watch_port)
            cmd = [CLI, "run", "--connect", sitl.tcp_url, "--scenario", str(scenario), "--lockstep", "--yes",
                   "--json", "--log", str(log), "--duration", str(duration), "--seed", str(seed)]
            t0 = time.monotonic()
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
            next_report = t0 + 60.0
            while proc.poll() is None and time.monotonic() - t0 < wall_limit:
                kib = rss_kib(proc.pid)
                if kib is not None:
                    samples.append(Sample(time.monotonic() - t0, watcher.sim_s, kib))
                if progress and time.monotonic() >= next_report:
                    next_report += 60.0
                    s = samples[-1] if samples else None
                    if s is not None:
                        print(f"  [{s.wall_s:6.0f} s wall] sim {s.sim_s / 3600:5.2f} h  RSS {s.rss_kib / 1024:6.1f} MiB",
                              file=sys.stderr, flush=True)
                try:
                    proc.wait(sample_s)
                except subprocess.TimeoutExpired:
                    pass
            wall = time.monotonic() - t0
            if proc.poll() is None:
                proc.kill()
            out, _ = proc.communicate(timeout=30)
        finally:
            if watcher is not None:
                watcher.close()
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(10)
        err.seek(0)
        stderr_tail = err.read()[-3000:]
    summary: dict[str, Any] = {}
    lines = (out or "").strip().splitlines()
    if lines:
        try:
            summary = json.loads(lines[-1])
        except ValueError:
            summary = {}
    decisions = [(float(r.data["t_s"]), float(r.data["latency_ms"]))
                 for r in LogReader(log, topics=[topics.DECISION]).records()]
    return SoakResult(hours, wall, proc.returncode if proc else None, summary, stderr_tail, samples, decisions,
                      _mission_start_boot_s(log), log.stat().st_size)


def _pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    k = (len(s) - 1) * q / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


@dataclass
class Bin:
    label: str
    t_from_s: float
    t_to_s: float
    rss_end_mib: float | None
    rss_peak_mib: float | None
    decisions: int
    lat_p50_ms: float | None
    lat_p99_ms: float | None
    wall_s: float | None


def bins(result: SoakResult, width_s: float, *, warmup_s: float = 120.0) -> list[Bin]:
    """Per ``width_s`` of mission time: RSS at the end and peak, decision latency p50/p99, wall time."""
    duration = result.hours * 3600.0
    n = max(1, int(math.ceil(duration / width_s - 1e-9)))
    out = []
    for i in range(n):
        a, b = i * width_s, min(duration, (i + 1) * width_s)
        ss = [s for s in result.samples if a <= s.sim_s - result.t0_boot_s < b]
        lat = [ms for t, ms in result.decisions if a <= t < b and t >= warmup_s]
        walls = [s.wall_s for s in ss]
        out.append(Bin(
            f"{a / 3600:.2f}-{b / 3600:.2f} h", a, b,
            ss[-1].rss_kib / 1024 if ss else None, max(s.rss_kib for s in ss) / 1024 if ss else None,
            len([t for t, _ in result.decisions if a <= t < b]), _pct(lat, 50), _pct(lat, 99),
            (max(walls) - min(walls)) if len(walls) > 1 else None,
        ))
    return out


@dataclass
class Verdict:
    rss_start_mib: float
    rss_end_mib: float
    rss_growth_mib: float
    rss_peak_mib: float
    lat_p50_start_ms: float
    lat_p50_end_ms: float
    lat_p99_start_ms: float
    lat_p99_end_ms: float
    lat_p50_ratio: float
    rss_ok: bool
    latency_ok: bool


def verdict(result: SoakResult, *, warmup_s: float = 120.0) -> Verdict:
    """Start = first tenth of the mission (after warm-up), end = last tenth; RSS at their ends."""
    duration = result.hours * 3600.0
    tenth = duration / 10.0
    rel = [(s.sim_s - result.t0_boot_s, s.rss_kib / 1024) for s in result.samples if s.sim_s > result.t0_boot_s]
    if not rel or len(result.decisions) < 5:
        raise RuntimeError(f"soak produced too little data: {len(rel)} samples, {len(result.decisions)} decisions; "
                           f"exit {result.returncode}\n{result.stderr_tail}")
    start_rss = [m for t, m in rel if t <= max(tenth, warmup_s)] or [rel[0][1]]
    end_rss = [m for t, m in rel if t >= duration - tenth] or [rel[-1][1]]
    lat_a = [ms for t, ms in result.decisions if warmup_s <= t < warmup_s + tenth]
    lat_b = [ms for t, ms in result.decisions if t >= duration - tenth]
    a50, b50 = _pct(lat_a, 50) or math.nan, _pct(lat_b, 50) or math.nan
    growth = end_rss[-1] - start_rss[-1]
    return Verdict(
        start_rss[-1], end_rss[-1], growth, max(m for _, m in rel), a50, b50,
        _pct(lat_a, 99) or math.nan, _pct(lat_b, 99) or math.nan, b50 / a50,
        growth <= RSS_GROWTH_MAX_MIB, b50 / a50 <= LATENCY_P50_DRIFT_MAX,
    )


def _f(x: float | None, spec: str = ".1f") -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def report(result: SoakResult, width_s: float = 3600.0) -> str:
    v = verdict(result)
    s = result.summary
    lines = [
        f"soak: {result.hours:g} simulated h in {result.wall_s:.0f} s wall "
        f"({result.hours * 3600 / max(result.wall_s, 1e-9):.1f} sim-s/wall-s); exit {result.returncode}; "
        f"end: {s.get('end_reason', '?')}",
        f"  decisions {s.get('decisions')}, fixes {s.get('fixes')} (+{s.get('fixes_rejected')} rejected), "
        f"waypoints {s.get('waypoints_reached')}/{s.get('waypoints_total')}, MAE {_f(s.get('mae'), '.3f')}, "
        f"log {result.log_bytes / 1e6:.1f} MB, {len(result.samples)} RSS samples",
        "",
        f"  {'mission time':>13s} {'RSS end MiB':>12s} {'RSS peak':>9s} {'decisions':>9s} "
        f"{'lat p50 ms':>10s} {'lat p99 ms':>10s} {'wall s':>7s}",
    ]
    for b in bins(result, width_s):
        lines.append(f"  {b.label:>13s} {_f(b.rss_end_mib):>12s} {_f(b.rss_peak_mib):>9s} {b.decisions:>9d} "
                     f"{_f(b.lat_p50_ms, '.2f'):>10s} {_f(b.lat_p99_ms, '.2f'):>10s} {_f(b.wall_s, '.0f'):>7s}")
    lines += [
        "",
        f"  start (first tenth): RSS {v.rss_start_mib:.1f} MiB, latency p50 {v.lat_p50_start_ms:.2f} ms, "
        f"p99 {v.lat_p99_start_ms:.2f} ms",
        f"  end   (last tenth):  RSS {v.rss_end_mib:.1f} MiB, latency p50 {v.lat_p50_end_ms:.2f} ms, "
        f"p99 {v.lat_p99_end_ms:.2f} ms",
        f"  RSS growth {v.rss_growth_mib:+.1f} MiB (bound {RSS_GROWTH_MAX_MIB:g}) -> {'OK' if v.rss_ok else 'GROWING'}; "
        f"peak {v.rss_peak_mib:.1f} MiB",
        f"  latency p50 end/start {v.lat_p50_ratio:.2f} (bound {LATENCY_P50_DRIFT_MAX:g}) -> "
        f"{'OK' if v.latency_ok else 'DRIFTING'}",
    ]
    return "\n".join(lines)


def tracemalloc_growth(hours: float, workdir: Path, *, first_snapshot_h: float = 0.25, seed: int = 1,
                       top: int = 15, frames: int = 6) -> str:
    """Fly the soak mission *in this process* under tracemalloc; the allocations that grew between a
    snapshot at ``first_snapshot_h`` and the end, grouped by traceback (where memory accumulates)."""
    import tracemalloc

    from tvpomdp_hil.controller import BrainSettings, MissionController
    from tvpomdp_hil.profiles import load_profile
    from tvpomdp_hil.scenarios import load_scenario
    from tvpomdp_hil.session import RunOptions, run_mission

    scenario_path = workdir / "usv-soak.toml"
    scenario_path.write_text(soak_scenario_toml(hours), encoding="utf-8")
    scenario = load_scenario(scenario_path)
    profile = load_profile("usv")
    snaps: list[tuple[float, tracemalloc.Snapshot]] = []
    next_snap = [first_snapshot_h * 3600.0]

    def tick(t: float, _c: MissionController) -> None:
        if t >= next_snap[0]:
            snaps.append((t, tracemalloc.take_snapshot()))
            next_snap[0] = math.inf

    tracemalloc.start(frames)
    with SitlProcess(["--vehicle", "usv", "--scenario", str(scenario_path), "--lockstep", "--seed", str(seed),
                      "--max-wall-s", str(max(600.0, hours * 3600.0))]) as sitl:
        opts = RunOptions(connect_url=sitl.tcp_url, duration_s=hours * 3600.0, brain=BrainSettings(seed=seed),
                          lockstep=True, log_path=workdir / "tracemalloc.mcap", scenario=scenario.name)
        result = run_mission(profile, scenario.mission, opts, on_tick=tick)
        snaps.append((hours * 3600.0, tracemalloc.take_snapshot()))
    tracemalloc.stop()
    if len(snaps) < 2:
        return f"tracemalloc: no first snapshot (mission ended: {result.end_reason})"
    (t_a, a), (t_b, b) = snaps[0], snaps[-1]
    filters = [tracemalloc.Filter(False, tracemalloc.__file__), tracemalloc.Filter(False, "<frozen *>")]
    a, b = a.filter_traces(filters), b.filter_traces(filters)
    total_a = sum(st.size for st in a.statistics("filename"))
    total_b = sum(st.size for st in b.statistics("filename"))
    lines = [f"tracemalloc: traced Python memory {total_a / 2**20:.2f} MiB at {t_a / 3600:.2f} h -> "
             f"{total_b / 2**20:.2f} MiB at {t_b / 3600:.2f} h ({(total_b - total_a) / 2**10:+.0f} KiB); "
             f"{result.end_reason}", "  largest growth by traceback (outermost frame first; the allocation site is the last):"]
    for st in b.compare_to(a, "traceback")[:top]:
        if st.size_diff <= 0:
            continue
        where = " <- ".join(f"{Path(f.filename).name}:{f.lineno}" for f in st.traceback)
        lines.append(f"  {st.size_diff / 2**10:+9.1f} KiB {st.count_diff:+8d} blocks  {where}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=6.0, help="simulated hours (default 6)")
    ap.add_argument("--sample-s", type=float, default=5.0, help="RSS sampling period, wall s (default 5)")
    ap.add_argument("--bin-h", type=float, default=1.0, help="table rows per this many simulated hours")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-wall-s", type=float, default=None, help="give up after this long (default: hours*1200)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write samples, decisions and verdict as JSON")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep the scenario, log and stderr in DIR")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="instead: fly --hours in-process under tracemalloc and print where memory grew")
    a = ap.parse_args()
    ctx = tempfile.TemporaryDirectory(prefix="soak-") if a.keep is None else None
    workdir = Path(ctx.name if ctx else a.keep)
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        if a.tracemalloc:
            print(tracemalloc_growth(a.hours, workdir, seed=a.seed))
            return 0
        res = run_soak(a.hours, workdir, sample_s=a.sample_s, seed=a.seed, max_wall_s=a.max_wall_s)
        text = report(res, a.bin_h * 3600.0)
        print(text)
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json).write_text(json.dumps({
                "hours": res.hours, "wall_s": res.wall_s, "returncode": res.returncode, "summary": res.summary,
                "samples": [asdict(s) for s in res.samples], "decisions": res.decisions, "t0_boot_s": res.t0_boot_s,
                "verdict": asdict(verdict(res)), "bins": [asdict(b) for b in bins(res, a.bin_h * 3600.0)],
            }, indent=1), encoding="utf-8")
        v = verdict(res)
        return 0 if (res.returncode == 0 and v.rss_ok and v.latency_ok) else 1
    finally:
        if ctx is not None:
            ctx.cleanup()


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    raise SystemExit(main())
