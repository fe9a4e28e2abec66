"""Command line of the SITL, shared by ``python -m sitl`` and ``tvpomdp-hil sitl``."""

from __future__ import annotations

import argparse
import io
import math
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, TextIO

from tvpomdp_hil.errors import ConfigError, TvpomdpError

from .autopilot import BOOT_PROFILES

if TYPE_CHECKING:  # the server, links and physics pull in pymavlink and numpy: imported when a SITL starts,
    # so that ``--help`` answers at once
    from .server import SitlServer
    from .vehicle import ExtraFaultWindows

DEFAULT_LINK = "tcpin:127.0.0.1:5760"
DEFAULT_SCENARIO = {"usv": "usv-s1", "turtlebot": "rover-s1"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("vehicle and world")
    g.add_argument("--vehicle", default=None, help="vehicle profile: usv, turtlebot or a TOML path (default: the scenario's)")
    g.add_argument("--scenario", default=None, help="scenario name (usv-s1, usv-s2, rover-s1, rover-s2, rover-s3) or TOML path")
    g.add_argument("--seed", type=int, default=0, help="seed of every random stream (default 0)")
    g.add_argument("--home", default=None, metavar="LAT,LON,ALT,HDG", help="start point and heading (default: the scenario's)")
    g.add_argument("--boot", choices=sorted(BOOT_PROFILES), default="fast",
                   help="boot timeline: fast (armable at 5 s) or ardupilot (as the real SITL: armable at 42 s)")
    g.add_argument("--sysid", type=int, default=None, help="MAVLink system id of the vehicle (MAV_SYSID, default 1)")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="set a parameter at boot (repeatable)")
    g.add_argument("--gps-sigma", type=float, default=None, metavar="M", help="GPS horizontal noise sigma (SIM_GPS1_HSIGMA)")
    g.add_argument("--gps-hz", type=float, default=None, metavar="HZ", help="GPS fix rate (SIM_GPS1_HZ)")
    g.add_argument("--gps-repeat", action="store_true",
                   help="stream GPS_RAW_INT at its requested rate, repeating the latest reading, as ArduPilot does "
                        "(with --gps-hz 5 and a 10 Hz request each fix goes out twice with the same time_usec)")
    g.add_argument("--gps-time-zero", action="store_true", help="GPS_RAW_INT with time_usec 0, as PX4's SIH sends it")
    g.add_argument("--no-disturbance", action="store_true", help="every period nominal (SIM_DIST_ENABLE=0)")
    g.add_argument("--true-t", type=float, default=None, metavar="T", help="constant T instead of the schedule (SIM_DIST_T_OVR)")
    t = p.add_argument_group("time and links")
    t.add_argument("--link", action="append", default=None, metavar="URL",
                   help=f"endpoint, mavutil form; repeatable (default {DEFAULT_LINK}); tcpin:, udpin:, udpout:")
    t.add_argument("--speedup", type=float, default=1.0, metavar="K", help="K x real time; 0 or inf: as fast as possible")
    t.add_argument("--lockstep", action="store_true", help="advance one frame per TIMESYNC request (protocol: sitl package docstring)")
    t.add_argument("--lockstep-frame-ms", type=int, default=100, metavar="MS", help="lockstep frame length, multiple of 20 ms")
    t.add_argument("--duration", type=float, default=None, metavar="SIM_S", help="stop at this simulated time")
    t.add_argument("--max-wall-s", type=float, default=None, metavar="S", help="stop after this much wall-clock time")
    t.add_argument("--signing-key", default=None, metavar="FILE|PASSPHRASE",
                   help="MAVLink 2 signing from boot: key file (32 bytes or 64 hex) or passphrase (sha256)")
    t.add_argument("--epoch", type=float, default=None, metavar="UNIX_S", help="UNIX time of boot for SYSTEM_TIME (default: now)")
    f = p.add_argument_group("fault injection (same as the SIM_* parameters; windows in simulated s since boot)")
    f.add_argument("--loss-out", type=float, default=None, metavar="PCT", help="outgoing frame loss (SIM_MAV_LOSS_OUT)")
    f.add_argument("--loss-in", type=float, default=None, metavar="PCT", help="incoming frame loss (SIM_MAV_LOSS_IN)")
    f.add_argument("--latency-ms", type=float, default=None, metavar="MS", help="added latency each way (SIM_MAV_LAT_MS)")
    f.add_argument("--jitter-ms", type=float, default=None, metavar="MS", help="uniform extra latency (SIM_MAV_JIT_MS)")
    f.add_argument("--dup", type=float, default=None, metavar="PCT", help="outgoing duplication (SIM_MAV_DUP_PCT)")
    f.add_argument("--corrupt", type=float, default=None, metavar="PCT", help="outgoing byte corruption (SIM_MAV_CORR_PCT)")
    f.add_argument("--outage", action="append", default=[], metavar="START,DUR", help="link outage window (SIM_MAV_OUTAGE_T/D); repeatable")
    f.add_argument("--gps-dropout", action="append", default=[], metavar="START,DUR[,silent]", help="no fix (fix_type 1), or no GPS_RAW_INT with ',silent'; repeatable")
    f.add_argument("--gps-glitch", action="append", default=[], metavar="START,DUR,NORTH_M,EAST_M", help="position jump window (SIM_GPS_GLT_*); repeatable")
    f.add_argument("--gps-bad", action="append", default=[], metavar="START,DUR,KIND",
                   help="bad fixes: kind 1 lat/lon INT32_MAX, 2 fix_type 2, 3 time backwards, 4 fix_type 0; repeatable")
    f.add_argument("--reboot", action="append", default=[], metavar="START[,DUR]",
                   help="the autopilot reboots at START: silent DUR s (default 5), then back disarmed in MANUAL with "
                        "its boot clock restarted and default stream rates; repeatable")
    f.add_argument("--gps-bad-pct", type=float, default=None, metavar="PCT", help="random bad fixes (SIM_GPS_BAD_PCT)")


def _floats(flag: str, text: str, n_min: int, n_max: int) -> list[str]:
    parts = [s.strip() for s in text.split(",")]
    if not n_min <= len(parts) <= n_max:
        raise ConfigError(f"{flag} {text!r}: expected {n_min}..{n_max} comma-separated values")
    return parts


def _num(flag: str, s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise ConfigError(f"{flag}: not a number: {s!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{flag}: must be finite, got {s!r}")
    return v


def param_overrides(args: argparse.Namespace) -> dict[str, float]:
    """Every single-valued flag that maps to a parameter."""
    o: dict[str, float] = {}
    simple = {
        "gps_sigma": "SIM_GPS1_HSIGMA", "gps_hz": "SIM_GPS1_HZ", "true_t": "SIM_DIST_T_OVR", "loss_out": "SIM_MAV_LOSS_OUT",
        "loss_in": "SIM_MAV_LOSS_IN", "latency_ms": "SIM_MAV_LAT_MS", "jitter_ms": "SIM_MAV_JIT_MS", "dup": "SIM_MAV_DUP_PCT",
        "corrupt": "SIM_MAV_CORR_PCT", "gps_bad_pct": "SIM_GPS_BAD_PCT",
    }
    for attr, name in simple.items():
        v = getattr(args, attr)
        if v is not None:
            o[name] = float(v)
    if args.no_disturbance:
        o["SIM_DIST_ENABLE"] = 0
    if args.sysid is not None:
        if not 1 <= args.sysid <= 255:
            raise ConfigError(f"--sysid must be 1..255, got {args.sysid}")
        o["MAV_SYSID"] = args.sysid
    return o


def fault_windows(args: argparse.Namespace) -> tuple[dict[str, float], ExtraFaultWindows]:
    """Repeatable window flags: the first of each kind sets its SIM_* parameters, the rest are extra."""
    from .vehicle import ExtraFaultWindows

    o: dict[str, float] = {}
    outages = [tuple(_num("--outage", x) for x in _floats("--outage", w, 2, 2)) for w in args.outage]
    drops = []
    for w in args.gps_dropout:
        a = _floats("--gps-dropout", w, 2, 3)
        if len(a) == 3 and a[2] != "silent":
            raise ConfigError(f"--gps-dropout: third value must be 'silent', got {a[2]!r}")
        drops.append((_num("--gps-dropout", a[0]), _num("--gps-dropout", a[1]), len(a) == 3))
    glitches = [tuple(_num("--gps-glitch", x) for x in _floats("--gps-glitch", w, 4, 4)) for w in args.gps_glitch]
    bads = []
    for w in args.gps_bad:
        a = [_num("--gps-bad", x) for x in _floats("--gps-bad", w, 3, 3)]
        if int(a[2]) not in (1, 2, 3, 4) or a[2] != int(a[2]):
            raise ConfigError(f"--gps-bad {w!r}: kind must be 1..4, got {a[2]:g}")
        bads.append((a[0], a[1], int(a[2])))
    if outages:
        o["SIM_MAV_OUTAGE_T"], o["SIM_MAV_OUTAGE_D"] = outages[0]
    if drops:
        o["SIM_GPS_DROP_T"], o["SIM_GPS_DROP_D"] = drops[0][:2]
        o["SIM_GPS_DROP_TYP"] = 1 if drops[0][2] else 0
    if glitches:
        o["SIM_GPS_GLT_T"], o["SIM_GPS_GLT_D"], o["SIM_GPS_GLT_N"], o["SIM_GPS_GLT_E"] = glitches[0]
    if bads:
        o["SIM_GPS_BAD_T"], o["SIM_GPS_BAD_D"], o["SIM_GPS_BAD_KIND"] = bads[0]
    extra = ExtraFaultWindows(
        gps_drops=tuple(drops[1:]), gps_glitches=tuple(glitches[1:]),  # type: ignore[arg-type]
        gps_bads=tuple(bads[1:]), outages=tuple(outages[1:]),  # type: ignore[arg-type]
    )
    return o, extra


def reboot_windows(args: argparse.Namespace) -> tuple[tuple[float, float], ...]:
    """``--reboot START[,DUR]`` windows (simulated s since boot; DUR defaults to 5 s)."""
    out = []
    for w in args.reboot:
        a = [_num("--reboot", x) for x in _floats("--reboot", w, 1, 2)]
        start, dur = a[0], (a[1] if len(a) == 2 else 5.0)
        if start < 0 or dur <= 0:
            raise ConfigError(f"--reboot {w!r}: start must be >= 0 and duration > 0")
        out.append((start, dur))
    return tuple(out)


def param_assignments(args: argparse.Namespace) -> dict[str, float]:
    o: dict[str, float] = {}
    for kv in args.param:
        if "=" not in kv:
            raise ConfigError(f"--param {kv!r}: expected NAME=VALUE")
        k, v = kv.split("=", 1)
        o[k.strip().upper()] = _num(f"--param {k}", v)
    return o


def build_server(args: argparse.Namespace, out: TextIO | None = None) -> SitlServer:
    from tvpomdp_hil.profiles import load_profile
    from tvpomdp_hil.scenarios import Home, load_scenario

    from .links import parse_link
    from .params import make_param_store
    from .server import ServerOptions, SitlServer
    from .signing import load_key
    from .vehicle import SimConfig

    scen_name = args.scenario
    veh = args.vehicle
    if scen_name is None:
        scen_name = DEFAULT_SCENARIO.get(veh or "usv", "usv-s1")
    scenario = load_scenario(scen_name)
    profile = load_profile(veh or scenario.vehicle)
    home = None
    if args.home:
        a = [_num("--home", x) for x in _floats("--home", args.home, 4, 4)]
        if not (-90 <= a[0] <= 90 and -180 <= a[1] <= 180):
            raise ConfigError(f"--home {args.home!r}: latitude/longitude out of range")
        home = Home(a[0], a[1], a[2], a[3])
    overrides = param_overrides(args)
    window_params, extra = fault_windows(args)
    overrides.update(window_params)
    overrides.update(param_assignments(args))  # --param wins
    overrides.setdefault("SIM_SPEEDUP", 0.0 if math.isinf(args.speedup) else args.speedup)
    unknown = sorted(set(overrides) - set(make_param_store(profile.frame).names))
    if unknown:
        raise ConfigError(f"unknown parameter(s): {', '.join(unknown)}")
    if args.lockstep_frame_ms < 20 or args.lockstep_frame_ms % 20:
        raise ConfigError(f"--lockstep-frame-ms must be a positive multiple of 20, got {args.lockstep_frame_ms}")
    if args.speedup < 0 or math.isnan(args.speedup):
        raise ConfigError(f"--speedup must be >= 0, got {args.speedup}")
    links = [parse_link(u) for u in (args.link or [DEFAULT_LINK])]
    cfg = SimConfig(profile, scenario, seed=args.seed, home=home, param_overrides=overrides, extra_faults=extra,
                    boot=BOOT_PROFILES[args.boot])
    opts = ServerOptions(
        links=links, speedup=overrides["SIM_SPEEDUP"], lockstep=args.lockstep, lockstep_frame_us=args.lockstep_frame_ms * 1000,
        duration_s=args.duration, max_wall_s=args.max_wall_s,
        epoch_us=None if args.epoch is None else int(args.epoch * 1e6),
        signing_key=None if args.signing_key is None else load_key(args.signing_key),
        gps_repeat=args.gps_repeat, gps_time_zero=args.gps_time_zero, reboots=reboot_windows(args),
        **({} if out is None else {"out": out}),
    )
    return SitlServer(cfg, opts)


def run(args: argparse.Namespace) -> int:
    if any(u.strip().startswith("inproc:") for u in (args.link or [])):
        raise ConfigError("--link inproc:NAME serves clients in the same process only; a SITL process of its own "
                          "needs tcpin:, udpin: or udpout: (in-process: sitl.cli.InprocSitl)")
    return build_server(args).run()


class InprocSitl:
    """A lockstep SITL inside this process, served on ``inproc:NAME`` (same flags as ``python -m sitl``).

    >>> with InprocSitl(["--vehicle", "usv", "--lockstep"], name="demo") as sitl:   # doctest: +SKIP
    ...     link = connect(sitl.url)   # "inproc:demo"

    No thread and no socket: the SITL runs whenever the client waits for input (its TIMESYNC
    request steps the simulation), so it needs ``--lockstep``. What it would print goes to
    :attr:`lines` instead of stdout. With ``--signing-key`` the SITL's first link (ArduPilot's
    channel 0, which accepts unsigned input) is ``inproc:NAME-serial0`` and :attr:`url` the second,
    where signing is enforced, as the demo does with two TCP links.
    """

    def __init__(self, args: Sequence[str], *, name: str = "sitl") -> None:
        a = list(args)
        if "--link" in a:
            raise ConfigError("InprocSitl: give no --link (it serves inproc:NAME only)")
        if "--lockstep" not in a:
            raise ConfigError("an in-process SITL runs in lockstep only: add --lockstep")
        parser = argparse.ArgumentParser(prog="sitl (in-process)")
        add_arguments(parser)
        links = ["--link", f"inproc:{name}-serial0"] if "--signing-key" in a else []
        self.args = parser.parse_args([*a, *links, "--link", f"inproc:{name}"])
        self.url = f"inproc:{name}"
        self._out = io.StringIO()
        self.server: SitlServer | None = None

    @property
    def lines(self) -> list[str]:
        return self._out.getvalue().splitlines()

    def __enter__(self) -> InprocSitl:
        self.server = build_server(self.args, out=self._out)
        self.server.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sitl", description="ArduPilot-Rover-like SITL for USVs and rovers (see sitl docs)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except TvpomdpError as e:
        print(f"sitl: error: {e}", file=sys.stderr)
        return 2
