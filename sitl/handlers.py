"""What the vehicle does with each MAVLink message it receives (a mixin of :class:`~sitl.server.SitlServer`).

Commands are always answered with COMMAND_ACK (ACCEPTED, FAILED, DENIED or UNSUPPORTED) before any
message they produce, as ArduPilot does; setpoints are converted from their MAVLink frame into the
autopilot's local north/east frame and handed to :class:`~sitl.autopilot.Autopilot`, which applies
Rover's rules. Non-finite inputs are refused, never propagated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from .autopilot import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Mode, Severity
from .links import Channel
from .mavlink import mavlink
from .missionproto import GLOBAL_FRAMES_INT, NAV_WAYPOINT, Item
from .streams import STREAMABLE
from .telemetry import BOARD_ID, FIRMWARE_BANNER
from .vehicle import TICK_US

if TYPE_CHECKING:
    from .faults import LinkFaults
    from .missionproto import MissionProtocol
    from .params import ParamStore
    from .server import Counters, ServerOptions
    from .signing import Signing
    from .telemetry import Telemetry
    from .vehicle import VehicleSim

OWN_COMPID = 1
MAV_CMD = {
    "NAV_RETURN_TO_LAUNCH": 20, "DO_SET_MODE": 176, "DO_CHANGE_SPEED": 178, "DO_SET_HOME": 179,
    "DO_REPOSITION": 192, "NAV_SET_YAW_SPEED": 213, "DO_SET_MISSION_CURRENT": 224, "MISSION_START": 300,
    "COMPONENT_ARM_DISARM": 400, "GET_HOME_POSITION": 410, "GET_MESSAGE_INTERVAL": 510,
    "SET_MESSAGE_INTERVAL": 511, "REQUEST_MESSAGE": 512, "REQUEST_PROTOCOL_VERSION": 519,
    "REQUEST_AUTOPILOT_CAPABILITIES": 520,
}
FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_FAIL, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 1, 7, 10


class MessageHandlers:
    """Incoming-message handlers; the server supplies state and the output methods."""

    sim: VehicleSim
    p: ParamStore
    tele: Telemetry
    opts: ServerOptions
    mission: MissionProtocol
    counters: Counters
    faults: LinkFaults
    _param_q: dict[int, tuple[Channel, int]]
    send: Callable[..., None]
    broadcast: Callable[[mavlink.MAVLink_message | None], None]
    advance: Callable[[], None]
    param_value: Callable[..., mavlink.MAVLink_message]
    _drain_params: Callable[[], None]
    _build: Callable[[int], list[mavlink.MAVLink_message]]
    signing: Signing
    apply_signing: Callable[[], None]

    def _handle(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        sysid = m.get_srcSystem()
        own = int(self.p["MAV_SYSID"])
        if sysid == own and m.get_srcComponent() == OWN_COMPID:
            return  # our own echo
        if int(self.p.get("MAV_OPTIONS", 0)) & 1 and sysid not in (int(self.p["MAV_GCS_SYSID"]), own):
            if m.get_type() not in ("RADIO", "RADIO_STATUS"):
                self.counters.ignored += 1
                return
        tgt = getattr(m, "target_system", None)
        if tgt is not None and tgt not in (0, own):
            self.counters.ignored += 1
            return
        fn = self._dispatch.get(m.get_type())
        if fn is None:
            if not self.mission.handle(ch, m, self.sim.now_s):
                self.counters.ignored += 1
            return
        fn(ch, m)

    @property
    def _dispatch(self) -> dict[str, Callable[[Channel, mavlink.MAVLink_message], None]]:
        d = getattr(self, "_dispatch_table", None)
        if d is None:
            d = self._dispatch_table = {
                "HEARTBEAT": self._on_heartbeat,
                "COMMAND_LONG": self._on_command_long,
                "COMMAND_INT": self._on_command_int,
                "SET_MODE": self._on_set_mode,
                "PARAM_REQUEST_LIST": self._on_param_request_list,
                "PARAM_REQUEST_READ": self._on_param_request_read,
                "PARAM_SET": self._on_param_set,
                "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target_local,
                "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target_global,
                "SET_ATTITUDE_TARGET": self._on_attitude_target,
                "MANUAL_CONTROL": self._on_manual_control,
                "RC_CHANNELS_OVERRIDE": self._on_rc_override,
                "REQUEST_DATA_STREAM": self._on_request_data_stream,
                "TIMESYNC": self._on_timesync,
                "FILE_TRANSFER_PROTOCOL": self._on_ftp,
                "SETUP_SIGNING": self._on_setup_signing,
            }
        return d

    def _on_heartbeat(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        self.sim.autopilot.on_gcs_traffic(m.get_srcSystem())  # counts only from MAV_GCS_SYSID

    def _on_set_mode(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        ok = bool(m.base_mode & 1) and self.sim.autopilot.set_mode(int(m.custom_mode))
        # ArduPilot ACKs SET_MODE with a COMMAND_ACK whose "command" is the message id 11
        self._ack(ch, m, 11, ACCEPTED if ok else (FAILED if m.base_mode & 1 else UNSUPPORTED))

    def _on_param_request_list(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        self.send(ch, mavlink.MAVLink_statustext_message(6, FIRMWARE_BANNER.encode(), 0, 0))
        self.send(ch, mavlink.MAVLink_statustext_message(6, BOARD_ID.encode(), 0, 0))
        self._param_q[id(ch)] = (ch, 0)
        if self.opts.lockstep:
            self._drain_params()

    def _on_param_request_read(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        if m.param_index >= 0:
            row = self.p.at(int(m.param_index))
            if row is not None:
                self.send(ch, self.param_value(row[0], int(m.param_index)))
            return
        name = param_name_of(m.param_id)
        if name in self.p:
            self.send(ch, self.param_value(name))

    def _on_param_set(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        name = param_name_of(m.param_id)
        value = float(m.param_value)
        if not math.isfinite(value) or not self.p.set(name, value):
            return  # ArduPilot ignores unknown names and NaN/inf values
        # the echo goes to every link, with index 65535 as the real firmware sends it
        self.broadcast(self.param_value(name, 65535))

    # ------------------------------------------------------------------ commands
    def _ack(self, ch: Channel, m: mavlink.MAVLink_message, command: int, result: int) -> None:
        self.send(ch, mavlink.MAVLink_command_ack_message(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def _on_command_long(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(ch, m, int(m.command), p, frame=None)

    def _on_command_int(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        p = (m.param1, m.param2, m.param3, m.param4, m.x * 1e-7, m.y * 1e-7, m.z)
        self._command(ch, m, int(m.command), p, frame=int(m.frame))

    def _command(self, ch: Channel, m: mavlink.MAVLink_message, cmd: int, p: tuple[float, ...], frame: int | None) -> None:
        follow: list[mavlink.MAVLink_message] = []
        try:
            result = self._run_command(ch, cmd, p, follow)
        except (ValueError, OverflowError, TypeError):  # e.g. NaN where an integer is needed
            result, follow = FAILED, []
        self._ack(ch, m, cmd, result)
        for f in follow:  # ArduPilot's order: the ACK first, then the message
            self.send(ch, f)

    def _run_command(self, ch: Channel, cmd: int, p: tuple[float, ...], follow: list[mavlink.MAVLink_message]) -> int:
        ap = self.sim.autopilot
        c = MAV_CMD
        if cmd == c["DO_SET_MODE"]:
            if not int(p[0]) & 1:
                return UNSUPPORTED
            return ACCEPTED if ap.set_mode(int(p[1])) else FAILED
        if cmd == c["COMPONENT_ARM_DISARM"]:
            if p[0] == 1:
                return ap.arm(p[1])
            if p[0] == 0:
                return ap.disarm(p[1])
            return DENIED
        if cmd == c["SET_MESSAGE_INTERVAL"]:
            if p[2] != 0:
                return DENIED
            return ACCEPTED if ch.streams.set_interval(int(p[0]), p[1], self.sim.now_us) else DENIED
        if cmd in (c["GET_MESSAGE_INTERVAL"], c["SET_MESSAGE_INTERVAL"], c["REQUEST_MESSAGE"]) and not 0 <= p[0] <= 65535:
            return DENIED
        if cmd == c["GET_MESSAGE_INTERVAL"]:
            follow.append(mavlink.MAVLink_message_interval_message(int(p[0]), ch.streams.get_interval(int(p[0]))))
            return ACCEPTED
        if cmd == c["REQUEST_MESSAGE"]:
            return self._request_message(ch, int(p[0]), p, follow)
        if cmd == c["REQUEST_AUTOPILOT_CAPABILITIES"]:
            follow.append(self.tele.autopilot_version())
            return ACCEPTED
        if cmd == c["GET_HOME_POSITION"]:
            hp = self.tele.home_position()
            if hp is None:
                return FAILED
            follow.append(hp)
            return ACCEPTED
        if cmd == c["DO_REPOSITION"]:
            if not _valid_latlon(p[4], p[5]) or (p[4] == 0 and p[5] == 0):
                return FAILED
            n, e, _ = self.sim.frame.to_local(p[4], p[5])
            if max(abs(n), abs(e)) > MAX_TARGET_M:
                return FAILED
            return ap.reposition(n, e, p[0] if math.isfinite(p[0]) else 0.0, bool(int(p[1]) & 1))
        if cmd == c["DO_CHANGE_SPEED"]:
            return ap.change_speed(p[1])
        if cmd == c["NAV_RETURN_TO_LAUNCH"]:
            return ACCEPTED if ap.set_mode(Mode.RTL) else FAILED
        if cmd == c["MISSION_START"]:
            if self.mission.count() <= 1:
                return FAILED
            return ACCEPTED if ap.set_mode(Mode.AUTO) else FAILED
        if cmd == c["DO_SET_MISSION_CURRENT"]:
            return ACCEPTED if ap.set_mission_current(int(p[0])) else FAILED
        if cmd == c["DO_SET_HOME"]:
            if p[0] == 1:
                e = self.sim.estimate()
                ap.set_home((e.north_m, e.east_m))
            else:
                if not _valid_latlon(p[4], p[5]):
                    return FAILED
                n, e2, _ = self.sim.frame.to_local(p[4], p[5])
                if math.hypot(n, e2) > MAX_HOME_M:
                    return FAILED
                ap.set_home((n, e2))
            return ACCEPTED
        return UNSUPPORTED  # includes NAV_SET_YAW_SPEED (compiled out since 4.6) and REQUEST_PROTOCOL_VERSION

    def _request_message(self, ch: Channel, mid: int, p: tuple[float, ...], follow: list[mavlink.MAVLink_message]) -> int:
        t = self.tele
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            follow.append(t.autopilot_version())
        elif mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            hp = t.home_position()
            if hp is None:
                return FAILED
            follow.append(hp)
        elif mid == mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            go = t.gps_global_origin()
            if go is None:
                return FAILED
            follow.append(go)
        elif mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            follow.append(t.heartbeat())
        elif mid == mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            if not 0 <= p[1] <= 65535:
                return DENIED
            follow.append(mavlink.MAVLink_message_interval_message(int(p[1]), ch.streams.get_interval(int(p[1]))))
        elif mid == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            follow.append(t.gps_raw_int())
        elif mid in STREAMABLE:
            msgs = self._build(mid)
            if not msgs:
                return FAILED
            follow.extend(msgs)
        else:
            return UNSUPPORTED
        return ACCEPTED

    # ------------------------------------------------------------------ guided
    def _on_position_target_local(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        est = self.sim.estimate()
        ap = self.sim.autopilot
        frame = int(m.coordinate_frame)
        yaw = est.yaw_rad
        vn, ve = m.vx, m.vy
        north: float | None
        east: float | None
        if frame == mavlink.MAV_FRAME_LOCAL_NED:
            if not ap.origin_set:
                return
            north, east = m.x, m.y
        elif frame == mavlink.MAV_FRAME_LOCAL_OFFSET_NED:
            north, east = est.north_m + m.x, est.east_m + m.y
        elif frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(yaw), math.sin(yaw)
            north, east = est.north_m + c * m.x - s * m.y, est.east_m + s * m.x + c * m.y
            vn, ve = c * m.vx - s * m.vy, s * m.vx + c * m.vy
        else:
            return
        if not _finite(north, east, vn, ve) or max(abs(north), abs(east)) > MAX_TARGET_M:
            return
        ap.position_target("SET_POSITION_TARGET_LOCAL_NED", int(m.type_mask), north, east, vn, ve,
                           _finite_or(m.yaw, 0.0), _finite_or(m.yaw_rate, 0.0), vx_body=m.vx)

    def _on_position_target_global(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        frame = int(m.coordinate_frame)
        if frame not in (0, 3, 10, *GLOBAL_FRAMES_INT):
            return
        north: float | None = None
        east: float | None = None
        if not (m.type_mask & 0b11) and (m.lat_int != 0 or m.lon_int != 0):
            if not _valid_latlon(m.lat_int * 1e-7, m.lon_int * 1e-7):
                return
            north, east, _ = self.sim.frame.to_local(m.lat_int * 1e-7, m.lon_int * 1e-7)
            if max(abs(north), abs(east)) > MAX_TARGET_M:
                return
        if not _finite(m.vx, m.vy):
            return
        self.sim.autopilot.position_target("SET_POSITION_TARGET_GLOBAL_INT", int(m.type_mask), north, east, m.vx,
                                           m.vy, _finite_or(m.yaw, 0.0), _finite_or(m.yaw_rate, 0.0), vx_body=m.vx)

    def _on_attitude_target(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        w, x, y, z = m.q
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self.sim.autopilot.attitude_target(int(m.type_mask), yaw, _finite_or(m.body_yaw_rate, 0.0), float(m.thrust))

    def _guided_goto(self, item: Item) -> bool:
        if not self.sim.autopilot.in_guided() or not _valid_latlon(item.x * 1e-7, item.y * 1e-7):
            return False
        n, e, _ = self.sim.frame.to_local(item.x * 1e-7, item.y * 1e-7)
        if max(abs(n), abs(e)) > MAX_TARGET_M:
            return False
        self.sim.autopilot.set_wp_target(n, e)
        return True

    def _home_item(self) -> Item:
        h = self.sim.autopilot.home_ne or (0.0, 0.0)
        lat, lon, _ = self.sim.frame.to_geodetic(h[0], h[1], 0.0)
        alt = self.sim.home_geo.alt_m
        return Item(0, NAV_WAYPOINT, 1, 0.0, 0.0, 0.0, 0.0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt)

    def _mission_changed(self, items: list[Item]) -> None:
        wps = []
        for it in items:
            if it.command == NAV_WAYPOINT and it.frame in (0, 3, 10, *GLOBAL_FRAMES_INT) and _valid_latlon(
                it.x * 1e-7, it.y * 1e-7
            ):
                n, e, _ = self.sim.frame.to_local(it.x * 1e-7, it.y * 1e-7)
                wps.append((n, e))
        self.sim.autopilot.set_mission(wps)

    # ------------------------------------------------------------------ RC and manual
    def _on_manual_control(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        ap = self.sim.autopilot
        if m.get_srcSystem() != int(self.p["MAV_GCS_SYSID"]) or m.target != int(self.p["MAV_SYSID"]):
            return
        ap.on_gcs_traffic(m.get_srcSystem())
        steer = None if m.y == 32767 else int(1500 + max(-1000, min(1000, m.y)) / 2)
        thr = None if m.z == 32767 else int(1500 + max(-1000, min(1000, m.z)) / 2)
        ap.rc_override(steer, thr)

    def _on_rc_override(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        ap = self.sim.autopilot
        if m.get_srcSystem() != int(self.p["MAV_GCS_SYSID"]):
            return
        ap.on_gcs_traffic(m.get_srcSystem())
        steer = None if m.chan1_raw in (0, 65535) else int(m.chan1_raw)
        thr = None if m.chan3_raw in (0, 65535) else int(m.chan3_raw)
        ap.rc_override(steer, thr)

    def _on_request_data_stream(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        rate = int(m.req_message_rate) if m.start_stop else 0
        ch.streams.set_group(int(m.req_stream_id), rate, self.sim.now_us)

    # ------------------------------------------------------------------ timesync, lockstep, ftp
    def _on_timesync(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        if m.tc1 != 0:
            return  # a reply to our own request
        if self.opts.lockstep:
            self.counters.lockstep_frames += 1
            for _ in range(max(1, self.opts.lockstep_frame_us // TICK_US)):
                self.advance()
        self.send(ch, mavlink.MAVLink_timesync_message(self.sim.now_us * 1000, m.ts1), bypass_faults=self.opts.lockstep)

    def _on_setup_signing(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        if self.sim.autopilot.armed:
            self.sim.autopilot.say(Severity.WARNING, "Won't setup signing when armed")
            return
        self.signing.setup(bytes(m.secret_key), int(m.initial_timestamp))
        self.apply_signing()

    def _on_ftp(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        pl = bytes(m.payload)
        if len(pl) < 12:
            return
        seq = pl[0] | (pl[1] << 8)
        session, opcode = pl[2], pl[3]
        reply = bytearray(251)
        nseq = (seq + 1) & 0xFFFF
        reply[0], reply[1], reply[2] = nseq & 0xFF, nseq >> 8, session
        reply[5] = opcode
        if opcode in (1, 2):  # TerminateSession, ResetSessions
            reply[3] = FTP_ACK
        else:
            reply[3] = FTP_NAK
            reply[4] = 1
            reply[12] = FTP_ERR_FILE_NOT_FOUND if opcode in (3, 4, 6, 11) else FTP_ERR_UNKNOWN_COMMAND
        self.send(ch, mavlink.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(), list(reply)))


def param_name_of(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


MAX_TARGET_M = 1_000_000.0  # local targets farther than this from the origin are refused
MAX_HOME_M = 50_000.0  # a home this far from the EKF origin is refused


def _valid_latlon(lat: float, lon: float) -> bool:
    return math.isfinite(lat) and math.isfinite(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0


def _finite(*xs: float | None) -> bool:
    return all(x is not None and math.isfinite(x) for x in xs)


def _finite_or(x: float, default: float) -> float:
    return x if math.isfinite(x) else default

