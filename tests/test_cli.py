"""The installed console script: every verb has help, and user errors are one line and exit 2."""

from __future__ import annotations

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
