"""The experiment harness: the paper's Tables I and II (and a user's scenarios) as real SITL missions.

:func:`run_experiment` plans every scenario × planner × seed (:mod:`.spec`), runs each as a
lockstep SITL plus the controller in a worker process (:mod:`.worker`: both in it by default, the
SITL as a process of its own with ``--transport process``) on a local pool or
a Dask cluster (:mod:`.sweep`), and writes under ``out_dir``::

    logs/<run_id>.mcap       one MCAP per run (replayable with ``tvpomdp-hil replay``)
    results.csv, .json       one row per run: spec, status/error, every summary metric, wall time, log
    tables.md                Tables I/II in the paper's layout (mean ± 95 % CI, paper value beside)
    plots/                   T̂_t against T_t per scenario, trajectories, one replay figure per planner
    errors/<run_id>.txt      the traceback of each run that failed inside the worker

Planners are named (:data:`~.spec.PLANNERS`); each gets its options (its per-decision compute
budget among them) from ``planner_options[name]`` through ``BrainSettings.planner_options``.
Without an explicit planner list, planners this build does not have are skipped with a note;
named explicitly, their runs fail with the error and the sweep goes on. The reference rows
(:data:`~.spec.REFERENCE_ROWS`: ``oracle``, ``nominal``, ``autopilot-auto``) run only when named;
``tables.md`` then also has ``oracle − nominal`` and each planner − AUTO per scenario, with 95 %
intervals paired by seed (:func:`~.report.paired_difference`). Lockstep runs are a pure
function of their spec, so the same seeds give the same table on any machine and scheduler — as
long as a planner's budget is counted in work (iterations, trials), not wall seconds.
"""

from __future__ import annotations

import os
import platform
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import __version__
from .report import COLUMNS, METRIC_COLUMNS, markdown_report, order_key, write_results
from .spec import PAPER, PLANNERS, TABLES, RunSpec, choose_planners, plan_runs, select_scenarios

__all__ = ["COLUMNS", "METRIC_COLUMNS", "PAPER", "PLANNERS", "TABLES", "ExperimentConfig", "ExperimentOutcome",
           "RunSpec", "run_experiment"]


@dataclass(frozen=True)
class ExperimentConfig:
    table: str | None = "all"  # "usv", "rover", "all" or None (user scenarios only)
    seeds: int = 10
    first_seed: int = 0
    jobs: int | None = None  # None: os.cpu_count()
    out_dir: Path = Path("out/experiment")
    planners: list[str] | None = None  # None: every available one
    scenario_files: list[str] = field(default_factory=list)
    duration_s: float | None = None  # None: each scenario's own
    scheduler: str | None = None  # tcp://HOST:PORT: a Dask cluster
    planner_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    wall_limit_s: float | None = None  # per run; None: mission time + 120 s
    retries: int = 1  # further attempts of a run after a transient failure
    plots: bool = True


@dataclass
class ExperimentOutcome:
    rows: list[dict[str, Any]]
    meta: dict[str, Any]
    csv_path: Path
    json_path: Path
    tables_path: Path
    plots: list[Path]

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] != "ok"]


def code_version() -> dict[str, Any]:
    """The git commit of the code that ran and whether the tree had local changes (best effort)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    if head.returncode != 0:
        return {"commit": None, "dirty": None}
    return {"commit": head.stdout.strip(), "dirty": bool(dirty.stdout.strip())}


def _sigterm_interrupts() -> Any:
    """In the main thread: SIGTERM ends the sweep like Ctrl-C (live runs killed, results written)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    return signal.signal(signal.SIGTERM, handler)


def run_experiment(cfg: ExperimentConfig, *, progress: bool = True, note: Any = None) -> ExperimentOutcome:
    """Plan, run, tabulate and plot one sweep (see the module docstring). ``note(str)`` gets notices."""
    from tqdm import tqdm

    from ..errors import ConfigError
    from .sweep import check_scheduler_address, run_dask, run_local

    say = note or (lambda msg: print(msg, file=sys.stderr))
    if cfg.retries < 0:
        raise ConfigError(f"--retries must be >= 0, got {cfg.retries}")
    if cfg.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {cfg.seeds}")
    if cfg.duration_s is not None and not cfg.duration_s > 0:
        raise ConfigError(f"--duration must be > 0, got {cfg.duration_s}")
    if cfg.scheduler:
        check_scheduler_address(cfg.scheduler)
    scenarios = select_scenarios(cfg.table, cfg.scenario_files)
    planners, skipped = choose_planners(cfg.planners, cfg.planner_options)
    for name, why in skipped.items():
        say(f"experiment: skipping planner {name!r}: {why}")
    if not planners:
        raise ConfigError("no planner to run")
    seeds = list(range(cfg.first_seed, cfg.first_seed + cfg.seeds))
    out_dir = Path(cfg.out_dir)
    specs = plan_runs(scenarios, planners, seeds, out_dir, duration_s=cfg.duration_s, wall_limit_s=cfg.wall_limit_s,
                      planner_options=cfg.planner_options, series=cfg.plots, retries=cfg.retries)
    jobs = cfg.jobs or os.cpu_count() or 1
    (out_dir / "logs").mkdir(parents=True, exist_ok=True)

    rows: list[dict[str, Any]] = []
    series: dict[str, dict[str, Any]] = {}
    bar = tqdm(total=len(specs), unit="run", desc="experiment", file=sys.stderr, dynamic_ncols=True,
               disable=not progress)

    def on_row(row: dict[str, Any]) -> None:
        if "series" in row:
            series[row["run_id"]] = row.pop("series")
        tb = row.pop("traceback", None)
        if tb:
            errors = out_dir / "errors"
            errors.mkdir(parents=True, exist_ok=True)
            (errors / f"{row['run_id']}.txt").write_text(f"{row['error']}\n\n{tb}", encoding="utf-8")
        rows.append(row)
        n_failed = sum(r["status"] != "ok" for r in rows)
        bar.set_postfix_str(f"last {row['run_id']} ({row['status']}), failed {n_failed}", refresh=False)
        bar.update(1)

    t0 = time.monotonic()
    interrupted = False
    previous_term = _sigterm_interrupts()
    try:
        if cfg.scheduler:
            run_dask(specs, cfg.scheduler, on_row)
        else:
            run_local(specs, jobs, on_row)
    except KeyboardInterrupt:  # the live runs are killed; what completed is still written
        interrupted = True
    finally:
        bar.close()
        if previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)
    wall = time.monotonic() - t0
    scenario_order = [s.name for s in scenarios]
    rows.sort(key=lambda r: order_key(r, scenario_order, planners))
    meta = {
        "tvpomdp_hil": __version__, "code": code_version(), "python": platform.python_version(), "machine": platform.node(),
        "cpus": os.cpu_count(), "scheduler": cfg.scheduler or f"local pool, {jobs} jobs",
        "table": cfg.table, "planners": planners, "skipped": skipped, "seeds": seeds,
        "duration_s": cfg.duration_s, "planner_options": cfg.planner_options,
        "scenarios": [{"name": s.name, "table": s.table, "source": s.source, "kind": s.kind,
                       "duration_s": float(cfg.duration_s or s.duration_s)} for s in scenarios],
        "runs": len(rows), "planned_runs": len(specs), "failed": sum(r["status"] != "ok" for r in rows),
        "wall_s": wall, "interrupted": interrupted,
    }
    csv_path, json_path = write_results(rows, out_dir, meta)
    tables_path = out_dir / "tables.md"
    tables_path.write_text(markdown_report(rows, meta) + "\n", encoding="utf-8")
    if interrupted:
        say(f"experiment: interrupted after {len(rows)} of {len(specs)} runs; partial results in {out_dir}")
        raise KeyboardInterrupt
    plots: list[Path] = []
    if cfg.plots:
        from .plots import plot_scenario

        with_series = [{**r, "series": series.get(r["run_id"])} for r in rows]
        for s in scenarios:
            try:
                plots += plot_scenario(with_series, s.name, s.source, planners, out_dir / "plots")
            except Exception as exc:  # a figure must not lose the results
                say(f"experiment: plots of {s.name} failed: {type(exc).__name__}: {exc}")
    return ExperimentOutcome(rows, meta, csv_path, json_path, tables_path, plots)
