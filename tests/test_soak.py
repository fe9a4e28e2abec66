"""Soak, shortened: 30 simulated minutes of usv at lockstep speed; memory and decision latency stay flat.

The harness is ``bench/soak.py`` (``.venv/bin/python bench/soak.py`` runs the full 6 simulated hours and
prints RSS and latency per hour). Here: the controller's RSS (``VmRSS``) may grow by at most
``RSS_GROWTH_MAX_MIB`` from the end of the first 30 % of the mission to its end, and the decision
latency median of the last 30 % may be at most ``LATENCY_FACTOR`` × that of the first 30 % (after a
2-minute warm-up) + ``LATENCY_SLACK_MS`` — bounds a leak or an O(n)-per-decision cost would break, and
machine load (latency is wall time) would not.
"""

from __future__ import annotations

import importlib.util
import statistics
import sys
import tracemalloc
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
HOURS = 0.5
RSS_GROWTH_MAX_MIB = 24.0
LATENCY_FACTOR = 2.5
LATENCY_SLACK_MS = 10.0
WARMUP_S = 120.0


# Regression: a chunked MCAP writer keeps one ChunkIndex per flushed chunk until finish(), ~1.5 KiB per
# 0.5 s flush (~11 MiB per real-time hour); the LogWriter is unchunked for that reason.


def _bench(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "bench" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_short_soak_memory_and_latency_stay_flat(tmp_path: Path) -> None:
    soak = _bench("soak")
    r = soak.run_soak(HOURS, tmp_path, sample_s=2.0, max_wall_s=480.0, progress=False)
    duration = HOURS * 3600.0
    ctx = f"exit {r.returncode}, summary {r.summary}\n{r.stderr_tail[-1500:]}"
    assert r.returncode == 0 and r.summary.get("end_reason", "").startswith("time limit"), ctx
    assert r.summary["decisions"] == int(duration / 10) + 1, ctx
    ctx = soak.report(r, 600.0)
    rel = [(s.sim_s - r.t0_boot_s, s.rss_kib / 1024) for s in r.samples]
    early = [m for t, m in rel if 0 <= t <= 0.3 * duration]
    late = [m for t, m in rel if t >= 0.9 * duration]
    assert len(early) >= 3 and late, ctx
    assert late[-1] - early[-1] <= RSS_GROWTH_MAX_MIB, ctx
    lat_a = [ms for t, ms in r.decisions if WARMUP_S <= t <= 0.3 * duration]
    lat_b = [ms for t, ms in r.decisions if t >= 0.7 * duration]
    assert len(lat_a) >= 30 and len(lat_b) >= 40, ctx
    a, b = statistics.median(lat_a), statistics.median(lat_b)
    assert b <= LATENCY_FACTOR * a + LATENCY_SLACK_MS, ctx
    print("\n" + ctx)


@pytest.mark.timeout(120)
def test_log_writer_memory_does_not_grow_with_flushes(tmp_path: Path) -> None:
    """One wall-hour of a real-time mission is 7200 flushes (every 0.5 s); the writer's memory must stay flat."""
    from tvpomdp_hil.mcaplog import topics
    from tvpomdp_hil.mcaplog.writer import LogWriter

    t = [0.0]
    names = [*topics.ALL_TOPICS, "/track", "/truth/deviation"]
    with LogWriter(tmp_path / "flushes.mcap", clock=lambda: t[0]) as log:
        tracemalloc.start()
        try:
            before = 0
            for i in range(7400):
                if i == 200:  # channels registered, allocator warm
                    before = tracemalloc.get_traced_memory()[0]
                t_ns = i * 500_000_000
                for name in names:
                    if name in topics.RAW_TOPICS:
                        log.write_mavlink("in" if name == topics.MAVLINK_IN else "out", b"\xfd" + bytes(20), t_ns)
                    else:
                        log.write(name, {"t_s": i * 0.5, "value": i}, t_ns)
                t[0] += 0.5  # the next write flushes, as in the live loop
            growth = tracemalloc.get_traced_memory()[0] - before
        finally:
            tracemalloc.stop()
    assert growth <= 1 << 20, f"{growth / 1024:.0f} KiB over 7200 flushes ({growth / 7200:.0f} B per flush)"
