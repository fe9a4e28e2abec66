"""The MAVLink edge: links (:mod:`.link`), pure codec (:mod:`.codec`), vehicle facade (:mod:`.vehicle`).

Only :func:`tvpomdp_hil.mav.link.connect` opens links. Everything speaks MAVLink 2 with the
``ardupilotmega`` dialect (see :mod:`.dialect` for why that is pinned once, explicitly).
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
    "SimState", "StatusText", "StreamResult", "SystemTime", "Vehicle", "VehicleError", "VehicleEvent",
    "VehicleKind", "VehicleState", "connect", "offline_link", "parse_url",
]
