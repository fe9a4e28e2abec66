"""Missions under link faults: ``tvpomdp-hil run`` ⇄ ``tvpomdp-hil proxy`` ⇄ SITL, separate processes.

The harness is ``bench/fault_missions.py`` (its docstring explains the profiles and the fix ledger);
here each profile flies 60 simulated seconds of usv-s2 and must end in a documented state, with no
exception, and with every fix the controller received during the mission in its log.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
DURATION_S = 60.0


def _bench(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "bench" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


fm = _bench("fault_missions")


def _binomial_ok(k: int, n: int, p: float, z: float = 5.0) -> bool:
    return abs(k - n * p) <= z * math.sqrt(n * p * (1 - p)) + 1


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("faults")


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", list(fm.PROFILES))
def test_mission_under_faults(name: str, workdir: Path) -> None:
    r = fm.run_profile(fm.PROFILES[name], workdir, duration_s=DURATION_S, seed=3)
    ctx = f"{name}: {r.end_reason!r} exit {r.returncode}\n{fm.table([r])}\n{r.stderr_tail}"
    # no unhandled exception, a documented end, and the vehicle left alone or in HOLD afterwards
    assert r.returncode == 0 and r.exceptions == 0, ctx
    assert r.safe_end, ctx
    assert r.completed, ctx  # none of these faults is a takeover or a disarm: the mission runs to its limit
    assert r.events.get("hold", 0) + r.events.get("hold_failed", 0) == 1, ctx
    assert not r.log_truncated, ctx
    # the mission flies: it decides every 10 s and makes progress on truth. Not a count near the clean
    # run's: at K > 1 the loop runs on wall time, so runs of one seed differ, and a waypoint the estimate
    # passes outside its confidence margin is turned back to (~10-30 s each). Measured, corrupt1e-3 at
    # seed 3, 60 s: 3, 4 (a CI run), 9, 9, 13, 13, 14, 14, 14 waypoints in 9 runs; loss30, seeds 0-3: 12-13.
    assert r.decisions >= 5 and r.waypoints_reached >= 2, ctx

    led = r.ledger
    # every fix received between the first and the last logged one is in /fix or /fix/rejected …
    assert led.missing == 0 and led.logged_not_received == 0, ctx
    assert led.logged == led.in_window == led.accepted + led.rejected + led.repeated, ctx
    # … and the ones outside that window came before arming or after the loop had ended
    assert led.before_last_t_s is None or led.before_last_t_s < 0.5, ctx
    assert led.after_first_t_s is None or led.after_first_t_s >= DURATION_S - 0.5, ctx
    assert led.received >= 0.5 * 10 * DURATION_S, ctx  # 10 Hz GPS, at most ~30 % lost on the way
    # against the proxy: the controller parsed what the proxy delivered intact, less at most what was
    # in flight when it closed (≤ 1 wall-s of fixes) and, under corruption, parser resync losses
    in_flight = 10 * r.speedup
    slack = in_flight + (0.05 * led.proxy_delivered if r.proxy_down["corrupted"] else 0)
    assert 0 <= led.proxy_delivered - led.received <= slack, ctx
    # frames of every id likewise, leaving out the corrupted-id frames the link passes on as UNKNOWN_<id>
    assert 0 <= r.proxy_intact_out - (r.raw_in_frames - r.raw_in_unknown) <= 10 * slack, ctx
    assert r.raw_in_unknown == 0 or r.proxy_down["corrupted"] > 0, ctx

    down, up = r.proxy_down, r.proxy_up
    if name == "loss30":
        for d in (down, up):
            assert _binomial_ok(d["dropped"], d["frames_in"] - d["outage_dropped"], 0.3), ctx
    elif name == "latency500":
        assert 450 <= down["mean_delay_ms"] <= 550 and 450 <= up["mean_delay_ms"] <= 550, ctx
    elif name == "corrupt1e-3":
        assert down["corrupted"] > 20 and up["corrupted"] > 0, ctx
        assert r.raw_in_frames < down["frames_out"], ctx  # corrupted copies never reached the log
    elif name == "outage5s":
        assert down["outage_dropped"] > 0 and up["outage_dropped"] > 0, ctx
        # detected mid-mission (3 s without heartbeat), commanding suspended and resumed
        assert len(r.link_lost_at_s) == 1 and 5.0 < r.link_lost_at_s[0] < DURATION_S - 5.0, ctx
        assert r.events.get("commanding_suspended") == 1 and r.events.get("commanding_resumed") == 1, ctx
        assert r.events.get("link_restored") == 1, ctx


# Regression: at --speedup K a command's ACK timeout must stay in wall time (a 500 ms link at K=4
# once made every COMMAND_ACK "late"); session.run_mission scales the vehicle's command timeouts by K.


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_latency_500ms_at_speedup_4_still_flies(workdir: Path) -> None:
    r = fm.run_profile(fm.Profile("latency500-k4", ("--latency", "500"), 4.0, "500 ms both ways at K=4"), workdir,
                       duration_s=40.0, seed=3)
    assert r.returncode == 0 and r.exceptions == 0, f"{r.end_reason!r}\n{r.stderr_tail[-600:]}"
    assert r.completed
