"""Maximum sustainable SITL speed-up: USV, 10 Hz GPS, one TCP client receiving and parsing everything.

    .venv/bin/python bench/bench_sitl.py               # flat out (--speedup 0), 10 s of wall time
    .venv/bin/python bench/bench_sitl.py --speedup 1000 --wall 10

Prints simulated seconds per wall second measured by the client (slope of SYSTEM_TIME.time_boot_ms
against its wall clock), the message rate it parsed, the SITL's own summary line, and simulated
seconds per CPU second of the SITL process — the speed-up one core sustains, independent of what else
the machine is doing.
"""

from __future__ import annotations

import argparse
import re
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from sitl.testing import SitlProcess  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speedup", default="0", help="SITL --speedup (0 = as fast as possible)")
    ap.add_argument("--wall", type=float, default=10.0, help="wall seconds to measure")
    ap.add_argument("--vehicle", default="usv")
    a = ap.parse_args()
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
