"""Fuzz the MAVLink receive paths with random and mutated frames; print what was sent and rejected.

    .venv/bin/python bench/fuzz_mavlink.py --frames 100000 --seed 0 [--sitl]

Targets (each gets the same corpus):

* ``link``     — :meth:`Link.feed` on a fresh ``offline_link()`` per frame: every frame is classified
  as accepted (a known message), unknown id, rejected (counted bad) or pending (incomplete);
* ``signed``   — the same with a signing key set: only correctly signed frames may be accepted;
* ``stream``   — one long-lived offline Link fed the whole corpus as one noisy byte stream, then a
  run of good frames that must still decode (the parser resynchronises);
* ``vehicle``  — a :class:`Vehicle` over an offline link pumping after every frame (decoders see
  random field values from the vehicle's own sysid);
* ``socket``   — datagrams over real loopback UDP into ``connect("udpin:...")`` and a Vehicle;
* ``sitl``     — (``--sitl``) datagrams into ``python -m sitl`` over UDP; afterwards it must still
  answer with heartbeats.

A crash is an exception escaping a target; the process exits 1 if there was any. The corpus
generator is imported by ``tests/test_fuzz.py``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import socket
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tvpomdp_hil.mav import codec  # noqa: E402
from tvpomdp_hil.mav.dialect import mavlink  # noqa: E402
from tvpomdp_hil.mav.link import Link, connect, offline_link  # noqa: E402
from tvpomdp_hil.mav.vehicle import Vehicle  # noqa: E402

KEY = hashlib.sha256(b"fuzz").digest()
WRONG_KEY = hashlib.sha256(b"not the key").digest()
KNOWN_IDS = np.array(sorted(mavlink.mavlink_map))
V1_IDS = KNOWN_IDS[KNOWN_IDS < 256]
DECODED_IDS = np.array(sorted(int(getattr(mavlink, f"MAVLINK_MSG_ID_{t}")) for t in codec.DECODED_TYPES))
"""Ids the controller's codec translates: a third of the valid frames use them, so decoders see
random field values (NaN floats, INT32_MAX positions, undecodable text)."""
VEHICLE_SYSID = 1

SITL_TYPES = (
    "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
    "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "MANUAL_CONTROL",
    "RC_CHANNELS_OVERRIDE", "REQUEST_DATA_STREAM", "TIMESYNC", "FILE_TRANSFER_PROTOCOL", "MISSION_COUNT",
    "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
    "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_ACK", "SETUP_SIGNING", "SYSTEM_TIME",
)
"""What an autopilot acts on: ``targeted`` frames come from a GCS (255/190) and address sysid 1."""
SITL_IDS = np.array([int(getattr(mavlink, f"MAVLINK_MSG_ID_{t}")) for t in SITL_TYPES])
COMMANDS = (20, 176, 178, 179, 192, 213, 224, 300, 400, 410, 510, 511, 512, 519, 520)
PARAM_NAMES = ("WP_SPEED", "SIM_GPS1_HZ", "SIM_GPS1_HSIGMA", "SIM_MAV_LAT_MS", "SIM_MAV_LOSS_OUT", "SIM_DIST_T_OVR",
               "SR0_POSITION", "MAV_GCS_SYSID", "FS_GCS_ENABLE", "CRUISE_SPEED")

MUST_REJECT = frozenset({"bitflip", "truncated", "bad_crc", "bad_flags"})
"""Kinds no parser may accept as a known message (CRC-16 catches every 1-3 bit error). Wrongly
signed frames pass an unsigned link by design; the ``signed`` target checks them."""
VALID = frozenset({"valid", "valid_v1", "signed", "targeted"})
"""Kinds that are well-formed frames (accepted by an unsigned link)."""
KINDS = ("random", "valid", "valid_v1", "signed", "bitflip", "truncated", "length_lie", "bad_crc", "unknown_id",
         "v1v2_mix", "wrong_key", "bad_signature", "bad_flags", "targeted", "concat")


# ------------------------------------------------------------------ frame building
def crc16(data: bytes, crc_extra: int | None) -> int:
    return mavlink.x25crc(data + (bytes([crc_extra]) if crc_extra is not None else b"")).crc


def v2_frame(msg_id: int, payload: bytes, *, seq: int = 0, sysid: int = VEHICLE_SYSID, compid: int = 1,
             incompat: int = 0, crc_extra: int | None = None) -> bytes:
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), incompat, 0, seq, sysid, compid, msg_id & 0xFFFF,
                         msg_id >> 16)
    if crc_extra is None and msg_id in mavlink.mavlink_map:
        crc_extra = mavlink.mavlink_map[msg_id].crc_extra
    return header + payload + struct.pack("<H", crc16(header[1:] + payload, crc_extra))


def v1_frame(msg_id: int, payload: bytes, *, seq: int = 0, sysid: int = VEHICLE_SYSID, compid: int = 1) -> bytes:
    header = struct.pack("<BBBBBB", 0xFE, len(payload), seq, sysid, compid, msg_id)
    return header + payload + struct.pack("<H", crc16(header[1:] + payload, mavlink.mavlink_map[msg_id].crc_extra))


def sign(frame: bytes, key: bytes, timestamp: int, link_id: int = 0) -> bytes:
    """Set the signed flag (recomputing the CRC) and append link_id, timestamp and signature."""
    msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    body = bytearray(frame[:-2])
    body[2] |= 0x01
    crc = crc16(bytes(body[1:]), mavlink.mavlink_map[msg_id].crc_extra if msg_id in mavlink.mavlink_map else None)
    signed = bytes(body) + struct.pack("<H", crc) + bytes([link_id]) + timestamp.to_bytes(6, "little")
    return signed + hashlib.sha256(key + signed).digest()[:6]


@dataclass
class Corpus:
    """Seeded generator of fuzz frames; ``kind`` says how each one was made."""

    rng: np.random.Generator
    timestamp: int = 10**12
    """Signing timestamp of the first signed frame (fixed, so a seed gives the same bytes every run)."""
    seq: int = 0

    def payload(self, msg_id: int) -> bytes:
        size = mavlink.mavlink_map[msg_id].unpacker.size
        n = size if self.rng.random() < 0.7 else int(self.rng.integers(1, size + 1))  # v2 truncates zeros
        return self.rng.bytes(n)

    def valid(self, *, sysid: int = VEHICLE_SYSID) -> bytes:
        msg_id = int(self.rng.choice(DECODED_IDS if self.rng.random() < 1 / 3 else KNOWN_IDS))
        self.seq = (self.seq + 1) % 256
        return v2_frame(msg_id, self.payload(msg_id), seq=self.seq, sysid=sysid)

    def valid_v1(self) -> bytes:
        msg_id = int(self.rng.choice(V1_IDS))
        size = mavlink.mavlink_map[msg_id].unpacker.size
        return v1_frame(msg_id, self.rng.bytes(size))

    def signed(self, key: bytes = KEY) -> bytes:
        self.timestamp += 1
        return sign(self.valid(), key, self.timestamp)

    def targeted(self) -> bytes:
        """A GCS message an autopilot acts on, addressed to sysid 1, with random field values."""
        r = self.rng
        msg_id = int(r.choice(SITL_IDS))
        spec = mavlink.mavlink_map[msg_id]
        parser = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        try:
            m = parser.decode(bytearray(v2_frame(msg_id, r.bytes(spec.unpacker.size), sysid=255, compid=190)))
            if hasattr(m, "target_system"):
                m.target_system = 1 if r.random() < 0.9 else int(r.integers(0, 256))
            if hasattr(m, "target_component"):
                m.target_component = int(r.choice([0, 1]))
            if hasattr(m, "command") and r.random() < 0.8:
                m.command = int(r.choice(COMMANDS))
            if msg_id == mavlink.MAVLINK_MSG_ID_PARAM_SET and r.random() < 0.5:
                m.param_id = str(r.choice(PARAM_NAMES))
            if msg_id == mavlink.MAVLINK_MSG_ID_COMMAND_LONG and r.random() < 0.5:
                m.param1, m.param2 = float(r.choice([0.0, 1.0, 21196.0, 2989.0, -1.0, 1e9])), float(r.integers(0, 30))
            self.seq = (self.seq + 1) % 256
            parser.seq = self.seq
            return bytes(m.pack(parser))
        except Exception:  # a field pymavlink cannot re-pack: send the raw random payload instead
            return v2_frame(msg_id, r.bytes(spec.unpacker.size), sysid=255, compid=190)

    def make(self, kind: str) -> bytes:
        r = self.rng
        if kind == "random":
            data = r.bytes(int(r.integers(1, 300)))
            return (bytes([int(r.choice([0xFD, 0xFE]))]) + data) if r.random() < 0.5 else data
        if kind == "valid":
            return self.valid()
        if kind == "valid_v1":
            return self.valid_v1()
        if kind == "signed":
            return self.signed()
        if kind == "bitflip":
            f = bytearray(self.valid())
            for bit in r.choice(8 * (len(f) - 1), size=int(r.integers(1, 4)), replace=False):
                f[1 + (bit >> 3)] ^= 1 << (bit & 7)  # anywhere after the start byte
            return bytes(f)
        if kind == "truncated":
            f = self.valid()
            return f[: int(r.integers(1, len(f)))]
        if kind == "length_lie":
            f = bytearray(self.valid())
            f[1] = (f[1] + int(r.integers(1, 256))) % 256
            return bytes(f)
        if kind == "bad_crc":
            f = bytearray(self.valid())
            f[-2] ^= int(r.integers(1, 256))
            return bytes(f)
        if kind == "unknown_id":
            while True:
                msg_id = int(r.integers(0, 1 << 24))
                if msg_id not in mavlink.mavlink_map:
                    return v2_frame(msg_id, r.bytes(int(r.integers(0, 256))), crc_extra=int(r.integers(0, 256)))
        if kind == "v1v2_mix":
            f = bytearray(self.valid() if r.random() < 0.5 else self.valid_v1())
            f[0] = 0xFE if f[0] == 0xFD else 0xFD
            return bytes(f)
        if kind == "wrong_key":
            self.timestamp += 1
            return sign(self.valid(), WRONG_KEY, self.timestamp)
        if kind == "bad_signature":
            f = bytearray(self.signed())
            f[-1 - int(r.integers(0, 13))] ^= int(r.integers(1, 256))  # link id, timestamp or signature
            return bytes(f)
        if kind == "bad_flags":
            f = bytearray(self.valid())
            f[2] = int(r.integers(2, 256)) & ~0x01 or 0x02  # unknown incompat flags: must be refused
            msg_id = f[7] | (f[8] << 8) | (f[9] << 16)
            f[-2:] = struct.pack("<H", crc16(bytes(f[1:-2]), mavlink.mavlink_map[msg_id].crc_extra))
            return bytes(f)
        if kind == "targeted":
            return self.targeted()
        if kind == "concat":
            return b"".join(self.make(str(r.choice(KINDS[:-1]))) for _ in range(int(r.integers(2, 5))))
        raise ValueError(kind)

    def frames(self, n: int) -> Iterator[tuple[str, bytes]]:
        for _ in range(n):
            kind = str(self.rng.choice(KINDS))
            yield kind, self.make(kind)


# ------------------------------------------------------------------ targets
@dataclass
class Tally:
    """Outcomes per target; ``crashes`` must stay 0."""

    sent: Counter[str] = field(default_factory=Counter)
    outcome: Counter[str] = field(default_factory=Counter)
    by_kind: dict[str, Counter[str]] = field(default_factory=dict)
    crashes: int = 0
    crash_examples: list[str] = field(default_factory=list)
    violations: list[str] = field(default_factory=list)
    bytes_sent: int = 0
    messages: int = 0
    link_stats: Counter[str] = field(default_factory=Counter)

    def note(self, kind: str, outcome: str) -> None:
        self.sent[kind] += 1
        self.outcome[outcome] += 1
        self.by_kind.setdefault(kind, Counter())[outcome] += 1

    def crash(self, where: str, exc: BaseException, data: bytes) -> None:
        self.crashes += 1
        if len(self.crash_examples) < 5:
            self.crash_examples.append(f"{where}: {type(exc).__name__}: {exc} on {data[:40].hex()}")

    def add_stats(self, link: Link) -> None:
        s = link.stats
        for name in ("frames_in", "bad_frames", "bad_bytes", "unknown_frames", "parser_errors", "bytes_in"):
            self.link_stats[name] += getattr(s, name)

    @property
    def total(self) -> int:
        return sum(self.sent.values())


def classify(msgs: list, bad_delta: int) -> str:
    known = [m for m in msgs if not m.get_type().startswith("UNKNOWN_")]
    if known:
        return "accepted"
    if msgs:
        return "unknown"
    return "rejected" if bad_delta else "pending"


def fuzz_isolated(frames: list[tuple[str, bytes]], tally: Tally, *, key: bytes | None = None) -> None:
    """Each frame into a fresh Link; check the outcome is allowed for its kind."""
    for kind, data in frames:
        link = offline_link(source_system=200)
        if key is not None:
            link.setup_signing(key, initial_timestamp=0)
        try:
            msgs = link.feed(data)
        except Exception as exc:  # a crash: the point of fuzzing
            tally.crash("Link.feed", exc, data)
            continue
        tally.bytes_sent += len(data)
        tally.messages += len(msgs)
        outcome = classify(msgs, link.stats.bad_frames)
        tally.note(kind, outcome)
        tally.add_stats(link)
        if kind in MUST_REJECT and outcome == "accepted":
            tally.violations.append(f"{kind} accepted: {data.hex()}")
        if key is not None and outcome == "accepted" and kind != "signed" and kind != "concat":
            # only a correctly signed frame may pass a signing link (CRC-chance acceptances of random
            # bytes are unsigned and so refused too)
            tally.violations.append(f"signing link accepted {kind}: {data.hex()}")
        if kind in VALID and key is None and not (outcome == "accepted" and len(msgs) == 1):
            tally.violations.append(f"{kind} not accepted once ({outcome}, {len(msgs)}): {data.hex()}")
        if key is not None and kind == "signed" and outcome != "accepted":
            tally.violations.append(f"good signature refused: {data.hex()}")


def sentinels(n: int = 20) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=VEHICLE_SYSID, srcComponent=1)
    return b"".join(bytes(mavlink.MAVLink_named_value_int_message(i, b"sentinel", i).pack(mav)) for i in range(n))


def recovered(msgs: list) -> int:
    return sum(1 for m in msgs if m.get_type() == "NAMED_VALUE_INT" and m.name == "sentinel")


def fuzz_stream(frames: list[tuple[str, bytes]], tally: Tally) -> int:
    """One Link, the whole corpus as a byte stream; return how many of 20 sentinel frames decoded after."""
    link = offline_link(source_system=200)
    for kind, data in frames:
        try:
            msgs = link.feed(data)
        except Exception as exc:
            tally.crash("Link.feed(stream)", exc, data)
            continue
        tally.bytes_sent += len(data)
        tally.messages += len(msgs)
        tally.note(kind, "fed")
    # 300 filler bytes end any frame a length lie left open, then the sentinels must all decode
    got = recovered(link.feed(b"\x00" * 300 + sentinels()))
    tally.add_stats(link)
    return got


def vehicle_on(link: Link) -> Vehicle:
    v = Vehicle(link)
    hb = mavlink.MAVLink_heartbeat_message(10, 3, 1, 15, 4, 3)
    mav = mavlink.MAVLink(None, srcSystem=VEHICLE_SYSID, srcComponent=1)
    link.feed(bytes(hb.pack(mav)), queue=True)
    v.pump(0.0)
    return v


def fuzz_vehicle(frames: list[tuple[str, bytes]], tally: Tally, *, pump_every: int = 1) -> int:
    """A Vehicle pumped over a fuzzed offline link (its own sysid, so decoders run); return sentinels seen."""
    link = offline_link()
    v = vehicle_on(link)
    items = 0
    for k, (kind, data) in enumerate(frames):
        try:
            link.feed(data, queue=True)
            if k % pump_every == 0:
                items += len(v.pump(0.0))
                v.drain_events()
        except Exception as exc:
            tally.crash("Vehicle.pump", exc, data)
            link = offline_link()  # carry on with a fresh vehicle
            v = vehicle_on(link)
            continue
        tally.bytes_sent += len(data)
        tally.note(kind, "fed")
    tally.messages += items
    link.feed(b"\x00" * 300 + sentinels(), queue=True)
    left = v.link.recv_all(0.0)
    tally.add_stats(link)
    return recovered(left)


def fuzz_socket(frames: list[tuple[str, bytes]], tally: Tally) -> int:
    """Datagrams over loopback UDP into connect() + a Vehicle; return sentinels seen after."""
    link = connect("udpin:127.0.0.1:0", source_system=255)
    port = link.local_address[1]
    v = vehicle_on(link)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k, (kind, data) in enumerate(frames):
            sock.sendto(data, ("127.0.0.1", port))
            tally.bytes_sent += len(data)
            tally.note(kind, "sent")
            if k % 16 == 15:
                try:
                    tally.messages += len(v.pump(0.0))
                except Exception as exc:
                    tally.crash("Vehicle.pump(socket)", exc, data)
        idle_since = time.monotonic()
        while time.monotonic() - idle_since < 0.3:  # read the backlog before the sentinels go out
            if link.recv_all(0.05):
                idle_since = time.monotonic()
        sock.sendto(b"\x00" * 300, ("127.0.0.1", port))
        sock.sendto(sentinels(), ("127.0.0.1", port))
        got = 0
        end = time.monotonic() + 2.0
        while time.monotonic() < end and got < 20:
            got += recovered(link.recv_all(0.05))
    finally:
        sock.close()
        tally.add_stats(link)
        link.close()
    return got


def sitl_alive(url: str, timeout_s: float = 10.0) -> int:
    """Heartbeats a fresh pymavlink GCS gets from the SITL within ``timeout_s`` (stops at 3)."""
    from tvpomdp_hil.mav.dialect import mavutil

    gcs = mavutil().mavlink_connection(url, source_system=255, source_component=190, retries=20,
                                       reconnect_delay=0.1)
    try:
        n = 0
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and n < 3:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            n += m is not None and m.get_srcSystem() == 1
        return n
    finally:
        gcs.close()


KNOWN_SITL_CRASHERS: dict[int, str] = {}
"""Commands (COMMAND_LONG/INT ids) known to crash the SITL and not fixed yet; ``--skip-known``
leaves them out so the rest of the corpus still runs. The first one found (179 DO_SET_HOME at an
out-of-range latitude: struct.error packing HOME_POSITION) has been fixed in sitl/handlers.py."""


def known_sitl_crasher(frame: bytes) -> bool:
    """True for a COMMAND_LONG/COMMAND_INT frame whose command is in :data:`KNOWN_SITL_CRASHERS`."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(frame) or []
    except Exception:
        return False
    return any(m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and m.command in KNOWN_SITL_CRASHERS for m in msgs)


def _sitl() -> object:
    from sitl.testing import SitlProcess

    return SitlProcess(["--vehicle", "usv", "--speedup", "1", "--max-wall-s", "600", "--link", "udpin:127.0.0.1:0",
                        "--link", "tcpin:127.0.0.1:0"])


def fuzz_sitl(frames: list[tuple[str, bytes]], tally: Tally, *, pace_every: int = 64,
              skip_known: bool = False) -> tuple[int, list[str]]:
    """Datagrams (and, for every other one, a TCP byte stream) into ``python -m sitl``.

    A SITL that dies is a crash: its last traceback line is recorded and a fresh one started.
    Returns (heartbeats a new GCS got at the end, out of 3; last lines of tracebacks).
    """
    deaths: list[str] = []
    k = 0
    while k < len(frames):
        with _sitl() as sitl:  # type: ignore[attr-defined]
            udp_port = int(sitl.url("udpin").rsplit(":", 1)[1])
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            stream = socket.create_connection(("127.0.0.1", sitl.port), timeout=5)
            stream.setblocking(False)
            try:
                while k < len(frames):
                    kind, data = frames[k]
                    k += 1
                    if skip_known and kind in ("targeted", "concat") and known_sitl_crasher(data):
                        tally.note(kind, "skipped (known crasher)")
                        continue
                    sock.sendto(data, ("127.0.0.1", udp_port))
                    if k % 2 == 0:
                        try:
                            stream.send(data)
                            stream.recv(65536)  # keep its output flowing
                        except OSError:
                            pass
                    tally.bytes_sent += len(data)
                    tally.note(kind, "sent")
                    if k % pace_every == 0:
                        time.sleep(0.001)  # let it read; a UDP socket buffer holds a few hundred datagrams
                        if sitl.proc.poll() is not None:
                            break
            finally:
                sock.close()
                stream.close()
            time.sleep(0.3)
            if sitl.proc.poll() is not None:
                tb = [ln for ln in sitl.lines if ln and not ln.startswith((" ", "sitl:", "Traceback"))]
                deaths.append(tb[-1] if tb else f"exit code {sitl.proc.poll()}")
                tally.crash("sitl", RuntimeError(deaths[-1]), b"")
                continue
            if k >= len(frames):
                alive = min(sitl_alive(sitl.url("udpin")), sitl_alive(sitl.tcp_url))
                if sitl.proc.poll() is not None or any("Traceback" in ln for ln in sitl.lines):
                    tally.crash("sitl", RuntimeError("traceback in its log"), b"")
                return alive, deaths
    return 0, deaths


# ------------------------------------------------------------------ report
def report(name: str, tally: Tally, out: Callable[[str], None] = print, extra: str = "") -> None:
    out(f"{name:8s} frames {tally.total:7d}  bytes {tally.bytes_sent:9d}  messages {tally.messages:7d}  "
        f"crashes {tally.crashes}  violations {len(tally.violations)}  {extra}")
    if tally.outcome and set(tally.outcome) - {"fed", "sent"}:
        out("         outcomes " + ", ".join(f"{k} {v}" for k, v in sorted(tally.outcome.items())))
    if tally.link_stats:
        s = tally.link_stats
        out(f"         link counters: frames_in {s['frames_in']}, bad_frames {s['bad_frames']}, "
            f"unknown {s['unknown_frames']}, parser_errors {s['parser_errors']}, bad_bytes {s['bad_bytes']}")
    for line in tally.crash_examples + tally.violations[:5]:
        out("         ! " + line)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=100_000, help="corpus size per target (default 100000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sitl", action="store_true", help="also fuzz python -m sitl over UDP/TCP")
    ap.add_argument("--skip-known", action="store_true", help="leave out frames that crash the SITL today")
    ap.add_argument("--targets", default="link,signed,stream,vehicle,socket", help="comma-separated")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    frames = list(Corpus(rng).frames(args.frames))
    kinds = Counter(k for k, _ in frames)
    print(f"corpus: {len(frames)} frames, {sum(len(d) for _, d in frames)} bytes, seed {args.seed}")
    print("         " + ", ".join(f"{k} {kinds[k]}" for k in KINDS))
    targets = [t for t in args.targets.split(",") if t] + (["sitl"] if args.sitl else [])
    total_sent = total_crashes = total_violations = 0
    for name in targets:
        tally = Tally()
        t0 = time.perf_counter()
        extra = ""
        if name == "link":
            fuzz_isolated(frames, tally)
        elif name == "signed":
            fuzz_isolated(frames, tally, key=KEY)
        elif name == "stream":
            extra = f"sentinels decoded after {fuzz_stream(frames, tally)}/20"
        elif name == "vehicle":
            extra = f"sentinels decoded after {fuzz_vehicle(frames, tally)}/20"
        elif name == "socket":
            extra = f"sentinels decoded after {fuzz_socket(frames, tally)}/20"
        elif name == "sitl":
            alive, deaths = fuzz_sitl(frames, tally, skip_known=args.skip_known)
            extra = f"heartbeats after {alive}/3, SITL deaths {len(deaths)}"
            if alive < 3:
                tally.crashes += 1
            for why, n in Counter(deaths).most_common():
                print(f"         SITL died {n}x: {why}")
        else:
            raise SystemExit(f"unknown target {name!r}")
        report(name, tally, extra=f"{extra}  ({time.perf_counter() - t0:.1f} s)")
        total_sent += tally.total
        total_crashes += tally.crashes
        total_violations += len(tally.violations)
    print(f"total: frames sent {total_sent}, crashes {total_crashes}, violations {total_violations}")
    return 1 if total_crashes or total_violations else 0


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    sys.exit(main())
