"""Fault specifications (parsed from the command line) and the per-direction fault channel.

Pure: no sockets and no clock reads; time (seconds) and random streams are arguments, so the same
seed and the same input sequence give the same fault pattern, frame for frame.

Per frame, in this order: outage window → loss → telemetry radio → duplicate → per-copy bit
corruption → latency (± uniform jitter) → reorder. The radio (``bandwidth_bps`` > 0) is a SiK-like
serial modem: the frame enters a transmit buffer of ``radio_buffer_bytes``, a frame that does not
fit in what is still queued is dropped (counted in ``radio_dropped``), and the air carries
``bandwidth_bps / 10`` bytes per second (8N1 serial framing: 10 bits a byte), so a frame leaves
``bytes·10/baud`` seconds after the one before it finished; latency is added after the air. Each
direction gets the whole rate (a real SiK pair shares its air rate between the two directions by
time slots, so this is the optimistic side), and a duplicate copy takes no extra air time. Delivery per direction stays first-in first-out under jitter (like a
radio modem's queue); only ``reorder`` changes the order: a chosen frame is held back and sent
right after the next frame of the same direction (it is counted as reordered when that happens;
a held frame with no successor within ``reorder_hold_s`` goes out in order, counted in
``reorder_expired``). Junk (bytes that are not a valid frame) is forwarded as is: only outages and
latency apply to it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, TypeVar

import numpy as np

from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.proxy.framing import Unit

DIRECTIONS = ("up", "down")
"""``up``: listen side → forward side (GCS/controller → autopilot); ``down``: the reverse."""

T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class Outage:
    """Drop every frame whose arrival is in ``[start_s, start_s + duration_s)`` of the outage clock."""

    start_s: float
    duration_s: float

    def covers(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass(frozen=True, slots=True)
class DirectionFaults:
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt_ber: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    outages: tuple[Outage, ...] = ()
    bandwidth_bps: float = 0.0
    """Air rate of a telemetry radio in bits/s (0: no radio); see the module docstring."""
    radio_buffer_bytes: int = 2048
    """The radio's transmit buffer (bytes). 2048 is this model's default, not a measured SiK figure."""

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["outages"] = [[o.start_s, o.duration_s] for o in self.outages]
        return d


@dataclass(frozen=True, slots=True)
class FaultConfig:
    up: DirectionFaults = DirectionFaults()
    down: DirectionFaults = DirectionFaults()

    def direction(self, name: str) -> DirectionFaults:
        return self.up if name == "up" else self.down


# ------------------------------------------------------------------ command-line syntax
def _number(flag: str, text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise ConfigError(f"{flag}: not a number: {text!r}") from None
    if not math.isfinite(x):
        raise ConfigError(f"{flag}: must be finite, got {text!r}")
    return x


def parse_probability(flag: str, text: str) -> float:
    p = _number(flag, text)
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"{flag}: probability must be in [0, 1], got {text!r}")
    return p


def parse_latency(flag: str, text: str) -> tuple[float, float]:
    """``MS``, ``MS±JITTER`` or ``MS+-JITTER`` (milliseconds) → (mean, jitter)."""
    parts = re.split(r"±|\+-", text.strip(), maxsplit=1)
    mean = _number(flag, parts[0])
    jitter = _number(flag, parts[1]) if len(parts) == 2 else 0.0
    if mean < 0 or jitter < 0:
        raise ConfigError(f"{flag}: latency and jitter must be >= 0 ms, got {text!r}")
    if mean > 600_000 or jitter > 600_000:
        raise ConfigError(f"{flag}: latency above 600 s, got {text!r}")
    return mean, jitter


def parse_outage(flag: str, text: str) -> Outage:
    """``START+DURATION`` in seconds of the outage clock."""
    start, sep, dur = text.strip().partition("+")
    if not sep:
        raise ConfigError(f"{flag}: expected START+DURATION in seconds (e.g. 20+5), got {text!r}")
    o = Outage(_number(flag, start), _number(flag, dur))
    if o.start_s < 0 or o.duration_s <= 0:
        raise ConfigError(f"{flag}: start must be >= 0 and duration > 0, got {text!r}")
    return o


def parse_per_direction(flag: str, text: str, parse: Callable[[str, str], T]) -> dict[str, T]:
    """``V`` (both directions) or ``up=V,down=V`` (either may be left out) → {direction: value}."""
    text = text.strip()
    if "=" not in text:
        value = parse(flag, text)
        return {d: value for d in DIRECTIONS}
    out: dict[str, T] = {}
    for item in text.split(","):
        name, sep, value_text = item.partition("=")
        name = name.strip()
        if not sep or name not in DIRECTIONS:
            raise ConfigError(f"{flag}: expected VALUE or up=VALUE,down=VALUE, got {text!r}")
        if name in out:
            raise ConfigError(f"{flag}: direction {name!r} given twice in {text!r}")
        out[name] = parse(flag, value_text)
    return out


def parse_bandwidth(flag: str, text: str) -> float:
    """Air rate in bits/s, e.g. 57600 (0 turns the radio off)."""
    bps = _number(flag, text)
    if bps < 0 or (0 < bps < 300):
        raise ConfigError(f"{flag}: bits/s must be 0 (off) or >= 300, got {text!r}")
    return bps


def parse_buffer(flag: str, text: str) -> int:
    n = _number(flag, text)
    if n != int(n) or not 280 <= n <= 1_000_000:  # at least one MAVLink 2 frame (280 bytes, signed)
        raise ConfigError(f"{flag}: a whole number of bytes in 280..1000000, got {text!r}")
    return int(n)


def build_config(
    *,
    loss: str | None = None,
    latency: str | None = None,
    duplicate: str | None = None,
    reorder: str | None = None,
    corrupt: str | None = None,
    outages: list[str] | None = None,
    bandwidth: str | None = None,
    radio_buffer: str | None = None,
) -> FaultConfig:
    """Turn the proxy's flag strings into a :class:`FaultConfig`; errors name the flag."""
    fields: dict[str, dict[str, Any]] = {d: {} for d in DIRECTIONS}

    def put(flag: str, text: str | None, parse: Callable[[str, str], Any], *keys: str) -> None:
        if text is None:
            return
        for d, value in parse_per_direction(flag, text, parse).items():
            values = value if len(keys) > 1 else (value,)
            fields[d].update(zip(keys, values, strict=True))

    put("--loss", loss, parse_probability, "loss")
    put("--duplicate", duplicate, parse_probability, "duplicate")
    put("--reorder", reorder, parse_probability, "reorder")
    put("--corrupt", corrupt, parse_probability, "corrupt_ber")
    put("--latency", latency, parse_latency, "latency_ms", "jitter_ms")
    put("--bandwidth", bandwidth, parse_bandwidth, "bandwidth_bps")
    put("--radio-buffer", radio_buffer, parse_buffer, "radio_buffer_bytes")
    windows: dict[str, list[Outage]] = {d: [] for d in DIRECTIONS}
    for text in outages or []:
        for d, o in parse_per_direction("--outage", text, parse_outage).items():
            windows[d].append(o)
    up, down = (replace(DirectionFaults(**fields[d]), outages=tuple(windows[d])) for d in DIRECTIONS)
    return FaultConfig(up, down)


# ------------------------------------------------------------------ counting
@dataclass(slots=True)
class DirectionStats:
    """What one direction did. Identity: ``frames_in = dropped + outage_dropped + radio_dropped +
    passed`` and
    ``passed + duplicated = frames_out + unsent + pending``, where ``unsent = no_peer_dropped +
    send_errors`` (all counted in frames)."""

    frames_in: int = 0
    frames_out: int = 0
    """Frame copies written to the other side (duplicates included)."""
    passed: int = 0
    """Frames that survived outage and loss (each counted once)."""
    dropped: int = 0
    outage_dropped: int = 0
    radio_dropped: int = 0
    """Frames that did not fit in the radio's transmit buffer."""
    radio_delay_ms_total: float = 0.0
    """Time frames waited in the radio's buffer and on the air (ms, summed)."""
    radio_queue_max_bytes: int = 0
    """The most the radio's buffer held (bytes, the arriving frame included)."""
    duplicated: int = 0
    reordered: int = 0
    reorder_expired: int = 0
    corrupted: int = 0
    """Frame copies with at least one flipped bit."""
    bits_flipped: int = 0
    delayed: int = 0
    delay_ms_total: float = 0.0
    no_peer_dropped: int = 0
    """Copies due while the other side had no peer (UDP client not seen yet, TCP not connected)."""
    send_errors: int = 0
    pending: int = 0
    """Copies scheduled but not yet written (at exit: discarded)."""
    bytes_in: int = 0
    bytes_out: int = 0
    junk_bytes_in: int = 0
    junk_bytes_out: int = 0
    junk_bytes_dropped: int = 0
    intact_out_by_msgid: dict[int, int] = field(default_factory=dict)
    """Uncorrupted copies written, per message id (duplicates included)."""
    unique_intact_out_by_msgid: dict[int, int] = field(default_factory=dict)
    """Frames with at least one uncorrupted copy written, per message id."""

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["intact_out_by_msgid"] = {str(k): v for k, v in sorted(self.intact_out_by_msgid.items())}
        d["unique_intact_out_by_msgid"] = {str(k): v for k, v in sorted(self.unique_intact_out_by_msgid.items())}
        d["mean_delay_ms"] = self.delay_ms_total / self.passed if self.passed else 0.0
        return d


@dataclass(slots=True)
class Release:
    """One copy to write at ``time_s`` (same clock as the ``now_s`` given to the channel)."""

    time_s: float
    data: bytes
    msg_id: int
    is_frame: bool
    intact: bool
    first_copy: bool
    frame_no: int
    """Index of the frame in this direction's input (junk: -1)."""


# ------------------------------------------------------------------ the channel
class FaultChannel:
    """Applies one direction's faults to frames; returns the copies to write and when."""

    def __init__(self, faults: DirectionFaults, seed: np.random.SeedSequence, *,
                 reorder_hold_s: float = 0.5) -> None:
        self.faults = faults
        self.stats = DirectionStats()
        self.reorder_hold_s = reorder_hold_s
        # one independent stream per fault kind, so e.g. adding latency does not change the loss pattern
        streams = seed.spawn(5)
        self._loss, self._dup, self._corrupt, self._delay, self._reorder = (np.random.default_rng(s) for s in streams)
        self._last_release_s = -math.inf
        self._held: list[Release] = []
        self._held_since_s = 0.0
        self._frame_no = 0
        self._air_free_s = -math.inf  # when the radio finishes sending what it holds

    def in_outage(self, outage_t_s: float | None) -> bool:
        return outage_t_s is not None and any(o.covers(outage_t_s) for o in self.faults.outages)

    def on_unit(self, unit: Unit, now_s: float, outage_t_s: float | None) -> list[Release]:
        """Process one frame/junk run that arrived at ``now_s`` (``outage_t_s``: outage clock)."""
        st = self.stats
        st.bytes_in += len(unit.data)
        if not unit.is_frame:
            return self._junk(unit, now_s, outage_t_s)
        frame_no = self._frame_no
        self._frame_no += 1
        st.frames_in += 1
        f = self.faults
        if self.in_outage(outage_t_s):
            st.outage_dropped += 1
            return []
        if f.loss > 0 and self._loss.random() < f.loss:
            st.dropped += 1
            return []
        t_air = now_s
        if f.bandwidth_bps > 0:
            done = self._radio(len(unit.data), now_s)
            if done is None:
                st.radio_dropped += 1
                return []
            t_air = done
        st.passed += 1
        copies = 1
        if f.duplicate > 0 and self._dup.random() < f.duplicate:
            copies = 2
            st.duplicated += 1
        t = self._release_time(t_air)
        out = []
        for k in range(copies):
            data, flipped = self._corrupt_bits(unit.data)
            if flipped:
                st.corrupted += 1
                st.bits_flipped += flipped
            out.append(Release(t, data, unit.msg_id, True, not flipped, k == 0, frame_no))
        st.pending += copies
        return self._maybe_reorder(out, now_s)

    def expire_held(self, now_s: float) -> list[Release]:
        """A held (to-be-reordered) frame with no successor in time goes out in order."""
        if not self._held or now_s - self._held_since_s < self.reorder_hold_s:
            return []
        held, self._held = self._held, []
        self.stats.reorder_expired += 1
        for r in held:
            r.time_s = max(r.time_s, now_s)
        self._last_release_s = max(self._last_release_s, held[-1].time_s)
        return held

    @property
    def next_expiry_s(self) -> float | None:
        return self._held_since_s + self.reorder_hold_s if self._held else None

    # -------------------------------------------------------------- pieces
    def _junk(self, unit: Unit, now_s: float, outage_t_s: float | None) -> list[Release]:
        st = self.stats
        st.junk_bytes_in += len(unit.data)
        if self.in_outage(outage_t_s):
            st.junk_bytes_dropped += len(unit.data)
            return []
        t = max(now_s + self.faults.latency_ms / 1000.0, self._last_release_s)
        self._last_release_s = t
        return [Release(t, unit.data, -1, False, True, True, -1)]

    def _radio(self, n_bytes: int, now_s: float) -> float | None:
        """The time a frame of ``n_bytes`` arriving at ``now_s`` is off the air, or None if the buffer is full."""
        f = self.faults
        byte_s = 10.0 / f.bandwidth_bps
        queued = max(0.0, self._air_free_s - now_s) / byte_s
        if queued + n_bytes > f.radio_buffer_bytes:
            return None
        self.stats.radio_queue_max_bytes = max(self.stats.radio_queue_max_bytes, round(queued) + n_bytes)
        done = max(now_s, self._air_free_s) + n_bytes * byte_s
        self._air_free_s = done
        self.stats.radio_delay_ms_total += (done - now_s) * 1000.0
        return done

    def _release_time(self, now_s: float) -> float:
        f = self.faults
        delay_ms = f.latency_ms
        if f.jitter_ms > 0:
            delay_ms += self._delay.uniform(-f.jitter_ms, f.jitter_ms)
        delay_ms = max(0.0, delay_ms)
        t = max(now_s + delay_ms / 1000.0, self._last_release_s)  # FIFO: never overtake
        actual_ms = (t - now_s) * 1000.0
        if actual_ms > 0:
            self.stats.delayed += 1
            self.stats.delay_ms_total += actual_ms
        self._last_release_s = t
        return t

    def _corrupt_bits(self, data: bytes) -> tuple[bytes, int]:
        ber = self.faults.corrupt_ber
        if ber <= 0:
            return data, 0
        n_bits = 8 * len(data)
        k = int(self._corrupt.binomial(n_bits, ber))
        if k == 0:
            return data, 0
        buf = bytearray(data)
        for bit in self._corrupt.choice(n_bits, size=k, replace=False):
            buf[bit >> 3] ^= 1 << (bit & 7)
        return bytes(buf), k

    def _maybe_reorder(self, copies: list[Release], now_s: float) -> list[Release]:
        if self._held:
            held, self._held = self._held, []
            for r in held:
                r.time_s = copies[-1].time_s  # right after the frame that overtook it
            self.stats.reordered += 1
            return copies + held
        if self.faults.reorder > 0 and self._reorder.random() < self.faults.reorder:
            self._held = copies
            self._held_since_s = now_s
            return []
        return copies


def new_channels(config: FaultConfig, seed: int, *, reorder_hold_s: float = 0.5) -> dict[str, FaultChannel]:
    """One channel per direction, each with its own random streams derived from ``seed``."""
    up_seed, down_seed = np.random.SeedSequence(seed).spawn(2)
    return {
        "up": FaultChannel(config.up, up_seed, reorder_hold_s=reorder_hold_s),
        "down": FaultChannel(config.down, down_seed, reorder_hold_s=reorder_hold_s),
    }
