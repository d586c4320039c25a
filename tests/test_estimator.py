"""Attitude estimator (Mahony-style complementary filter) against a synthetic rotating body.

The truth is integrated in the test from known body rates; the IMU model adds a constant gyro bias and
white noise drawn from a seeded numpy Generator. Noise levels are of the MPU-9250's order (its datasheet
gives gyro noise ~0.01 dps/sqrt(Hz), accel ~300 ug/sqrt(Hz); at ~100 Hz bandwidth) rounded up.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.estimate.attitude import MahonyEstimator
from flightstack.messages import AttitudeEstimate
from flightstack.rotation import (
    euler_to_quat,
    quat_mul,
    quat_normalize,
    quat_rotate_inv,
    quat_to_euler,
    wrap_pi,
)

G = 9.81
DT = 0.005  # 200 Hz attitude loop (paper, Table 1 / section IV)
GYRO_NOISE_RADS = 0.003
ACCEL_NOISE_MPS2 = 0.05


def qexp(w: tuple[float, float, float], dt: float) -> tuple[float, float, float, float]:
    """exp(w dt / 2) as a quaternion: the exact rotation for a constant body rate w over dt."""
    n = math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(0.5 * n * dt) / n
    return (math.cos(0.5 * n * dt), w[0] * s, w[1] * s, w[2] * s)


def wobble_rates(t: float) -> tuple[float, float, float]:
    """Body rates (p, q, r) of a body whose ZYX angles wobble (roll +-0.6, pitch +-0.5 rad) while yawing.

    Derived from the Euler-angle rates by the inverse of the kinematics behind (2), so the integrated
    attitude stays away from pitch = 90 deg and roll/pitch errors are well defined.
    """
    phi = 0.6 * math.sin(0.9 * t)
    th = 0.5 * math.sin(0.6 * t + 1.0)
    dphi = 0.54 * math.cos(0.9 * t)
    dth = 0.3 * math.cos(0.6 * t + 1.0)
    dpsi = 0.4 * math.cos(0.3 * t)
    return (
        dphi - dpsi * math.sin(th),
        dth * math.cos(phi) + dpsi * math.sin(phi) * math.cos(th),
        -dth * math.sin(phi) + dpsi * math.cos(phi) * math.cos(th),
    )


def specific_force(q_true) -> tuple[float, float, float]:
    """Accelerometer reading of a body at rest or rotating about its IMU: R^T (0, 0, g)."""
    return quat_rotate_inv(q_true, (0.0, 0.0, G))


def tilt_error_deg(q_est, q_true) -> tuple[float, float]:
    e = quat_to_euler(q_est)
    t = quat_to_euler(q_true)
    return (math.degrees(wrap_pi(e[0] - t[0])), math.degrees(wrap_pi(e[1] - t[1])))


def make(**kw) -> MahonyEstimator:
    params = dict(kp=1.0, ki=0.3, accel_gate_frac=0.1, mocap_yaw_gain=2.0)
    params.update(kw)
    return MahonyEstimator(**params)


def simulate_wobble(est: MahonyEstimator, bias, t_end: float, rng: np.random.Generator):
    """Run est against the wobbling body; returns (roll/pitch errors [deg] per step, bias history, q_true)."""
    n = int(round(t_end / DT))
    gn = rng.normal(0.0, GYRO_NOISE_RADS, (n, 3))
    an = rng.normal(0.0, ACCEL_NOISE_MPS2, (n, 3))
    q_true = euler_to_quat(0.6 * math.sin(0.0), 0.5 * math.sin(1.0), 0.0)
    est.initialize(specific_force(q_true), yaw_rad=0.0)
    errs = np.empty((n, 2))
    biases = np.empty((n, 3))
    w = (0.0, 0.0, 0.0)
    for k in range(n):
        w = wobble_rates(k * DT)
        f = specific_force(q_true)
        gyro = (w[0] + bias[0] + gn[k, 0], w[1] + bias[1] + gn[k, 1], w[2] + bias[2] + gn[k, 2])
        accel = (f[0] + an[k, 0], f[1] + an[k, 1], f[2] + an[k, 2])
        est.update(gyro, accel, DT)
        q_true = quat_normalize(quat_mul(q_true, qexp(w, DT)))  # truth, same rate held over the step
        errs[k] = tilt_error_deg(est.q, q_true)
        biases[k] = est.gyro_bias_rads
    return errs, biases, q_true, w


def test_converges_on_rotating_body_with_bias_and_noise() -> None:
    """GIVEN a wobbling, yawing body, gyro bias (0.03, -0.02, 0.015) rad/s and IMU noise
    WHEN the filter runs 40 s at 200 Hz THEN roll/pitch RMS error over the last 20 s < 0.5 deg and the
    bias estimate (mean of the last 5 s) is within 2 mrad/s of the truth on every axis (z is observable
    only through the tilt variation, hence the wobble)."""
    rng = np.random.default_rng(12)
    bias = (0.03, -0.02, 0.015)
    est = make()
    errs, biases, _, w_last = simulate_wobble(est, bias, 40.0, rng)
    n = len(errs)
    rms = np.sqrt(np.mean(errs[n // 2 :] ** 2, axis=0))
    assert np.all(rms < 0.5), rms
    np.testing.assert_allclose(biases[-1000:].mean(axis=0), bias, atol=2e-3)
    assert est.accel_gated_count == 0  # 0.05 m/s^2 noise is far inside a 10 % gate
    # rates_rads is the bias-corrected gyro of the last update
    assert np.allclose(est.rates_rads, w_last, atol=5 * GYRO_NOISE_RADS + 2e-3)
    # and without integral action the same bias leaves a visibly larger tilt error
    errs0, biases0, _, _ = simulate_wobble(make(ki=0.0), bias, 40.0, np.random.default_rng(12))
    assert np.all(biases0 == 0.0)
    assert np.sqrt(np.mean(errs0[n // 2 :] ** 2)) > 2.0 * np.sqrt(np.mean(errs[n // 2 :] ** 2))


@pytest.mark.parametrize("roll0_deg", [20.0, -20.0, 90.0])
def test_wrong_initial_tilt_converges(roll0_deg: float) -> None:
    """GIVEN a body at rest tilted by roll0 and an estimator left at identity (not aligned)
    WHEN the filter runs THEN the error shrinks monotonically at first and ends below 0.5 deg.
    A sign error in the correction term would push the estimate away (towards the antipode) instead."""
    q_true = euler_to_quat(math.radians(roll0_deg), math.radians(5.0), 0.3)
    est = make(ki=0.0)  # proportional path only: the sign of e matters here
    f = specific_force(q_true)
    history = []
    for _ in range(int(10.0 / DT)):
        est.update((0.0, 0.0, 0.0), f, DT)
        history.append(abs(tilt_error_deg(est.q, q_true)[0]))
    assert history[99] < history[0] < abs(roll0_deg) + 1e-9  # error falls over the first 0.5 s
    assert max(abs(e) for e in tilt_error_deg(est.q, q_true)) < 0.5


def test_accel_spike_is_gated() -> None:
    """GIVEN a level, aligned estimator WHEN a 2 g accelerometer spike (0.2 s, e.g. a bump) arrives
    THEN the gated filter ignores it (attitude unchanged, every spike sample counted), whereas the same
    filter with the gate wide open is yanked by degrees."""
    level = (0.0, 0.0, G)
    spike = (1.7 * G, 0.0, G)  # |a| = 1.97 g, 59 deg off vertical
    n_spike = 40
    results = {}
    for gate in (0.1, 10.0):
        est = make(accel_gate_frac=gate)
        est.initialize(level)
        for _ in range(200):
            est.update((0.0, 0.0, 0.0), level, DT)
        before = est.accel_gated_count
        for _ in range(n_spike):
            est.update((0.0, 0.0, 0.0), spike, DT)
        tilt = max(abs(e) for e in tilt_error_deg(est.q, (1.0, 0.0, 0.0, 0.0)))
        results[gate] = (tilt, est.accel_gated_count - before)
    assert results[0.1][0] < 1e-9
    assert results[0.1][1] == n_spike
    assert results[10.0][0] > 2.0
    assert results[10.0][1] == 0


def test_gate_accepts_moderate_acceleration() -> None:
    """GIVEN |a| = 1.05 g and a 10 % gate WHEN updating THEN the sample is used, not counted as gated."""
    est = make(accel_gate_frac=0.1)
    est.update((0.0, 0.0, 0.0), (0.0, 0.0, 1.05 * G), DT)
    est.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), DT)  # free fall: gated, no division by zero
    assert est.accel_gated_count == 1


@pytest.mark.parametrize(
    "roll_deg, pitch_deg, yaw", [(25.0, -15.0, 0.4), (-40.0, 60.0, -2.0), (170.0, 10.0, 1.0)]
)
def test_initial_alignment_recovers_tilt(roll_deg: float, pitch_deg: float, yaw: float) -> None:
    """GIVEN the accelerometer of a tilted body at rest WHEN initialize(accel, yaw) THEN roll and pitch
    (ZYX, (2)) are recovered and the yaw is the given one."""
    q_true = euler_to_quat(math.radians(roll_deg), math.radians(pitch_deg), yaw)
    est = make()
    est.initialize(specific_force(q_true), yaw_rad=yaw)
    r, p, y = est.euler()
    assert math.degrees(wrap_pi(r - math.radians(roll_deg))) == pytest.approx(0.0, abs=1e-9)
    assert math.degrees(p) == pytest.approx(pitch_deg, abs=1e-9)
    assert wrap_pi(y - yaw) == pytest.approx(0.0, abs=1e-12)
    assert est.gyro_bias_rads == (0.0, 0.0, 0.0)


def test_yaw_correction_converges_without_touching_roll_pitch() -> None:
    """GIVEN a tilted body at rest with yaw 0.8 rad and an estimator aligned in tilt but at yaw 0
    WHEN updates and mocap yaw corrections run (gain 2 /s) THEN yaw converges to the mocap yaw within
    5 s and roll/pitch never move by more than 1e-6 deg."""
    q_true = euler_to_quat(math.radians(10.0), math.radians(-5.0), 0.8)
    est = make()
    f = specific_force(q_true)
    est.initialize(f, yaw_rad=0.0)
    worst = 0.0
    for _ in range(int(5.0 / DT)):
        est.update((0.0, 0.0, 0.0), f, DT)
        est.correct_yaw(0.8, DT)
        worst = max(worst, *(abs(e) for e in tilt_error_deg(est.q, q_true)))
    assert worst < 1e-6
    assert est.euler()[2] == pytest.approx(0.8, abs=math.radians(0.01))


def test_yaw_correction_step_rotates_about_world_z_only() -> None:
    """GIVEN a tilted estimate WHEN one correct_yaw step runs THEN yaw moves by gain*dt of the error and
    roll/pitch are bit-for-bit unchanged (to 1e-12); a gain*dt >= 1 lands exactly on the mocap yaw."""
    est = make(mocap_yaw_gain=2.0)
    q0 = euler_to_quat(0.3, -0.2, 0.1)
    est.initialize(specific_force(q0), yaw_rad=0.1)
    r0, p0, _ = est.euler()
    est.correct_yaw(0.6, 0.05)  # k = 0.1
    r1, p1, y1 = est.euler()
    assert (r1, p1) == (pytest.approx(r0, abs=1e-12), pytest.approx(p0, abs=1e-12))
    assert y1 == pytest.approx(0.1 + 0.1 * 0.5, abs=1e-12)
    est.correct_yaw(-1.0, 1.0)  # k clamped to 1
    assert est.euler()[2] == pytest.approx(-1.0, abs=1e-12)


def test_yaw_correction_takes_the_short_way_round() -> None:
    """GIVEN yaw 3.0 rad and a mocap yaw of -3.0 rad (0.28 rad away through +pi) WHEN corrected THEN the
    yaw increases through pi (not 6 rad the long way) and settles on -3.0."""
    est = make(mocap_yaw_gain=2.0)
    est.initialize((0.0, 0.0, G), yaw_rad=3.0)
    est.correct_yaw(-3.0, DT)
    step = wrap_pi(est.euler()[2] - 3.0)
    assert 0.0 < step < 0.01
    for _ in range(3000):  # k = 0.01 per step: error * 0.99^3000 ~ 1e-14
        est.correct_yaw(-3.0, DT)
    assert wrap_pi(est.euler()[2] + 3.0) == pytest.approx(0.0, abs=1e-6)


def test_bias_estimate_is_clamped() -> None:
    """GIVEN a gyro bias of 0.5 rad/s beyond the 0.2 rad/s limit WHEN the filter runs THEN each bias
    component stays within the limit (the x one sits on it)."""
    est = make(bias_limit_rads=0.2, ki=1.0)
    q_true = euler_to_quat(0.1, 0.0, 0.0)
    est.initialize(specific_force(q_true))
    for _ in range(int(20.0 / DT)):
        est.update((0.5, 0.0, 0.0), specific_force(q_true), DT)
    b = est.gyro_bias_rads
    assert all(abs(v) <= 0.2 for v in b)
    assert b[0] == pytest.approx(0.2)


def test_estimate_snapshot_matches_state() -> None:
    """GIVEN a running estimator WHEN estimate(t) is taken THEN it carries t and the current q, euler,
    bias-corrected rates and bias."""
    est = make()
    est.initialize((0.0, 0.5, G))
    est.update((0.1, -0.2, 0.3), (0.0, 0.5, G), DT)
    snap = est.estimate(12.5)
    assert isinstance(snap, AttitudeEstimate)
    assert snap.t_s == 12.5
    assert snap.q_wxyz == est.q
    assert snap.euler_rad == est.euler()
    assert snap.gyro_bias_rads == est.gyro_bias_rads
    expected_rates = tuple(g - b for g, b in zip((0.1, -0.2, 0.3), est.gyro_bias_rads))
    assert snap.rates_rads == pytest.approx(expected_rates)


@pytest.mark.parametrize(
    "kw", [dict(kp=0.0), dict(ki=-1.0), dict(accel_gate_frac=-0.1), dict(gravity_mps2=0.0), dict(kp=math.nan)]
)
def test_bad_parameters_rejected(kw: dict) -> None:
    """GIVEN a non-physical gain or constant WHEN constructing THEN ValueError."""
    with pytest.raises(ValueError):
        make(**kw)


def _exp_rotation(rate, dt):
    """exp(rate dt / 2) as the estimate stage computed it before `_rotate_by` fused it with the product."""
    x, y, z = rate
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        return (1.0, 0.5 * x * dt, 0.5 * y * dt, 0.5 * z * dt)
    half = 0.5 * n * dt
    s = math.sin(half) / n
    return (math.cos(half), x * s, y * s, z * s)


def test_rotate_by_is_bit_identical_to_the_product_of_two_steps():
    """The stage's fused carry-forward step gives exactly quat_mul(q, exp(rate dt / 2)), float for float (the
    flights must not change), for large, small and zero rates (the small-angle branch) and any attitude."""
    from flightstack.estimate.stage import _rotate_by

    rng = np.random.default_rng(7)
    for k in range(2000):
        q = quat_normalize(tuple(rng.standard_normal(4)))
        scale = (10.0, 1e-3, 1e-13, 0.0)[k % 4]
        rate = tuple(float(v) * scale for v in rng.standard_normal(3))
        dt = float(rng.uniform(0.0, 0.02))
        assert _rotate_by(q, rate, dt) == quat_mul(q, _exp_rotation(rate, dt))


def _reference_tilts(a, b):
    """tilt_of(a), tilt_between(a, b), angle_between(a, b) as rotation.py computed them with min()/max() and
    tuples, before the clamps were written as comparisons."""
    c = 1.0 - 2.0 * (a[1] * a[1] + a[2] * a[2])
    tilt = math.acos(max(-1.0, min(1.0, c)))
    ax = 2.0 * (a[1] * a[3] + a[0] * a[2]), 2.0 * (a[2] * a[3] - a[0] * a[1]), 1.0 - 2.0 * (a[1] ** 2 + a[2] ** 2)
    bx = 2.0 * (b[1] * b[3] + b[0] * b[2]), 2.0 * (b[2] * b[3] - b[0] * b[1]), 1.0 - 2.0 * (b[1] ** 2 + b[2] ** 2)
    c = ax[0] * bx[0] + ax[1] * bx[1] + ax[2] * bx[2]
    between = math.acos(max(-1.0, min(1.0, c)))
    d = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    return tilt, between, 2.0 * math.acos(min(1.0, d))


def test_the_supervisors_tilt_angles_are_the_same_floats_as_with_min_and_max():
    """The tip-over and divergence checks' angles: unit and slightly non-unit quaternions (|c| a hair above 1, the
    clamp's edge), opposite attitudes, and a NaN (which the clamp turns into 0 tilt), float for float."""
    from flightstack.rotation import angle_between, tilt_between, tilt_of

    rng = np.random.default_rng(11)
    cases = [((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0)), ((0.0, 1.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0)),
             ((math.nan, 0.0, 0.0, 0.0), (1.0, math.nan, 0.0, 0.0)), ((1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))]
    for k in range(3000):
        a = quat_normalize(tuple(rng.standard_normal(4)))
        b = quat_normalize(tuple(rng.standard_normal(4))) if k % 3 else a
        stretch = 1.0 + float(rng.uniform(-1e-15, 1e-15)) if k % 2 else 1.0
        cases.append((tuple(v * stretch for v in a), b))
    for a, b in cases:
        got = (tilt_of(a), tilt_between(a, b), angle_between(a, b))
        want = _reference_tilts(a, b)
        assert [repr(v) for v in got] == [repr(v) for v in want]  # repr: NaN == NaN, and -0.0 apart from 0.0


def test_stage_attitude_is_bit_identical_to_the_rotation_helpers():
    """StateEstimator.attitude writes quat_to_euler and euler_rates_from_body out (one call per tick instead of
    three): the same angles and Euler rates, float for float, for any attitude, including pitch at and past the
    +-90 deg clamp (sin(pitch) rounding above 1) and the cos(pitch) floor."""
    from flightstack.config import default_config_path, load_config
    from flightstack.rotation import euler_rates_from_body, euler_to_quat, quat_to_euler
    from flightstack.runtime.build import build_estimator

    est = build_estimator(load_config([default_config_path()]))
    rng = np.random.default_rng(11)
    for k in range(3000):
        if k % 3 == 0:
            q = euler_to_quat(float(rng.uniform(-3, 3)), float(rng.choice([math.pi / 2, -math.pi / 2])) +
                              float(rng.normal(0.0, 1e-9)), float(rng.uniform(-3, 3)))
        else:
            q = quat_normalize(tuple(float(v) for v in rng.standard_normal(4)))
        rates = tuple(float(v) for v in rng.normal(0.0, 3.0, 3))
        est.ahrs.q, est.ahrs.rates_rads = q, rates
        got = est.attitude(False, None, True, None, None)
        euler = quat_to_euler(q)
        assert est.euler == euler
        assert got == euler_rates_from_body(euler[0], euler[1], rates)
