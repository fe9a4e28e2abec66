"""``tvpomdp-hil demo``: the bundled SITL (its own process, or in this one with ``--transport inproc``),
the MPSE mission against it, a summary."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConfigError, TvpomdpError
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

if TYPE_CHECKING:
    from ..controller import MissionController

NAME = "demo"
HELP = "start the bundled SITL (USV, time-varying scenario 2) and fly the MPSE mission against it"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=None, help="usv or turtlebot or a profile TOML (default: the scenario's)")
    p.add_argument("--scenario", default=None, help="usv-s1, usv-s2, rover-s1, rover-s2, rover-s3 or a TOML path")
    p.add_argument("--speedup", type=float, default=0.0, metavar="K",
                   help="0 (default): lockstep, as fast as the controller answers and the same on any machine; "
                        "K > 0: the SITL runs K x real time")
    p.add_argument("--transport", choices=("process", "inproc"), default="process",
                   help="process (default): the SITL in its own process over loopback TCP; inproc: the SITL in "
                        "this process, MAVLink bytes handed over in memory (lockstep only; same results, faster)")
    add_duration_argument(p)
    p.add_argument("--log", default=None, metavar="PATH", help="MCAP log path (default logs/<time>-...mcap)")
    p.add_argument("--signing-key", default=None, metavar="FILE", help="sign the link (SITL and controller)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_live_argument(p)
    add_brain_arguments(p)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..session import RunOptions, parse_signing_key, run_mission

    profile, scenario = resolve_vehicle_and_scenario(args.vehicle, args.scenario)
    settings = brain_settings(args)
    duration = mission_duration(args, scenario)
    lockstep = args.speedup <= 0
    inproc = args.transport == "inproc"
    if inproc and not lockstep:
        raise ConfigError("--transport inproc runs in lockstep only: leave --speedup at 0")
    sitl_args = ["--vehicle", profile.source, "--scenario", scenario.source, "--seed", str(args.seed),
                 "--max-wall-s", "1800"]
    sitl_args += ["--lockstep"] if lockstep else ["--speedup", str(args.speedup)]
    if args.signing_key:
        # the SITL's first link is ArduPilot's channel 0 (USB), which accepts unsigned traffic; the
        # controller connects to a second one, where signing is enforced (InprocSitl does the same)
        sitl_args += ["--signing-key", args.signing_key]
        if not inproc:
            sitl_args += ["--link", "tcpin:127.0.0.1:0", "--link", "tcpin:127.0.0.1:0"]
    key = parse_signing_key(args.signing_key)
    bar = None if args.no_progress else tqdm(total=round(duration), unit="s", desc=f"{scenario.name} {settings.planner}",
                                              file=sys.stderr, dynamic_ncols=True)

    def tick(t: float, c: MissionController) -> None:
        if bar is None:
            return
        n = min(round(max(t, 0.0)), bar.total)
        if n > bar.n:
            pr = c.brain.scorer.progress
            bar.set_postfix_str(f"T^={c.brain.T_hat:.2f} wp={pr.waypoints_reached}/{c.brain.scorer.waypoints_total}",
                                refresh=False)
            bar.update(n - bar.n)

    try:
        with live_view(args.live) as live, _sitl(sitl_args, inproc) as sitl:
            options = RunOptions(
                connect_url=sitl.url if inproc else (
                    ("tcp:" + sitl.links[1].split(":", 1)[1]) if args.signing_key else sitl.tcp_url),
                duration_s=duration, brain=settings, lockstep=lockstep,
                speedup=args.speedup if not lockstep else 1.0, signing_key=key,
                log_path=Path(args.log) if args.log else None, scenario=scenario.name,
                sinks=(live,) if live is not None else (),
            )
            result = run_mission(profile, scenario.mission, options, on_tick=tick)
    except RuntimeError as exc:  # the SITL failed to start
        raise TvpomdpError(str(exc)) from exc
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        print(json.dumps({**result.summary, "end_reason": result.end_reason, "log": result.log_path}))
    else:
        print(f"{scenario.name} ({scenario.description}) with {settings.planner}/{settings.estimator_name}: "
              f"{result.end_reason}")
        print(format_summary(result.summary))
        print(f"log: {result.log_path}")
        print(f"replay it: tvpomdp-hil replay {result.log_path} --plot {Path(result.log_path).with_suffix('.png')}")
    return 0


def _sitl(sitl_args: list[str], inproc: bool) -> Any:
    """The SITL's own launcher: a separate process, or :class:`sitl.cli.InprocSitl` in this one."""
    if inproc:
        import os

        from sitl.cli import InprocSitl

        return InprocSitl(sitl_args, name=f"demo-{os.getpid()}")
    from sitl.testing import SitlProcess

    return SitlProcess(sitl_args)
