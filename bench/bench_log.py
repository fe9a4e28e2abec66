"""Logging cost per record and as a share of a 10 Hz control loop.

Each simulated control cycle (0.1 s of a USV mission) logs a realistic mix:

* the raw MAVLink frames of 0.1 s of traffic: at 10 Hz GPS_RAW_INT and GLOBAL_POSITION_INT, the ~24
  other 1 Hz streams Rover sends (≈ 2.4 per cycle), our 5 Hz setpoint re-send and 1 Hz heartbeat;
* one ``foxglove.LocationFix`` fix, one ``/truth/position`` and one ``/truth/T``;
* one estimate (T̂ and a 20-long weight vector), one belief summary, one decision, one setpoint;
* a chunk flush every 0.5 s of mission time (every 5 cycles), as in a live run.

Run:  .venv/bin/python bench/bench_log.py [--cycles N] [--compression zstd|lz4|none]
Prints per-record and per-cycle cost (wall) and the cost as % of the 100 ms loop period, and the CPU
time per record (process time: what to compare on a loaded machine).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time

from tvpomdp_hil.mav import codec
from tvpomdp_hil.mav.dialect import new_parser
from tvpomdp_hil.mcaplog import LogWriter, location_fix, topics

LOOP_PERIOD_S = 0.1


def sample_frames() -> dict[str, bytes]:
    vehicle = new_parser(1, 1)
    gcs = new_parser(255, 190)
    fix = codec.Fix(123456789, -35.363261, 149.16523, 584.0, 6, 0.7, 10, 1.0, 0.3, 1.5, 3.0)
    from tvpomdp_hil.mav.dialect import mavlink

    return {
        "gps": bytes(codec.encode_fix(fix).pack(vehicle)),
        "gpos": bytes(mavlink.MAVLink_global_position_int_message(1000, -353632610, 1491652300, 584000, 100,
                                                                   100, 0, 0, 9000).pack(vehicle)),
        "attitude": bytes(mavlink.MAVLink_attitude_message(1000, 0.01, 0.02, 1.5, 0, 0, 0.1).pack(vehicle)),
        "setpoint": bytes(codec.heading_speed_local_ned(1.0, 1.0, target_system=1, with_yaw=False).pack(gcs)),
        "heartbeat": bytes(codec.gcs_heartbeat().pack(gcs)),
    }


def run(cycles: int, compression: str, path: str, chunked: bool = False) -> tuple[float, int, list[float], float]:
    frames = sample_frames()
    weights = [1.0 / 20] * 20
    per_cycle: list[float] = []
    records = 0
    sim = {"t": 0.0}  # mission time: the writer flushes every 0.5 s of it, i.e. every 5 cycles, as live
    t0, cpu0 = time.perf_counter(), time.process_time()
    with LogWriter(path, metadata={"bench": "bench_log", "cycles": cycles}, compression=compression, chunked=chunked,
                   clock=lambda: sim["t"]) as w:
        for i in range(cycles):
            sim["t"] = i * LOOP_PERIOD_S
            t = 1_700_000_000_000_000_000 + i * 100_000_000
            start = time.perf_counter()
            w.write_mavlink("in", frames["gps"], t)
            w.write_mavlink("in", frames["gpos"], t + 1000)
            for k in range(2 + (i % 5 < 2)):  # ≈ 2.4 other 1 Hz streams per cycle
                w.write_mavlink("in", frames["attitude"], t + 2000 + k)
            w.write_mavlink("out", frames["setpoint"], t + 50_000_000)
            if i % 2:
                w.write_mavlink("out", frames["setpoint"], t + 60_000_000)
            if i % 10 == 0:
                w.write_mavlink("out", frames["heartbeat"], t + 70_000_000)
            lat = -35.363261 + 1e-6 * i
            w.write(topics.FIX, location_fix(t, lat, 149.16523, 584.0, h_sigma_m=1.5, v_sigma_m=3.0), t)
            w.write(topics.TRUTH_POSITION, location_fix(t, lat, 149.16523, 584.0, frame_id="truth"), t)
            w.write(topics.TRUTH_T, {"t_s": i * 0.1, "T": 1 - i * 0.005}, t)
            w.write(topics.ESTIMATE, {"t_s": i * 0.1, "estimator": "mpse", "T_hat": 0.7, "z": 0.9,
                                      "weights": weights}, t + 3_000_000)
            w.write(topics.BELIEF, {"t_s": i * 0.1, "entropy": 2.3, "map_state": 17, "map_probability": 0.4,
                                    "mean_east_m": 1.0, "mean_north_m": 2.0}, t + 3_100_000)
            w.write(topics.DECISION, {"t_s": i * 0.1, "step": i, "action": [15, -20], "value": 12.5,
                                      "latency_ms": 2.1, "waypoint_index": i // 40, "reward": 0.0}, t + 3_200_000)
            w.write(topics.SETPOINT, {"timestamp": {"sec": t // 10**9, "nsec": t % 10**9},
                                      "heading_rad": math.radians(i % 360), "speed_mps": 1.0, "sent": True},
                    t + 3_300_000)
            per_cycle.append(time.perf_counter() - start)
        records = w.message_count
    total = time.perf_counter() - t0  # includes open, metadata, periodic flushes and close
    return total, records, per_cycle, time.process_time() - cpu0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=6000, help="control cycles (6000 = a 10-minute mission)")
    ap.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"],
                    help="chunk compression; only with --chunked (the controller's logs are unchunked)")
    ap.add_argument("--chunked", action="store_true", help="chunked, compressed MCAP instead of the default")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mcap")
        total, records, per_cycle, cpu = run(args.cycles, args.compression, path, args.chunked)
        size = os.path.getsize(path)
    mean_cycle = statistics.fmean(per_cycle)
    p99_cycle = sorted(per_cycle)[int(0.99 * (len(per_cycle) - 1))]
    per_record_us = total / records * 1e6
    print(f"cycles {args.cycles}  records {records} ({records / args.cycles:.1f}/cycle)  "
          f"file {size / 1e6:.2f} MB ({args.compression if args.chunked else 'unchunked, uncompressed'})")
    print(f"per record           {per_record_us:7.2f} us   (total {total:.3f} s incl. flushes and close)")
    print(f"per record, CPU      {cpu / records * 1e6:7.2f} us   (process time {cpu:.3f} s)")
    print(f"per cycle, mean      {mean_cycle * 1e3:7.3f} ms   = {100 * mean_cycle / LOOP_PERIOD_S:5.2f} % "
          f"of the {LOOP_PERIOD_S * 1e3:.0f} ms loop")
    print(f"per cycle, p99       {p99_cycle * 1e3:7.3f} ms   = {100 * p99_cycle / LOOP_PERIOD_S:5.2f} %")
    amortised = total / args.cycles
    print(f"per cycle, amortised {amortised * 1e3:7.3f} ms   = {100 * amortised / LOOP_PERIOD_S:5.2f} % "
          f"(budget 2 %)")


if __name__ == "__main__":
    main()
