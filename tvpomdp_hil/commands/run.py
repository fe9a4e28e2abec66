"""``tvpomdp-hil run``: fly a mission on a real (or simulated) autopilot."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ..errors import TvpomdpError
from ._common import (
    add_brain_arguments,
    add_duration_argument,
    add_live_argument,
    brain_settings,
    format_summary,
    live_view,
    mission_duration,
    resolve_vehicle_and_scenario,
)

NAME = "run"
HELP = "fly a mission against an autopilot over MAVLink (serial, UDP or TCP)"


class Declined(TvpomdpError):
    """The operator did not confirm the safety summary."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", required=True, metavar="URL",
                   help="autopilot link: /dev/ttyUSB0,57600 | udpin:0.0.0.0:14550 | udpout:H:P | tcp:H:P | tcpin:H:P")
    p.add_argument("--vehicle", default=None, help="usv, turtlebot or a profile TOML (default: the scenario's)")
    p.add_argument("--scenario", default=None, help="scenario whose built-in mission to fly (default by vehicle)")
    p.add_argument("--mission", default=None, metavar="FILE", help="QGC .plan or WPL 110 .waypoints, relative to home")
    p.add_argument("--log", default=None, metavar="PATH", help="MCAP log path (default logs/<time>-...mcap)")
    add_duration_argument(p)
    p.add_argument("--gcs-sysid", type=int, default=255, help="our MAVLink system id (autopilot's MAV_GCS_SYSID)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing: 32-byte key file, 64 hex chars, or a passphrase")
    p.add_argument("--no-truth", action="store_true", help="ignore simulator ground truth messages")
    p.add_argument("--lockstep", action="store_true", help="drive a lockstep SITL frame by frame")
    p.add_argument("--speedup", type=float, default=1.0, help="the SITL's speed-up (timers scale with it)")
    p.add_argument("--yes", action="store_true", help="arm without asking (non-interactive use)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_live_argument(p)
    add_brain_arguments(p)


def confirm(summary: dict[str, Any], assume_yes: bool) -> None:
    print("Safety summary before arming:", file=sys.stderr)
    for k, v in summary.items():
        if k != "streams":
            print(f"  {k}: {v}", file=sys.stderr)
    if assume_yes:
        return
    if not sys.stdin.isatty():
        raise Declined("not a terminal: pass --yes to arm without confirmation")
    answer = input("Arm and start the mission? Type 'arm' to proceed: ")
    if answer.strip().lower() != "arm":
        raise Declined("operator declined; nothing was armed")


def run(args: argparse.Namespace) -> int:
    from ..session import RunOptions, parse_signing_key, run_mission

    profile, scenario = resolve_vehicle_and_scenario(args.vehicle, args.scenario)
    settings = brain_settings(args)
    mission = scenario.mission
    with live_view(args.live) as live:
        options = RunOptions(
            connect_url=args.connect,
            duration_s=mission_duration(args, scenario),
            brain=settings,
            lockstep=args.lockstep,
            speedup=args.speedup,
            truth=not args.no_truth,
            gcs_sysid=args.gcs_sysid,
            signing_key=parse_signing_key(args.signing_key),
            log_path=Path(args.log) if args.log else None,
            scenario=scenario.name,
            mission_file=args.mission,
            sinks=(live,) if live is not None else (),
        )
        result = run_mission(profile, mission, options, on_ready=lambda s: confirm(s, args.yes))
    if args.json:
        print(json.dumps({**result.summary, "end_reason": result.end_reason, "log": result.log_path}))
    else:
        print(f"mission ended: {result.end_reason}")
        print(format_summary(result.summary))
        print(f"log: {result.log_path}")
    return 0
