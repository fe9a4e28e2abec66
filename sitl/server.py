"""The SITL process: links, the loop on simulated time (real-time × K, or lockstep), and the MAVLink
handlers that translate between the wire and :class:`~sitl.vehicle.VehicleSim`.

Every incoming message is handled at the current simulated time; telemetry is due on simulated
time; STATUSTEXT and state-change announcements go out on the tick they happen. In lockstep mode
time moves only when a client sends a TIMESYNC request (see :mod:`sitl`).
"""

from __future__ import annotations

import heapq
import math
import selectors
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

from .autopilot import ACCEPTED, DENIED, FAILED, UNSUPPORTED, Mode
from .faults import LinkFaultConfig, LinkFaults
from .links import Channel, Endpoint, LinkSpec, open_endpoint
from .mavlink import mavlink
from .missionproto import GLOBAL_FRAMES_INT, NAV_WAYPOINT, Item, MissionProtocol
from .streams import STREAMABLE, msg_id
from .telemetry import BOARD_ID, FIRMWARE_BANNER, Telemetry
from .vehicle import TICK_US, SimConfig, VehicleSim

OWN_SYSID, OWN_COMPID = 1, 1
PARAMS_PER_TICK = 16  # ≈ 800 PARAM_VALUE per simulated second, like the real SITL's download
VEHICLE_TIMESYNC_US = 10_000_000
FAULT_KEYS = {
    "SIM_MAV_LOSS_OUT", "SIM_MAV_LOSS_IN", "SIM_MAV_LAT_MS", "SIM_MAV_JIT_MS", "SIM_MAV_DUP_PCT",
    "SIM_MAV_CORR_PCT", "SIM_MAV_OUTAGE_T", "SIM_MAV_OUTAGE_D",
}
MAV_CMD = {
    "NAV_RETURN_TO_LAUNCH": 20, "DO_SET_MODE": 176, "DO_CHANGE_SPEED": 178, "DO_SET_HOME": 179,
    "DO_REPOSITION": 192, "NAV_SET_YAW_SPEED": 213, "DO_SET_MISSION_CURRENT": 224, "MISSION_START": 300,
    "COMPONENT_ARM_DISARM": 400, "GET_HOME_POSITION": 410, "GET_MESSAGE_INTERVAL": 510,
    "SET_MESSAGE_INTERVAL": 511, "REQUEST_MESSAGE": 512, "REQUEST_PROTOCOL_VERSION": 519,
    "REQUEST_AUTOPILOT_CAPABILITIES": 520,
}
FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_FAIL, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 1, 7, 10


@dataclass
class ServerOptions:
    links: list[LinkSpec]
    speedup: float = 1.0  # <= 0 or inf: as fast as possible
    lockstep: bool = False
    lockstep_frame_us: int = 100_000
    duration_s: float | None = None  # stop at this simulated time
    max_wall_s: float | None = None
    epoch_us: int | None = None
    out: TextIO = field(default=sys.stdout)


@dataclass
class Counters:
    rx_msgs: int = 0
    tx_frames: int = 0
    bad_bytes: int = 0
    ignored: int = 0
    lockstep_frames: int = 0


class SitlServer:
    """One SITL: call :meth:`run` (blocking) or drive :meth:`advance` / :meth:`poll` yourself."""

    def __init__(self, cfg: SimConfig, opts: ServerOptions) -> None:
        self.opts = opts
        self.sim = VehicleSim(cfg)
        self.p = self.sim.params
        epoch = opts.epoch_us if opts.epoch_us is not None else int(time.time() * 1e6)
        self.tele = Telemetry(self.sim, epoch)
        self.sel = selectors.DefaultSelector()
        self.faults = LinkFaults(cfg.seed, LinkFaultConfig.from_params(self.p))
        self.p.subscribe(self._on_param)
        gps_iv = int(round(1e6 / max(1.0, self.p["SIM_GPS1_HZ"])))
        self.endpoints: list[Endpoint] = [open_endpoint(s, self.sel, gps_iv) for s in opts.links]
        self.mission = MissionProtocol(self.send, self._home_item, self._mission_changed, self._guided_goto)
        self.counters = Counters()
        self._out_q: list[tuple[int, int, Channel, bytes]] = []  # delayed outgoing (due µs)
        self._in_q: list[tuple[int, int, Channel, mavlink.MAVLink_message]] = []  # delayed incoming
        self._qseq = 0
        self._param_q: dict[int, tuple[Channel, int]] = {}  # id(channel) -> (channel, next index)
        self._next_hb_us = 0
        self._next_ts_us = VEHICLE_TIMESYNC_US
        self._period_seq = 0
        self._stop = False
        self._text_id = 0
        self._known_peers: set[tuple[int, tuple[str, int] | None]] = set()
        self._speedup = opts.speedup
        self._wall0 = time.monotonic()
        self._sim0_us = 0
        self._dispatch = self._build_dispatch()

    # ================================================================== output
    @property
    def channels(self) -> list[Channel]:
        return [c for e in self.endpoints for c in e.channels]

    def send(self, ch: Channel, msg: mavlink.MAVLink_message, bypass_faults: bool = False) -> None:
        if not ch.alive:
            return
        frame = ch.encode(msg)
        now = self.sim.now_us
        copies = [(now, frame)] if bypass_faults else self.faults.outgoing(frame, now)
        for due, data in copies:
            if due <= now:
                ch.endpoint.send(ch, data)
                self.counters.tx_frames += 1
            else:
                self._qseq += 1
                heapq.heappush(self._out_q, (due, self._qseq, ch, data))

    def broadcast(self, msg: mavlink.MAVLink_message | None) -> None:
        if msg is None:
            return
        for ch in self.channels:
            self.send(ch, msg)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT; longer than 50 bytes goes out in chunks sharing an ``id`` (MAVLink 2, as ArduPilot)."""
        raw = text.encode()[:150]
        if len(raw) <= 50:
            self.broadcast(mavlink.MAVLink_statustext_message(severity, raw, 0, 0))
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")
        for seq, chunk in enumerate(chunks):
            self.broadcast(mavlink.MAVLink_statustext_message(severity, chunk, self._text_id, seq))

    # ================================================================== time
    def advance(self) -> None:
        """One simulation tick followed by everything that becomes due."""
        sim = self.sim
        sim.tick()
        now = sim.now_us
        while self._in_q and self._in_q[0][0] <= now:
            _, _, ch, m = heapq.heappop(self._in_q)
            self._handle(ch, m)
        ap = sim.autopilot
        if ap.texts:
            for sev, text in ap.texts:
                self.statustext(sev, text)
            ap.texts.clear()
        if ap.events:
            self._announce(ap.events)
            ap.events.clear()
        if now >= self._next_hb_us:
            self._next_hb_us += 1_000_000
            self.broadcast(self.tele.heartbeat())
        if now >= self._next_ts_us:
            self._next_ts_us += VEHICLE_TIMESYNC_US
            self.broadcast(mavlink.MAVLink_timesync_message(0, now * 1000 + 1))
        if sim.period_seq != self._period_seq:
            self._period_seq = sim.period_seq
            for m in self.tele.truth_values():
                self.broadcast(m)
        if now >= int(sim.cfg.boot.ready_s * 1e6):
            self._streams(now)
        if self._param_q:
            self._drain_params()
        self.mission.tick(sim.now_s)
        while self._out_q and self._out_q[0][0] <= now:
            _, _, ch, data = heapq.heappop(self._out_q)
            if ch.alive:
                ch.endpoint.send(ch, data)
                self.counters.tx_frames += 1
        self.flush()

    def flush(self) -> None:
        for ep in self.endpoints:
            for ch in ep.channels:
                if ch.pending:
                    ep.flush(ch)

    def _streams(self, now: int) -> None:
        sim = self.sim
        cache: dict[int, list[mavlink.MAVLink_message]] = {}
        fix_iv = int(round(1e6 / max(1.0, self.p["SIM_GPS1_HZ"])))
        for ch in self.channels:
            st = ch.streams
            if sim.fix is not None and st.gps_due(now, sim.fix_seq, fix_iv) and sim.fix.send:
                self.send(ch, self._built(cache, msg_id("GPS_RAW_INT")))
            for mid in st.due(now):
                msgs = cache.get(mid)
                if msgs is None:
                    msgs = cache[mid] = self._build(mid)
                for m in msgs:
                    self.send(ch, m)

    def _built(self, cache: dict[int, list[mavlink.MAVLink_message]], mid: int) -> mavlink.MAVLink_message:
        if mid not in cache:
            cache[mid] = self._build(mid)
        return cache[mid][0]

    def _build(self, mid: int) -> list[mavlink.MAVLink_message]:
        name = STREAMABLE.get(mid)
        if name is None:
            return []
        if name == "NAMED_VALUE_FLOAT":
            return self.tele.truth_values()
        if name == "MISSION_CURRENT":
            return [self.tele.mission_current(self.mission.count())]
        m = getattr(self.tele, name.lower())()
        return [] if m is None else [m]

    def _announce(self, events: list[tuple[str, int]]) -> None:
        for kind, value in events:
            if kind == "home":
                self.broadcast(self.tele.home_position())
                self.broadcast(self.tele.gps_global_origin())
            elif kind == "reached":
                self.broadcast(mavlink.MAVLink_mission_item_reached_message(value))
            elif kind == "mission_current":
                self.broadcast(self.tele.mission_current(self.mission.count()))

    # ================================================================== parameters
    def _on_param(self, name: str, value: float) -> None:
        if name in FAULT_KEYS:
            self.faults.cfg = LinkFaultConfig.from_params(self.p)
        elif name == "SIM_SPEEDUP" and not self.opts.lockstep:
            self.set_speedup(value)

    def param_value(self, name: str, index: int | None = None) -> mavlink.MAVLink_message:
        idx = self.p.index[name] if index is None else index
        return mavlink.MAVLink_param_value_message(
            name.encode(), float(self.p[name]), self.p.types[name], len(self.p), idx
        )

    def _drain_params(self) -> None:
        for key, (ch, nxt) in list(self._param_q.items()):
            end = len(self.p) if self.opts.lockstep else min(len(self.p), nxt + PARAMS_PER_TICK)
            for i in range(nxt, end):
                self.send(ch, self.param_value(self.p.names[i], i))
            if end >= len(self.p) or not ch.alive:
                del self._param_q[key]
            else:
                self._param_q[key] = (ch, end)

    # ================================================================== input
    def _handle(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        sysid = m.get_srcSystem()
        if sysid == OWN_SYSID and m.get_srcComponent() == OWN_COMPID:
            return  # our own echo
        if int(self.p.get("MAV_OPTIONS", 0)) & 1 and sysid not in (int(self.p["MAV_GCS_SYSID"]), OWN_SYSID):
            if m.get_type() not in ("RADIO", "RADIO_STATUS"):
                self.counters.ignored += 1
                return
        tgt = getattr(m, "target_system", None)
        if tgt is not None and tgt not in (0, OWN_SYSID):
            self.counters.ignored += 1
            return
        fn = self._dispatch.get(m.get_type())
        if fn is None:
            if not self.mission.handle(ch, m, self.sim.now_s):
                self.counters.ignored += 1
            return
        fn(ch, m)

    def _build_dispatch(self) -> dict[str, Callable[[Channel, mavlink.MAVLink_message], None]]:
        return {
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
        }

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
        name = _param_name(m.param_id)
        if name in self.p:
            self.send(ch, self.param_value(name))

    def _on_param_set(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        name = _param_name(m.param_id)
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
            if not (math.isfinite(p[4]) and math.isfinite(p[5])) or (p[4] == 0 and p[5] == 0):
                return FAILED
            n, e, _ = self.sim.frame.to_local(p[4], p[5])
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
                if not (math.isfinite(p[4]) and math.isfinite(p[5])):
                    return FAILED
                n, e2, _ = self.sim.frame.to_local(p[4], p[5])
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
        if not _finite(north, east, vn, ve):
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
            north, east, _ = self.sim.frame.to_local(m.lat_int * 1e-7, m.lon_int * 1e-7)
        if not _finite(m.vx, m.vy):
            return
        self.sim.autopilot.position_target("SET_POSITION_TARGET_GLOBAL_INT", int(m.type_mask), north, east, m.vx,
                                           m.vy, _finite_or(m.yaw, 0.0), _finite_or(m.yaw_rate, 0.0), vx_body=m.vx)

    def _on_attitude_target(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        w, x, y, z = m.q
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        self.sim.autopilot.attitude_target(int(m.type_mask), yaw, _finite_or(m.body_yaw_rate, 0.0), float(m.thrust))

    def _guided_goto(self, item: Item) -> bool:
        if not self.sim.autopilot.in_guided():
            return False
        n, e, _ = self.sim.frame.to_local(item.x * 1e-7, item.y * 1e-7)
        self.sim.autopilot.set_wp_target(n, e)
        return True

    def _home_item(self) -> Item:
        h = self.sim.autopilot.home_ne or (0.0, 0.0)
        lat, lon, alt = self.sim.frame.to_geodetic(h[0], h[1], 0.0)
        return Item(0, NAV_WAYPOINT, 1, 0.0, 0.0, 0.0, 0.0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt)

    def _mission_changed(self, items: list[Item]) -> None:
        wps = []
        for it in items:
            if it.command == NAV_WAYPOINT and it.frame in (0, 3, 10, *GLOBAL_FRAMES_INT):
                n, e, _ = self.sim.frame.to_local(it.x * 1e-7, it.y * 1e-7)
                wps.append((n, e))
        self.sim.autopilot.set_mission(wps)

    # ------------------------------------------------------------------ RC and manual
    def _on_manual_control(self, ch: Channel, m: mavlink.MAVLink_message) -> None:
        ap = self.sim.autopilot
        if m.get_srcSystem() != int(self.p["MAV_GCS_SYSID"]) or m.target != OWN_SYSID:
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

    # ================================================================== I/O loop
    def set_speedup(self, k: float) -> None:
        self._wall0 = time.monotonic()
        self._sim0_us = self.sim.now_us
        self._speedup = k

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for traffic and handle all of it."""
        for key, events in self.sel.select(timeout_s):
            ep: Endpoint = key.data[0]
            if events & selectors.EVENT_WRITE:
                ep.on_writable(key)
            if not events & selectors.EVENT_READ:
                continue
            for ch, data in list(ep.on_readable(key)):
                self._receive(ch, data)
        self.flush()

    def _receive(self, ch: Channel, data: bytes) -> None:
        before = ch.bad_bytes
        msgs = ch.parse(data)
        self.counters.bad_bytes += ch.bad_bytes - before
        peer = (id(ch), ch.last_peer)
        if peer not in self._known_peers:
            self._known_peers.add(peer)
            if self.opts.lockstep:
                self.send(ch, self.tele.heartbeat(), bypass_faults=True)  # frozen time: say hello once
        for m in msgs:
            self.counters.rx_msgs += 1
            lockstep_ctl = self.opts.lockstep and m.get_type() == "TIMESYNC"
            due = self.sim.now_us if lockstep_ctl else self.faults.incoming(self.sim.now_us)
            if due is None:
                continue
            if due > self.sim.now_us:
                self._qseq += 1
                heapq.heappush(self._in_q, (due, self._qseq, ch, m))
            else:
                try:
                    self._handle(ch, m)
                except Exception as e:  # a message we cannot digest must never stop the vehicle
                    self.counters.ignored += 1
                    print(f"sitl: ignored {m.get_type()}: {e!r}", file=sys.stderr)

    def request_stop(self, *_: object) -> None:
        self._stop = True

    def _done(self, wall0: float) -> bool:
        o = self.opts
        if self._stop:
            return True
        if o.duration_s is not None and self.sim.now_us >= int(o.duration_s * 1e6):
            return True
        return o.max_wall_s is not None and time.monotonic() - wall0 >= o.max_wall_s

    def run(self) -> int:
        """Serve until stopped; returns the exit status."""
        out = self.opts.out
        for ep in self.endpoints:
            print(f"sitl: link {ep.url}", file=out)
        print(f"sitl: ready ({'lockstep' if self.opts.lockstep else f'speedup {self._speedup:g}'})", file=out, flush=True)
        old = {s: signal.signal(s, self.request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        self.set_speedup(self._speedup)
        try:
            if self.opts.lockstep:
                self.advance_once_at_boot()
                while not self._done(wall0):
                    self.poll(0.2)
            else:
                self._run_realtime(wall0)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            wall = time.monotonic() - wall0
            cpu = time.process_time() - cpu0
            sim_s = self.sim.now_s
            c = self.counters
            print(
                f"sitl: stopped at sim {sim_s:.3f} s after {wall:.3f} s wall ({sim_s / max(wall, 1e-9):.1f} sim-s/wall-s, "
                f"{sim_s / max(cpu, 1e-9):.1f} sim-s/cpu-s); rx {c.rx_msgs} tx {c.tx_frames} bad-bytes {c.bad_bytes} "
                f"ignored {c.ignored}",
                file=out, flush=True,
            )
            for ep in self.endpoints:
                ep.close()
        return 0

    def advance_once_at_boot(self) -> None:
        """Lockstep starts at t = 0 with the boot heartbeat already on the wire."""
        self.broadcast(self.tele.heartbeat())
        self._next_hb_us = 1_000_000

    def _run_realtime(self, wall0: float) -> None:
        tick_s = TICK_US * 1e-6
        while not self._done(wall0):
            k = self._speedup
            unlimited = k <= 0 or math.isinf(k)
            if unlimited:
                for _ in range(5):
                    self.advance()
                self.poll(0.0)
                continue
            target_us = self._sim0_us + (time.monotonic() - self._wall0) * k * 1e6
            burst = 0
            while self.sim.now_us + TICK_US <= target_us and burst < 50:
                self.advance()
                burst += 1
            if burst == 50 and self.sim.now_us + 10 * TICK_US * k < target_us:
                self.set_speedup(k)  # cannot keep up: run as fast as possible rather than jump
            wait = (self.sim.now_us + TICK_US - target_us) / (k * 1e6)
            self.poll(max(0.0, min(wait, tick_s)))


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def _finite(*xs: float | None) -> bool:
    return all(x is not None and math.isfinite(x) for x in xs)


def _finite_or(x: float, default: float) -> float:
    return x if math.isfinite(x) else default

