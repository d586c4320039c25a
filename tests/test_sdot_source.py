"""The finite-time position loop's s_dot from the measured acceleration (control.position.sdot_source: accel).

s = eps_dot + a p(eps) of (4) differentiates to s_dot = x_ddot_d - x_ddot + a p'(eps) eps_dot: with x_ddot the
accelerometer's world acceleration the K_D s_dot term of (6) keeps the disturbance (the accelerometer feels it)
without differencing the velocity estimate that each 120 Hz mocap correction kicks. Unit tests of the pieces here;
the flights (the quieter hover, the gust kept, the bias, the IMU-failed fallback) in tests/test_hover_quality.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import load_config
from flightstack.config.build import build_position_controller
from flightstack.control.filters import FilteredDerivative
from flightstack.control.ftsmc import FtsmcAxis
from flightstack.control.gains import FtsmcGains
from flightstack.control.position import NO_ACCEL, PositionController
from flightstack.estimate.velocity import VelocityObserver
from flightstack.messages import PositionSetpoint

ROOT = Path(__file__).resolve().parents[1]
GAINS = FtsmcGains(kp1=0.8, alpha=0.8, kp2=4.0, ki=0.1, kd=0.4, beta=0.7, band=0.05, reach_band=0.1)
DT = 1.0 / 120.0


def _axis(trim_hz: float = 0.0) -> FtsmcAxis:
    ax = FtsmcAxis(GAINS, 10.0, 6.0, 0.0, derivative_order=2)
    ax.set_derivative_trim(trim_hz)
    return ax


def _trajectory(n: int = 600):
    """x(t) = 0.2 sin(2 pi 0.5 t) tracked towards x_d = 0: (eps, eps_dot, x_dot, x_ddot) per tick."""
    w = 2.0 * math.pi * 0.5
    for k in range(n):
        t = k * DT
        x, v, a = 0.2 * math.sin(w * t), 0.2 * w * math.cos(w * t), -0.2 * w * w * math.sin(w * t)
        yield -x, -v, v, a


def test_measured_s_dot_agrees_with_the_differenced_one_on_a_clean_trajectory() -> None:
    """GIVEN a smooth, noiseless trajectory WHEN one axis takes s_dot from the true acceleration and another
    differences s THEN both give the same s_dot (within the filters' lag, 5 % of its amplitude): the formula
    x_ddot_d - x_ddot + a p'(eps) eps_dot is the derivative of (4), signs included."""
    meas, diff = _axis(), _axis()
    got_m, got_d = [], []
    for eps, eps_dot, x_dot, acc in _trajectory():
        meas.update_error(eps, eps_dot, x_dot, 0.0, DT, 0.0, acc)
        diff.update_error(eps, eps_dot, x_dot, 0.0, DT)
        got_m.append(meas.s_dot)
        got_d.append(diff.s_dot)
    m, d = np.array(got_m[120:]), np.array(got_d[120:])
    assert np.abs(m).max() > 1.0  # not a vacuous comparison
    assert np.abs(m - d).max() < 0.05 * np.abs(d).max()


def test_measured_s_dot_is_quieter_than_differencing_the_observer_velocity() -> None:
    """GIVEN a vehicle at rest seen as the stack sees it (the velocity observer at 3 Hz, 200 Hz accelerometer
    samples with the world's 0.05 m/s^2 white noise, 120 Hz mocap positions with 0.5 mm noise) WHEN one axis
    differences s (of the observer's velocity) and another takes s_dot from the tick's mean acceleration THEN the
    measured s_dot's std is less than half the differenced one's (each correction kicks v by beta x the noise)."""
    rng = np.random.default_rng(1)
    obs = VelocityObserver(3.0, 9.81)
    obs.reset((0.0, 0.0, 1.0))
    q = (1.0, 0.0, 0.0, 0.0)
    meas, diff = _axis(0.1), _axis()
    sm, sd = [], []
    t_imu = 0.0
    for k in range(1, 2400):
        t = k * DT
        while t_imu + 0.005 <= t + 1e-12:  # the IMU samples of this position tick
            obs.predict((0.05 * rng.standard_normal(), 0.0, 9.81), q, 0.005)
            t_imu += 0.005
        acc = obs.take_mean_accel()[0]
        obs.correct((5e-4 * rng.standard_normal(), 0.0, 1.0), DT)
        v, x = obs.v[0], 5e-4 * rng.standard_normal()
        meas.update_error(-x, -v, v, 0.0, DT, 0.0, acc)
        diff.update_error(-x, -v, v, 0.0, DT)
        sm.append(meas.s_dot)
        sd.append(diff.s_dot)
    assert np.std(sm[240:]) < 0.5 * np.std(sd[240:]), (np.std(sm[240:]), np.std(sd[240:]))


def test_the_trim_removes_an_accelerometer_bias_from_s_dot() -> None:
    """GIVEN a hover (s constant) and an accelerometer reading a constant bias of 0.2 m/s^2 WHEN s_dot is measured
    THEN without the trim s_dot settles at -0.2 (K_D x 0.2 on u), with the shipped trim it returns to 0 within
    60 s; a NaN acceleration (no IMU) falls back to the difference, with no kick."""
    raw, trimmed = _axis(0.0), _axis(0.1)
    for _ in range(int(60.0 / DT)):
        raw.update_error(0.01, 0.0, 0.0, 0.0, DT, 0.0, 0.2)
        trimmed.update_error(0.01, 0.0, 0.0, 0.0, DT, 0.0, 0.2)
    assert raw.s_dot == pytest.approx(-0.2, abs=1e-3)
    assert abs(trimmed.s_dot) < 1e-3
    trimmed.update_error(0.01, 0.0, 0.0, 0.0, DT, 0.0, math.nan)  # the IMU lost: differenced, s unchanged
    assert abs(trimmed.s_dot) < 1e-3


def test_filtered_derivative_trim_is_validated() -> None:
    with pytest.raises(ValueError, match="trim_hz"):
        FilteredDerivative(10.0).set_trim(-1.0)
    with pytest.raises(ValueError, match="trim_hz"):
        FilteredDerivative(10.0).set_trim(math.nan)


def test_observer_gives_the_mean_world_acceleration_of_the_tick_and_nan_when_it_coasts() -> None:
    """GIVEN the velocity observer WHEN two IMU samples are integrated (level, 0.3 m/s^2 then 0.5 m/s^2 forward
    specific force) THEN take_mean_accel gives their time-weighted mean with gravity removed, then starts afresh;
    coasting (the IMU not trusted) gives NaN, which the position loop reads as 'difference'."""
    obs = VelocityObserver(3.0, 9.81)
    obs.reset((0.0, 0.0, 1.0))
    q = (1.0, 0.0, 0.0, 0.0)
    obs.predict((0.3, 0.0, 9.81), q, 0.005)
    obs.predict((0.5, 0.0, 9.91), q, 0.005)
    ax, ay, az = obs.take_mean_accel()
    assert (ax, ay, az) == pytest.approx((0.4, 0.0, 0.05))
    assert all(math.isnan(c) for c in obs.take_mean_accel())  # nothing since
    obs.coast(0.005)
    assert all(math.isnan(c) for c in obs.take_mean_accel())


def test_shipped_position_loop_takes_s_dot_from_the_accelerometer_and_falls_back_without_it() -> None:
    """GIVEN the shipped configuration THEN sdot_source is accel; WHEN a tick has no measured acceleration (NaN, the
    IMU not trusted) THEN the position loop's output is exactly the differencing loop's; WHEN it has one THEN it
    differs (the source is used)."""
    import dataclasses

    cfg = load_config(ROOT / "config" / "quad.yaml")
    assert cfg.control.position.sdot_source == "accel"
    diff_cfg = dataclasses.replace(cfg, control=dataclasses.replace(
        cfg.control, position=dataclasses.replace(cfg.control.position, sdot_source="difference")))
    acc, dif, acc2 = build_position_controller(cfg), build_position_controller(diff_cfg), build_position_controller(cfg)
    sp = PositionSetpoint((0.0, 0.0, 1.0))
    outs = []
    for k in range(5):
        p, v = (0.01 * k, -0.004 * k, 1.0 - 0.002 * k), (0.02, -0.01, 0.003 * k)
        a = acc.update(p, v, sp, DT, k * DT, NO_ACCEL)
        d = dif.update(p, v, sp, DT, k * DT, (0.3, 0.1, -0.2))  # 'difference' ignores it
        m = acc2.update(p, v, sp, DT, k * DT, (0.3, 0.1, -0.2))
        outs.append((a, d, m))
    assert all(a == d for a, d, _ in outs)
    assert outs[-1][2].roll_rad != outs[-1][1].roll_rad
    with pytest.raises(ValueError, match="sdot_source"):
        PositionController("ftsmc", GAINS, GAINS, GAINS, 9.81, (0.0, 0.0, 0.0), 0.5, 2.0, 16.0, (6.0, 6.0, 6.0), 10.0,
                           2, "model")


def test_attitude_rate_sdot_differences_the_measured_rate_not_the_setpoint() -> None:
    """GIVEN the finite-time attitude loop with sdot_source 'rate' (a documented option, not shipped) WHEN the roll
    setpoint steps while the vehicle turns at a constant rate THEN s_dot is a p'(eps) eps_dot alone (the rate's
    difference is 0, x_ddot_d is 0): the setpoint's step is not differenced, where 'difference' sees it as a spike;
    an unknown source is refused."""
    from flightstack.control.attitude import AttitudeController
    from flightstack.messages import AttitudeSetpoint

    g = FtsmcGains(kp1=6.0, alpha=1.0, kp2=10.0, ki=0.5, kd=0.2, beta=0.9, band=0.0)
    args = ("ftsmc", g, g, g, (0.02, 0.02, 0.04), (0.0, 0.0, 0.0), (60.0, 60.0, 15.0), 30.0, 2)
    rate, diff = AttitudeController(*args, "rate"), AttitudeController(*args, "difference")
    dt = 0.005
    for k in range(40):
        sp = AttitudeSetpoint(k * dt, 0.0 if k < 20 else 0.05, 0.0, 0.0, 9.81)
        euler = (0.1 * k * dt, 0.0, 0.0)
        rate.update(euler, (0.1, 0.0, 0.0), sp, dt)
        diff.update(euler, (0.1, 0.0, 0.0), sp, dt)
        if k == 20:
            spike = abs(diff.axes[0].s_dot)
    ax = rate.axes[0]
    assert ax.s_dot == pytest.approx(6.0 * ax.eps_dot, rel=0.05)  # a p' eps_dot with p' = 1 (alpha 1, no band)
    assert spike > 10.0 * abs(ax.s_dot)
    with pytest.raises(ValueError, match="sdot_source"):
        AttitudeController(*args, "model")
