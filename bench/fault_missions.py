"""Missions under link faults: controller ⇄ fault-injecting proxy ⇄ SITL, three processes on loopback.

    .venv/bin/python bench/fault_missions.py                         # every profile, 120 sim-s each
    .venv/bin/python bench/fault_missions.py --profile loss30 --duration 300 --seeds 3

The proxy works on wall time, so the SITL runs at ``--speedup K`` (not lockstep) and the controller
gets ``run --speedup K`` (its vehicle-time timers scale with it). Profiles (both directions):

- ``loss30``: 30 % frame loss (K = 4);
- ``latency500``: 500 ms added latency each way (K = 2: the command timeout is 3 vehicle-s, i.e.
  1.5 wall-s at K = 2, above the 1 s round trip; at K = 4 it would be 0.75 wall-s, below it);
- ``corrupt1e-3``: byte corruption 1e-3 per byte, given to the proxy as a per-bit rate
  ``--corrupt 1.25e-4`` (1 - (1 - 1.25e-4)^8 = 1.0e-3 per byte) (K = 4);
- ``outage5s``: a 5 s wall outage (both directions) starting 30 s after the proxy's first frame,
  i.e. mid-mission (K = 1, so it is also 5 s of vehicle time).

Per run it checks and reports: the mission outcome (end reason, waypoints, decisions, link events);
exceptions (non-zero exit or a traceback on stderr); and the fix ledger:

- *received*: GPS_RAW_INT frames in the log's raw ``/mavlink/in`` channel (the link's tap logs every
  frame that passed CRC, so these are exactly the fixes the controller received);
- *logged*: ``/fix`` + ``/fix/rejected`` + ``/fix/repeated`` records (a duplicated frame is a repeat); every received fix from the first logged one to the
  last logged one must be among them (matched by ``time_usec``), ``missing`` counts those that are
  not; received fixes before that window arrived before arming, those after it during the final
  HOLD (the mission had ended) — both are reported;
- *proxy*: GPS_RAW_INT frames the proxy wrote downstream with at least one intact copy
  (``unique_intact_out_by_msgid["24"]``); ``proxy - received`` is what was delivered but never parsed:
  frames in flight when the controller closed its socket, plus (under corruption) intact frames the
  receiver's parser lost while resynchronising after a corrupted one.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sitl.testing import SitlProcess  # noqa: E402
from tvpomdp_hil.mav.dialect import mavlink, new_parser  # noqa: E402
from tvpomdp_hil.mcaplog import topics  # noqa: E402
from tvpomdp_hil.mcaplog.reader import LogReader, decode_metadata_value  # noqa: E402
from tvpomdp_hil.mcaplog.topics import FIX_REPEATED  # noqa: E402
from tvpomdp_hil.proxy.testing import ProxyProcess  # noqa: E402

CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
GPS_RAW_INT = 24
HEARTBEAT = 0
COMPLETED = ("time limit", "controller judged the goal reached")
"""End reasons of a mission that ran to its end."""
SAFE_ENDS = ("pilot took over", "disarmed")
"""Documented early ends (README, "What the controller does when things go wrong")."""


@dataclass(frozen=True)
class Profile:
    name: str
    proxy_args: tuple[str, ...]
    speedup: float
    description: str


PROFILES: dict[str, Profile] = {p.name: p for p in (
    Profile("loss30", ("--loss", "0.3"), 4.0, "30% frame loss both ways"),
    Profile("latency500", ("--latency", "500"), 2.0, "500 ms latency both ways"),
    Profile("corrupt1e-3", ("--corrupt", "1.25e-4"), 4.0, "1e-3/byte corruption (1.25e-4/bit) both ways"),
    Profile("outage5s", ("--outage", "30+5", "--outage-from", "first-frame"), 1.0, "5 s outage both ways at 30 s"),
)}


@dataclass
class FixLedger:
    received: int = 0
    """GPS_RAW_INT frames in /mavlink/in."""
    logged: int = 0
    """/fix + /fix/rejected + /fix/repeated records."""
    accepted: int = 0
    rejected: int = 0
    repeated: int = 0
    in_window: int = 0
    """Received fixes between the first and the last logged one (inclusive)."""
    missing: int = 0
    """Received in that window but neither in /fix nor /fix/rejected."""
    logged_not_received: int = 0
    """Logged fixes with no raw frame (should be 0)."""
    before: int = 0
    """Received before the first logged fix (before arming)."""
    after: int = 0
    """Received after the last logged fix (during the final HOLD)."""
    before_last_t_s: float | None = None
    """Mission time of the last fix received before the window (< 0: before arming)."""
    after_first_t_s: float | None = None
    """Mission time of the first fix received after the window (>= the time limit: after the loop)."""
    proxy_delivered: int | None = None
    """GPS_RAW_INT frames the proxy wrote downstream with an intact copy."""
    rejected_reasons: dict[str, int] = field(default_factory=dict)


@dataclass
class FaultRun:
    profile: str
    seed: int
    speedup: float
    duration_s: float
    returncode: int | None
    wall_s: float
    end_reason: str
    waypoints_reached: int | None
    waypoints_total: int | None
    decisions: int | None
    exceptions: int
    """Tracebacks on the controller's stderr, plus one for a non-zero exit or a missing summary."""
    events: dict[str, int]
    link_lost_at_s: list[float]
    """Mission time of each link_lost event."""
    ledger: FixLedger
    proxy_down: dict[str, int]
    proxy_up: dict[str, int]
    raw_in_frames: int
    """Frames in the log's /mavlink/in (every frame the controller parsed)."""
    raw_in_unknown: int
    """Of those, frames with an id the dialect does not know. The link passes unknown ids on by design
    (a newer dialect), and pymavlink cannot check their CRC (no CRC_EXTRA), so under corruption a frame
    whose id bits were flipped lands in the raw log as ``UNKNOWN_<id>``; the vehicle ignores it."""
    proxy_intact_out: int
    """Intact frame copies the proxy wrote downstream (all message ids)."""
    stderr_tail: str
    log_truncated: bool

    @property
    def completed(self) -> bool:
        return self.end_reason.startswith(COMPLETED)

    @property
    def safe_end(self) -> bool:
        return self.completed or any(s in self.end_reason for s in SAFE_ENDS)


def _msg_id(frame: bytes) -> int:
    if frame[:1] == b"\xfd" and len(frame) >= 10:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    if frame[:1] == b"\xfe" and len(frame) >= 6:
        return frame[5]
    return -1


def fix_ledger(log: Path) -> tuple[FixLedger, dict[str, Any]]:
    """Compare the GPS_RAW_INT frames in ``/mavlink/in`` with ``/fix`` + ``/fix/rejected`` (see module doc)."""
    reader = LogReader(log, topics=[topics.MAVLINK_IN, topics.FIX, topics.FIX_REJECTED, FIX_REPEATED, topics.EVENT,
                                    topics.DECISION])
    parser = new_parser()
    raw: list[int] = []  # time_usec of each GPS_RAW_INT received, in arrival order
    logged: Counter[int] = Counter()
    led = FixLedger()
    reasons: Counter[str] = Counter()
    events: list[dict[str, Any]] = []
    raw_frames = 0
    raw_unknown = 0
    t0_ns: int | None = None
    for rec in reader.records():
        if rec.topic == topics.MAVLINK_IN:
            raw_frames += 1
            raw_unknown += _msg_id(rec.data) not in mavlink.mavlink_map
            if _msg_id(rec.data) == GPS_RAW_INT:
                msg = parser.decode(bytearray(rec.data))
                raw.append(int(msg.time_usec))
        elif rec.topic == topics.FIX:
            led.accepted += 1
            logged[rec.log_time_ns // 1000] += 1
        elif rec.topic == topics.FIX_REJECTED:
            led.rejected += 1
            logged[int(rec.data["time_usec"])] += 1
            reasons[str(rec.data["reason"]).split("(")[0].strip()] += 1
        elif rec.topic == FIX_REPEATED:
            led.repeated += 1
            logged[int(rec.data["time_usec"])] += 1
        elif rec.topic == topics.EVENT:
            events.append({"kind": rec.data.get("kind"), "t_ns": rec.log_time_ns})
        elif rec.topic == topics.DECISION and t0_ns is None:
            # a decision is logged at its fix's time: that time minus its mission time is the mission's origin
            t0_ns = rec.log_time_ns - round(float(rec.data["t_s"]) * 1e9)
    led.received = len(raw)
    led.logged = led.accepted + led.rejected + led.repeated
    led.rejected_reasons = dict(reasons)
    in_log = [i for i, t in enumerate(raw) if t in logged]
    if in_log:
        lo, hi = in_log[0], in_log[-1]
        led.before, led.after = lo, len(raw) - 1 - hi
        window = Counter(raw[lo:hi + 1])
        led.in_window = hi - lo + 1
        led.missing = sum(max(0, n - logged.get(t, 0)) for t, n in window.items())
        led.logged_not_received = sum(max(0, n - window.get(t, 0)) for t, n in logged.items())
        if t0_ns is not None:
            if lo > 0:
                led.before_last_t_s = raw[lo - 1] / 1e6 - t0_ns / 1e9
            if hi < len(raw) - 1:
                led.after_first_t_s = raw[hi + 1] / 1e6 - t0_ns / 1e9
    else:
        led.before = len(raw)
        led.logged_not_received = led.logged
    meta = {name: {k: decode_metadata_value(v) for k, v in m.items()} for name, m in reader.metadata.items()}
    return led, {"events": events, "raw_in_frames": raw_frames, "raw_in_unknown": raw_unknown,
                 "truncated": reader.truncated, "meta": meta,
                 "t0_ns": t0_ns}


def _counts(d: dict[str, Any]) -> dict[str, int]:
    keys = ("frames_in", "frames_out", "dropped", "outage_dropped", "corrupted", "bits_flipped", "delayed",
            "no_peer_dropped", "send_errors", "pending", "mean_delay_ms")
    return {k: int(d.get(k, 0)) for k in keys}


def run_profile(profile: Profile, workdir: Path, *, duration_s: float = 60.0, seed: int = 0,
                scenario: str = "usv-s2") -> FaultRun:
    """SITL (``--speedup K``) ← proxy (the profile's faults) ← ``tvpomdp-hil run``; analyse the log."""
    workdir.mkdir(parents=True, exist_ok=True)
    log = workdir / f"{profile.name}-seed{seed}.mcap"
    k = profile.speedup
    wall_budget = duration_s / k + 120.0
    sitl_args = ["--scenario", scenario, "--speedup", f"{k:g}", "--seed", str(seed),
                 "--max-wall-s", str(int(wall_budget + 60))]
    err_path = workdir / f"{profile.name}-seed{seed}.stderr"
    proc: subprocess.Popen[str] | None = None
    with SitlProcess(sitl_args) as sitl, ProxyProcess(
        sitl.tcp_url, [*profile.proxy_args, "--seed", str(seed), "--quiet"], listen="tcpin:127.0.0.1:0",
        stats_json=workdir / f"{profile.name}-seed{seed}.proxy.json", max_duration_s=wall_budget + 30,
    ) as px, open(err_path, "w+", encoding="utf-8") as err:
        cmd = [CLI, "run", "--connect", f"tcp:127.0.0.1:{px.port}", "--scenario", scenario, "--yes", "--json",
               "--log", str(log), "--speedup", f"{k:g}", "--duration", f"{duration_s:g}", "--seed", str(seed)]
        t0 = time.monotonic()
        try:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
            try:
                out, _ = proc.communicate(timeout=wall_budget)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate(timeout=10)
            wall = time.monotonic() - t0
            sitl.stop()  # nothing more downstream: the proxy's counts are final once it stops
            stats = px.stop()
        finally:
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(10)
        err.seek(0)
        stderr = err.read()
    summary: dict[str, Any] = {}
    lines = (out or "").strip().splitlines()
    try:
        summary = json.loads(lines[-1]) if lines else {}
    except ValueError:
        summary = {}
    exceptions = stderr.count("Traceback (most recent call last)")
    if proc is None or proc.returncode != 0 or not summary:
        exceptions += 1 if exceptions == 0 else 0
    led, info = fix_ledger(log) if log.exists() else (FixLedger(), {"events": [], "raw_in_frames": 0,
                                                                     "raw_in_unknown": 0, "truncated": True, "meta": {}, "t0_ns": None})
    led.proxy_delivered = int(stats["down"].get("unique_intact_out_by_msgid", {}).get(str(GPS_RAW_INT), 0))
    kinds = Counter(str(e["kind"]) for e in info["events"])
    t0_ns = info.get("t0_ns")
    lost_at = [(e["t_ns"] - t0_ns) / 1e9 for e in info["events"] if e["kind"] == "link_lost" and t0_ns is not None]
    return FaultRun(
        profile.name, seed, k, duration_s, None if proc is None else proc.returncode, wall,
        str(summary.get("end_reason", "")), summary.get("waypoints_reached"), summary.get("waypoints_total"),
        summary.get("decisions"), exceptions, dict(kinds), lost_at, led, _counts(stats["down"]), _counts(stats["up"]),
        int(info["raw_in_frames"]), int(info["raw_in_unknown"]), sum(int(v) for v in stats["down"].get("intact_out_by_msgid", {}).values()),
        stderr[-3000:], bool(info["truncated"]),
    )


def _t(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def table(runs: list[FaultRun]) -> str:
    """One row per run: outcome, fixes received vs logged vs delivered, exceptions."""
    head = (f"{'profile':12s} {'seed':>4s} {'K':>3s} {'end':24s} {'wp':>7s} {'dec':>4s} {'lost':>4s} "
            f"{'proxy':>6s} {'recv':>6s} {'logged':>6s} {'rej':>4s} {'miss':>4s} {'pre':>4s} {'post':>4s} "
            f"{'exc':>3s} {'wall':>5s}")
    rows = [head, "-" * len(head)]
    for r in runs:
        led = r.ledger
        end = r.end_reason.replace("reached", "").strip()[:24]
        rows.append(
            f"{r.profile:12s} {r.seed:>4d} {r.speedup:>3g} {end:24s} "
            f"{str(r.waypoints_reached) + '/' + str(r.waypoints_total):>7s} {r.decisions!s:>4s} "
            f"{r.events.get('link_lost', 0):>4d} {led.proxy_delivered!s:>6s} {led.received:>6d} {led.logged:>6d} "
            f"{led.rejected:>4d} {led.missing:>4d} {led.before:>4d} {led.after:>4d} {r.exceptions:>3d} {r.wall_s:>5.0f}"
        )
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", action="append", choices=sorted(PROFILES), help="profile(s) to run (default: all)")
    ap.add_argument("--duration", type=float, default=120.0, help="mission time limit, simulated s (default 120)")
    ap.add_argument("--seeds", type=int, default=1, help="runs per profile, seeds 0..N-1")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write every run as JSON")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep logs, stderr and proxy stats in DIR")
    a = ap.parse_args()
    ctx = tempfile.TemporaryDirectory(prefix="faults-") if a.keep is None else None
    workdir = Path(ctx.name if ctx else a.keep)
    runs: list[FaultRun] = []
    try:
        for name in a.profile or list(PROFILES):
            for seed in range(a.seeds):
                r = run_profile(PROFILES[name], workdir, duration_s=a.duration, seed=seed)
                runs.append(r)
                print(f"  {name} seed {seed}: {r.end_reason or 'NO SUMMARY'} ({r.wall_s:.0f} s wall)",
                      file=sys.stderr, flush=True)
    finally:
        if ctx is not None:
            ctx.cleanup()
    print(table(runs))
    print("\nproxy: wp = waypoints reached/total, dec = decisions, lost = link_lost events; fixes: proxy = GPS_RAW_INT "
          "delivered intact downstream, recv = in /mavlink/in, logged = /fix + /fix/rejected, rej = rejected, "
          "miss = received during the mission but not logged, pre/post = received before arming / in the final HOLD")
    for r in runs:
        d = r.proxy_down
        print(f"  {r.profile} seed {r.seed}: down {d['frames_in']} in, {d['dropped']} lost, {d['outage_dropped']} in "
              f"outage, {d['corrupted']} corrupted, {d['frames_out']} out; up {r.proxy_up['frames_in']} in, "
              f"{r.proxy_up['dropped']} lost; frames intact out {r.proxy_intact_out} vs in the log {r.raw_in_frames} "
              f"({r.raw_in_unknown} of unknown id: corrupted ids, CRC uncheckable); "
              f"fix window: last pre-arming fix at {_t(r.ledger.before_last_t_s)} s, first post-loop fix at "
              f"{_t(r.ledger.after_first_t_s)} s; events {dict(sorted(r.events.items()))}; link lost at "
              f"{[round(t, 1) for t in r.link_lost_at_s]} s")
    if a.json:
        Path(a.json).write_text(json.dumps([asdict(r) for r in runs], indent=1), encoding="utf-8")
    ok = all(r.safe_end and r.exceptions == 0 and r.ledger.missing == 0 for r in runs)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
