"""``tvpomdp-hil proxy``: a fault-injecting MAVLink proxy between a GCS/controller and an autopilot.

Directions: ``up`` is listen side → forward side (GCS/controller → autopilot: commands,
setpoints), ``down`` the reverse (telemetry, GPS fixes). Every fault flag takes either one value for
both directions (``--loss 0.3``) or per-direction values (``--loss up=0.3,down=0.1``; a direction
left out gets no fault). Outage windows are ``START+DURATION`` seconds, repeatable, on the clock
chosen by ``--outage-from`` (default: proxy start; ``first-frame``: the first frame seen in either
direction). Stats go to stdout on exit and, with ``--stats-json``, to a JSON file every second and
on exit (``"running": false`` in the final one).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from tvpomdp_hil.errors import ConfigError

if TYPE_CHECKING:
    from tvpomdp_hil.proxy import ProxyOptions

NAME = "proxy"
HELP = "fault-injecting MAVLink proxy (loss, latency, duplicate, reorder, corrupt, outages; per direction)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", required=True, metavar="URL",
                   help="side the GCS/controller talks to: udpin:H:P or tcpin:H:P (empty host = 127.0.0.1)")
    p.add_argument("--forward", required=True, metavar="URL",
                   help="side of the autopilot: udpout:H:P, tcp:H:P (or udpin:/tcpin: if it connects to us)")
    f = p.add_argument_group("faults (VALUE for both directions, or up=VALUE,down=VALUE)")
    f.add_argument("--loss", metavar="P", help="frame loss probability")
    f.add_argument("--latency", metavar="MS[±J]", help="added latency in ms, optional uniform ±jitter (or MS+-J)")
    f.add_argument("--duplicate", metavar="P", help="probability that a frame is sent twice")
    f.add_argument("--reorder", metavar="P", help="probability that a frame is held back behind the next one")
    f.add_argument("--corrupt", metavar="BER",
                   help="per-bit error rate, bits flipped independently (a byte error rate q is BER ~ q/8)")
    f.add_argument("--outage", action="append", default=[], metavar="[DIR=]START+DURATION",
                   help="drop everything in this window, seconds (repeatable)")
    f.add_argument("--outage-from", choices=("start", "first-frame"), default="start",
                   help="outage clock origin: proxy start (default) or the first frame seen")
    f.add_argument("--bandwidth", metavar="BPS",
                   help="telemetry radio air rate in bits/s (e.g. 57600): bounded buffer, drops what does not fit")
    f.add_argument("--radio-buffer", metavar="BYTES", help="the radio's transmit buffer in bytes (default 2048)")
    f.add_argument("--reorder-hold-ms", type=float, default=500.0, metavar="MS",
                   help="longest a reordered frame waits for a successor (default 500)")
    r = p.add_argument_group("run")
    r.add_argument("--seed", type=int, default=0, help="seed of all fault draws (default 0)")
    r.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    r.add_argument("--stats-json", default=None, metavar="FILE", help="write counters as JSON every second and on exit")
    r.add_argument("--quiet", action="store_true", help="no stats table on exit")


def options_from_args(args: argparse.Namespace) -> ProxyOptions:
    """Validate the flags into :class:`~tvpomdp_hil.proxy.ProxyOptions` (ConfigError names the flag)."""
    from tvpomdp_hil.proxy import ProxyOptions, build_config

    faults = build_config(loss=args.loss, latency=args.latency, duplicate=args.duplicate, reorder=args.reorder,
                          corrupt=args.corrupt, outages=args.outage, bandwidth=args.bandwidth,
                          radio_buffer=args.radio_buffer)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise ConfigError(f"--duration: must be a positive number of seconds, got {args.duration}")
    if args.stats_json is not None and not Path(args.stats_json).resolve().parent.is_dir():
        raise ConfigError(f"--stats-json {args.stats_json!r}: its folder does not exist")
    if not (math.isfinite(args.reorder_hold_ms) and args.reorder_hold_ms >= 0):
        raise ConfigError(f"--reorder-hold-ms: must be >= 0, got {args.reorder_hold_ms}")
    return ProxyOptions(listen=args.listen, forward=args.forward, faults=faults, seed=args.seed,
                        duration_s=args.duration, stats_json=args.stats_json, outage_clock=args.outage_from,
                        reorder_hold_s=args.reorder_hold_ms / 1000.0)


def run(args: argparse.Namespace) -> int:
    from tvpomdp_hil.proxy import Proxy, format_stats

    proxy = Proxy(options_from_args(args))
    print(f"proxy: listen {proxy.listen_url}", flush=True)
    print(f"proxy: forward {proxy.forward_url}", flush=True)
    print("proxy: ready", flush=True)
    stats = proxy.run()
    if not args.quiet:
        format_stats(stats, sys.stdout)
    sys.stdout.flush()
    return 0
