"""The pure core does no I/O: it imports no socket, serial, pymavlink or MCAP code, opens no files and
reads no clock; and the SITL never imports the controller side.

Third-party numerics may import ``socket`` internally (scipy.optimize does), so sockets are checked
in our own source (AST), and the heavy I/O libraries in the transitive import closure.
"""

from __future__ import annotations

import ast
import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# model, filter, estimators, planners: no I/O at all
CORE = ["model", "belief", "evidence", "estimation", "planning", "rollout", "schedules", "missions", "brain", "simulate",
        "records"]
FORBIDDEN_CLOSURE = ["serial", "pymavlink", "mcap", "tvpomdp_hil.mav", "tvpomdp_hil.mcaplog", "sitl"]
FORBIDDEN_IMPORTS = {"socket", "serial", "pymavlink", "mcap", "subprocess", "select", "time", "datetime", "threading"}
FORBIDDEN_CALLS = {"open", "input", "print"}


def core_files(name: str) -> list[Path]:
    p = ROOT / "tvpomdp_hil" / name
    if p.is_dir():
        return sorted(p.rglob("*.py"))
    f = p.with_suffix(".py")
    return [f] if f.exists() else []


def closure(module: str) -> list[str]:
    code = f"import importlib, json, sys; importlib.import_module({module!r}); print(json.dumps(sorted(sys.modules)))"
    return json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


@pytest.mark.parametrize("name", CORE)
def test_core_source_does_no_io(name: str) -> None:
    files = core_files(name)
    if not files:
        pytest.skip(f"tvpomdp_hil.{name} not built yet")
    for f in files:
        tree = ast.parse(f.read_text(), str(f))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module.split(".")[0]]
            else:
                names = []
            bad = FORBIDDEN_IMPORTS.intersection(names)
            assert not bad, f"{f.relative_to(ROOT)}:{node.lineno} imports {bad}"
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id not in FORBIDDEN_CALLS, f"{f.relative_to(ROOT)}:{node.lineno} calls {node.func.id}()"


@pytest.mark.parametrize("name", [*CORE, "profiles", "scenarios", "geodesy"])
def test_core_pulls_in_no_io_library(name: str) -> None:
    module = f"tvpomdp_hil.{name}"
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name == module:
            pytest.skip(f"{module} not built yet")
        raise
    bad = [m for m in closure(module) if any(m == f or m.startswith(f + ".") for f in FORBIDDEN_CLOSURE)]
    assert not bad, f"{module} pulls in {bad}"


def test_sitl_never_imports_the_controller() -> None:
    if not (ROOT / "sitl" / "__main__.py").exists():
        pytest.skip("sitl not built yet")
    mods = closure("sitl.__main__")
    controller_side = ["estimation", "model", "belief", "evidence", "planning", "controller", "mav", "mcaplog", "rollout"]
    bad = [m for m in mods if any(m == f"tvpomdp_hil.{c}" or m.startswith(f"tvpomdp_hil.{c}.") for c in controller_side)]
    assert not bad, f"sitl imports controller modules {bad}"
