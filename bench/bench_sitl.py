"""Maximum sustainable SITL speed-up: USV, 10 Hz GPS, one TCP client receiving and parsing everything.

    .venv/bin/python bench/bench_sitl.py               # flat out (--speedup 0), 10 s of wall time
    .venv/bin/python bench/bench_sitl.py --speedup 1000 --wall 10

Prints simulated seconds per wall second measured by the client (slope of SYSTEM_TIME.time_boot_ms
against its wall clock), the message rate it parsed, the SITL's own summary line, and simulated
seconds per CPU second of the SITL process — the speed-up one core sustains, independent of what else
the machine is doing.

    .venv/bin/python bench/bench_sitl.py --encode-ab 600 --rounds 3

steps the in-process lockstep SITL (``inproc:``) from a controller-side ``Vehicle`` for that many 100 ms
frames per round, alternating the SITL's own framing (``sitl.mavlink.encode``) with pymavlink's ``pack``
in one process, and prints the CPU time per frame of each (SITL and client together).
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sitl.testing import SitlProcess  # noqa: E402


def _inproc_frames(frames: int, vehicle: str, pack: str) -> float:
    """CPU seconds per frame of ``frames`` lockstep frames, the SITL framing with ``pack`` (ours | pymavlink)."""
    import sitl.links
    from sitl.cli import InprocSitl
    from sitl.mavlink import encode
    from tvpomdp_hil.mav.link import connect
    from tvpomdp_hil.mav.vehicle import Vehicle

    sitl.links.encode = encode if pack == "ours" else (lambda msg, codec: msg.pack(codec))
    try:
        with InprocSitl(["--vehicle", vehicle, "--lockstep", "--epoch", "1767225600"], name=f"bench-{pack}") as s:
            link = connect(s.url)
            v = Vehicle(link, lockstep=True)
            link.send(link._mav.heartbeat_encode(6, 8, 0, 0, 4))
            link.recv_all(0.0)
            t0 = time.process_time()
            for _ in range(frames):
                v.step()
            cpu = time.process_time() - t0
            link.close()
    finally:
        sitl.links.encode = encode
    return cpu / frames


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speedup", default="0", help="SITL --speedup (0 = as fast as possible)")
    ap.add_argument("--wall", type=float, default=10.0, help="wall seconds to measure")
    ap.add_argument("--vehicle", default="usv")
    ap.add_argument("--encode-ab", type=int, metavar="FRAMES", help="in-process A/B of the SITL's framing")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    if a.encode_ab:
        for r in range(a.rounds):
            for pack in ("pymavlink", "ours"):
                print(f"round {r}: {pack:9s} {_inproc_frames(a.encode_ab, a.vehicle, pack) * 1e3:.3f} ms CPU per frame",
                      flush=True)
        print(f"load average {os.getloadavg()[0]:.1f}")
        return 0
    args = ["--vehicle", a.vehicle, "--speedup", a.speedup, "--max-wall-s", str(a.wall + 5), "--gps-hz", "10"]
    with SitlProcess(args) as s:
        sock = socket.create_connection(("127.0.0.1", s.port))
        sock.settimeout(1.0)
        mav = mavlink.MAVLink(None, 255, 190)
        mav.robust_parsing = True
        counts: dict[str, int] = {}
        first: tuple[float, int] | None = None
        last: tuple[float, int] | None = None
        t0 = time.monotonic()
        while time.monotonic() - t0 < a.wall:
            try:
                data = sock.recv(1 << 16)
            except TimeoutError:
                continue
            if not data:
                break
            for m in mav.parse_buffer(data) or []:
                typ = m.get_type()
                counts[typ] = counts.get(typ, 0) + 1
                if typ == "SYSTEM_TIME":
                    now = time.monotonic()
                    if first is None and m.time_boot_ms > 2000:
                        first = (now, m.time_boot_ms)
                    last = (now, m.time_boot_ms)
        sock.close()
        s.stop()
        time.sleep(0.2)
    if first is None or last is None or last[0] <= first[0]:
        print("bench_sitl: no SYSTEM_TIME received", file=sys.stderr)
        return 1
    rate = (last[1] - first[1]) / 1000.0 / (last[0] - first[0])
    n = sum(counts.values())
    print(f"bench_sitl: vehicle {a.vehicle}, GPS 10 Hz, --speedup {a.speedup}: {rate:.1f} sim-s per wall-s "
          f"({n / a.wall:.0f} msgs/s parsed by the client; GPS_RAW_INT {counts.get('GPS_RAW_INT', 0) / a.wall:.0f}/s)")
    for line in s.lines:
        if line.startswith("sitl: stopped"):
            print(line)
            cpu = re.search(r"([0-9.]+) sim-s/cpu-s", line)
            if cpu and float(a.speedup) == 0:
                print(f"bench_sitl: maximum sustainable speed-up on one core ~ {float(cpu.group(1)):.0f}x "
                      "(simulated seconds per CPU second of the SITL process)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
