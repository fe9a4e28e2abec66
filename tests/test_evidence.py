"""GPS fixes → per-step evidence: likelihood integrals, course std, fix and step rejection."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from tvpomdp_hil.evidence import (
    CourseEvidence,
    EvidenceConfig,
    clipped_gaussian_mass,
    course_likelihoods,
    heading_settle_time_s,
    nominal_posterior,
    wrap_angle,
)

DEG = math.pi / 180.0


def _drive(ev: CourseEvidence, rng: np.random.Generator, t0: float, seconds: float, speed: float,
           course: float, start: tuple[float, float] = (0.0, 0.0), sigma: float = 1.5,
           rate: float = 10.0) -> tuple[float, float]:
    """Straight run at constant speed and course from ``start``; return the end position."""
    n = int(round(seconds * rate))
    e, nn = start
    for i in range(1, n + 1):
        t = t0 + i / rate
        e1 = start[0] + speed * math.cos(course) * i / rate
        n1 = start[1] + speed * math.sin(course) * i / rate
        ev.add_fix(t, e1 + rng.normal(0.0, sigma), n1 + rng.normal(0.0, sigma))
        e, nn = e1, n1
    return e, nn


# -- likelihoods ----------------------------------------------------------------------------------


def _clipped_mc(delta: float, s: float, sd: float, c: float, rng: np.random.Generator, n: int) -> float:
    theta = np.clip(rng.normal(0.0, sd, n), -c, c)
    return float(np.mean(np.exp(-0.5 * ((delta - theta) / s) ** 2) / (s * math.sqrt(2 * math.pi))))


@pytest.mark.parametrize("delta_deg", [-14.0, -10.0, -3.0, 0.0, 2.5, 9.0, 12.0])
@pytest.mark.parametrize("s_deg, sd_deg", [(1.3, 10.0), (2.6, 5.0), (6.0, 10.0)])
def test_deviation_likelihood_matches_monte_carlo(delta_deg: float, s_deg: float, sd_deg: float) -> None:
    rng = np.random.default_rng(7)
    d, s, sd, c = delta_deg * DEG, s_deg * DEG, sd_deg * DEG, 10 * DEG
    _, l_dev = course_likelihoods(d, s, sd, c)
    mc = _clipped_mc(d, s, sd, c, rng, 400_000)
    assert l_dev == pytest.approx(mc, rel=0.02, abs=1e-3)


@pytest.mark.parametrize("kind", ["clipped", "truncated"])
@pytest.mark.parametrize("delta_deg", [-11.0, -4.0, 0.0, 6.0, 10.0])
def test_deviation_likelihood_matches_quadrature(kind: str, delta_deg: float) -> None:
    d, s, sd, c = delta_deg * DEG, 1.8 * DEG, 10 * DEG, 10 * DEG

    def n(x: float, sdev: float) -> float:
        return math.exp(-0.5 * (x / sdev) ** 2) / (sdev * math.sqrt(2 * math.pi))

    cont, _ = quad(lambda th: n(d - th, s) * n(th, sd), -c, c, points=[d], epsabs=1e-12)
    mass = clipped_gaussian_mass(sd, c)
    want = cont + mass * (n(d - c, s) + n(d + c, s)) if kind == "clipped" else cont / (1 - 2 * mass)
    assert course_likelihoods(d, s, sd, c, kind)[1] == pytest.approx(want, rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    s=st.floats(0.2 * DEG, 8 * DEG),
    sd=st.floats(1 * DEG, 20 * DEG),
    c=st.floats(2 * DEG, 20 * DEG),
    kind=st.sampled_from(["clipped", "truncated"]),
)
def test_likelihoods_are_densities_in_the_residual(s: float, sd: float, c: float, kind: str) -> None:
    lim = c + 12 * s
    for which in (0, 1):
        total, _ = quad(lambda d, w=which: course_likelihoods(d, s, sd, c, kind)[w], -lim, lim, limit=200,
                        points=[-c, 0.0, c])
        assert total == pytest.approx(1.0, abs=1e-6)


def test_likelihood_symmetry_and_bad_args() -> None:
    a = course_likelihoods(3 * DEG, 2 * DEG, 10 * DEG, 10 * DEG)
    b = course_likelihoods(-3 * DEG, 2 * DEG, 10 * DEG, 10 * DEG)
    assert a == pytest.approx(b)
    with pytest.raises(ValueError, match="sigma"):
        course_likelihoods(0.0, 0.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="kind"):
        course_likelihoods(0.0, 0.1, 0.1, 0.1, kind="folded")


def test_nominal_posterior_and_wrap() -> None:
    lk = np.array([[2.0, 1.0], [1.0, 3.0]])
    assert nominal_posterior(lk, 0.5) == pytest.approx([2 / 3, 0.25])
    assert nominal_posterior(lk, 0.8)[0] == pytest.approx(0.8 * 2 / (0.8 * 2 + 0.2))
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-0.1) == pytest.approx(-0.1)


# -- course std -----------------------------------------------------------------------------------


@pytest.mark.parametrize("speed, seconds", [(2.5, 10.0), (0.22, 30.0)])
def test_course_std_matches_analytic_and_empirical_spread(speed: float, seconds: float) -> None:
    rng = np.random.default_rng(11)
    cfg = EvidenceConfig(max_speed_mps=max(speed, 0.5), settle_margin_s=0.0)
    residuals, sigmas = [], []
    reps = 300
    for _ in range(reps):
        ev = CourseEvidence(cfg, track_filter=False)
        ev.start_step(0.0, 0.4, speed)
        _drive(ev, rng, 0.0, seconds, speed, 0.4)
        se = ev.finish_step(seconds)
        assert se.usable, se.reason
        residuals.append(se.residual_rad)
        sigmas.append(se.sigma_rad)
    n = int(seconds * 10)
    # σ_v² = σ²/Σ(t−t̄)² with Σ(t−t̄)² = dt² n (n²−1)/12 for n fixes dt apart; σ_χ = σ_v/|v|
    analytic = 1.5 / math.sqrt(0.01 * n * (n * n - 1) / 12.0) / speed
    assert np.median(sigmas) == pytest.approx(analytic, rel=0.05)
    assert np.std(residuals) == pytest.approx(np.mean(sigmas), rel=0.12)  # ~3 standard errors at 300
    assert abs(np.mean(residuals)) < 4 * np.mean(sigmas) / math.sqrt(reps)


def test_turn_transient_is_left_out_of_the_fit() -> None:
    cfg = EvidenceConfig(yaw_rate_max_rad_s=30 * DEG, settle_margin_s=0.5, heading_gain_per_s=None)
    ev = CourseEvidence(cfg)
    rng = np.random.default_rng(2)
    ev.start_step(0.0, 0.0, 2.0)
    end = _drive(ev, rng, 0.0, 10.0, 2.0, 0.0)
    first = ev.finish_step(10.0)
    assert first.n_fixes == 96  # no previous command, moving from rest: margin only (t >= 0.5 s)
    assert ev.settle_time_s(90 * DEG) == pytest.approx(3.5)
    ev.start_step(10.0, 90 * DEG, 2.0)
    _drive(ev, rng, 10.0, 10.0, 2.0, 90 * DEG, start=end)
    second = ev.finish_step(20.0)
    assert second.n_fixes == 66  # t >= 10 + 90°/(30°/s) + 0.5 s = 13.5 s
    assert second.fit_span_s == pytest.approx(6.5)


def test_settle_time_of_a_heading_p_loop() -> None:
    w, tol = 30 * DEG, 0.5 * DEG
    # saturated from 90 deg down to the knee w/k = 30 deg (2 s), then e^{-t}: ln(30/0.5) s
    assert heading_settle_time_s(90 * DEG, w, 1.0, tol) == pytest.approx(2.0 + math.log(60.0))
    assert heading_settle_time_s(-6 * DEG, w, 1.0, tol) == pytest.approx(math.log(12.0))
    assert heading_settle_time_s(0.2 * DEG, w, 1.0, tol) == 0.0
    assert heading_settle_time_s(90 * DEG, w, None, tol) == pytest.approx(3.0)
    ev = CourseEvidence(EvidenceConfig(yaw_rate_max_rad_s=w, heading_gain_per_s=2.0, settle_margin_s=0.25))
    ev.start_step(0.0, 0.0, 1.0)
    assert ev.settle_time_s(40 * DEG) == pytest.approx(25 / 30 + math.log(15 / 3) / 2.0 + 0.25)  # ε = 3° default


# -- rejection ------------------------------------------------------------------------------------


def test_bad_fixes_are_rejected_with_reasons() -> None:
    ev = CourseEvidence(EvidenceConfig(max_speed_mps=2.5))
    assert ev.add_fix(0.0, 0.0, 0.0).accepted
    r = ev.add_fix(0.1, math.nan, 0.0)
    assert not r.accepted and r.reason == "nan"
    r = ev.add_fix(0.1, 0.1, 0.0)
    assert r.accepted
    r = ev.add_fix(0.05, 0.1, 0.0)
    assert not r.accepted and "backwards" in r.reason
    r = ev.add_fix(0.1, 0.2, 0.0)
    assert not r.accepted and "repeated" in r.reason
    r = ev.add_fix(0.2, 50.0, 0.0)
    assert not r.accepted and r.reason.startswith("jump of 49.9 m")
    assert ev.add_fix(0.3, 0.5, 0.0).accepted
    assert (ev.fixes_accepted, ev.fixes_rejected) == (3, 4)


def test_without_track_filter_the_evidence_is_the_same() -> None:
    out = []
    for track in (True, False):
        rng = np.random.default_rng(4)
        ev = CourseEvidence(track_filter=track)
        ev.start_step(0.0, 0.2, 2.0)
        _drive(ev, rng, 0.0, 10.0, 2.0, 0.25)
        out.append(ev.finish_step(10.0))
        assert (ev.estimate() is None) != track
    assert out[0].usable and np.array_equal(out[0].likelihood, out[1].likelihood)
    assert (out[0].z, out[0].n_fixes, out[0].residual_rad) == (out[1].z, out[1].n_fixes, out[1].residual_rad)


def test_filter_restarts_after_a_relocation() -> None:
    ev = CourseEvidence(EvidenceConfig(max_speed_mps=1.0, reacquire_after=5))
    ev.add_fix(0.0, 0.0, 0.0)
    results = [ev.add_fix(0.1 * (i + 1), 500.0, 0.0) for i in range(7)]
    assert [r.accepted for r in results] == [False] * 5 + [True, True]
    est = ev.estimate()
    assert est is not None and est.east_m == pytest.approx(500.0, abs=1.0)


def test_filtered_track_follows_the_vehicle() -> None:
    rng = np.random.default_rng(5)
    ev = CourseEvidence()
    assert ev.estimate() is None and not ev.step_open
    ev.start_step(0.0, 30 * DEG, 2.0)
    assert ev.step_open
    _drive(ev, rng, 0.0, 20.0, 2.0, 30 * DEG)
    est = ev.estimate()
    assert est is not None
    assert est.east_m == pytest.approx(40 * math.cos(30 * DEG), abs=1.5)
    assert est.north_m == pytest.approx(40 * math.sin(30 * DEG), abs=1.5)
    assert est.speed_mps == pytest.approx(2.0, abs=0.3)
    assert est.course_rad == pytest.approx(30 * DEG, abs=8 * DEG)
    ahead = ev.estimate(21.0)
    assert ahead is not None and ahead.t_s == 21.0
    assert math.hypot(ahead.east_m - est.east_m, ahead.north_m - est.north_m) == pytest.approx(est.speed_mps, rel=1e-6)
    assert ahead.covariance[0, 0] > est.covariance[0, 0]


def test_steps_without_evidence_say_why() -> None:
    rng = np.random.default_rng(3)
    ev = CourseEvidence()
    ev.start_step(0.0, 0.0, 0.0)  # zero thrust
    _drive(ev, rng, 0.0, 10.0, 0.0, 0.0)
    se = ev.finish_step(10.0)
    assert not se.usable and "commanded speed" in se.reason and se.z == 0.5
    assert list(se.likelihood) == [1.0, 1.0]

    ev.start_step(10.0, 0.0, 2.0)  # commanded, but the vehicle does not move
    _drive(ev, rng, 10.0, 10.0, 0.0, 0.0)
    se = ev.finish_step(20.0)
    assert not se.usable and "too low for the GPS noise" in se.reason

    ev.start_step(20.0, 0.0, 2.0)
    for i in range(1, 6):
        ev.add_fix(20.0 + i, 2.0 * i, 0.0)
    se = ev.finish_step(30.0)
    assert not se.usable and "fixes after the turn transient" in se.reason

    ev.start_step(30.0, 0.0, 2.0)  # goes 60 deg off: outside both hypotheses
    _drive(ev, rng, 30.0, 10.0, 2.0, 60 * DEG, start=(10.0, 0.0))
    se = ev.finish_step(40.0)
    assert not se.usable and "beyond the clip" in se.reason

    with pytest.raises(RuntimeError, match="start_step"):
        ev.finish_step(50.0)
    with pytest.raises(ValueError, match="finite"):
        ev.start_step(50.0, math.nan, 1.0)


def test_deviated_step_scores_low_and_nominal_high() -> None:
    rng = np.random.default_rng(9)
    ev = CourseEvidence(EvidenceConfig(settle_margin_s=0.0))
    ev.start_step(0.0, 0.0, 2.5)
    end = _drive(ev, rng, 0.0, 10.0, 2.5, 0.0)
    nominal = ev.finish_step(10.0)
    ev.start_step(10.0, 0.0, 2.5)
    _drive(ev, rng, 10.0, 10.0, 2.5, 10 * DEG, start=end)
    deviated = ev.finish_step(20.0)
    assert nominal.usable and deviated.usable
    assert nominal.z > 0.8 and deviated.z < 0.05
    assert deviated.residual_rad == pytest.approx(10 * DEG, abs=4 * deviated.sigma_rad)
    assert deviated.likelihood[1] > deviated.likelihood[0]


def test_config_validation_and_from_profile() -> None:
    from tvpomdp_hil.profiles import load_profile

    with pytest.raises(ValueError, match="gps_sigma_m"):
        CourseEvidence(EvidenceConfig(gps_sigma_m=0.0))
    cfg = EvidenceConfig.from_profile(load_profile("turtlebot"), settle_margin_s=1.0)
    assert cfg.deviation_sigma_rad == pytest.approx(5 * DEG)
    assert cfg.max_speed_mps == pytest.approx(0.22)
    assert cfg.settle_margin_s == 1.0


def test_track_filter_is_consistent_on_its_own_motion_model() -> None:
    """On a trajectory drawn from the filter's white-acceleration model, NEES averages dim(x) = 4."""
    from filterpy.common import Q_discrete_white_noise

    rng = np.random.default_rng(21)
    dt, q = 0.1, 0.5
    qd = Q_discrete_white_noise(dim=2, dt=dt, var=q * q, block_size=2)  # order e, ve, n, vn
    chol = np.linalg.cholesky(qd + 1e-15 * np.eye(4))
    f = np.eye(4)
    f[0, 1] = f[2, 3] = dt
    nees = []
    for _ in range(40):
        ev = CourseEvidence(EvidenceConfig(accel_sigma_mps2=q, max_speed_mps=5.0))
        x = np.array([0.0, 1.0, 0.0, 0.5])
        for i in range(1, 301):
            x = f @ x + chol @ rng.normal(size=4)
            ev.add_fix(i * dt, x[0] + rng.normal(0, 1.5), x[2] + rng.normal(0, 1.5))
            if i > 100 and i % 20 == 0:
                est = ev.estimate()
                assert est is not None
                err = np.array([est.east_m - x[0], est.north_m - x[2], est.v_east_mps - x[1], est.v_north_mps - x[3]])
                nees.append(float(err @ np.linalg.solve(est.covariance, err)))
    assert np.mean(nees) == pytest.approx(4.0, rel=0.15)


def test_anchor_ties_consecutive_steps() -> None:
    rng = np.random.default_rng(13)
    free, anchored, sig_free, sig_anch = [], [], [], []
    for _ in range(120):
        ev = CourseEvidence(EvidenceConfig(max_speed_mps=0.5, heading_gain_per_s=2.0, yaw_rate_max_rad_s=2.8),
                            track_filter=False)
        pos, res, sig = (0.0, 0.0), [], []
        for k in range(3):
            ev.start_step(30.0 * k, 0.0, 0.22)
            pos = _drive(ev, rng, 30.0 * k, 30.0, 0.22, 0.0, start=pos)
            se = ev.finish_step(30.0 * (k + 1))
            res.append(se.residual_rad)
            sig.append(se.sigma_rad)
        free.append(res[0])
        anchored.append(res[1:])
        sig_free.append(sig[0])
        sig_anch.append(sig[2])
    anchored_arr = np.array(anchored)
    assert np.median(sig_anch) < 0.85 * np.median(sig_free)
    assert np.std(anchored_arr[:, 1]) == pytest.approx(np.median(sig_anch), rel=0.2)
    assert np.corrcoef(anchored_arr[:, 0], anchored_arr[:, 1])[0, 1] < -0.2
    # no anchor across a sharp turn, and none when switched off
    ev = CourseEvidence()
    ev.start_step(0.0, 0.0, 2.0)
    end = _drive(ev, rng, 0.0, 10.0, 2.0, 0.0)
    ev.finish_step(10.0)
    ev.start_step(10.0, 40 * DEG, 2.0)
    assert ev._anchor is None
    ev = CourseEvidence(EvidenceConfig(anchor=False))
    ev.start_step(0.0, 0.0, 2.0)
    _drive(ev, rng, 0.0, 10.0, 2.0, 0.0, start=end)
    ev.finish_step(10.0)
    ev.start_step(10.0, 0.0, 2.0)
    assert ev._anchor is None


@pytest.mark.slow
def test_evidence_is_calibrated_on_the_sitl(tmp_path) -> None:
    """End to end over MAVLink: the demo's per-step evidence against the SITL's true deviation."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    mcap_reader = pytest.importorskip("mcap.reader")
    log = tmp_path / "demo.mcap"
    script = Path(sys.executable).with_name("tvpomdp-hil")
    p = subprocess.run([str(script), "demo", "--scenario", "usv-s2", "--duration", "400", "--json", "--no-progress",
                        "--log", str(log)], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    steps, dev_t, dev_v = [], [], []
    with open(log, "rb") as f:
        for _, ch, msg in mcap_reader.make_reader(f).iter_messages(topics=["/estimate", "/truth/deviation"]):
            d = json.loads(msg.data)
            if ch.topic == "/estimate" and d.get("usable"):
                steps.append(d)
            elif ch.topic == "/truth/deviation":
                dev_t.append(d["t_s"])
                dev_v.append(d["deviation_deg"])
    assert len(steps) > 30
    order = np.argsort(dev_t, kind="stable")
    t_arr, v_arr = np.asarray(dev_t)[order], np.asarray(dev_v)[order]
    theta = np.array([v_arr[np.searchsorted(t_arr, s["step_start_s"] + 5.0, side="right") - 1] for s in steps])
    res = np.array([s["residual_deg"] for s in steps])
    sig = np.array([s["sigma_deg"] for s in steps])
    z = np.array([s["z"] for s in steps])
    norm = (res + theta) / sig  # the SITL's deviation is clockwise-positive, the residual ENU
    assert 0.6 < norm.std() < 1.4 and abs(norm.mean()) < 0.5
    assert z[theta == 0].mean() > z[theta != 0].mean() + 0.3
