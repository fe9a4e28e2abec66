"""The installed console script: every verb has help, and user errors are one line and exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
VERBS = ["demo", "run", "replay", "estimate", "experiment", "sitl", "proxy"]


def call(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=timeout)


def test_top_level_help_lists_every_verb() -> None:
    out = call("--help")
    assert out.returncode == 0
    for verb in VERBS:
        assert verb in out.stdout


@pytest.mark.parametrize("verb", VERBS)
def test_each_verb_has_help(verb: str) -> None:
    out = call(verb, "--help")
    assert out.returncode == 0 and "usage:" in out.stdout


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["replay", "/nonexistent/run.mcap"], "/nonexistent/run.mcap"),
        (["demo", "--scenario", "usv-s9"], "unknown scenario 'usv-s9'"),
        (["run", "--connect", "bogus://x", "--vehicle", "usv", "--yes"], "bogus://x"),
        (["run", "--connect", "/dev/does-not-exist,57600", "--vehicle", "usv", "--yes"], "does not exist"),
        (["demo", "--vehicle", "submarine"], "unknown vehicle 'submarine'"),
        (["demo", "--prior-t", "1.5"], "--prior-t"),
        (["demo", "--duration", "-5"], "--duration"),
        (["run", "--connect", "tcp:127.0.0.1:9", "--duration", "nan", "--yes"], "--duration"),
        (["replay", __file__], "test_cli.py"),
        (["replay", "/dev/null", "--estimator", "magic"], "magic"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(args: list[str], fragment: str) -> None:
    out = call(*args)
    assert out.returncode == 2, out
    assert fragment in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_broken_scenario_toml_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "broken.toml"
    bad.write_text("[scenario\nname=")
    out = call("demo", "--scenario", str(bad))
    assert out.returncode == 2 and "broken.toml" in out.stderr and "Traceback" not in out.stderr


def test_run_without_a_terminal_needs_yes(tmp_path: Path) -> None:
    """The safety summary must be confirmed; piped stdin cannot confirm, so nothing is armed."""
    from sitl.testing import SitlProcess

    with SitlProcess(["--scenario", "usv-s2", "--lockstep"]) as sitl:
        out = subprocess.run([CLI, "run", "--connect", sitl.tcp_url, "--scenario", "usv-s2", "--lockstep",
                              "--log", str(tmp_path / "x.mcap")], capture_output=True, text=True, timeout=60,
                             stdin=subprocess.DEVNULL)
    assert out.returncode == 2
    assert "pass --yes" in out.stderr and "Safety summary" in out.stderr


HEAVY = ("scipy", "filterpy", "matplotlib", "pymavlink", "mcap", "foxglove", "tqdm", "numba", "tvpomdp_hil.controller")


def modules_after_help(*args: str) -> set[str]:
    """The modules ``tvpomdp-hil ARGS --help`` has imported when it is done (a fresh interpreter)."""
    code = ("import json, sys\nfrom tvpomdp_hil.cli import main\ntry:\n    main(sys.argv[1:])\n"
            "except SystemExit:\n    pass\nprint(json.dumps(sorted(sys.modules)), file=sys.stderr)")
    out = subprocess.run([sys.executable, "-c", code, *args, "--help"], capture_output=True, text=True, timeout=60)
    assert "usage:" in out.stdout, out
    return set(json.loads(out.stderr.strip().splitlines()[-1]))


@pytest.mark.parametrize("verb", ["", *VERBS])
def test_help_imports_no_heavy_module(verb: str) -> None:
    """--help answers at once: no verb imports scipy, filterpy, pymavlink, matplotlib, ... to describe itself."""
    mods = modules_after_help(*([verb] if verb else []))
    assert not [m for m in HEAVY if m in mods]
    if verb:  # the verb's own arguments were built, the other verbs' were not
        assert f"tvpomdp_hil.commands.{verb}" in mods


def test_help_names_are_the_registries() -> None:
    """The planner and estimator names --help lists (restated so it stays light) are the registries' own."""
    from tvpomdp_hil.commands import _common
    from tvpomdp_hil.commands import experiment as experiment_verb
    from tvpomdp_hil.controller import ESTIMATOR_FOR_PLANNER
    from tvpomdp_hil.estimation import ESTIMATORS
    from tvpomdp_hil.experiment import spec

    assert list(_common.PLANNER_NAMES) == list(ESTIMATOR_FOR_PLANNER)
    assert list(_common.ESTIMATOR_NAMES) == list(ESTIMATORS)
    assert experiment_verb.PLANNERS == spec.PLANNERS
    assert experiment_verb.REFERENCE_ROWS == spec.REFERENCE_ROWS


@pytest.mark.parametrize(("flag", "value"), [("--planner", "magic-planner"), ("--estimator", "magic-estimator")])
def test_unknown_planner_or_estimator_is_one_line_naming_it(flag: str, value: str) -> None:
    out = call("demo", flag, value)
    assert out.returncode == 2 and value in out.stderr and flag in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
