"""The SITL process: links, the loop on simulated time (real-time × K, or lockstep), and the output
side of the wire (streams, announcements, parameters); :mod:`sitl.handlers` is the input side.

Every incoming message is handled at the current simulated time; telemetry is due on simulated
time; STATUSTEXT and state-change announcements go out on the tick they happen. In lockstep mode
time moves only when a client sends a TIMESYNC request (see :mod:`sitl`). In the controller's own
process (``inproc:`` links, :class:`sitl.cli.InprocSitl`) there is no loop at all: a client that waits
for input runs :meth:`SitlServer.pump` (between :meth:`SitlServer.start` and :meth:`SitlServer.stop`).

A simulated reboot (``ServerOptions.reboots``: start, duration in simulated s) makes the autopilot
silent for the duration (nothing out, nothing handled; in lockstep the simulator's own TIMESYNC
replies still run the clock), then it comes back as a rebooted ArduPilot does: disarmed, in MANUAL,
its boot clock (``time_boot_ms``, GPS ``time_usec``) counting from the power-on, and every link back
at the default stream rates (requested intervals are lost).
"""

from __future__ import annotations

import heapq
import math
import selectors
import signal
import struct
import sys
import time
from dataclasses import dataclass, field
from typing import TextIO

from .autopilot import Mode
from .faults import LinkFaultConfig, LinkFaults
from .handlers import MessageHandlers
from .links import Channel, Endpoint, InprocEndpoint, LinkSpec, open_endpoint
from .mavlink import mavlink
from .missionproto import MissionProtocol
from .signing import Signing
from .streams import STREAMABLE, StreamTable, msg_id
from .telemetry import Telemetry
from .vehicle import TICK_US, SimConfig, VehicleSim

PARAMS_PER_TICK = 16  # ≈ 800 PARAM_VALUE per simulated second, like the real SITL's download
VEHICLE_TIMESYNC_US = 10_000_000
FAULT_KEYS = {
    "SIM_MAV_LOSS_OUT", "SIM_MAV_LOSS_IN", "SIM_MAV_LAT_MS", "SIM_MAV_JIT_MS", "SIM_MAV_DUP_PCT",
    "SIM_MAV_CORR_PCT", "SIM_MAV_OUTAGE_T", "SIM_MAV_OUTAGE_D",
}


@dataclass
class ServerOptions:
    links: list[LinkSpec]
    speedup: float = 1.0  # <= 0 or inf: as fast as possible
    lockstep: bool = False
    lockstep_frame_us: int = 100_000
    duration_s: float | None = None  # stop at this simulated time
    max_wall_s: float | None = None
    epoch_us: int | None = None
    signing_key: bytes | None = None
    gps_repeat: bool = False
    """Stream GPS_RAW_INT at its interval, repeating the latest reading (ArduPilot's behaviour)."""
    gps_time_zero: bool = False
    """GPS_RAW_INT with ``time_usec = 0`` (PX4 SIH's behaviour)."""
    reboots: tuple[tuple[float, float], ...] = ()
    """Simulated reboots: (start s, silent s) since boot (module docstring)."""
    out: TextIO = field(default=sys.stdout)


@dataclass
class Counters:
    rx_msgs: int = 0
    tx_frames: int = 0
    bad_bytes: int = 0
    ignored: int = 0
    lockstep_frames: int = 0
    unencodable: int = 0


class SitlServer(MessageHandlers):
    """One SITL: call :meth:`run` (blocking) or drive :meth:`advance` / :meth:`poll` yourself."""

    def __init__(self, cfg: SimConfig, opts: ServerOptions) -> None:
        self.opts = opts
        self.sim = VehicleSim(cfg)
        self.p = self.sim.params
        epoch = opts.epoch_us if opts.epoch_us is not None else int(time.time() * 1e6)
        self.tele = Telemetry(self.sim, epoch, gps_time_zero=opts.gps_time_zero)
        self.sel = selectors.DefaultSelector()
        self.faults = LinkFaults(cfg.seed, LinkFaultConfig.from_params(self.p, cfg.extra_faults.outages))
        self.p.subscribe(self._on_param)
        gps_iv = int(round(1e6 / max(1.0, self.p["SIM_GPS1_HZ"])))
        self.signing = Signing(opts.signing_key)
        self._n_channels = 0
        self.endpoints: list[Endpoint] = []
        for spec in opts.links:
            self.endpoints.append(open_endpoint(spec, self.sel, gps_iv, self._on_new_channel))
        self._inproc = [ep for ep in self.endpoints if isinstance(ep, InprocEndpoint)]
        for ep in self._inproc:
            ep.set_pump(self.pump)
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
        self._reboots = sorted((int(t0 * 1e6), int(d * 1e6)) for t0, d in opts.reboots if d > 0)
        self._silent_until_us: int | None = None
        self._wall0 = time.monotonic()
        self._sim0_us = 0
        self._wall_start = self._wall0
        self._cpu_start = time.process_time()

    def _on_new_channel(self, ch: Channel) -> None:
        ch.link_id = self._n_channels
        # the first --link is ArduPilot's SERIAL0 (USB): unsigned input is always accepted there
        ch.channel0 = not self.endpoints or ch.endpoint is self.endpoints[0]
        self._n_channels += 1
        ch.codec.srcSystem = int(self.p["MAV_SYSID"])  # MAV_SYSID is read at boot, as ArduPilot does
        self.signing.apply(ch, ch.link_id, ch.channel0)

    def apply_signing(self) -> None:
        for ch in self.channels:
            self.signing.apply(ch, ch.link_id, ch.channel0)

    # ================================================================== output
    @property
    def channels(self) -> list[Channel]:
        return [c for e in self.endpoints for c in e.channels]

    def send(self, ch: Channel, msg: mavlink.MAVLink_message, bypass_faults: bool = False) -> None:
        if not ch.alive or (self._silent_until_us is not None and not bypass_faults):
            return
        try:
            frame = ch.encode(msg)
        except (struct.error, OverflowError, ValueError, TypeError) as e:  # a value out of its field's range
            self.counters.unencodable += 1
            if self.counters.unencodable <= 5:
                print(f"sitl: could not encode {msg.get_type()}: {e}", file=sys.stderr)
            return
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
        self._reboot_step(now)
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

    def _reboot_step(self, now: int) -> None:
        """Enter a due reboot (disarm, MANUAL, silence) or come back from one (boot clock, streams)."""
        if self._silent_until_us is None and self._reboots and now >= self._reboots[0][0]:
            start, dur = self._reboots.pop(0)
            self._silent_until_us = start + dur
            ap = self.sim.autopilot
            ap.disarm()
            ap.set_mode(int(Mode.MANUAL))
            self.tele.boot_offset_us = start
            print(f"sitl: reboot at sim {start / 1e6:.3f} s, silent for {dur / 1e6:.3f} s", file=self.opts.out,
                  flush=True)
        elif self._silent_until_us is not None and now >= self._silent_until_us:
            self._silent_until_us = None
            gps_iv = int(round(1e6 / max(1.0, self.p["SIM_GPS1_HZ"])))
            for ch in self.channels:
                ch.streams = StreamTable.rover_defaults(gps_iv)
            self._next_hb_us = now  # the first heartbeat of the new boot goes out at once

    def _streams(self, now: int) -> None:
        sim = self.sim
        cache: dict[int, list[mavlink.MAVLink_message]] = {}
        fix_iv = int(round(1e6 / max(1.0, self.p["SIM_GPS1_HZ"])))
        for ch in self.channels:
            st = ch.streams
            if sim.fix is not None and st.gps_due(now, sim.fix_seq, fix_iv, self.opts.gps_repeat) and sim.fix.send:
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
            self.faults.cfg = LinkFaultConfig.from_params(self.p, self.sim.cfg.extra_faults.outages)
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

    # ================================================================== I/O loop
    def set_speedup(self, k: float) -> None:
        self._wall0 = time.monotonic()
        self._sim0_us = self.sim.now_us
        self._speedup = k

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for traffic and handle all of it."""
        for ep in self.endpoints:
            ep.service()
        for key, events in self.sel.select(timeout_s):
            ep: Endpoint = key.data[0]
            if not events & selectors.EVENT_READ:
                continue
            for ch, data in list(ep.on_readable(key)):
                self._receive(ch, data)
        self.flush()

    def pump(self) -> None:
        """Handle what in-process clients wrote (``inproc:`` links), then put the answers in their pipes.

        A waiting client calls this (see :mod:`tvpomdp_hil.transport.pipe`); in lockstep its TIMESYNC
        request advances the simulation here, synchronously, exactly as :meth:`poll` would on a socket.
        """
        for ep in self._inproc:
            for ch, data in list(ep.read_all()):
                self._receive(ch, data)
        self.flush()

    def _receive(self, ch: Channel, data: bytes) -> None:
        before = ch.bad_bytes
        peer = (id(ch), ch.last_peer)
        if peer not in self._known_peers:
            self._known_peers.add(peer)
            if self.opts.lockstep:
                self.send(ch, self.tele.heartbeat(), bypass_faults=True)  # frozen time: say hello once
        for m in ch.parse(data):
            self.counters.rx_msgs += 1
            lockstep_ctl = self.opts.lockstep and m.get_type() == "TIMESYNC"
            if self._silent_until_us is not None and not lockstep_ctl:
                continue  # the autopilot is rebooting: nobody listens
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
        self.counters.bad_bytes += ch.bad_bytes - before

    def request_stop(self, *_: object) -> None:
        self._stop = True

    def _done(self, wall0: float) -> bool:
        o = self.opts
        if self._stop:
            return True
        if o.duration_s is not None and self.sim.now_us >= int(o.duration_s * 1e6):
            return True
        return o.max_wall_s is not None and time.monotonic() - wall0 >= o.max_wall_s

    def start(self) -> None:
        """Print the links and ``ready``, start the clocks; in lockstep put the boot heartbeat out."""
        out = self.opts.out
        for ep in self.endpoints:
            print(f"sitl: link {ep.url}", file=out)
        print(f"sitl: ready ({'lockstep' if self.opts.lockstep else f'speedup {self._speedup:g}'})", file=out, flush=True)
        self._wall_start = time.monotonic()
        self._cpu_start = time.process_time()
        self.set_speedup(self._speedup)
        if self.opts.lockstep:
            self._announce_boot()

    def stop(self) -> None:
        """Print the ``stopped`` line and close every link."""
        wall = time.monotonic() - self._wall_start
        cpu = time.process_time() - self._cpu_start
        sim_s = self.sim.now_s
        c = self.counters
        print(
            f"sitl: stopped at sim {sim_s:.3f} s after {wall:.3f} s wall ({sim_s / max(wall, 1e-9):.1f} sim-s/wall-s, "
            f"{sim_s / max(cpu, 1e-9):.1f} sim-s/cpu-s); rx {c.rx_msgs} tx {c.tx_frames} bad-bytes {c.bad_bytes} "
            f"ignored {c.ignored}",
            file=self.opts.out, flush=True,
        )
        for ep in self.endpoints:
            ep.close()

    def run(self) -> int:
        """Serve until stopped; returns the exit status."""
        old = {s: signal.signal(s, self.request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
        self.start()
        wall0 = self._wall_start
        try:
            if self.opts.lockstep:
                while not self._done(wall0):
                    self.poll(0.2)
            else:
                self._run_realtime(wall0)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.stop()
        return 0

    def _announce_boot(self) -> None:
        """Lockstep starts frozen at t = 0 with the boot heartbeat on the wire."""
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

