"""Link fault injection, decided per MAVLink frame on simulated time.

Outgoing frames can be dropped, duplicated, corrupted (one byte flipped, so the receiver's CRC check
fails) and delayed (latency + uniform jitter, in ms of simulated time); incoming frames can be dropped
and delayed; during the outage window nothing passes either way. Settings come from the SIM_MAV_*
parameters and may change at run time. The generator is only consulted for faults that are switched
on, so enabling one never perturbs another random stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import ParamStore

STREAM_FAULTS = 0x6661756C  # "faul"


@dataclass(frozen=True, slots=True)
class LinkFaultConfig:
    loss_out_pct: float = 0.0
    loss_in_pct: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    dup_pct: float = 0.0
    corrupt_pct: float = 0.0
    outages: tuple[tuple[float, float], ...] = ()  # (start s, duration s)

    @classmethod
    def from_params(cls, p: ParamStore, extra_outages: tuple[tuple[float, float], ...] = ()) -> LinkFaultConfig:
        outages = tuple(w for w in ((p["SIM_MAV_OUTAGE_T"], p["SIM_MAV_OUTAGE_D"]), *extra_outages) if w[1] > 0)
        return cls(
            p["SIM_MAV_LOSS_OUT"], p["SIM_MAV_LOSS_IN"], p["SIM_MAV_LAT_MS"], p["SIM_MAV_JIT_MS"],
            p["SIM_MAV_DUP_PCT"], p["SIM_MAV_CORR_PCT"], outages,
        )

    @property
    def clean(self) -> bool:
        return (
            self.loss_out_pct <= 0 and self.loss_in_pct <= 0 and self.latency_ms <= 0 and self.jitter_ms <= 0
            and self.dup_pct <= 0 and self.corrupt_pct <= 0 and not self.outages
        )


@dataclass(slots=True)
class FaultCounters:
    dropped_out: int = 0
    dropped_in: int = 0
    duplicated: int = 0
    corrupted: int = 0
    delayed: int = 0


class LinkFaults:
    """Decides what happens to each frame; returns delivery times in µs of simulated time."""

    def __init__(self, seed: int, cfg: LinkFaultConfig | None = None) -> None:
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, STREAM_FAULTS])))
        self.cfg = cfg or LinkFaultConfig()
        self.counters = FaultCounters()

    def in_outage(self, now_us: int) -> bool:
        t = now_us * 1e-6
        return any(d > 0 and t0 <= t < t0 + d for t0, d in self.cfg.outages)

    def _pct(self, pct: float) -> bool:
        return pct > 0 and float(self.rng.random()) * 100.0 < pct

    def _delay_us(self) -> int:
        c = self.cfg
        d = c.latency_ms
        if c.jitter_ms > 0:
            d += float(self.rng.random()) * c.jitter_ms
        return int(d * 1000.0)

    def outgoing(self, frame: bytes, now_us: int) -> list[tuple[int, bytes]]:
        """What goes on the wire for ``frame`` sent at ``now_us``: (due µs, bytes) copies."""
        c = self.cfg
        if c.clean:
            return [(now_us, frame)]
        if self.in_outage(now_us) or self._pct(c.loss_out_pct):
            self.counters.dropped_out += 1
            return []
        if self._pct(c.corrupt_pct) and len(frame) > 1:
            self.counters.corrupted += 1
            b = bytearray(frame)
            i = 1 + int(self.rng.integers(0, len(b) - 1))
            b[i] ^= 1 << int(self.rng.integers(0, 8))
            frame = bytes(b)
        d = self._delay_us()
        if d:
            self.counters.delayed += 1
        out = [(now_us + d, frame)]
        if self._pct(c.dup_pct):
            self.counters.duplicated += 1
            out.append((now_us + d, frame))
        return out

    def incoming(self, now_us: int) -> int | None:
        """Delivery time (µs) of a frame received at ``now_us``, or None if it is lost."""
        c = self.cfg
        if c.clean:
            return now_us
        if self.in_outage(now_us) or self._pct(c.loss_in_pct):
            self.counters.dropped_in += 1
            return None
        return now_us + self._delay_us()
