"""What MPSE observes: GPS fixes turned into one piece of evidence about ``T_t`` per decision step.

The disturbance
    In every decision step the vehicle draws one outcome: *nominal* with probability ``T_t``, or
    *deviated*, in which case its course over ground is rotated by ``θ ~ N(0, σ_d²)`` clipped to
    ``±clip`` (the clip puts point masses of ``Φ(-clip/σ_d)`` at each bound). The heading is not
    rotated, so a compass says nothing; only the GPS track does.

The evidence of a step
    1. *Track filter.* Every fix goes through a constant-velocity Kalman filter
       (:class:`TrackFilter`: state east, north, v_east, v_north; measurement = fix with ``R = σ² I``;
       ``Q`` from a white-acceleration model, as filterpy's ``Q_discrete_white_noise``). It gives
       the controller its filtered position and velocity, and it gates fixes (NaN, time going backwards, a jump no vehicle of this top speed
       could make). Its velocity is *not* used as the evidence: to follow speed changes and turns it
       must forget, and a filter that forgets resolves the course worse than a fit of the whole
       step. Measured on straight runs: USV 2.5 m/s, 10 s, acceleration noise 0.5 m/s²: 2.7° from
       the filter against 1.25° from the step fit; rover 0.22 m/s, 30 s: 5.3° even at 0.05 m/s²
       (which cannot follow a turn) against 2.6°. A filter with less forgetting reaches below the
       step fit only by carrying the previous step's course into this one, which mixes outcomes.
    2. *Step fit.* The course over ground ``χ`` of the step is the direction of a least-squares
       straight-line fit ``p(t) = p₀ + v t`` of the step's accepted fixes (running sums, O(1) per
       fix). Fixes of the turn transient are left out. The autopilot's heading loop is modelled as
       ArduPilot's: turn rate ``= clip(k·e, ±yaw_rate_max)`` for a heading error ``e`` (gain ``k``
       1/s, ``ATC_STR_ANG_P``-like). After a course change ``Δ`` the error falls linearly at
       ``yaw_rate_max`` down to ``yaw_rate_max/k``, then decays as ``e^{−k t}``; the fit starts once
       it is below ``heading_tolerance`` ``ε``, plus ``settle_margin`` for the rate lag:
       ``t_settle = max(0, |Δ| − ω/k)/ω + ln(max(1, min(|Δ|, ω/k)/ε))/k + margin``. The error left
       at the start of a fit of length ``L`` bends the course by only ``≈ 6 ε/(k L)²`` (the tail's
       lateral offset ``v ε/k`` sits at the start of the window), so ``ε = 3°`` costs 0.3° of bias
       for the USV while keeping most fixes: on mission-following USV rollouts ``ε`` = 0.5°, 3°, 5°
       leave 75, 90, 93 fixes per step and information ``η`` = 0.51, 0.60, 0.61, all calibrated
       (normalised residual spread 1.00 ± 0.01). With course offsets of up to ±90° and the transient
       kept in, the normalised residuals of the USV spread 5 times wider than they should.
       Speed changes (thrust lag) move the fixes along the line only and do not bias the
       direction. *Anchor:* the track is continuous, so the line of a step starts where the line of
       the previous step ended; that end point (its variance from the previous fit, inflated by
       ``(v·t_settle·sin Δ)²`` for the curve of the turn) enters the fit as a prior on the line's
       start, unless the course turned by more than 30°. This cuts ``σ_χ`` by a quarter (rover
       2.66° → 2.03°, information per step 0.18 → 0.27; USV 1.39° → 1.08°) and, on the bench,
       the rover's MAE by 0.01–0.03 for every estimator (USV unchanged). The price: consecutive
       course errors share the boundary point, so they are anticorrelated (lag-1 correlation −0.5
       for the rover, −0.3 for the USV); each step's likelihood stays calibrated, and the product
       over steps is a composite likelihood (the anchor ignores what the previous outcome says
       about the previous line). ``anchor=False`` gives independent steps. With fixes of white noise ``σ`` at times ``t_k``, ``var(v_e) = var(v_n) = σ_v² = σ² / Σ(t_k − t̄)²``; the cross-track part of that error
       turns the course, so ``σ_χ = sqrt((σ_v/|v|)² + σ_c²)`` (``σ_c`` an optional course-keeping
       noise of the autopilot, 0 in the pure model). For ``n`` fixes evenly over ``L`` seconds,
       ``σ_χ ≈ σ √(12/n) / (|v| L)``: 1.3° for the USV at 2.5 m/s over 10 s, 2.6° for the rover at
       0.22 m/s over 30 s (measured figures and the information per step: :mod:`tvpomdp_hil.rollout`).
    3. *Residual.* ``δ = wrap(χ − χ_cmd)`` against the course commanded for the step.
    4. *Likelihoods.* ``ℓ_nom = N(δ; 0, σ_χ²)`` and ``ℓ_dev = ∫ N(δ; θ, σ_χ²) p(θ) dθ`` over the
       clipped (or, optionally, truncated) Gaussian, in closed form: the Gaussian part is a product
       of normals, ``N(δ; 0, σ_χ²+σ_d²)·[Φ((c−μ)/τ) − Φ((−c−μ)/τ)]`` with ``μ = δσ_d²/(σ_χ²+σ_d²)``,
       ``τ² = σ_χ²σ_d²/(σ_χ²+σ_d²)``; each clip mass adds ``Φ(−c/σ_d)·N(δ; ±c, σ_χ²)``.
    5. *Observation.* ``z = ℓ_nom/(ℓ_nom + ℓ_dev)``, the nominal-evidence score in ``[0, 1]``: the
       posterior probability that the step was nominal under an even prior. The posterior under a
       prior ``T`` is ``T ℓ_nom / (T ℓ_nom + (1−T) ℓ_dev)`` (:func:`nominal_posterior`; on rollouts
       it is calibrated: its mean in each bin matches the nominal frequency). The estimators take
       the pair ``ℓ`` and turn it into expected outcome counts under their current estimate (the
       EM step); MPSE's autocorrelation and deviation scores use the series of ``z``.

A step carries no evidence (``usable = False``, the estimators skip it) when it has too few fixes
after the transient, when the commanded or fitted speed is too low for the noise (a USV at zero
thrust), when the fit is not finite, or when the residual lies beyond ``clip + outlier_sigmas·σ_χ``
(impossible under both hypotheses: the model does not describe that step, so it must not count as a
deviation); ``reason`` says which.

Assumptions, and what to change when they fail
    The course commanded at the start of a step is held for the whole step (an action of the
    TV-POMDP); a controller that re-plans the course mid-step must close the step and open a new
    one. GPS errors are taken as white; a real receiver's errors are correlated over seconds, which
    makes ``σ_χ`` optimistic: set ``course_noise_rad`` (and, for the track filter, ``gps_sigma_m``)
    from a recorded static log. The receiver's Doppler velocity is not used (the SITL's is as noisy
    as differencing fixes 1 s apart). The residual is counter-clockwise positive (ENU); the SITL's
    ``TRUE_DEV`` is clockwise positive, so ``δ ≈ −TRUE_DEV``. Decision steps should fall on the
    disturbance periods (``t = k P`` since arming); a step that straddles two periods mixes
    outcomes. Measured end to end against the bundled SITL over MAVLink (``tvpomdp-hil demo``,
    USV, 40 steps): ``(δ + TRUE_DEV)/σ_χ`` spreads 0.81, mean ``z`` 0.83 on nominal steps and 0.20 on
    deviated ones, information per step 0.54 (the pure model's: 0.53–0.60); rover, 30 steps: 0.88,
    0.66 / 0.32, 0.22 (pure model 0.26).

In the controller loop::

    ev = CourseEvidence(EvidenceConfig.from_profile(profile))
    # per fix (t_s since arming, ENU metres):
    r = ev.add_fix(t_s, east_m, north_m)
    if not r.accepted:
        log_rejected_fix(t_s, r.reason)
    track = ev.estimate(t_s)                 # filtered position/velocity for belief and guidance
    # per decision, at t_s:
    if ev.step_open:
        se = ev.finish_step(t_s)
        if se.usable:
            t_hat = estimator.update(se.t_s, se.likelihood, se.z)[0]
    ev.start_step(t_s, commanded_course_rad, commanded_speed_mps)

Pure: time and fixes are arguments, no clocks, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.special import ndtr

if TYPE_CHECKING:
    from .profiles import VehicleProfile

__all__ = [
    "DEFAULT_HEADING_GAIN",
    "CourseEvidence",
    "EvidenceConfig",
    "FixResult",
    "StepEvidence",
    "TrackEstimate",
    "TrackFilter",
    "clipped_gaussian_mass",
    "course_likelihoods",
    "heading_settle_time_s",
    "nominal_posterior",
    "wrap_angle",
]

_SQRT_2PI = math.sqrt(2.0 * math.pi)

#: Heading-loop P gain (1/s) by frame, as the bundled SITL's autopilot steers (ArduPilot-like
#: ``ATC_STR_ANG_P``); the vehicle profiles carry no such field yet.
DEFAULT_HEADING_GAIN: dict[str, float] = {"boat": 1.0, "rover": 2.0}


def wrap_angle(a: float) -> float:
    """``a`` (rad) wrapped to ``[-π, π)``."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _normal_pdf(x: float, sd: float) -> float:
    return math.exp(-0.5 * (x / sd) ** 2) / (sd * _SQRT_2PI)


def clipped_gaussian_mass(sigma_rad: float, clip_rad: float) -> float:
    """Mass ``Φ(-clip/σ)`` a clipped ``N(0, σ²)`` puts on each bound ``±clip``."""
    return float(ndtr(-clip_rad / sigma_rad))


def course_likelihoods(
    residual_rad: float,
    sigma_chi_rad: float,
    deviation_sigma_rad: float,
    clip_rad: float,
    kind: str = "clipped",
) -> tuple[float, float]:
    """``(ℓ_nom, ℓ_dev)`` (densities, 1/rad) of a course residual ``δ`` measured with std ``σ_χ``.

    ``ℓ_nom = N(δ; 0, σ_χ²)``; ``ℓ_dev = ∫ N(δ; θ, σ_χ²) p(θ) dθ`` with ``p`` the deviation law:
    ``kind="clipped"`` (``N(0, σ_d²)`` clipped to ``±clip``: point masses at the bounds, the paper's
    model) or ``kind="truncated"`` (renormalised on ``(-clip, clip)``). Exact, closed form.
    """
    d, s, sd, c = residual_rad, sigma_chi_rad, deviation_sigma_rad, clip_rad
    if not (s > 0.0 and sd > 0.0 and c > 0.0):
        raise ValueError(f"sigmas and clip must be > 0, got sigma_chi={s}, sigma_d={sd}, clip={c}")
    l_nom = _normal_pdf(d, s)
    var = s * s + sd * sd
    mu = d * sd * sd / var
    tau = s * sd / math.sqrt(var)
    inside = float(ndtr((c - mu) / tau) - ndtr((-c - mu) / tau))
    gauss_part = _normal_pdf(d, math.sqrt(var)) * inside
    if kind == "clipped":
        l_dev = gauss_part + clipped_gaussian_mass(sd, c) * (_normal_pdf(d - c, s) + _normal_pdf(d + c, s))
    elif kind == "truncated":
        l_dev = gauss_part / (1.0 - 2.0 * clipped_gaussian_mass(sd, c))
    else:
        raise ValueError(f"kind must be 'clipped' or 'truncated', got {kind!r}")
    return l_nom, l_dev


def heading_settle_time_s(
    turn_rad: float, yaw_rate_max_rad_s: float, gain_per_s: float | None, tolerance_rad: float
) -> float:
    """Seconds until a heading loop ``rate = clip(k e, ±ω)`` brings an error ``turn_rad`` below ``tolerance_rad``.

    ``gain_per_s`` None: a pure slew at ``ω`` (``|turn|/ω``).
    """
    turn = abs(turn_rad)
    w = yaw_rate_max_rad_s
    if gain_per_s is None:
        return turn / w
    knee = w / gain_per_s  # below this error the loop is linear
    saturated = max(0.0, turn - knee) / w
    return saturated + math.log(max(1.0, min(turn, knee) / tolerance_rad)) / gain_per_s


def nominal_posterior(likelihood: np.ndarray, prior_nominal: float | np.ndarray) -> np.ndarray:
    """``P(nominal | evidence)`` for likelihood pairs ``(…, 2)`` under the prior ``T``."""
    lk = np.asarray(likelihood, dtype=float)
    num = prior_nominal * lk[..., 0]
    return num / (num + (1.0 - prior_nominal) * lk[..., 1])


@dataclass(frozen=True)
class EvidenceConfig:
    """Parameters of the GPS → evidence map (SI units).

    ``gps_sigma_m``/``gps_rate_hz``: fix noise per axis and nominal rate (the rate is only checked:
    the fit, ``σ_χ`` and the filter use the times of the fixes that arrive, so a 5 Hz receiver
    simply gives fewer fixes per step and a wider ``σ_χ``); ``deviation_sigma_rad``,
    ``clip_rad``, ``deviation_kind``: the deviation law; ``yaw_rate_max_rad_s``,
    ``heading_gain_per_s`` (None: a pure slew at the rate limit), ``heading_tolerance_rad`` and
    ``settle_margin_s``: the turn transient left out of the fit; ``max_speed_mps``: the jump gate;
    ``accel_sigma_mps2``: white-acceleration noise of the track filter; ``course_noise_rad``:
    course-keeping noise of the autopilot added to ``σ_χ`` in quadrature (0 for the pure model);
    ``min_fixes``, ``min_speed_mps``, ``min_speed_snr``: below these a step carries no evidence;
    ``jump_sigmas``: noise allowance of the jump gate; ``reacquire_after``: consecutive jump rejections
    after which the filter restarts at the new position; ``outlier_sigmas``: residual gate;
    ``anchor``: tie each step's line to where the previous step's line ended (the track is
    continuous), unless the commanded course turned by more than ``anchor_max_turn_rad``.
    """

    gps_sigma_m: float = 1.5
    gps_rate_hz: float = 10.0
    deviation_sigma_rad: float = math.radians(10.0)
    clip_rad: float = math.radians(10.0)
    deviation_kind: str = "clipped"
    yaw_rate_max_rad_s: float = math.radians(30.0)
    heading_gain_per_s: float | None = 1.0
    heading_tolerance_rad: float = math.radians(3.0)
    settle_margin_s: float = 0.5
    max_speed_mps: float = 2.5
    accel_sigma_mps2: float = 0.5
    course_noise_rad: float = 0.0
    min_fixes: int = 10
    min_speed_mps: float = 0.05
    min_speed_snr: float = 5.0
    jump_sigmas: float = 6.0
    outlier_sigmas: float = 6.0
    anchor: bool = True
    anchor_max_turn_rad: float = math.radians(30.0)
    reacquire_after: int = 20

    @classmethod
    def from_profile(cls, profile: VehicleProfile, **overrides: Any) -> EvidenceConfig:
        """The config for a :class:`~tvpomdp_hil.profiles.VehicleProfile` (GPS, disturbance, dynamics)."""
        kw = dict(
            gps_sigma_m=profile.gps.sigma_m,
            gps_rate_hz=profile.gps.rate_hz,
            deviation_sigma_rad=profile.disturbance.sigma_rad,
            clip_rad=profile.disturbance.clip_rad,
            yaw_rate_max_rad_s=profile.dynamics.yaw_rate_max_rad_s,
            heading_gain_per_s=DEFAULT_HEADING_GAIN.get(profile.frame, 1.0),
            max_speed_mps=profile.dynamics.max_speed_mps,
        )
        kw.update(overrides)
        return cls(**kw)


@dataclass(frozen=True)
class StepEvidence:
    """The evidence of one decision step that started at ``t_s`` (s).

    ``likelihood = (ℓ_nom, ℓ_dev)`` (1/rad), ``z = ℓ_nom/(ℓ_nom+ℓ_dev)``; ``residual_rad`` = fitted
    minus commanded course, ``sigma_rad`` its std; ``course_rad``/``speed_mps`` the fitted course over
    ground and speed; ``n_fixes`` fixes used in the fit over ``fit_span_s``; ``usable`` False with a
    ``reason`` when the step carries no evidence (then ``likelihood`` is ``(1, 1)`` and ``z`` 0.5).
    """

    t_s: float
    likelihood: np.ndarray
    z: float
    residual_rad: float
    sigma_rad: float
    n_fixes: int
    usable: bool
    reason: str = ""
    course_rad: float = math.nan
    speed_mps: float = math.nan
    commanded_course_rad: float = math.nan
    fit_span_s: float = 0.0
    fit_rms_m: float = math.nan


@dataclass(frozen=True)
class FixResult:
    """Whether a fix was accepted; if not, why (``"nan"``, ``"time went backwards"``, ``"jump …"``)."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class TrackEstimate:
    """Filtered state at ``t_s``: position (m, ENU), velocity (m/s), 4×4 covariance."""

    t_s: float
    east_m: float
    north_m: float
    v_east_mps: float
    v_north_mps: float
    covariance: np.ndarray

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.v_east_mps, self.v_north_mps)

    @property
    def course_rad(self) -> float:
        return math.atan2(self.v_north_mps, self.v_east_mps)


class TrackFilter:
    """Constant-velocity Kalman filter of a planar track: the equations of filterpy's ``KalmanFilter``
    (predict ``P = F P Fᵀ + Q``; update with ``K = P Hᵀ S⁻¹`` and Joseph's form
    ``P = (I − KH) P (I − KH)ᵀ + K R Kᵀ``), written out per axis.

    Hand-written, not filterpy, for speed: filterpy runs 4×4 numpy products and a matrix inverse per
    fix (predict + update 34–51 µs of CPU against 1.3–2.3 µs here, load ~3.5). With ``R = σ² I``, the same diagonal initial ``P`` on both axes and
    ``Q_discrete_white_noise(block_size=2)``, east and north never couple, and both share one 2×2
    covariance (it does not depend on the fixes), so the filter is one covariance update and two
    scalar state updates. ``Q`` is filterpy's ``Q_discrete_white_noise(dim=2)`` written out (three
    products), so a run does not import filterpy and, with it, scipy.stats (0.44 s of CPU on top of
    the run's other imports, bench/PROFILE.md).
    ``tests/test_track_filter.py`` keeps filterpy's filter as the reference (state and covariance
    within 1e-9 on recorded fixes, ``Q`` exact).
    """

    __slots__ = ("e", "ve", "n", "vn", "p_pp", "p_pv", "p_vv", "r", "accel_var", "_dt", "_q")

    def __init__(self, east_m: float, north_m: float, pos_var_m2: float, vel_var_m2s2: float,
                 meas_var_m2: float, accel_var_m2s4: float) -> None:
        self.e, self.ve, self.n, self.vn = float(east_m), 0.0, float(north_m), 0.0
        self.p_pp, self.p_pv, self.p_vv = float(pos_var_m2), 0.0, float(vel_var_m2s2)
        self.r = float(meas_var_m2)
        self.accel_var = float(accel_var_m2s4)
        self._dt = math.nan
        self._q = (0.0, 0.0, 0.0)

    def _noise(self, dt: float) -> tuple[float, float, float]:
        """``Q``'s (pp, pv, vv) for ``dt`` (white acceleration of variance ``accel_var`` held over the
        interval: ``[[dt⁴/4, dt³/2], [dt³/2, dt²]]·var``), kept while the fix interval stays."""
        if not abs(dt - self._dt) <= 1e-9 * dt:
            v = self.accel_var
            self._q = (0.25 * dt**4 * v, 0.5 * dt**3 * v, dt**2 * v)
            self._dt = dt
        return self._q

    def _predicted(self, dt: float) -> tuple[float, float, float, float, float, float, float]:
        """State (e, ve, n, vn) and covariance (pp, pv, vv) ``dt`` s ahead."""
        q_pp, q_pv, q_vv = self._noise(dt) if dt > 0.0 else (0.0, 0.0, 0.0)
        a, b, c = self.p_pp, self.p_pv, self.p_vv
        b1 = b + dt * c  # (F P)[0, 1]
        return (self.e + dt * self.ve, self.ve, self.n + dt * self.vn, self.vn,
                a + dt * b + dt * b1 + q_pp, b1 + q_pv, c + q_vv)

    def predict(self, dt: float) -> None:
        """Advance the state ``dt`` s (> 0) at constant velocity."""
        self.e, self.ve, self.n, self.vn, self.p_pp, self.p_pv, self.p_vv = self._predicted(dt)

    def update(self, east_m: float, north_m: float) -> None:
        """Correct the state with one fix (ENU m, variance ``r`` per axis)."""
        a, b, c, r = self.p_pp, self.p_pv, self.p_vv, self.r
        s = a + r
        k0, k1 = a / s, b / s
        y_e, y_n = east_m - self.e, north_m - self.n
        self.e += k0 * y_e
        self.ve += k1 * y_e
        self.n += k0 * y_n
        self.vn += k1 * y_n
        g = 1.0 - k0  # Joseph form, as filterpy: stays positive definite whatever the rounding
        self.p_pp = g * a * g + r * k0 * k0
        self.p_pv = g * (b - k1 * a) + r * k0 * k1
        self.p_vv = (k1 * a - b) * k1 + (c - k1 * b) + r * k1 * k1

    def state_at(self, dt: float) -> tuple[float, float, float, float, np.ndarray]:
        """(east, north, v_east, v_north, 4×4 covariance in that order) ``dt`` ≥ 0 s ahead, no state change."""
        e, ve, n, vn, a, b, c = self._predicted(dt) if dt > 0.0 else (
            self.e, self.ve, self.n, self.vn, self.p_pp, self.p_pv, self.p_vv)
        cov = np.array([[a, 0.0, b, 0.0], [0.0, a, 0.0, b], [b, 0.0, c, 0.0], [0.0, b, 0.0, c]])
        return e, n, ve, vn, cov


class _LineFit:
    """Running least-squares fit of ``p(t) = p₀ + v (t − t_ref)`` in east and north."""

    def __init__(self, t_ref: float) -> None:
        self.t_ref = t_ref
        self.n = 0
        self.st = self.stt = 0.0
        self.se = self.sn = self.ste = self.stn = self.see = self.snn = 0.0
        self.t_first = self.t_last = math.nan

    def add(self, t: float, e: float, n: float) -> None:
        x = t - self.t_ref
        if self.n == 0:
            self.t_first = t
        self.t_last = t
        self.n += 1
        self.st += x
        self.stt += x * x
        self.se += e
        self.sn += n
        self.ste += x * e
        self.stn += x * n
        self.see += e * e
        self.snn += n * n

    def solve_anchored(
        self, anchor_e: float, anchor_n: float, anchor_var_m2: float, sigma_m: float
    ) -> tuple[float, float, float, float, float, float, float]:
        """Fit with a prior ``N(anchor, anchor_var I)`` on the position at ``t_ref``.

        Returns ``(v_east, v_north, var_v, a_east, a_north, var_a, cov_av)`` (per axis, m, m/s).
        """
        lam = sigma_m * sigma_m / anchor_var_m2
        m00, m01, m11 = self.n + lam, self.st, self.stt
        det = m00 * m11 - m01 * m01
        if not det > 0.0:
            nan = math.nan
            return nan, nan, nan, nan, nan, nan, nan
        rhs_e, rhs_n = self.se + lam * anchor_e, self.sn + lam * anchor_n
        ve = (m00 * self.ste - m01 * rhs_e) / det
        vn = (m00 * self.stn - m01 * rhs_n) / det
        ae = (m11 * rhs_e - m01 * self.ste) / det
        an = (m11 * rhs_n - m01 * self.stn) / det
        s2 = sigma_m * sigma_m
        return ve, vn, s2 * m00 / det, ae, an, s2 * m11 / det, -s2 * m01 / det

    def solve(self) -> tuple[float, float, float, float]:
        """``(v_east, v_north, Σ(t−t̄)², rms residual)``; NaNs if degenerate."""
        if self.n < 2:
            return math.nan, math.nan, 0.0, math.nan
        sxx = self.stt - self.st * self.st / self.n
        if not sxx > 0.0:
            return math.nan, math.nan, 0.0, math.nan
        sxe = self.ste - self.st * self.se / self.n
        sxn = self.stn - self.st * self.sn / self.n
        ve, vn = sxe / sxx, sxn / sxx
        see = self.see - self.se * self.se / self.n - ve * sxe
        snn = self.snn - self.sn * self.sn / self.n - vn * sxn
        dof = max(2 * self.n - 4, 1)
        rms = math.sqrt(max(see + snn, 0.0) / dof)
        return ve, vn, sxx, rms


class CourseEvidence:
    """Turns a stream of GPS fixes into per-decision-step :class:`StepEvidence` (see module doc).

    Per fix call :meth:`add_fix`; at each decision call :meth:`finish_step` for the step that ends
    (if one is open), then :meth:`start_step` with the course and speed commanded for the next one.
    :meth:`estimate` gives the filtered position and velocity at any time. ``track_filter=False``
    skips the Kalman filter (the evidence does not use it; offline benches run 3× faster) and
    :meth:`estimate` then returns None.
    """

    def __init__(self, config: EvidenceConfig | None = None, *, track_filter: bool = True) -> None:
        self.config = config or EvidenceConfig()
        self.track_filter = track_filter
        c = self.config
        for name in ("gps_sigma_m", "gps_rate_hz", "deviation_sigma_rad", "clip_rad", "max_speed_mps"):
            v = getattr(c, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"EvidenceConfig.{name} must be > 0, got {v}")
        self._kf: TrackFilter | None = None
        self._kf_t = math.nan
        self._last_fix: tuple[float, float, float] | None = None
        self._rejected_in_row = 0
        self._step_open = False
        self._step_t0 = math.nan
        self._fit_from = math.nan
        self._cmd_course = math.nan
        self._cmd_speed = math.nan
        self._prev_cmd_course: float | None = None
        self._fit: _LineFit | None = None
        self._anchor: tuple[float, float, float] | None = None  # east, north, var at the open step's start
        self._end: tuple[float, float, float, float] | None = None  # t, east, north, var of the last fit's end
        self.fixes_accepted = 0
        self.fixes_rejected = 0

    # -- track filter -------------------------------------------------------------------------
    def _kf_init(self, t: float, e: float, n: float) -> None:
        c = self.config
        self._kf = TrackFilter(e, n, c.gps_sigma_m**2, c.max_speed_mps**2, c.gps_sigma_m**2, c.accel_sigma_mps2**2)
        self._kf_t = t

    def _kf_predict(self, t: float) -> None:
        assert self._kf is not None
        dt = t - self._kf_t
        if dt <= 0.0:
            return
        self._kf.predict(dt)
        self._kf_t = t

    def estimate(self, t_s: float | None = None) -> TrackEstimate | None:
        """Filtered position/velocity, predicted to ``t_s`` if given (no state change); None before a fix."""
        if self._kf is None:
            return None
        t = self._kf_t
        if t_s is not None and t_s > t:
            e, n, ve, vn, cov = self._kf.state_at(t_s - t)
            t = t_s
        else:
            e, n, ve, vn, cov = self._kf.state_at(0.0)
        return TrackEstimate(float(t), e, n, ve, vn, cov)

    # -- fixes --------------------------------------------------------------------------------
    def add_fix(self, t_s: float, east_m: float, north_m: float) -> FixResult:
        """Feed one GPS fix (time s, ENU m). Rejects NaN/inf, time going backwards and impossible jumps."""
        c = self.config
        if not (math.isfinite(t_s) and math.isfinite(east_m) and math.isfinite(north_m)):
            return self._reject("nan")
        if self._last_fix is not None:
            t0, e0, n0 = self._last_fix
            dt = t_s - t0
            if dt <= 0.0:
                return self._reject(f"time went backwards or repeated ({t_s:.3f} s after {t0:.3f} s)")
            dist = math.hypot(east_m - e0, north_m - n0)
            limit = c.max_speed_mps * dt + c.jump_sigmas * c.gps_sigma_m * math.sqrt(2.0)
            if dist > limit and self._rejected_in_row < c.reacquire_after:
                return self._reject(f"jump of {dist:.1f} m in {dt:.2f} s exceeds {limit:.1f} m")
            if dist > limit:  # the old position was the outlier, or the vehicle was relocated: restart
                self._kf = None
                self._anchor = self._end = None
                if self._fit is not None:
                    self._fit = _LineFit(self._step_t0)
        self._rejected_in_row = 0
        self._last_fix = (t_s, east_m, north_m)
        self.fixes_accepted += 1
        if not self.track_filter:
            pass
        elif self._kf is None:
            self._kf_init(t_s, east_m, north_m)
        else:
            self._kf_predict(t_s)
            self._kf.update(east_m, north_m)
        if self._step_open and self._fit is not None and t_s >= self._fit_from:
            self._fit.add(t_s, east_m, north_m)
        return FixResult(True)

    def _reject(self, reason: str) -> FixResult:
        self._rejected_in_row += 1
        self.fixes_rejected += 1
        return FixResult(False, reason)

    # -- steps --------------------------------------------------------------------------------
    @property
    def step_open(self) -> bool:
        """True between :meth:`start_step` and :meth:`finish_step`."""
        return self._step_open

    def settle_time_s(self, commanded_course_rad: float) -> float:
        """Seconds of turn transient left out of the fit after commanding ``commanded_course_rad``."""
        prev = self._prev_cmd_course
        if prev is None:
            est = self.estimate()
            if est is None or est.speed_mps < self.config.min_speed_mps:
                return self.config.settle_margin_s
            prev = est.course_rad
        c = self.config
        turn = wrap_angle(commanded_course_rad - prev)
        return heading_settle_time_s(turn, c.yaw_rate_max_rad_s, c.heading_gain_per_s, c.heading_tolerance_rad) + (
            c.settle_margin_s
        )

    def _step_anchor(
        self, t_s: float, course: float, speed: float, settle_s: float
    ) -> tuple[float, float, float] | None:
        """Where the previous step's line put the vehicle at ``t_s``, inflated for the turn transient."""
        c = self.config
        if not c.anchor or self._end is None or self._prev_cmd_course is None:
            return None
        t_end, e, n, var = self._end
        turn = abs(wrap_angle(course - self._prev_cmd_course))
        if abs(t_s - t_end) > 1e-6 or turn > c.anchor_max_turn_rad:
            return None
        # the curved path of the transient leaves the new line by about v·t_settle·sin(turn)
        bend = max(speed, self._cmd_speed if math.isfinite(self._cmd_speed) else 0.0) * settle_s * math.sin(turn)
        return e, n, var + bend * bend

    def start_step(self, t_s: float, commanded_course_rad: float, commanded_speed_mps: float) -> None:
        """Open a decision step at ``t_s`` with the course (rad, ENU) and speed (m/s) held during it."""
        if not (math.isfinite(t_s) and math.isfinite(commanded_course_rad) and math.isfinite(commanded_speed_mps)):
            raise ValueError(
                f"start_step needs finite values, got t_s={t_s}, course={commanded_course_rad}, "
                f"speed={commanded_speed_mps}"
            )
        settle = self.settle_time_s(commanded_course_rad)
        self._anchor = self._step_anchor(t_s, commanded_course_rad, commanded_speed_mps, settle)
        self._fit_from = t_s + settle
        self._step_open = True
        self._step_t0 = t_s
        self._cmd_course = commanded_course_rad
        self._cmd_speed = commanded_speed_mps
        self._prev_cmd_course = commanded_course_rad
        self._fit = _LineFit(t_s)

    def finish_step(self, t_s: float) -> StepEvidence:
        """Close the open step at ``t_s`` and return its evidence."""
        if not self._step_open or self._fit is None:
            raise RuntimeError("finish_step called without an open step (call start_step first)")
        c = self.config
        fit = self._fit
        self._step_open = False
        self._fit = None
        base = dict(t_s=self._step_t0, commanded_course_rad=self._cmd_course, n_fixes=fit.n)

        def unusable(reason: str, **extra: float) -> StepEvidence:
            return StepEvidence(
                likelihood=np.ones(2), z=0.5, residual_rad=math.nan, sigma_rad=math.nan, usable=False,
                reason=reason, **base, **extra,
            )  # fmt: skip

        if self._cmd_speed < c.min_speed_mps:
            return unusable(f"commanded speed {self._cmd_speed:.2f} m/s below {c.min_speed_mps:.2f} m/s")
        if fit.n < c.min_fixes:
            return unusable(f"{fit.n} fixes after the turn transient, need {c.min_fixes}")
        ve, vn, sxx, rms = fit.solve()
        span = fit.t_last - fit.t_first
        if not (math.isfinite(ve) and math.isfinite(vn) and sxx > 0.0):
            self._end = None
            return unusable("degenerate fit (no time spread or non-finite)", fit_span_s=span)
        sigma_v = c.gps_sigma_m / math.sqrt(sxx)
        anchor, self._anchor = self._anchor, None
        self._end = None
        if c.anchor:
            ae, an, avar = anchor if anchor is not None else (0.0, 0.0, math.inf)
            if math.isinf(avar):
                avar = 1e12
            ve, vn, var_v, pe, pn, var_a, cov = fit.solve_anchored(ae, an, avar, c.gps_sigma_m)
            if math.isfinite(ve) and math.isfinite(vn):
                sigma_v = math.sqrt(var_v)
                x = t_s - fit.t_ref
                self._end = (t_s, pe + ve * x, pn + vn * x, var_a + 2.0 * x * cov + x * x * var_v)
        speed = math.hypot(ve, vn)
        if speed < max(c.min_speed_mps, c.min_speed_snr * sigma_v):
            return unusable(
                f"fitted speed {speed:.3f} m/s too low for the GPS noise (velocity std {sigma_v:.3f} m/s)",
                speed_mps=speed, fit_span_s=span, fit_rms_m=rms,
            )  # fmt: skip
        course = math.atan2(vn, ve)
        sigma_chi = math.hypot(sigma_v / speed, c.course_noise_rad)
        residual = wrap_angle(course - self._cmd_course)
        if abs(residual) > c.clip_rad + c.outlier_sigmas * sigma_chi:
            return unusable(
                f"residual {math.degrees(residual):.1f} deg beyond the clip + {c.outlier_sigmas:g} sigma "
                f"({math.degrees(c.clip_rad + c.outlier_sigmas * sigma_chi):.1f} deg)",
                speed_mps=speed, fit_span_s=span, fit_rms_m=rms, course_rad=course,
            )  # fmt: skip
        l_nom, l_dev = course_likelihoods(residual, sigma_chi, c.deviation_sigma_rad, c.clip_rad, c.deviation_kind)
        total = l_nom + l_dev
        if not (math.isfinite(total) and total > 0.0):
            return unusable("likelihoods not finite", speed_mps=speed, fit_span_s=span, fit_rms_m=rms)
        return StepEvidence(
            likelihood=np.array([l_nom, l_dev]),
            z=l_nom / total,
            residual_rad=residual,
            sigma_rad=sigma_chi,
            usable=True,
            course_rad=course,
            speed_mps=speed,
            fit_span_s=span,
            fit_rms_m=rms,
            **base,
        )
