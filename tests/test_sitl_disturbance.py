"""The paper's disturbance: deviation frequency = 1 − T_t per period (each paper scenario), angles
follow N(0, σ²) clipped to ±clip; plus one black-box check of TRUE_DEV/TRUE_PER through the wire."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest
from scipy import stats

from sitl.disturbance import DeviationSpec, DisturbanceProcess, draw_period
from sitl.testing import SitlProcess
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.scenarios import load_scenario

SCENARIOS = ["usv-s1", "usv-s2", "rover-s1", "rover-s2", "rover-s3"]
SEEDS = 250


def _spec(vehicle: str) -> DeviationSpec:
    d = load_profile(vehicle).disturbance
    return DeviationSpec(d.sigma_rad, d.clip_rad)


@pytest.mark.parametrize("name", SCENARIOS)
def test_deviation_frequency_matches_one_minus_t(name: str) -> None:
    sc = load_scenario(name)
    spec = _spec(sc.vehicle)
    period = sc.disturbance_period_s
    assert period is not None
    n_periods = int(sc.duration_s // period)
    t_k = sc.schedule.values(np.arange(n_periods) * period)
    dev = np.zeros((SEEDS, n_periods), dtype=bool)
    for seed in range(SEEDS):
        proc = DisturbanceProcess(seed, sc.schedule, period, spec)
        for k in range(n_periods):
            d = proc.at(k * period + 0.5 * period)
            assert d.index == k and d.true_t == pytest.approx(t_k[k])
            dev[seed, k] = d.deviated
    # per period (same T across seeds): a binomial bound, Bonferroni over the periods
    counts = dev.sum(axis=0)
    p = 1.0 - t_k
    alpha = 1e-3 / n_periods
    lo = stats.binom.ppf(alpha / 2, SEEDS, p)
    hi = stats.binom.isf(alpha / 2, SEEDS, p)
    bad = np.nonzero((counts < lo) | (counts > hi))[0]
    assert bad.size == 0, f"periods {bad.tolist()} outside the binomial bound"
    # pooled: total deviations against sum of (1 - T_k), normal approximation
    mean = SEEDS * p.sum()
    var = SEEDS * (p * (1 - p)).sum()
    assert abs(dev.sum() - mean) < 4.0 * math.sqrt(var) + 1.0


@pytest.mark.parametrize("vehicle", ["usv", "turtlebot"])
def test_deviation_angles_follow_the_clipped_gaussian(vehicle: str) -> None:
    spec = _spec(vehicle)
    thetas = np.array([draw_period(s, k, 10.0, 0.0, spec).theta_rad for s in range(40) for k in range(500)])
    assert np.all(thetas != 0.0) and np.all(np.abs(thetas) <= spec.clip_rad + 1e-15)
    c = spec.clip_rad / spec.sigma_rad
    at_clip = np.mean(np.abs(thetas) >= spec.clip_rad - 1e-12)
    expect = 2.0 * stats.norm.sf(c)
    n = thetas.size
    assert abs(at_clip - expect) < 5.0 * math.sqrt(expect * (1 - expect) / n) + 1e-4
    inner = thetas[np.abs(thetas) < spec.clip_rad - 1e-12] / spec.sigma_rad
    ks = stats.kstest(inner, stats.truncnorm(-c, c).cdf)
    assert ks.pvalue > 1e-3
    assert abs(np.mean(thetas)) < 5.0 * np.std(thetas) / math.sqrt(n)


def test_draws_are_pure_and_independent_of_other_periods() -> None:
    spec = DeviationSpec(math.radians(10), math.radians(10))
    a = [draw_period(7, k, 10.0, 0.6, spec) for k in range(50)]
    b = [draw_period(7, k, 10.0, 0.6, spec) for k in reversed(range(50))][::-1]
    assert a == b
    # changing T of one period changes nothing else; T = 1 never deviates, T = 0 always does
    c = [draw_period(7, k, 10.0, 0.6 if k != 10 else 1.0, spec) for k in range(50)]
    assert [x.theta_rad for i, x in enumerate(a) if i != 10] == [x.theta_rad for i, x in enumerate(c) if i != 10]
    assert not c[10].deviated
    assert all(draw_period(3, k, 1.0, 0.0, spec).deviated for k in range(200))


def _truth_through_the_wire(seed: int, n_periods: int) -> dict[int, float]:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    args = ["--vehicle", "usv", "--scenario", "usv-s1", "--seed", str(seed), "--speedup", "0", "--true-t", "0.5",
            "--param", "SIM_DIST_PERIOD=1", "--max-wall-s", "60"]
    out: dict[int, float] = {}
    with SitlProcess(args) as s:
        m = mavutil.mavlink_connection(s.tcp_url, source_system=255, source_component=190, dialect="ardupilotmega")
        try:
            t0 = time.monotonic()
            armed = False
            last_dev: float | None = None
            while len(out) < n_periods and time.monotonic() - t0 < 50:
                msg = m.recv_match(blocking=True, timeout=0.2)
                if msg is None:
                    continue
                typ = msg.get_type()
                if typ == "SYS_STATUS" and not armed and msg.onboard_control_sensors_health & (1 << 28):
                    m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                    armed = True
                elif typ == "NAMED_VALUE_FLOAT":
                    if msg.name == "TRUE_DEV":
                        last_dev = msg.value
                    elif msg.name == "TRUE_PER" and msg.value >= 0 and last_dev is not None:
                        out[int(msg.value)] = last_dev
        finally:
            m.close()
    return out


@pytest.mark.timeout(90)
def test_true_dev_on_the_wire_matches_the_model() -> None:
    """TRUE_DEV per TRUE_PER from a SITL running flat out equals the pure model's draw for that period,
    and over ~300 periods the deviated fraction matches 1 − T = 0.5."""
    seed, n = 11, 300
    got = _truth_through_the_wire(seed, n)
    assert len(got) >= n
    spec = _spec("usv")
    for k, dev_deg in got.items():
        want = math.degrees(draw_period(seed, k, 1.0, 0.5, spec).theta_rad)
        assert dev_deg == pytest.approx(want, abs=1e-4), k
        assert abs(dev_deg) <= 10.0 + 1e-4
    frac = np.mean([v != 0.0 for v in got.values()])
    lo, hi = stats.binom.ppf(5e-4, len(got), 0.5) / len(got), stats.binom.isf(5e-4, len(got), 0.5) / len(got)
    assert lo <= frac <= hi
