"""Metrics on synthetic signals whose settling time, overshoot, rise time and phase are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.tools.metrics import (
    mean_tracking_error,
    overshoot_pct,
    phase_delay_rad,
    rise_time,
    rms,
    settling_time,
)


def first_order(t: np.ndarray, tau: float, initial: float = 0.0, target: float = 1.0) -> np.ndarray:
    return target + (initial - target) * np.exp(-t / tau)


def second_order(t: np.ndarray, zeta: float, wn: float, initial: float = 0.0, target: float = 1.0) -> np.ndarray:
    """Unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), scaled to the step initial -> target."""
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    phi = math.acos(zeta)
    unit = 1.0 - np.exp(-zeta * wn * t) / math.sqrt(1.0 - zeta * zeta) * np.sin(wd * t + phi)
    return initial + (target - initial) * unit


def second_order_settling(zeta: float, wn: float, band: float = 0.02) -> float:
    """Exact 2 % settling time of the unit step response, found independently of the code under test: the
    deviation at the k-th extremum t_k = k pi / wd is exp(-zeta wn t_k); between the last extremum above the band
    and the next zero of y - 1 the response is monotonic, so the band entry is found by bisection there."""
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    k = 1
    while math.exp(-zeta * wn * (k + 1) * math.pi / wd) > band:
        k += 1
    lo, hi = k * math.pi / wd, ((k + 1) * math.pi - math.acos(zeta)) / wd  # extremum k .. next zero crossing

    def dev(t: float) -> float:
        return abs(float(second_order(np.array([t]), zeta, wn)[0]) - 1.0)

    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if dev(mid) > band else (lo, mid)
    return 0.5 * (lo + hi)


T = np.arange(0.0, 10.0, 0.001)  # 1 kHz


# --------------------------------------------------------------------------------------------- step responses


def test_first_order_step() -> None:
    """GIVEN y = 1 - exp(-t/tau), tau = 0.25 s
    THEN 2 % settling = tau ln 50, 10-90 % rise = tau ln 9, no overshoot."""
    tau = 0.25
    y = first_order(T, tau)
    assert settling_time(T, y, 1.0) == pytest.approx(tau * math.log(50.0), abs=1e-3)
    assert settling_time(T, y, 1.0, band_frac=0.05) == pytest.approx(tau * math.log(20.0), abs=1e-3)
    assert rise_time(T, y, 1.0) == pytest.approx(tau * math.log(9.0), abs=1e-3)
    assert overshoot_pct(T, y, 1.0, 0.0) == 0.0


@pytest.mark.parametrize("zeta", [0.3, 0.5, 0.7])
def test_second_order_step(zeta: float) -> None:
    """GIVEN the step response of a second-order system, wn = 8 rad/s
    THEN overshoot = 100 exp(-pi zeta / sqrt(1 - zeta^2)) and the settling time equals the exact band entry."""
    wn = 8.0
    y = second_order(T, zeta, wn)
    assert overshoot_pct(T, y, 1.0, 0.0) == pytest.approx(100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)),
                                                          abs=1e-3)
    assert settling_time(T, y, 1.0) == pytest.approx(second_order_settling(zeta, wn), abs=1e-3)


def test_roll_regulation_from_minus_30_deg() -> None:
    """GIVEN a roll regulation -30 deg -> 0 (Table 3's scenario) as a second-order response, starting at t = 2 s
    THEN the metrics are measured in the direction of the step and from t[0]; overshoot is above 0, not below."""
    zeta, wn = 0.6, 6.0
    y = second_order(T, zeta, wn, initial=math.radians(-30.0), target=0.0)
    t = T + 2.0
    assert overshoot_pct(t, y, 0.0, math.radians(-30.0)) == pytest.approx(
        100.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), abs=1e-3)
    assert settling_time(t, y, 0.0) == pytest.approx(second_order_settling(zeta, wn), abs=1e-3)
    # the same curve read as a step upwards from -30 deg to -60 deg never settles there
    assert settling_time(t, y, math.radians(-60.0), initial=math.radians(-30.0)) == math.inf


def test_never_settles_and_already_settled() -> None:
    """GIVEN a sustained oscillation, and a signal inside the band from the start
    THEN settling is inf and 0 respectively; a rise that never reaches 90 % is inf."""
    y = 1.0 + 0.5 * np.cos(2 * math.pi * T)  # outside the band at the end of the record
    assert settling_time(T, y, 1.0, initial=0.0) == math.inf
    assert settling_time(T, np.full_like(T, 1.01), 1.0, initial=0.0) == 0.0
    assert rise_time(T, 0.5 * (1 - np.exp(-T)), 1.0, initial=0.0) == math.inf


def test_noise_robustness() -> None:
    """GIVEN the first-order response with Gaussian noise of 0.1 % of the step (seeded)
    THEN settling and rise time stay within 0.1 tau of the noise-free values, overshoot below 0.5 %."""
    rng = np.random.default_rng(42)
    tau = 0.25
    y = first_order(T, tau) + rng.normal(0.0, 0.001, T.size)
    assert settling_time(T, y, 1.0, initial=0.0) == pytest.approx(tau * math.log(50.0), abs=0.1 * tau)
    assert rise_time(T, y, 1.0, initial=0.0) == pytest.approx(tau * math.log(9.0), abs=0.1 * tau)
    assert overshoot_pct(T, y, 1.0, 0.0) < 0.5


def test_step_of_zero_size_is_refused() -> None:
    with pytest.raises(ValueError):
        settling_time(T, np.ones_like(T), 1.0)
    with pytest.raises(ValueError):
        overshoot_pct(T, np.ones_like(T), 1.0, 1.0)


# ---------------------------------------------------------------------------------------------- phase delay


@pytest.mark.parametrize("phase", [0.0, 0.3, 2.05, 2.92, math.pi, 5.0, 6.2])
def test_phase_delay_of_a_delayed_sine(phase: float) -> None:
    """GIVEN a 2 Hz reference (Fig. 8's roll tracking) and a response delayed by a known phase, with another
    amplitude and a DC offset, sampled at jittered instants
    THEN the phase delay is recovered to 0.01 rad (2.05 and 2.92 rad are the paper's F-time and PID values)."""
    rng = np.random.default_rng(1)
    f = 2.0
    t = np.cumsum(rng.uniform(0.004, 0.006, 1200))  # ~200 Hz with jitter, ~6 s
    ref = 0.3 * np.sin(2 * math.pi * f * t)
    act = 0.1 + 0.2 * np.sin(2 * math.pi * f * t - phase)
    got = phase_delay_rad(t, ref, act, f)
    assert 0.0 <= got < 2 * math.pi
    err = (got - phase + math.pi) % (2 * math.pi) - math.pi
    assert abs(err) < 0.01


def test_phase_delay_with_noise() -> None:
    """GIVEN a 0.5 Hz sine delayed by 1.2 rad with noise of 20 % of its amplitude
    THEN the estimate is within 0.05 rad."""
    rng = np.random.default_rng(7)
    f, phase = 0.5, 1.2
    t = np.arange(0.0, 12.0, 1.0 / 120.0)
    ref = np.sin(2 * math.pi * f * t)
    act = np.sin(2 * math.pi * f * t - phase) + rng.normal(0.0, 0.2, t.size)
    assert phase_delay_rad(t, ref, act, f) == pytest.approx(phase, abs=0.05)


def test_phase_delay_needs_two_periods() -> None:
    t = np.linspace(0.0, 0.9, 200)
    with pytest.raises(ValueError):
        phase_delay_rad(t, np.sin(t), np.sin(t), 2.0)  # 0.9 s < two 0.5 s periods


# ---------------------------------------------------------------------------------------------- errors, RMS


def test_mean_tracking_error_on_a_circle() -> None:
    """GIVEN the circle r = 0.5 m at 0.33 Hz (Fig. 10) and a vehicle on a circle of r = 0.6 m, same phase, 0.05 m
    higher THEN the mean Euclidean error is sqrt(0.1^2 + 0.05^2); rows with NaN (no pose) are left out."""
    t = np.arange(0.0, 6.0, 1.0 / 120.0)
    w = 2 * math.pi * 0.33
    ref = np.column_stack([0.5 * np.cos(w * t), 0.5 * np.sin(w * t), np.ones_like(t)])
    act = np.column_stack([0.6 * np.cos(w * t), 0.6 * np.sin(w * t), np.full_like(t, 1.05)])
    act[:10] = np.nan
    assert mean_tracking_error(ref, act) == pytest.approx(math.hypot(0.1, 0.05), rel=1e-12)
    with pytest.raises(ValueError):
        mean_tracking_error(ref, act[:, :2])


def test_rms() -> None:
    """RMS of A sin = A / sqrt(2) over whole periods; of a constant c, |c|."""
    t = np.arange(0.0, 2.0, 0.001)
    assert rms(0.7 * np.sin(2 * math.pi * 5 * t)) == pytest.approx(0.7 / math.sqrt(2), rel=1e-9)
    assert rms(np.full(10, -0.065)) == pytest.approx(0.065)
    with pytest.raises(ValueError):
        rms([])
