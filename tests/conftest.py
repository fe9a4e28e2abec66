"""Shared fixtures: SITL processes, pymavlink GCS clients, the installed console script, shared runs.

Every process a fixture starts is its own OS process on loopback and is stopped at the fixture's
teardown whatever the test did. Factories take the SITL's command-line arguments, so each test says
which vehicle, scenario and faults it runs; the ``module_`` factory keeps its processes for a whole
test module (a GCS test file shares one vehicle), and :func:`demo_run` caches each distinct demo
mission for the session so that several files can read the same run and its log.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from pathlib import Path

import pytest

from sitl.testing import Gcs, SitlProcess

ROOT = Path(__file__).resolve().parent.parent
CLI = str(Path(sys.executable).parent / "tvpomdp-hil")
"""The installed ``tvpomdp-hil`` console script of this interpreter's environment."""

StartSitl = Callable[[Sequence[str]], SitlProcess]


@pytest.fixture(scope="session", autouse=True)
def _planner_kernels_compiled() -> None:
    """Compile the planner's numba kernels into their on-disk cache once, before any test: on a fresh
    checkout the first compile takes ~15 s of CPU, which would otherwise fall inside whichever test plans
    first (possibly a wall-clock SITL mission, or several controller processes compiling at once)."""
    from tvpomdp_hil.kernels import warm_up

    warm_up()


def _sitl_starter(stack: ExitStack) -> StartSitl:
    def start(args: Sequence[str]) -> SitlProcess:
        return stack.enter_context(SitlProcess(list(args)))

    return start


@pytest.fixture
def start_sitl() -> Iterator[StartSitl]:
    """``start_sitl(args)`` runs ``python -m sitl args`` until the test ends; returns the running process."""
    with ExitStack() as stack:
        yield _sitl_starter(stack)


@pytest.fixture(scope="module")
def start_module_sitl() -> Iterator[StartSitl]:
    """As :func:`start_sitl`, but the processes live until the test module ends (shared vehicles)."""
    with ExitStack() as stack:
        yield _sitl_starter(stack)


@pytest.fixture
def connect_gcs() -> Iterator[Callable[..., Gcs]]:
    """``connect_gcs(url, speedup=1.0, sysid=255)``: a pymavlink GCS closed when the test ends."""
    opened: list[Gcs] = []

    def connect(url: str, speedup: float = 1.0, sysid: int = 255) -> Gcs:
        g = Gcs(url, speedup=speedup, sysid=sysid)
        opened.append(g)
        return g

    try:
        yield connect
    finally:
        for g in opened:
            g.close()


def cli_run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """``tvpomdp-hil args`` from the repository root, output captured as text."""
    return subprocess.run([CLI, *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def cli_json_of(*args: str, timeout: float = 300) -> dict:
    out = cli_run(*args, timeout=timeout)
    assert out.returncode == 0, f"{args}: exit {out.returncode}\n{out.stderr[-3000:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def cli() -> Callable[..., subprocess.CompletedProcess[str]]:
    """``cli(*args, timeout=300)``: run the console script; the completed process (exit code not checked)."""
    return cli_run


@pytest.fixture(scope="session")
def cli_json() -> Callable[..., dict]:
    """``cli_json(*args, timeout=300)``: run the console script, require exit 0, parse its last stdout line."""
    return cli_json_of


@pytest.fixture
def run_controller() -> Iterator[Callable[..., subprocess.Popen[str]]]:
    """``run_controller(sitl, *extra, log=PATH, scenario="usv-s2")``: ``tvpomdp-hil run --lockstep --yes --json``
    against a SITL, as a process of its own session; killed with its children if still running at teardown."""
    procs: list[subprocess.Popen[str]] = []

    def run(sitl: SitlProcess, *extra: str, log: Path, scenario: str = "usv-s2") -> subprocess.Popen[str]:
        p = subprocess.Popen(
            [CLI, "run", "--connect", sitl.tcp_url, "--scenario", scenario, "--lockstep", "--yes", "--json",
             "--log", str(log), *extra],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        )
        procs.append(p)
        return p

    try:
        yield run
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., tuple[dict, Path]]:
    """``demo_run(scenario, duration_s, seed)``: a lockstep ``tvpomdp-hil demo`` mission with its MCAP log,
    run once per distinct arguments in the session; returns (the run's JSON summary, the log's path)."""
    cache: dict[tuple[str, float, int], tuple[dict, Path]] = {}

    def run(scenario: str, duration_s: float, seed: int) -> tuple[dict, Path]:
        key = (scenario, float(duration_s), int(seed))
        if key not in cache:
            log = tmp_path_factory.mktemp(f"demo-{scenario}") / f"{scenario}-{seed}.mcap"
            summary = cli_json_of("demo", "--scenario", scenario, "--duration", f"{duration_s:g}", "--seed", str(seed),
                                  "--log", str(log), "--json", "--no-progress")
            cache[key] = (summary, log)
        return cache[key]

    return run
