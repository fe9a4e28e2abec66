"""The pure-model rollout: determinism, outcome frequencies, calibration of the evidence."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tvpomdp_hil.evidence import EvidenceConfig, nominal_posterior
from tvpomdp_hil.profiles import load_profile
from tvpomdp_hil.rollout import Rollout, default_steps, rollout, step_information
from tvpomdp_hil.scenarios import load_scenario
from tvpomdp_hil.schedules import Piece, Schedule

DEG = math.pi / 180.0


def constant(value: float) -> Schedule:
    return Schedule((Piece("constant", 0.0, 1e6, {"value": value}),), 1.0)


@pytest.fixture(scope="module")
def usv():
    return load_profile("usv"), load_scenario("usv-s2")


def _many(profile, schedule, mission, seeds: int, **kw) -> list[Rollout]:
    return [rollout(profile, schedule, mission, np.random.default_rng(s), **kw) for s in range(seeds)]


def test_same_seed_gives_identical_arrays(usv) -> None:
    profile, sc = usv
    a = rollout(profile, sc.schedule, sc.mission, np.random.default_rng(42), steps=12)
    b = rollout(profile, sc.schedule, sc.mission, np.random.default_rng(42), steps=12)
    c = rollout(profile, sc.schedule, sc.mission, np.random.default_rng(43), steps=12)
    for f in dataclasses.fields(Rollout):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y, equal_nan=True), f.name
            assert x.tobytes() == y.tobytes(), f.name
        else:
            assert x == y, f.name
    assert not np.array_equal(a.likelihoods, c.likelihoods)
    t, lk, z, true_t, dev, theta = a.as_tuple()
    assert t.shape == (12,) and lk.shape == (12, 2) and z.shape == true_t.shape == dev.shape == theta.shape


def test_default_steps_cover_the_schedule(usv) -> None:
    profile, sc = usv
    assert default_steps(sc.schedule, 10.0) == 70
    assert default_steps(load_scenario("rover-s2").schedule, 30.0) == 47
    r = rollout(profile, sc.schedule, sc.mission, np.random.default_rng(0), steps=5)
    assert np.allclose(r.t, [0, 10, 20, 30, 40])
    assert np.allclose(r.true_T, sc.schedule.values(r.t))


def test_deviation_frequency_matches_one_minus_t(usv) -> None:
    profile, sc = usv
    runs = _many(profile, constant(0.7), sc.mission, 12, steps=60)
    dev = np.concatenate([r.deviated for r in runs])
    n = dev.size
    assert abs(dev.mean() - 0.3) < 4 * math.sqrt(0.3 * 0.7 / n)
    theta = np.concatenate([r.theta for r in runs])
    assert np.all(theta[~dev] == 0.0)
    assert np.all(np.abs(theta) <= profile.disturbance.clip_rad + 1e-12)
    # the clip puts about Φ(-1) ≈ 15.9 % of the deviations on each bound
    at_clip = np.mean(np.isclose(np.abs(theta[dev]), profile.disturbance.clip_rad))
    assert abs(at_clip - 0.317) < 4 * math.sqrt(0.317 * 0.683 / dev.sum())


def test_deviation_frequency_follows_a_drifting_schedule(usv) -> None:
    profile, sc = usv  # T = 1 - t/700 s
    runs = _many(profile, sc.schedule, sc.mission, 12)
    dev = np.stack([r.deviated for r in runs]).astype(float)
    true_t = runs[0].true_T
    for lo in range(0, 70, 14):  # five bins of 14 steps
        sl = slice(lo, lo + 14)
        want = 1.0 - true_t[sl].mean()
        got = dev[:, sl].mean()
        assert abs(got - want) < 4 * math.sqrt(max(want * (1 - want), 0.02) / dev[:, sl].size) + 0.01


def test_evidence_is_calibrated(usv) -> None:
    """With the true T as prior, the mean posterior P(nominal) in each bin matches the nominal frequency."""
    profile, sc = usv
    runs = _many(profile, constant(0.5), sc.mission, 24, steps=60, course_offsets_rad=np.arange(-30, 31, 10) * DEG)
    lk = np.vstack([r.likelihoods[r.usable] for r in runs])
    nominal = ~np.concatenate([r.deviated[r.usable] for r in runs])
    post = nominal_posterior(lk, 0.5)
    edges = np.array([0.0, 0.1, 0.3, 0.7, 0.9, 1.0])
    idx = np.clip(np.digitize(post, edges) - 1, 0, len(edges) - 2)
    for b in range(len(edges) - 1):
        m = idx == b
        if m.sum() < 30:
            continue
        p = post[m].mean()
        freq = nominal[m].mean()
        assert abs(freq - p) < 4 * math.sqrt(max(p * (1 - p), 0.01) / m.sum()) + 0.02, (b, m.sum(), p, freq)
    # overall: mean posterior = nominal frequency (a proper score)
    assert abs(post.mean() - nominal.mean()) < 0.03


def test_residuals_are_normalised_with_turns() -> None:
    """Course offsets up to ±60° make turns of up to 120°: the fit must leave the transient out."""
    profile, sc = load_profile("usv"), load_scenario("usv-s1")
    offsets = np.arange(-60, 61, 30) * DEG
    runs = _many(profile, constant(0.5), sc.mission, 8, steps=40, course_offsets_rad=offsets)
    u = np.concatenate([r.usable for r in runs])
    res = np.concatenate([(r.residual - r.theta)[r.usable] / r.sigma[r.usable] for r in runs])
    assert u.mean() > 0.8  # a turn of 120° leaves ~2 s of a 10 s step: too short a fit, rejected
    reasons = {why.split(" ")[0] for r in runs for why in r.reasons if why}
    assert reasons <= {"fitted", "6", "7", "8", "9"}, reasons
    assert res.std() == pytest.approx(1.0, abs=0.1)
    assert abs(res.mean()) < 0.15
    # with the transient in the fit (an infinitely fast turn assumed) the residuals blow up
    cfg = EvidenceConfig.from_profile(profile, heading_gain_per_s=None, yaw_rate_max_rad_s=1e9, settle_margin_s=0.0)
    bad = _many(profile, constant(0.5), sc.mission, 4, steps=40, course_offsets_rad=offsets, evidence_config=cfg)
    res_bad = np.concatenate([(r.residual - r.theta)[r.usable] / r.sigma[r.usable] for r in bad])
    assert np.nanstd(res_bad) > 2.0


def test_heading_response_is_the_p_loop_solution() -> None:
    from tvpomdp_hil.rollout import heading_response

    w = 30 * DEG
    t = np.arange(0, 8.0, 0.001)
    exact = heading_response(0.0, 90 * DEG, t, w, 1.0)
    psi, euler = 0.0, []  # fine Euler integration of psi' = clip(k e, ±w)
    for _ in t:
        euler.append(psi)
        psi += 0.001 * float(np.clip(1.0 * (90 * DEG - psi), -w, w))
    assert np.max(np.abs(exact - np.array(euler))) < 1e-3
    assert heading_response(0.0, -20 * DEG, np.array([0.0]), w, None)[0] == pytest.approx(0.0)
    assert heading_response(0.0, -20 * DEG, np.array([1.0]), w, None)[0] == pytest.approx(-20 * DEG)


def test_zero_thrust_steps_carry_no_evidence(usv) -> None:
    profile, sc = usv
    r = rollout(profile, constant(0.5), sc.mission, np.random.default_rng(1), steps=4, speed_mps=0.0)
    assert not r.usable.any()
    assert all("commanded speed" in why for why in r.reasons)
    assert np.all(r.z == 0.5) and np.all(r.likelihoods == 1.0)


@pytest.mark.parametrize("track_filter", [False, True])
def test_vehicle_follows_the_mission(usv, track_filter: bool) -> None:
    profile, sc = usv
    r = rollout(profile, constant(1.0), sc.mission, np.random.default_rng(0), steps=60, track_filter=track_filter)
    # 600 s at up to 2.5 m/s along a track of 1510 m: well along it and close to it
    assert r.final_position[0] > 1300.0
    assert abs(r.final_position[1] - 20 * math.sin(2 * math.pi * r.final_position[0] / 400.0)) < 10.0


def test_bad_arguments(usv) -> None:
    profile, sc = usv
    with pytest.raises(ValueError, match="steps"):
        rollout(profile, sc.schedule, sc.mission, np.random.default_rng(0), steps=0)
    with pytest.raises(ValueError, match="speed"):
        rollout(profile, sc.schedule, sc.mission, np.random.default_rng(0), steps=2, speed_mps=-1.0)


def test_step_information_limits() -> None:
    perfect = np.array([[1.0, 0.0], [0.0, 1.0]])  # outcome seen directly
    assert step_information(perfect) == pytest.approx(1.0)
    assert step_information(np.ones((4, 2))) == 0.0
    seen = np.array([[1.0, 0.0]] * 3 + [[0.0, 1.0]] * 7)  # outcomes in proportion at T = 0.3
    assert step_information(seen, np.full(10, 0.3)) == pytest.approx(1.0)
    assert math.isnan(step_information(perfect, np.array([0.0, 1.0])))


def _physics_row(profile, mission, speed: float, step_s: float, seeds: int, steps: int) -> tuple[float, float, float]:
    runs = _many(profile, constant(0.5), mission, seeds, steps=steps, step_s=step_s, speed_mps=speed)
    lk = np.vstack([r.likelihoods[r.usable] for r in runs])
    sig = np.concatenate([r.sigma[r.usable] for r in runs])
    res = np.concatenate([(r.residual - r.theta)[r.usable] for r in runs])
    return float(np.median(sig)), float(np.std(res)), step_information(lk)


@pytest.mark.slow
def test_physics_report() -> None:
    """σ_χ and information per step for the paper's vehicles (run with -s to see the table)."""
    usv_p, usv_m = load_profile("usv"), load_scenario("usv-s1").mission
    rov_p, rov_m = load_profile("turtlebot"), load_scenario("rover-s1").mission
    rows = [("usv", v, 10.0, *_physics_row(usv_p, usv_m, v, 10.0, 20, 40)) for v in sorted(set(usv_p.speeds)) if v > 0]
    rows += [("turtlebot", 0.22, L, *_physics_row(rov_p, rov_m, 0.22, L, 20, 20)) for L in (30.0, 60.0)]
    print("\nvehicle    speed  step   sigma_chi(reported/empirical)  eta")
    for name, v, step, s_rep, s_emp, eta in rows:
        print(f"{name:<10} {v:5.2f} {step:5.0f}s  {math.degrees(s_rep):6.2f} / {math.degrees(s_emp):6.2f} deg   {eta:.3f}")
        assert s_emp == pytest.approx(s_rep, rel=0.15)
    etas = [r[5] for r in rows if r[0] == "usv"]
    assert etas == sorted(etas)  # faster → more information per step
    assert rows[-1][5] > 1.5 * rows[-2][5]  # the rover gains from a 60 s step
