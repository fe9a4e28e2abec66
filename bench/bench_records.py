"""Time per GPS fix of the controller's path outside the brain: fix judging, geodesy, and the records
(made, logged to MCAP, scored by the metrics, handed to the sinks).

    .venv/bin/python bench/bench_records.py [--log tests/data/ardurover-motorboat-session.mavlink-in.mcap]
                                            [--vehicle usv] [--repeat 5] [--truth]

A recorded run's ``/mavlink/in`` frames are fed, in order and on their logged vehicle time, into a
real :class:`~tvpomdp_hil.mav.vehicle.Vehicle` (offline link) and a real
:class:`~tvpomdp_hil.controller.MissionController` writing a real MCAP log, as
``tests/test_recorded_sessions.py`` does; the controller is put in its mission state when the
recording reports armed. The time (``time.perf_counter``: ~0.1 us a call here, where
``thread_time`` costs ~7 us and would dominate) of the controller's handling of the vehicle's messages
is split into the brain's share (``MissionBrain.on_fix`` and ``decide``, timed by wrappers) and the
rest; the rest per accepted fix is the figure. It is wall time of a single thread that never waits,
so on a loaded machine preemption inflates it: the minimum over ``--repeat`` runs is printed. The vehicle facade's parsing is
outside both. It uses only the controller's constructor, ``_handle_all`` and ``summary``, so the same
script measures an older checkout (``PYTHONPATH=/path/to/checkout``). Figures only.

``--log`` also takes a controller log of a SITL run (its ``/mavlink/in`` holds the SITL's frames;
with ``--truth`` its ground truth is logged and scored too).

``--micro`` times the record path alone: for each ``/fix`` of a controller log (default: a lockstep
SITL run flown first, usv-s2 seed 3, 60 s, in-process) the three records the loop writes per fix
(``/fix``, ``/track``, ``/truth/position``) are made from their values and emitted through a real
:class:`~tvpomdp_hil.runloop.RunLoop` (real MCAP writer, real metrics; ``--live``: plus an idle
:class:`~tvpomdp_hil.live.LiveView` sink), in the form the checkout uses: typed records
(:mod:`tvpomdp_hil.records`) where it has them, else the dicts and topics of the loop before them.
CPU time of the process (``time.process_time``, read once per pass) per fix, the minimum over
``--repeat`` passes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

from tvpomdp_hil.controller import BrainSettings, MissionBrain, MissionController
from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.mav.link import offline_link
from tvpomdp_hil.mav.vehicle import Vehicle
from tvpomdp_hil.mcaplog.reader import LogReader
from tvpomdp_hil.mcaplog.topics import MAVLINK_IN
from tvpomdp_hil.mcaplog.writer import LogWriter
from tvpomdp_hil.metrics import mission_from_metadata
from tvpomdp_hil.profiles import load_profile

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_LOG = ROOT / "tests" / "data" / "ardurover-motorboat-session.mavlink-in.mcap"


def _meta(md: dict[str, dict[str, str]], name: str) -> dict[str, str]:
    return md.get(name) or md[f"source_{name}"]


class BrainTimer:
    """Wraps a brain's ``on_fix`` and ``decide`` to add up their time (ns)."""

    def __init__(self, brain: MissionBrain) -> None:
        self.ns = 0
        for name in ("on_fix", "decide"):
            setattr(brain, name, self._timed(getattr(brain, name)))

    def _timed(self, fn: Any) -> Any:
        def call(*args: Any) -> Any:
            t0 = time.perf_counter_ns()
            try:
                return fn(*args)
            finally:
                self.ns += time.perf_counter_ns() - t0

        return call


def run_once(frames: list[tuple[int, bytes]], md: dict[str, dict[str, str]], vehicle_name: str, truth: bool,
             out: Path) -> dict[str, Any]:
    origin = _meta(md, "origin")
    mission = mission_from_metadata(_meta(md, "mission"))
    profile = load_profile(vehicle_name)
    now = {"s": 0.0}
    link = offline_link(clock_ns=lambda: int(now["s"] * 1e9))
    vehicle = Vehicle(link, clock=lambda: now["s"])
    brain = MissionBrain(profile, mission, BrainSettings(seed=0))
    timer = BrainTimer(brain)
    log = LogWriter(out, metadata={**_meta(md, "run"), "origin": origin, "mission": _meta(md, "mission")})
    ctl = MissionController(vehicle, brain, log, duration_s=1e9, truth=truth, wall_ns=lambda: int(now["s"] * 1e9))
    ctl.origin = GeoOrigin(float(origin["lat_deg"]), float(origin["lon_deg"]), float(origin["alt_m"]))
    ctl.metrics = type(ctl.metrics)(mission, profile.reward, ctl.origin)
    handle_ns = 0
    for t_ns, data in frames:
        now["s"] = t_ns / 1e9
        link.feed(data, queue=True)
        items = vehicle.poll()
        if ctl.t0_boot_s is None and vehicle.armed:
            ctl.t0_boot_s = ctl._now_ns() / 1e9  # the moment start() would have set
        t0 = time.perf_counter_ns()
        ctl._handle_all(items, ctl.wall_ns())
        handle_ns += time.perf_counter_ns() - t0
    summary = ctl.summary()
    log.close()
    return {"handle_ns": handle_ns, "brain_ns": timer.ns, "fixes": summary["fixes"],
            "handled": summary["fixes"] + summary["fixes_repeated"] + summary["fixes_rejected"],
            "decisions": summary["decisions"], "log_messages": log.message_count}


def _fly_sitl_log(out: Path) -> Path:
    from sitl.cli import InprocSitl
    from tvpomdp_hil.scenarios import load_scenario
    from tvpomdp_hil.session import RunOptions, run_mission

    sc = load_scenario("usv-s2")
    args = ["--vehicle", "usv", "--scenario", "usv-s2", "--seed", "3", "--lockstep", "--epoch", "1767225600"]
    with InprocSitl(args, name="bench-records") as sitl:
        run_mission(load_profile("usv"), sc.mission, RunOptions(connect_url=sitl.url, duration_s=60.0, lockstep=True,
                                                                brain=BrainSettings(seed=3), log_path=out))
    return out


def micro(log_path: Path | None, repeat: int, live: bool) -> None:
    from tvpomdp_hil.mcaplog import topics
    from tvpomdp_hil.metrics import RunMetrics
    from tvpomdp_hil.runloop import RunLoop

    if hasattr(RunMetrics, "on"):
        from tvpomdp_hil import records
    else:  # a checkout before the typed records: the dicts its loop built
        records = None
        from tvpomdp_hil.mcaplog.schemas import location_fix
    with tempfile.TemporaryDirectory() as tmp:
        src = log_path or _fly_sitl_log(Path(tmp) / "src.mcap")
        reader = LogReader(src, topics=[topics.FIX, "/track", topics.TRUTH_POSITION])
        md = reader.read_metadata()
        fixes, track, truth = [], [], []
        for r in reader.read_all():
            d = r.data
            if r.topic == topics.FIX:
                fixes.append((r.log_time_ns, d["latitude"], d["longitude"], d["altitude"],
                              d["position_covariance"][0] ** 0.5))
            elif r.topic == "/track":
                track.append((d["t_s"], d["east_m"], d["north_m"]))
            else:
                truth.append((r.log_time_ns, d["latitude"], d["longitude"]))
        n = min(len(fixes), len(track), len(truth))
        o = md["origin"]
        origin = GeoOrigin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_m"]))
        mission = mission_from_metadata(md["mission"])
        reward = load_profile("usv").reward
        sinks = []
        if live:
            from tvpomdp_hil.live import LiveView

            sinks.append(LiveView(0))
        best = float("inf")
        for k in range(max(1, repeat)):
            log = LogWriter(Path(tmp) / f"micro{k}.mcap")
            loop = RunLoop(Vehicle(offline_link()), log, RunMetrics(mission, reward, origin), duration_s=1e9,
                           lockstep=True, truth=True, wait_timeout_s=1.0, on_ready=None, log_path=None, sinks=sinks)
            emit = loop.emit
            t0 = time.process_time_ns()
            if records is not None:
                GpsFix, TrackPoint, TruthPosition = records.GpsFix, records.TrackPoint, records.TruthPosition
                for (t_ns, lat, lon, alt, sig), (t, e, nn), (tt_ns, tlat, tlon) in zip(fixes[:n], track[:n], truth[:n], strict=True):
                    emit(GpsFix(t_ns, lat, lon, alt, sig), t_ns)
                    emit(TrackPoint(t, e, nn), t_ns)
                    emit(TruthPosition(tt_ns, tlat, tlon), tt_ns)
            else:
                for (t_ns, lat, lon, alt, sig), (t, e, nn), (tt_ns, tlat, tlon) in zip(fixes[:n], track[:n], truth[:n], strict=True):
                    emit(topics.FIX, location_fix(t_ns, lat, lon, alt, h_sigma_m=sig), t_ns)
                    emit("/track", {"t_s": t, "east_m": e, "north_m": nn}, t_ns)
                    emit(topics.TRUTH_POSITION, location_fix(tt_ns, tlat, tlon, 0.0, frame_id="truth"), tt_ns)
            best = min(best, (time.process_time_ns() - t0) / n / 1e3)
            summary = loop.metrics.summary()
            log.close()
        for s in sinks:
            s.close()
    import tvpomdp_hil

    form = "typed records" if records is not None else "dicts"
    print(f"code: {Path(tvpomdp_hil.__file__).parent} ({form}); {n} fixes, {summary['fixes']} scored"
          f"{', idle live view' if live else ''}")
    print(f"record path per fix (/fix + /track + /truth/position: make, log, score{', sink' if live else ''}): "
          f"{best:.1f} us of CPU (min of {max(1, repeat)} passes)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, default=DEFAULT_LOG)
    ap.add_argument("--vehicle", default="usv")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--truth", action="store_true", help="log and score the recording's ground truth (SITL logs)")
    ap.add_argument("--micro", action="store_true", help="time the record path alone (see above)")
    ap.add_argument("--live", action="store_true", help="with --micro: an idle live view as a sink")
    args = ap.parse_args()
    if args.micro:
        micro(args.log if args.log != DEFAULT_LOG else None, args.repeat, args.live)
        return
    reader = LogReader(args.log, topics=[MAVLINK_IN])
    frames = [(r.log_time_ns, bytes(r.data)) for r in reader.read_all()]
    md = reader.read_metadata()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(max(1, args.repeat)):
            runs.append(run_once(frames, md, args.vehicle, args.truth, Path(tmp) / f"run{k}.mcap"))
    best = min(runs, key=lambda r: r["handle_ns"] - r["brain_ns"])
    n = best["fixes"]
    import tvpomdp_hil

    print(f"code: {Path(tvpomdp_hil.__file__).parent}")
    print(f"recording: {args.log.name}: {len(frames)} frames in; {n} fixes accepted, {best['handled'] - n} repeated "
          f"or rejected, {best['decisions']} decisions, {best['log_messages']} log messages")
    print(f"per accepted fix (min of {len(runs)} runs): controller {best['handle_ns'] / n / 1e3:.1f} us, "
          f"brain {best['brain_ns'] / n / 1e3:.1f} us, outside the brain {(best['handle_ns'] - best['brain_ns']) / n / 1e3:.1f} us")
    spread = sorted((r["handle_ns"] - r["brain_ns"]) / n / 1e3 for r in runs)
    print(f"outside the brain over the runs: {', '.join(f'{v:.1f}' for v in spread)} us")


if __name__ == "__main__":
    main()
