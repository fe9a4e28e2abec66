"""The MAVLink edge: links (:mod:`.link`), pure codec (:mod:`.codec`), vehicle facade (:mod:`.vehicle`).

Only :func:`tvpomdp_hil.mav.link.connect` opens links. Everything speaks MAVLink 2 with the
``ardupilotmega`` dialect (see :mod:`.dialect` for why that is pinned once, explicitly).

A controller loop uses it like this::

    link = connect("udpin:127.0.0.1:14550")
    link.add_tap(log.mavlink_tap())              # every raw frame in/out into the MCAP log
    v = Vehicle(link)                            # our GCS heartbeat, sysid 255, 1 Hz
    v.wait_heartbeat(10); v.wait_gps_fix(3, 30); v.wait_home(10)
    v.request_streams({24: 10, 33: 10})          # GPS_RAW_INT, GLOBAL_POSITION_INT at 10 Hz
    v.arm()                                      # ArduPilot: GUIDED then arm; PX4: start_guided first
    v.start_guided(Setpoint(heading_rad=0.0, speed_mps=0.0))
    while running:
        for r in v.pump(0.01):                   # telemetry, re-sends, heartbeats, link watchdog
            if isinstance(r.item, Fix): ...
        for e in v.drain_events(): ...           # link_lost, pilot_took_over, ...
        if v.can_command: v.send_setpoint(Setpoint(h, s))
    v.hold()
"""

from __future__ import annotations

from tvpomdp_hil.mav.codec import (
    TRUE_T_NAME,
    Attitude,
    Autopilot,
    CommandAck,
    Fix,
    GlobalPosition,
    HomePosition,
    NamedValue,
    SimState,
    StatusText,
    SystemTime,
    TimeSync,
    VehicleKind,
    VehicleState,
)
from tvpomdp_hil.mav.link import Link, LinkStats, RawFrame, connect, offline_link, parse_url
from tvpomdp_hil.mav.vehicle import (
    ArduPilotSetpointForm,
    EventKind,
    Received,
    Setpoint,
    StreamResult,
    Vehicle,
    VehicleError,
    VehicleEvent,
)

__all__ = [
    "TRUE_T_NAME", "ArduPilotSetpointForm", "Attitude", "Autopilot", "CommandAck", "EventKind", "Fix",
    "GlobalPosition", "HomePosition", "Link", "LinkStats", "NamedValue", "RawFrame", "Received", "Setpoint",
    "SimState", "StatusText", "StreamResult", "SystemTime", "TimeSync", "Vehicle", "VehicleError", "VehicleEvent",
    "VehicleKind", "VehicleState", "connect", "offline_link", "parse_url",
]
