"""The experiment harness: sweeps of real lockstep SITL missions through the installed console script.

One small sweep (usv-s2 and rover-s3, every registered planner, 2 seeds, 90 s missions) is shared by
most tests; determinism reruns it, the Dask test runs part of it on a ``LocalCluster`` and must get
the same figures. Short missions keep the suite to about two minutes on two cores.
"""

from __future__ import annotations

import csv
import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tvpomdp_hil.errors import ConfigError
from tvpomdp_hil.experiment import COLUMNS, METRIC_COLUMNS, PAPER
from tvpomdp_hil.experiment.plots import trajectories_figure
from tvpomdp_hil.experiment.report import format_cell, mean_ci
from tvpomdp_hil.experiment.spec import choose_planners, plan_runs, select_scenarios
from tvpomdp_hil.experiment.worker import _series_of, execute
from tvpomdp_hil.replay import mission_path, replay_log
from tvpomdp_hil.scenarios import load_scenario

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
PLANNERS = choose_planners(None, {})[0]  # mpse, plus the baselines once they are registered
SEEDS = 2
DURATION = "90"
SWEEP = ["--scenario", "usv-s2", "--scenario", "rover-s3", "--planners", ",".join(PLANNERS), "--seeds", str(SEEDS),
         "--duration", DURATION, "--jobs", "2", "--no-progress", "--json"]


def experiment(*args: str, expect: int = 0, timeout: float = 600) -> dict:
    out = subprocess.run([CLI, "experiment", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    assert out.returncode == expect, f"exit {out.returncode}\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


def runs_of(out_dir: Path) -> list[dict]:
    return json.loads((out_dir / "results.json").read_text())["runs"]


def metrics_by_run(rows: list[dict]) -> dict[str, dict]:
    return {r["run_id"]: {k: r[k] for k in METRIC_COLUMNS} for r in rows}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("sweep")
    return out, experiment(*SWEEP, "--out", str(out))


# ------------------------------------------------------------------ pieces


def test_mean_ci_is_the_t_interval() -> None:
    mean, half, n = mean_ci([1.0, 2.0, 3.0, None])
    assert (mean, n) == (2.0, 3)
    assert half == pytest.approx(4.302652729911275 * 1.0 / math.sqrt(3))  # t_{0.975,2} * s / sqrt(n)
    assert mean_ci([5.0])[1] is None and mean_ci([])[2] == 0
    assert format_cell([0.1, 0.3], 3, 2, 0.228, 3) == "0.200 ± 1.271 (0.228)"
    assert format_cell([7.0], 1, 2, 117, 0) == "7.0 ± n/a [n=1] (117)"
    assert format_cell([], 1, 2, None, 0) == "—"


def test_plan_is_the_full_product_in_a_fixed_order(tmp_path: Path) -> None:
    scenarios = select_scenarios("rover", [])
    specs = plan_runs(scenarios, ["mpse", "ta-pbvi"], [0, 1, 2], tmp_path, duration_s=50.0)
    assert len(specs) == 3 * 2 * 3
    assert specs[0].run_id == "rover-s1-mpse-seed0" and specs[-1].run_id == "rover-s3-ta-pbvi-seed2"
    assert {s.estimator for s in specs if s.planner == "ta-pbvi"} == {"window"}
    assert all(s.duration_s == 50.0 and s.wall_limit_s > 50.0 for s in specs)
    assert len({s.log_path for s in specs}) == len(specs)
    assert [e.name for e in select_scenarios("all", [])] == ["usv-s1", "usv-s2", "rover-s1", "rover-s2", "rover-s3"]
    with pytest.raises(ConfigError, match="twice"):
        select_scenarios("usv", ["usv-s1"])
    with pytest.raises(ConfigError, match="no such file"):
        select_scenarios(None, [str(tmp_path / "missing.toml")])


def test_explicit_planners_are_kept_and_missing_ones_skipped_by_default() -> None:
    assert choose_planners(["mpse", "nope"], {}) == (["mpse", "nope"], {})
    run, skipped = choose_planners(None, {})
    assert "mpse" in run and set(run) | set(skipped) == {"mpse", "dt-pomdp", "ta-despot", "ta-pbvi"}
    assert all(why for why in skipped.values())


def test_a_run_past_its_wall_limit_is_stopped_and_recorded(tmp_path: Path) -> None:
    spec = plan_runs(select_scenarios(None, ["usv-s1"]), ["mpse"], [0], tmp_path, wall_limit_s=2.0)[0]
    row = execute(spec.to_dict())
    assert row["status"] == "failed" and "wall-time limit" in row["error"], row
    assert row["wall_s"] < 2.0 + 30.0


def test_a_hung_run_is_killed_with_its_whole_process_group(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from tvpomdp_hil.experiment import worker

    pidfile = tmp_path / "child.pid"
    fake_python = tmp_path / "hang.sh"  # stands in for the interpreter: a run that never answers, with a child
    fake_python.write_text(f"#!/bin/sh\nsleep 60 &\necho $! > {pidfile}\nwait\n")
    fake_python.chmod(0o755)
    monkeypatch.setattr(worker, "GRACE_S", 0.5)
    spec = plan_runs(select_scenarios(None, ["usv-s1"]), ["mpse"], [0], tmp_path, wall_limit_s=1.0)[0]
    row = execute(spec.to_dict(), python=str(fake_python))
    assert row["status"] == "failed" and row["error"].startswith("killed:") and row["attempts"] == 1, row
    child = int(pidfile.read_text())
    deadline = time.monotonic() + 5
    while Path(f"/proc/{child}").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not Path(f"/proc/{child}").exists(), "the run's child process outlived the kill"


def test_transient_failures_are_retried_and_config_errors_are_not(monkeypatch: pytest.MonkeyPatch,
                                                                   tmp_path: Path) -> None:
    from tvpomdp_hil.experiment import worker

    spec = plan_runs(select_scenarios(None, ["usv-s1"]), ["mpse"], [0], tmp_path)[0]
    outcomes = iter([{"status": "failed", "error": "WaitTimeout: TIMESYNC reply: nothing within 2 s"},
                     {"status": "ok", "error": ""}])
    monkeypatch.setattr(worker, "_attempt", lambda s, p: dict(next(outcomes)))
    assert execute(spec.to_dict()) == {"status": "ok", "error": "", "attempts": 2}
    monkeypatch.setattr(worker, "_attempt", lambda s, p: {"status": "failed", "error": "ConfigError: no"})
    assert execute(spec.to_dict())["attempts"] == 1


# ------------------------------------------------------------------ the sweep through the CLI


@pytest.mark.slow
def test_results_have_one_row_per_run_and_every_column(sweep: tuple[Path, dict]) -> None:
    out, summary = sweep
    n = 2 * len(PLANNERS) * SEEDS
    assert summary["runs"] == n and summary["failed"] == 0
    with (out / "results.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames or ()) == COLUMNS
        csv_rows = list(reader)
    rows = runs_of(out)
    assert len(csv_rows) == len(rows) == n
    assert [r["run_id"] for r in csv_rows] == [r["run_id"] for r in rows]
    assert {(r["scenario"], r["planner"], r["seed"]) for r in rows} == {
        (s, p, k) for s in ("usv-s2", "rover-s3") for p in PLANNERS for k in range(SEEDS)}
    for r in rows:
        assert tuple(r) == COLUMNS
        assert r["status"] == "ok" and r["error"] == "" and r["replay_matches"] is True, r
        assert r["attempts"] >= 1
        # a decision every step from t = 0 to the 90 s limit: USV step 10 s, rover 30 s
        assert r["decisions"] == 1 + int(float(DURATION)) // (10 if r["vehicle"] == "usv" else 30), r
        truth = np.array(replay_log(r["log"])[1].T_true, dtype=float)
        assert len(truth) == r["decisions"] and not np.isnan(truth).any()
        prior_mae = float(np.mean(np.abs(0.5 - truth)))  # an estimator stuck at its 0.5 prior
        if r["vehicle"] == "usv":  # 9 updates: measured 0.16-0.17 against 0.436 for every planner
            assert r["mae"] <= 0.5 * prior_mae, (r["run_id"], r["mae"], prior_mae)
        # the rover's 3 updates in 90 s leave every estimator near its prior (T_t ~ 0.01 on rover-s3,
        # MAE measured 0.44-0.55 against 0.486): no bound there that a stuck estimator would fail
        assert r["fixes_rejected"] == 0
        assert r["end_reason"].startswith("time limit") and r["duration_limit_s"] == float(DURATION)
        assert r["wall_s"] > 0 and Path(r["log"]).is_file() and Path(r["log"]).parent == out / "logs"
        assert r["waypoints_total"] == (150 if r["vehicle"] == "usv" else 29)
        assert r["estimator"] == {"mpse": "mpse", "dt-pomdp": "classical"}.get(r["planner"], "window")


@pytest.mark.slow
def test_markdown_tables_have_the_papers_layout_and_numbers(sweep: tuple[Path, dict]) -> None:
    out, _ = sweep
    md = (out / "tables.md").read_text()
    i, ii = md.index("## Table I — USV"), md.index("## Table II — rover")
    table1, table2 = md[i:ii], md[ii:md.index("## Decision latency")]
    assert "| Algorithm | S2 MAE | S2 waypoints followed |" in table1
    assert "| Algorithm | S3 MAE | S3 cost incurred |" in table2
    for label, key in (("MPSE", "mpse"), ("DT-POMDP", "dt-pomdp"), ("TA-DESPOT", "ta-despot"), ("TA-PBVI", "ta-pbvi")):
        mae1, wp = PAPER[("usv-s2", key)]
        mae2, cost = PAPER[("rover-s3", key)]
        assert re.search(rf"\| {label} \| .*\({mae1:.3f}\) \| .*\({wp:.0f}\) \|", table1), label
        assert re.search(rf"\| {label} \| .*\({mae2:.3f}\) \| .*\({cost:.0f}\) \|", table2), label
    # a run planner's cells are "mean ± half-width (paper)"
    assert re.search(r"\| MPSE \| \d\.\d{3} ± \d\.\d{3} \(0\.228\) \| \d+\.\d ± \d+\.\d \(117\) \|", table1)
    assert "Failed runs" not in md
    # the header's closed-loop speed and replay check: every log of the sweep replayed to its summary
    speed = re.search(r"Closed loop: (\d+) simulated s in (\d+) s of run wall time, (\d+)× real time per run; "
                      r"the whole sweep (\d+)× real time; (\d+)/(\d+) logs replay to their logged summary\.", md)
    assert speed, md[:800]
    n = len(runs_of(out))
    assert int(speed[1]) == round(sum(r["duration_s"] for r in runs_of(out))) and int(speed[3]) > 1
    assert int(speed[5]) == int(speed[6]) == n


@pytest.mark.slow
def test_plots_per_scenario_and_per_planner(sweep: tuple[Path, dict]) -> None:
    out, summary = sweep
    plots = out / "plots"
    for sc in ("usv-s2", "rover-s3"):
        assert (plots / f"{sc}-estimate.png").stat().st_size > 10_000
        assert (plots / f"{sc}-trajectories.png").stat().st_size > 10_000
        for p in PLANNERS:
            assert (plots / "runs" / f"{sc}-{p}-seed0.png").is_file()
    assert len(summary["plots"]) == 2 * (2 + len(PLANNERS))


@pytest.mark.slow
def test_trajectory_figure_marks_each_planners_missed_waypoints(sweep: tuple[Path, dict]) -> None:
    out, _ = sweep
    rows = [{**r, "series": _series_of(r["log"])[0]} for r in runs_of(out) if r["seed"] == 0]  # as the sweep drew them
    for sc in ("usv-s2", "rover-s3"):
        ok = {p: sorted((r for r in rows if r["scenario"] == sc and r["planner"] == p), key=lambda r: r["seed"])
              for p in PLANNERS}
        mission = load_scenario(sc).mission
        fig = trajectories_figure(mission, sc, ok)
        frame, plan = ({ax.get_gid(): ax for ax in fig.axes}[g] for g in ("track-frame", "plan"))
        path = mission_path(mission)
        goal = len(path) - 2
        for p, rs in ok.items():
            missed = [i for i in rs[0]["series"]["missed"] if i < goal]
            reached = [i for i in rs[0]["series"]["reached"] if i < goal]
            assert len(reached) == rs[0]["waypoints_reached"]
            assert not set(missed) & set(reached)
            for ax in (frame, plan):
                marks = [ln for ln in ax.get_lines() if ln.get_gid() == f"missed:{p}"]
                assert len(marks) == 1 and len(marks[0].get_xydata()) == len(missed), (sc, p)
                tracks = [ln for ln in ax.get_lines() if ln.get_gid() == f"track:{p}"]
                assert len(tracks) == 1 and len(tracks[0].get_xydata()) == len(rs[0]["series"]["truth_xy"])
            np.testing.assert_allclose(np.asarray([ln for ln in plan.get_lines()
                                                   if ln.get_gid() == f"missed:{p}"][0].get_xydata()).reshape(-1, 2),
                                       path[1:][missed].reshape(-1, 2))


@pytest.mark.slow
def test_same_seeds_give_the_same_results(sweep: tuple[Path, dict], tmp_path: Path) -> None:
    out, _ = sweep
    rerun = [*SWEEP, "--no-plots", "--out", str(tmp_path)]
    rerun[rerun.index("--seeds") + 1] = "1"  # seed 0 of every scenario and planner, again
    experiment(*rerun)
    first, again = metrics_by_run(runs_of(out)), metrics_by_run(runs_of(tmp_path))
    assert set(again) == {k for k in first if k.endswith("-seed0")}
    assert again == {k: first[k] for k in again}
    assert len({json.dumps(m, sort_keys=True) for m in first.values()}) > 1  # runs differ from each other


@pytest.mark.slow
def test_user_scenario_and_a_failing_run_are_reported(tmp_path: Path) -> None:
    text = (ROOT / "scenarios" / "usv-s1.toml").read_text()
    text = text.replace('name = "usv-s1"', 'name = "my-lake"').replace("value = 0.7", "value = 0.8")
    user = tmp_path / "my-lake.toml"
    user.write_text(text)
    out = tmp_path / "out"
    summary = experiment("--scenario", str(user), "--planners", "mpse,no-such-planner", "--seeds", "1",
                         "--duration", "40", "--no-progress", "--json", "--out", str(out), expect=1)
    assert summary["runs"] == 2 and summary["failed"] == 1
    rows = {r["planner"]: r for r in runs_of(out)}
    assert rows["mpse"]["status"] == "ok" and rows["mpse"]["table"] == "user" and rows["mpse"]["scenario"] == "my-lake"
    bad = rows["no-such-planner"]
    assert bad["status"] == "failed" and "no-such-planner" in bad["error"] and bad["mae"] is None
    assert bad["attempts"] == 1  # a configuration error is not retried
    md = (out / "tables.md").read_text()
    assert "## my-lake (user scenario" in md and "Table I" not in md
    assert re.search(r"\| MPSE \| \d\.\d{3} ± n/a \| \d+\.\d ± n/a \|", md)
    assert "## Failed runs (1)" in md and "no-such-planner-seed0" in md


@pytest.mark.slow
def test_dask_cluster_gives_the_same_results(sweep: tuple[Path, dict], tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed", reason="the Dask path needs the 'distributed' package")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0", worker_dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        summary = experiment("--scenario", "usv-s2", "--planners", "mpse", "--seeds", str(SEEDS), "--duration",
                             DURATION, "--scheduler", address, "--no-progress", "--no-plots", "--json",
                             "--out", str(tmp_path))
    assert summary["runs"] == SEEDS and summary["failed"] == 0
    meta = json.loads((tmp_path / "results.json").read_text())["experiment"]
    assert meta["scheduler"] == address
    local = metrics_by_run(runs_of(sweep[0]))
    for run_id, m in metrics_by_run(runs_of(tmp_path)).items():
        assert m == local[run_id], run_id
    assert all((tmp_path / "logs" / f"usv-s2-mpse-seed{k}.mcap").is_file() for k in range(SEEDS))
