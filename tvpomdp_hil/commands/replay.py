"""``tvpomdp-hil replay``: metrics, offline re-estimation and plots from a run log."""

from __future__ import annotations

import argparse
import json

from ..errors import ConfigError
from ._common import ESTIMATOR_NAMES, format_summary

NAME = "replay"
HELP = "recompute a run's metrics from its MCAP log (also a truncated one), re-estimate offline, plot"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="an MCAP run log")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", default=None, metavar="OUT.png", help="trajectory and T_hat against T_t")
    p.add_argument("--estimator", action="append", default=[], metavar="NAME",
                   help=f"re-run an estimator on the logged evidence ({', '.join(ESTIMATOR_NAMES)}); repeatable")


def run(args: argparse.Namespace) -> int:
    from ..estimation.registry import ESTIMATORS
    from ..replay import mission_of_log, plot_replay, replay_log

    for name in args.estimator:
        if name not in ESTIMATORS:
            raise ConfigError(f"--estimator {name!r}: unknown (known: {', '.join(ESTIMATORS)})")
    summary, series = replay_log(args.log, estimators=args.estimator)
    if args.plot:
        title = f"{summary.get('scenario') or summary.get('vehicle')} / {summary.get('planner')}: MAE " + (
            f"{summary['mae']:.3f}" if summary.get("mae") is not None else "n/a")
        summary["plot"] = str(plot_replay(series, mission_of_log(args.log), args.plot, title))
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{args.log}{'  (TRUNCATED: ' + summary.get('truncation', '') + ')' if summary['truncated'] else ''}")
    print(format_summary(summary))
    for name, r in summary.get("reestimated", {}).items():
        mae = "n/a" if r["mae"] is None else f"{r['mae']:.3f}"
        print(f"  re-estimated with {name}: MAE {mae} over {r['decisions']} decisions")
    if "matches_logged_summary" in summary:
        print(f"  matches the run's own summary: {summary['matches_logged_summary']}")
    if args.plot:
        print(f"plot: {summary['plot']}")
    return 0
