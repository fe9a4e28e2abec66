"""``tvpomdp-hil sitl``: run the bundled ArduPilot-Rover-like SITL (same flags as ``python -m sitl``)."""

from __future__ import annotations

import argparse

NAME = "sitl"
HELP = "run the bundled SITL: a simulated USV/rover that speaks MAVLink like ArduPilot Rover"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sitl.cli import add_arguments as sitl_arguments

    sitl_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from sitl.cli import run as sitl_run

    return sitl_run(args)
