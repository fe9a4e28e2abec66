"""The wheel carries what an installed package needs: every bundled vehicle profile and scenario.

(.ci/run goes further: it installs the wheel into a fresh venv and runs the demo outside the checkout.)
The wheel is built from a copy of the package sources, so the checkout gets no build/ folder.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_wheel_ships_the_profiles_scenarios_and_console_script(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("tvpomdp_hil", "sitl"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", str(src), "-w", str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    (wheel,) = tmp_path.glob("tvpomdp_hil-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = sorted((ROOT / "tvpomdp_hil" / "data").rglob("*.toml"))
    assert len(shipped) >= 7  # usv, turtlebot and the paper's five scenarios
    for f in shipped:
        assert f.relative_to(ROOT).as_posix() in names, f"{f.name} is not in the wheel"
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "tvpomdp-hil = tvpomdp_hil.cli:main" in zipfile.ZipFile(wheel).read(entry_points).decode()
