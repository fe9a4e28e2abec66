"""Regression: the controller's fix path on what real autopilots sent (recorded sessions, tests/data).

Each recording's ``/mavlink/in`` frames are fed, in order and on their logged vehicle time, into a
real Vehicle (offline link: the real parser, codec and facade) and a real MissionController (its
fix/timing/repeat path, brain and MCAP log); the controller is put in its mission state at the
moment the recorded vehicle reports armed, as ``start()`` would. No sockets: the recorded autopilot
cannot answer, so set-up is not replayed.

- ArduPilot Rover SITL, motorboat: a 5 Hz GPS streamed at 10 Hz. Before the fix, 207 of 416 fixes
  were "rejected" ("time went backwards (44.435 s after 44.435 s)").
- PX4 SIH rover: ``time_usec = 0`` on every GPS_RAW_INT, ~7.6 per wall second (8 Hz on its clock). Before the fix, all 1616 were
  rejected ("no timestamp") and the controller made 0 decisions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tvpomdp_hil.controller import BrainSettings, MissionBrain, MissionController
from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.mav.link import offline_link
from tvpomdp_hil.mav.vehicle import Vehicle
from tvpomdp_hil.mcaplog.reader import LogReader
from tvpomdp_hil.mcaplog.topics import FIX, FIX_REJECTED, FIX_REPEATED, MAVLINK_IN
from tvpomdp_hil.mcaplog.writer import LogWriter
from tvpomdp_hil.metrics import mission_from_metadata
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.replay import replay_log

DATA = Path(__file__).parent / "data"
ARDUPILOT = DATA / "ardurover-motorboat-session.mavlink-in.mcap"
PX4 = DATA / "px4-sih-rover-session.mcap"


def _meta(reader: LogReader, name: str) -> dict[str, str]:
    """A metadata record of a controller log, or of an extract (``source_`` + its name)."""
    md = reader.read_metadata()
    return md.get(name) or md[f"source_{name}"]


def replay_session(path: Path, vehicle_name: str, log_path: Path) -> tuple[MissionController, dict[str, Any]]:
    """Feed a recording's vehicle frames through Vehicle + MissionController; return it and its summary."""
    reader = LogReader(path, topics=[MAVLINK_IN])
    origin = _meta(reader, "origin")
    mission = mission_from_metadata(_meta(reader, "mission"))
    profile = load_profile(vehicle_name)
    now = {"s": 0.0}
    link = offline_link(clock_ns=lambda: int(now["s"] * 1e9))
    vehicle = Vehicle(link, clock=lambda: now["s"])
    brain = MissionBrain(profile, mission, BrainSettings(seed=0))
    log = LogWriter(log_path, metadata={**_meta(reader, "run"), "origin": origin, "mission": _meta(reader, "mission")})
    ctl = MissionController(vehicle, brain, log, duration_s=1e9, truth=False, wall_ns=lambda: int(now["s"] * 1e9))
    ctl.origin = GeoOrigin(float(origin["lat_deg"]), float(origin["lon_deg"]), float(origin["alt_m"]))
    ctl.metrics = type(ctl.metrics)(mission, profile.reward, ctl.origin)
    for rec in reader:
        now["s"] = rec.log_time_ns / 1e9
        link.feed(rec.data, queue=True)
        items = vehicle.poll()
        if ctl.t0_boot_s is None and vehicle.armed:
            ctl.t0_boot_s = ctl._now_ns() / 1e9  # the moment start() would have set
        ctl._handle_all(items, ctl.wall_ns())
    summary = ctl.summary()
    log.add_metadata("summary", {**summary, "end_reason": "end of recording"})
    log.close()
    return ctl, summary


def topic_counts(path: Path) -> dict[str, int]:
    reader = LogReader(path, topics=[FIX, FIX_REJECTED, FIX_REPEATED])
    reader.read_all()
    return reader.report.per_topic


@pytest.mark.slow
def test_ardupilot_5hz_gps_at_10hz_is_repeats_not_rejects(tmp_path):
    out = tmp_path / "ardupilot.mcap"
    ctl, s = replay_session(ARDUPILOT, "usv", out)
    assert ctl.t0_boot_s is not None and ctl.vehicle.reboots == 0
    assert s["fixes_rejected"] == 0
    # every reading came twice (207 repeats before the fix; here the whole armed part)
    assert s["fixes"] > 150 and abs(s["fixes_repeated"] - s["fixes"]) <= 3
    assert s["fix_rate_hz"] == pytest.approx(5.0, abs=0.1)
    assert s["decisions"] >= 4
    counts = topic_counts(out)
    assert counts.get(FIX_REPEATED) == s["fixes_repeated"] and counts.get(FIX_REJECTED, 0) == 0
    # the log replays to the same figures, repeats and rate included
    r = replay_log(out)[0]
    assert (r["fixes"], r["fixes_repeated"], r["fixes_rejected"]) == (s["fixes"], s["fixes_repeated"], 0)
    assert r["fix_rate_hz"] == pytest.approx(s["fix_rate_hz"])


@pytest.mark.slow
def test_px4_fixes_without_time_usec_are_timed_by_the_boot_clock(tmp_path):
    out = tmp_path / "px4.mcap"
    ctl, s = replay_session(PX4, "turtlebot", out)
    assert ctl.t0_boot_s is not None
    assert s["fixes_rejected"] == 0 and s["fixes_repeated"] == 0
    assert s["fixes"] > 1400  # over the ~200 s armed
    # 8 Hz on PX4's own clock (fixes 125 ms apart); the 7.6 Hz of the notes is per wall second of a
    # simulator running slightly slower than real time
    assert s["fix_rate_hz"] == pytest.approx(8.0, abs=0.1)
    assert s["decisions"] >= 5  # 30 s steps; the recorded run made 0
    assert ctl.fix_clock.last_t_ns is not None
    # PX4's boot times step back by a few ms between message types (DISTANCE_SENSOR, ...): no reboot
    assert ctl.vehicle.reboots == 0
