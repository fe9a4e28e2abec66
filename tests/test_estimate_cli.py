"""``tvpomdp-hil estimate`` through the installed console script, and its error paths."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tvpomdp_hil.cli import main

SCRIPT = Path(sys.executable).with_name("tvpomdp-hil")
if not SCRIPT.exists():  # pragma: no cover - not in the venv
    SCRIPT = Path(shutil.which("tvpomdp-hil") or "tvpomdp-hil")


def run_cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(SCRIPT), "estimate", *args], capture_output=True, text=True, timeout=timeout)


def test_json_output_has_every_estimator() -> None:
    p = run_cli("--vehicle", "usv", "--schedule", "usv-s2", "--seeds", "3", "--steps", "12", "--json")
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout)
    from tvpomdp_hil.estimation import ESTIMATORS

    assert set(res["estimators"]) == {n for n, c in ESTIMATORS.items() if not getattr(c, "needs_truth", False)}
    assert "oracle" not in res["estimators"]  # it reads the simulator's truth, not the bench's evidence
    # "nominal" stays at the 0.5 prior; T_t >= 0.5 on these 12 steps, so its MAE is 0.5 - mean(1 - T_t)
    stuck = res["estimators"]["nominal"]["mae_mean"]
    assert stuck == pytest.approx(0.5 - res["evidence"]["expected_deviated_fraction"], abs=1e-9)
    for name, e in res["estimators"].items():
        if name != "nominal":  # learning from the evidence must beat it: measured 0.43-0.50 of it
            assert e["mae_mean"] <= 0.6 * stuck, (name, e["mae_mean"], stuck)
        assert e["mae_ci95"] >= 0.0 and math.isfinite(e["mae_ci95"])
        assert len(e["mae_per_seed"]) == 3
    assert res["steps"] == 12 and res["seeds"] == 3 and res["schedule"] == "usv-s2"
    assert res["evidence"]["usable_fraction"] == 1.0


def test_table_output_and_selection(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["estimate", "--schedule", "rover-s2", "--seeds", "2", "--steps", "4", "--estimators", "window,classical",
               "--oracle"])  # fmt: skip
    out = capsys.readouterr().out
    assert rc == 0
    assert "vehicle turtlebot" in out and "MAE" in out and "outcomes seen" in out
    rows = [ln.split()[0] for ln in out.splitlines()[4:]]
    assert sorted(rows) == ["classical", "window"]


def test_same_seeds_same_numbers(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["estimate", "--schedule", "usv-s1", "--seeds", "2", "--steps", "6", "--json", "--estimators", "mpse,bocpd"]
    main(args)
    a = json.loads(capsys.readouterr().out)
    main(args)
    b = json.loads(capsys.readouterr().out)
    assert a == b
    main([*args, "--set", "mpse.window=5", "--oracle"])
    c = json.loads(capsys.readouterr().out)
    assert c["overrides"] == {"mpse": {"window": 5}}
    assert 0.0 <= c["estimators"]["bocpd"]["mae_oracle_mean"] <= 1.0
    assert c["estimators"]["bocpd"]["mae_mean"] == a["estimators"]["bocpd"]["mae_mean"]
    assert a["anchor"] is True
    main([*args, "--no-anchor"])
    d = json.loads(capsys.readouterr().out)
    assert d["anchor"] is False and d["estimators"]["bocpd"]["mae_mean"] != a["estimators"]["bocpd"]["mae_mean"]


def test_schedule_only_file_needs_a_vehicle(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "ramp.toml"
    f.write_text(
        '[schedule]\ntime_unit_s = 10.0\ndelta_max = 0.03\n[[schedule.piece]]\nform = "linear"\n'
        "start = 0.0\nend = 10.0\nintercept = 0.9\nslope = -0.05\n"
    )
    assert main(["estimate", "--schedule", str(f), "--seeds", "2", "--json", "--estimators", "window"]) == 2
    assert "--vehicle is required" in capsys.readouterr().err
    assert main(["estimate", "--vehicle", "usv", "--schedule", str(f), "--seeds", "2", "--json",
                 "--estimators", "window"]) == 0  # fmt: skip
    res = json.loads(capsys.readouterr().out)
    assert res["steps"] == 10 and res["delta_max"] == 0.03 and res["schedule"] == "ramp"


def _one_line_error(p: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert "Traceback" not in p.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_broken_toml_is_one_line_naming_the_file(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("[schedule\ntime_unit_s = = 3\n")
    _one_line_error(run_cli("--vehicle", "usv", "--schedule", str(f), "--seeds", "1"), "broken.toml", "invalid TOML")


def test_missing_file_and_unknown_names(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.toml"
    _one_line_error(run_cli("--vehicle", "usv", "--schedule", str(missing), "--seeds", "1"), "nope.toml", "not found")

    def err(*argv: str) -> str:
        assert main(["estimate", *argv]) == 2
        e = capsys.readouterr().err.strip()
        assert len(e.splitlines()) == 1
        return e

    assert "unknown vehicle 'boaty'" in err("--vehicle", "boaty", "--schedule", "usv-s2", "--seeds", "1")
    assert "unknown scenario 'usv-s9'" in err("--vehicle", "usv", "--schedule", "usv-s9", "--seeds", "1")
    assert "unknown ['kalman']" in err("--schedule", "usv-s2", "--seeds", "1", "--estimators", "mpse,kalman")
    assert "--seeds" in err("--schedule", "usv-s2", "--seeds", "0")
    assert "--set" in err("--schedule", "usv-s2", "--seeds", "1", "--set", "mpse-window=3")
    assert "unknown parameter" in err("--schedule", "usv-s2", "--seeds", "1", "--steps", "2", "--set", "mpse.nope=3")
    bad_vehicle = tmp_path / "veh.toml"
    bad_vehicle.write_text("[vehicle]\nname = 'x'\nkind = 'blimp'\n")
    assert "veh.toml" in err("--vehicle", str(bad_vehicle), "--schedule", "usv-s2", "--seeds", "1")


def test_unknown_vehicle_through_the_console_script() -> None:
    _one_line_error(run_cli("--vehicle", "boaty", "--schedule", "usv-s2", "--seeds", "1"), "unknown vehicle", "boaty")


@pytest.mark.slow
def test_paper_scenarios_full_bench() -> None:
    for vehicle, sched in [("usv", "usv-s2"), ("turtlebot", "rover-s2")]:
        p = run_cli("--vehicle", vehicle, "--schedule", sched, "--seeds", "5", "--json", timeout=300)
        assert p.returncode == 0, p.stderr
        res = json.loads(p.stdout)
        stuck = res["estimators"]["nominal"]["mae_mean"]  # T-hat fixed at the prior
        # MPSE must beat it over the whole schedule (measured: 0.75x on usv-s2, 0.91x on rover-s2)
        assert res["estimators"]["mpse"]["mae_mean"] <= (0.85 if vehicle == "usv" else 0.97) * stuck, res["estimators"]
        assert all(0.0 < e["mae_mean"] < 0.5 for e in res["estimators"].values())


def test_missing_estimation_package_is_a_clear_error(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    import types

    monkeypatch.setitem(sys.modules, "tvpomdp_hil.estimation", types.ModuleType("tvpomdp_hil.estimation"))
    assert main(["estimate", "--schedule", "usv-s2", "--seeds", "1", "--steps", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tvpomdp_hil.estimation" in err and "make_estimator" in err


def test_step_override_rescales_delta_max(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["estimate", "--schedule", "rover-s2", "--seeds", "2", "--step-s", "60", "--json", "--estimators", "window"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert res["step_s"] == 60.0 and res["steps"] == 24
    assert res["delta_max"] == pytest.approx(0.04)  # the schedule's 0.02 per 30 s step
