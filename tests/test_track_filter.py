"""The hand-written track filter against filterpy's KalmanFilter (the reference), on recorded fixes.

The fixes are the GPS_RAW_INT readings of a real ArduPilot Rover (motorboat frame) SITL session in
tests/data (5 Hz, each reading sent twice: the repeats are dropped, as the controller does).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from tvpomdp_hil.evidence import CourseEvidence, EvidenceConfig, TrackFilter
from tvpomdp_hil.geodesy import GeoOrigin
from tvpomdp_hil.mav.dialect import new_parser
from tvpomdp_hil.mcaplog.reader import LogReader

SESSION = Path(__file__).parent / "data" / "ardurover-motorboat-session.mavlink-in.mcap"
ORDER = [0, 2, 1, 3]  # filterpy's block layout (e, ve, n, vn) → (e, n, ve, vn)


def recorded_fixes() -> list[tuple[float, float, float]]:
    """(t s, east m, north m) of the session's distinct 3D fixes, about the first one."""
    mav = new_parser()
    seen: set[int] = set()
    raw = []
    for rec in LogReader(SESSION, topics=["/mavlink/in"]).records():
        for m in mav.parse_buffer(bytes(rec.data)) or []:
            if m.get_type() == "GPS_RAW_INT" and m.fix_type >= 3 and m.time_usec not in seen:
                seen.add(m.time_usec)
                raw.append((m.time_usec / 1e6, m.lat / 1e7, m.lon / 1e7))
    origin = GeoOrigin(raw[0][1], raw[0][2])
    return [(t, *origin.to_enu(lat, lon)[:2]) for t, lat, lon in raw]


def reference_filter(e: float, n: float, c: EvidenceConfig) -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.array([e, 0.0, n, 0.0])
    kf.P = np.diag([c.gps_sigma_m**2, c.max_speed_mps**2, c.gps_sigma_m**2, c.max_speed_mps**2])
    kf.H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    kf.R = np.eye(2) * c.gps_sigma_m**2
    return kf


def reference_predict(kf: KalmanFilter, dt: float, accel_var: float) -> None:
    kf.F = np.array([[1.0, dt, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, dt], [0.0, 0.0, 0.0, 1.0]])
    kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=accel_var, block_size=2)
    kf.predict()


@pytest.fixture(scope="module")
def fixes() -> list[tuple[float, float, float]]:
    out = recorded_fixes()
    assert len(out) > 300 and out[-1][0] - out[0][0] > 60.0  # the session's 76 s at 5 Hz
    moved = np.hypot(out[-1][1] - out[0][1], out[-1][2] - out[0][2])
    assert moved > 20.0  # the boat travels, so the velocity states are exercised
    return out


@pytest.mark.parametrize("accel_sigma", [0.5, 0.05])
def test_track_filter_matches_filterpy_on_recorded_fixes(fixes: list, accel_sigma: float) -> None:
    c = EvidenceConfig(gps_sigma_m=1.5, max_speed_mps=3.0, accel_sigma_mps2=accel_sigma)
    t0, e0, n0 = fixes[0]
    ref = reference_filter(e0, n0, c)
    mine = TrackFilter(e0, n0, c.gps_sigma_m**2, c.max_speed_mps**2, c.gps_sigma_m**2, accel_sigma**2)
    t_prev = t0
    for t, e, n in fixes[1:]:
        reference_predict(ref, t - t_prev, accel_sigma**2)
        ref.update(np.array([e, n]))
        mine.predict(t - t_prev)
        mine.update(e, n)
        t_prev = t
        x = np.array([mine.e, mine.ve, mine.n, mine.vn])
        np.testing.assert_allclose(x, ref.x, rtol=1e-9, atol=1e-9)
        _, _, _, _, cov = mine.state_at(0.0)
        np.testing.assert_allclose(cov, ref.P[np.ix_(ORDER, ORDER)], rtol=1e-9, atol=1e-12)
    assert abs(ref.x[1]) + abs(ref.x[3]) > 0.5  # a moving track, not a filter at rest


def test_noise_is_filterpys_q_to_the_bit() -> None:
    f = TrackFilter(0.0, 0.0, 1.0, 1.0, 1.0, 0.25)
    for dt in (0.1, 0.2, 0.0999999, 1.7):
        q = Q_discrete_white_noise(dim=2, dt=dt, var=0.25)
        assert f._noise(dt) == (q[0, 0], q[0, 1], q[1, 1])


def test_course_evidence_estimate_is_filterpys_prediction(fixes: list) -> None:
    """CourseEvidence's estimate, also predicted ahead without a state change, on the reference's numbers."""
    c = EvidenceConfig(gps_sigma_m=1.5, max_speed_mps=3.0)
    ev = CourseEvidence(c)
    t0, e0, n0 = fixes[0]
    ref = reference_filter(e0, n0, c)
    t_prev = None
    for t, e, n in fixes:
        assert ev.add_fix(t, e, n).accepted
        if t_prev is not None:
            reference_predict(ref, t - t_prev, c.accel_sigma_mps2**2)
            ref.update(np.array([e, n]))
        t_prev = t
    for ahead in (0.0, 0.35, 2.0):
        est = ev.estimate(t_prev + ahead)
        assert est is not None and est.t_s == t_prev + ahead
        f = np.array([[1.0, ahead, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, ahead], [0, 0, 0, 1.0]])
        q = Q_discrete_white_noise(dim=2, dt=ahead, var=c.accel_sigma_mps2**2, block_size=2)
        x, p = f @ ref.x, f @ ref.P @ f.T + (q if ahead > 0 else 0.0)
        got = [est.east_m, est.v_east_mps, est.north_m, est.v_north_mps]
        np.testing.assert_allclose(got, x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(est.covariance, p[np.ix_(ORDER, ORDER)], rtol=1e-9, atol=1e-12)
    again = ev.estimate(t_prev)
    assert again is not None and again.east_m == pytest.approx(ref.x[0], abs=1e-9)  # no state change
