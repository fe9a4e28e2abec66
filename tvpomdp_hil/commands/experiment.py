"""``tvpomdp-hil experiment``: the paper's Tables I and II (or a user's scenarios) as SITL missions.

Every scenario × planner × seed is a real mission in a worker process: the lockstep SITL and the
controller in it over in-memory MAVLink pipes (``--transport inproc``, the default), or the SITL as
its own process over loopback TCP (``--transport process``); both give the same figures. Exit status: 0 when every run
completed, 1 when some failed (each is recorded with its error; the sweep still finishes and
writes everything), 2 for a usage error.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

#: tvpomdp_hil.experiment.spec's PLANNERS and REFERENCE_ROWS, restated so that --help does not import
#: the controller (tests/test_cli.py checks they are equal)
PLANNERS = ("mpse", "dt-pomdp", "ta-despot", "ta-pbvi")
REFERENCE_ROWS = ("oracle", "nominal", "autopilot-auto")

NAME = "experiment"
HELP = "run the paper's comparison (scenario x planner x seed SITL missions) and tabulate it"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--table", choices=("usv", "rover", "all"), default=None,
                   help="paper table to reproduce: usv (Table I), rover (Table II) or all "
                        "(default: all, or none when --scenario is given)")
    p.add_argument("--seeds", type=int, default=10, metavar="N", help="seeds per scenario and planner (default 10)")
    p.add_argument("--first-seed", type=int, default=0, metavar="K", help="seeds are K..K+N-1 (default 0)")
    p.add_argument("--jobs", type=int, default=None, metavar="J",
                   help=f"runs at a time on the local pool (default: cores, {os.cpu_count()})")
    p.add_argument("--out", default="out/experiment", metavar="DIR", help="output directory (default out/experiment)")
    p.add_argument("--planners", default=None, metavar="A,B",
                   help=f"comma-separated planner names (default: every available one of {','.join(PLANNERS)}; "
                        "unavailable ones are then skipped with a note); reference rows on request: "
                        f"{','.join(REFERENCE_ROWS)} (oracle: true T_t from the SITL; nominal: T-hat fixed at "
                        "the prior; autopilot-auto: the mission flown in the autopilot's AUTO mode)")
    p.add_argument("--scenario", action="append", default=[], metavar="FILE",
                   help="a scenario TOML of your own (repeatable; its own table section), or a paper scenario by name (usv-s2)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="mission time limit of every run (default: each scenario's own)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask distributed scheduler instead of the local pool")
    p.add_argument("--planner-options", default=None, metavar="FILE",
                   help='TOML with a table of options per planner (e.g. its budget: ["ta-despot"] max_trials = 300)')
    p.add_argument("--run-timeout", type=float, default=None, metavar="S",
                   help="wall-time limit of one run (default: its mission time + 120 s)")
    p.add_argument("--retries", type=int, default=1, metavar="R",
                   help="attempts after a transient failure of a run (default 1; lockstep: same figures)")
    p.add_argument("--transport", choices=("inproc", "process"), default=None,
                   help="inproc (default): SITL and controller in one worker process, MAVLink bytes handed over in "
                        "memory; process: the SITL as its own process over loopback TCP (same results). Sets "
                        "TVPOMDP_EXPERIMENT_TRANSPORT for the local pool's workers")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print a JSON summary of the sweep as the last line")


def run(args: argparse.Namespace) -> int:
    from ..experiment import ExperimentConfig, run_experiment
    from ..experiment.spec import load_planner_options

    if args.transport is not None:  # read by each worker process (experiment.worker.transport_choice)
        os.environ["TVPOMDP_EXPERIMENT_TRANSPORT"] = args.transport
    table = args.table if args.table is not None else (None if args.scenario else "all")
    planners = [s.strip() for s in args.planners.split(",") if s.strip()] if args.planners else None
    cfg = ExperimentConfig(
        table=table, seeds=args.seeds, first_seed=args.first_seed, jobs=args.jobs, out_dir=Path(args.out),
        planners=planners, scenario_files=list(args.scenario), duration_s=args.duration, scheduler=args.scheduler,
        planner_options=load_planner_options(args.planner_options), wall_limit_s=args.run_timeout,
        retries=args.retries, plots=not args.no_plots,
    )
    res = run_experiment(cfg, progress=not args.no_progress)
    failed = res.failed
    print(f"{len(res.rows)} runs ({len(failed)} failed) in {res.meta['wall_s']:.0f} s on {res.meta['scheduler']}")
    print(f"results: {res.csv_path}  {res.json_path}")
    print(f"tables:  {res.tables_path}")
    if res.plots:
        print(f"plots:   {len(res.plots)} in {res.plots[0].parent}")
    for r in failed:
        print(f"failed:  {r['run_id']}: {r['error']}")
    if args.json:
        print(json.dumps({"runs": len(res.rows), "failed": len(failed), "wall_s": res.meta["wall_s"],
                          "results_csv": str(res.csv_path), "results_json": str(res.json_path),
                          "tables": str(res.tables_path), "plots": [str(p) for p in res.plots]}))
    return 1 if failed else 0
