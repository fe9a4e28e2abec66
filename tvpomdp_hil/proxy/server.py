"""The proxy's event loop: read both sides, frame, apply faults, write on time, count, report."""

from __future__ import annotations

import heapq
import json
import os
import select
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TextIO

from tvpomdp_hil.proxy.endpoints import Endpoint, open_endpoint
from tvpomdp_hil.proxy.faults import DIRECTIONS, FaultChannel, FaultConfig, Release, new_channels
from tvpomdp_hil.proxy.framing import Framer, Unit

OutageClock = Literal["start", "first-frame"]
STREAM_FLUSH_S = 0.25
"""An incomplete frame held this long on a TCP stream is released (its start byte as junk)."""
STATS_PERIOD_S = 1.0
STATS_VERSION = 1


@dataclass(slots=True)
class ProxyOptions:
    listen: str
    forward: str
    faults: FaultConfig = field(default_factory=FaultConfig)
    seed: int = 0
    duration_s: float | None = None
    stats_json: str | None = None
    outage_clock: OutageClock = "start"
    reorder_hold_s: float = 0.5


@dataclass(slots=True)
class _Side:
    endpoint: Endpoint
    framer: Framer
    last_push_s: float = 0.0
    epoch: int = 0


class Proxy:
    """Listen on one URL, forward to another, inject faults per direction (``up`` = listen → forward)."""

    def __init__(self, options: ProxyOptions, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.options = options
        self.clock = clock
        self.channels: dict[str, FaultChannel] = new_channels(options.faults, options.seed,
                                                              reorder_hold_s=options.reorder_hold_s)
        listen = open_endpoint(options.listen)
        try:
            forward = open_endpoint(options.forward)
        except BaseException:
            listen.close()
            raise
        self.sides = {"up": _Side(listen, Framer()), "down": _Side(forward, Framer())}
        """``sides[d]`` is where direction ``d`` is *read*; it is written to the other side."""
        self._queue: list[tuple[float, int, str, Release]] = []
        self._seq = 0
        self._stop = False
        self.started_s = self.clock()
        self.first_frame_s: float | None = None
        self._next_stats_s = self.started_s
        self._last_intact_frame = {d: -1 for d in DIRECTIONS}

    # -------------------------------------------------------------- public
    @property
    def listen_url(self) -> str:
        return self.sides["up"].endpoint.bound

    @property
    def forward_url(self) -> str:
        return self.sides["down"].endpoint.bound

    def request_stop(self, *_: Any) -> None:
        self._stop = True

    def run(self, *, install_signals: bool = True) -> dict[str, Any]:
        """Run until ``duration_s``, SIGINT/SIGTERM or :meth:`request_stop`; return the final stats."""
        old: dict[int, Any] = {}
        if install_signals:
            old = {s: signal.signal(s, self.request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            while not self._stop:
                now = self.clock()
                if self.options.duration_s is not None and now - self.started_s >= self.options.duration_s:
                    break
                self.step(self._wait_s(now))
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            stats = self.stats(running=False)
            self._write_stats(stats)
            self.close()
        return stats

    def step(self, timeout_s: float) -> None:
        """One select + read + release round (the loop body; also for tests)."""
        fd_side: dict[int, str] = {}
        for d, side in self.sides.items():
            side.endpoint.service(self.clock())
            for fd in side.endpoint.fds():
                fd_side[fd] = d
        try:
            readable = select.select(list(fd_side), [], [], max(0.0, timeout_s))[0] if fd_side else []
        except InterruptedError:
            readable = []
        if not fd_side:
            time.sleep(max(0.0, min(timeout_s, 0.05)))
        for fd in readable:
            self._read(fd_side[fd], fd)
        now = self.clock()
        self._flush_stale_streams(now)
        for d, ch in self.channels.items():
            for r in ch.expire_held(now):
                self._schedule(d, r)
        self._release_due(now)
        if now >= self._next_stats_s:
            self._next_stats_s = now + STATS_PERIOD_S
            if self.options.stats_json:
                self._write_stats(self.stats(running=True))

    def stats(self, *, running: bool = True) -> dict[str, Any]:
        now = self.clock()
        out: dict[str, Any] = {
            "version": STATS_VERSION,
            "running": running,
            "elapsed_s": now - self.started_s,
            "seed": self.options.seed,
            "listen": self.listen_url,
            "forward": self.forward_url,
            "outage_clock": self.options.outage_clock,
            "first_frame_s": None if self.first_frame_s is None else self.first_frame_s - self.started_s,
            "faults": {d: self.options.faults.direction(d).to_json() for d in DIRECTIONS},
        }
        for d, ch in self.channels.items():
            out[d] = ch.stats.to_json()
        return out

    def close(self) -> None:
        for side in self.sides.values():
            try:
                side.endpoint.close()
            except OSError:
                pass

    # -------------------------------------------------------------- pieces
    def _wait_s(self, now: float) -> float:
        t = min(0.05, self._next_stats_s - now)
        if self._queue:
            t = min(t, self._queue[0][0] - now)
        for ch in self.channels.values():
            if ch.next_expiry_s is not None:
                t = min(t, ch.next_expiry_s - now)
        if self.options.duration_s is not None:
            t = min(t, self.started_s + self.options.duration_s - now)
        return max(0.0, t)

    def _outage_t(self, now: float) -> float | None:
        if self.options.outage_clock == "start":
            return now - self.started_s
        return None if self.first_frame_s is None else now - self.first_frame_s

    def _read(self, d: str, fd: int) -> None:
        side = self.sides[d]
        chunks = side.endpoint.read(fd)
        epoch = getattr(side.endpoint, "epoch", 0)
        if epoch != side.epoch:
            # a TCP connection ended: an incomplete frame it left can never complete, and forwarding
            # it would make the receiver's parser swallow the next good frame
            side.epoch = epoch
            n = side.framer.discard()
            st = self.channels[d].stats
            st.bytes_in += n
            st.junk_bytes_in += n
            st.junk_bytes_dropped += n
        for chunk in chunks:
            now = self.clock()
            side.last_push_s = now
            self._on_units(d, side.framer.push(chunk.data, final=chunk.datagram), now)
        self._release_due(self.clock())

    def _on_units(self, d: str, units: list[Unit], now: float) -> None:
        for unit in units:
            if unit.is_frame and self.first_frame_s is None:
                self.first_frame_s = now
            for r in self.channels[d].on_unit(unit, now, self._outage_t(now)):
                self._schedule(d, r)

    def _flush_stale_streams(self, now: float) -> None:
        for d, side in self.sides.items():
            if side.framer.pending and now - side.last_push_s > STREAM_FLUSH_S:
                self._on_units(d, side.framer.flush(), now)

    def _schedule(self, d: str, r: Release) -> None:
        self._seq += 1
        heapq.heappush(self._queue, (r.time_s, self._seq, d, r))

    def _release_due(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, d, r = heapq.heappop(self._queue)
            self._write(d, r)

    def _write(self, d: str, r: Release) -> None:
        st = self.channels[d].stats
        target = self.sides["down" if d == "up" else "up"].endpoint
        try:
            ok = target.write(r.data)
        except OSError:
            if r.is_frame:
                st.pending -= 1
                st.send_errors += 1
            return
        if not r.is_frame:
            if ok:
                st.junk_bytes_out += len(r.data)
                st.bytes_out += len(r.data)
            return
        st.pending -= 1
        if not ok:
            st.no_peer_dropped += 1
            return
        st.frames_out += 1
        st.bytes_out += len(r.data)
        if r.intact:
            st.intact_out_by_msgid[r.msg_id] = st.intact_out_by_msgid.get(r.msg_id, 0) + 1
            # copies of one frame are written back to back, so the last frame number is enough
            if self._last_intact_frame[d] != r.frame_no:
                self._last_intact_frame[d] = r.frame_no
                st.unique_intact_out_by_msgid[r.msg_id] = st.unique_intact_out_by_msgid.get(r.msg_id, 0) + 1

    def _write_stats(self, stats: dict[str, Any]) -> None:
        path = self.options.stats_json
        if not path:
            return
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        try:
            tmp.write_text(json.dumps(stats, indent=1, sort_keys=True) + "\n", encoding="utf-8")
            os.replace(tmp, p)
        except OSError:
            pass


def format_stats(stats: dict[str, Any], out: TextIO) -> None:
    """Print the counters of both directions as a small table."""
    keys = ["frames_in", "frames_out", "dropped", "outage_dropped", "radio_dropped", "duplicated", "reordered", "corrupted",
            "bits_flipped", "delayed", "no_peer_dropped", "send_errors", "pending", "junk_bytes_in"]
    print(f"proxy: {stats['elapsed_s']:.1f} s, seed {stats['seed']}", file=out)
    print(f"  {'':16s}{'up':>10s}{'down':>10s}", file=out)
    for k in keys:
        print(f"  {k:16s}{stats['up'][k]:>10}{stats['down'][k]:>10}", file=out)
    for d in DIRECTIONS:
        print(f"  {d} mean added delay {stats[d]['mean_delay_ms']:.1f} ms", file=out)
