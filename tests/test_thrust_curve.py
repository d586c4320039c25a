"""Thrust curve: ArduPilot's thrust-expo model (AP_MotorsMulticopter: T = (1 - e) a + e a^2, e = MOT_THST_EXPO).

T = thrust_max ((1 - e) a + e a^2), pulse = pulse_min + a (pulse_max - pulse_min).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightstack.actuate.thrust_curve import ThrustCurve

# Table 1 of the paper: F_i in [0, 5.4] N. Pulses: BLHeli_S 1000-2000 us calibration range with a
# minimum spinning pulse above the disarmed one.
TMAX = 5.4
PMIN, PMAX, PDIS = 1100.0, 1900.0, 1000.0

expos = st.sampled_from([0.0, 0.2, 0.65, 1.0]) | st.floats(0.0, 1.0)


def curve(expo: float = 0.65) -> ThrustCurve:
    return ThrustCurve(
        thrust_max_n=TMAX, pulse_min_us=PMIN, pulse_max_us=PMAX, disarmed_pulse_us=PDIS, expo=expo
    )


@settings(max_examples=200, deadline=None)
@given(expo=expos, pulse=st.floats(PMIN, PMAX))
def test_pulse_thrust_pulse_round_trip(expo: float, pulse: float) -> None:
    """GIVEN a pulse inside [pulse_min, pulse_max] WHEN converted to thrust and back THEN it is recovered."""
    c = curve(expo)
    assert c.pulse_from_thrust(c.thrust_from_pulse(pulse)) == pytest.approx(pulse, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(expo=expos, frac=st.floats(0.0, 1.0))
def test_thrust_pulse_thrust_round_trip(expo: float, frac: float) -> None:
    """GIVEN a thrust in [0, thrust_max] WHEN converted to a pulse and back THEN it is recovered."""
    c = curve(expo)
    t = frac * TMAX
    assert c.thrust_from_pulse(c.pulse_from_thrust(t)) == pytest.approx(t, abs=1e-9)


@pytest.mark.parametrize("expo", [0.0, 0.65, 1.0])
def test_forward_model_matches_hardware_md_formula(expo: float) -> None:
    """GIVEN command a WHEN the pulse for a is applied THEN T = Tmax((1-e)a + e a^2) (ArduPilot's thrust expo)."""
    c = curve(expo)
    for a in (0.0, 0.1, 0.25, 0.5, 0.8, 1.0):
        pulse = PMIN + a * (PMAX - PMIN)
        assert c.thrust_from_pulse(pulse) == pytest.approx(TMAX * ((1 - expo) * a + expo * a * a), abs=1e-12)


def test_inverse_matches_ardupilot_closed_form() -> None:
    """GIVEN e = 0.65 (MOT_THST_EXPO default) WHEN inverting THEN a = ((e-1) + sqrt((1-e)^2 + 4 e T)) / (2e).

    This is ArduPilot's form with lift_max = 1 (no battery compensation).
    """
    e = 0.65
    c = curve(e)
    for tn in (0.05, 0.3, 0.5, 0.9):
        a = ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * tn)) / (2.0 * e)
        assert c.pulse_from_thrust(tn * TMAX) == pytest.approx(PMIN + a * (PMAX - PMIN), abs=1e-9)


def test_clamps() -> None:
    """GIVEN out-of-range inputs WHEN converted THEN outputs clamp to the curve's ends.

    T <= 0 gives the minimum spinning pulse, not the disarmed pulse; a pulse below pulse_min gives 0 N.
    """
    c = curve()
    assert c.pulse_from_thrust(0.0) == PMIN
    assert c.pulse_from_thrust(-3.0) == PMIN
    assert c.pulse_from_thrust(float("nan")) == PMIN
    assert c.pulse_from_thrust(TMAX) == PMAX
    assert c.pulse_from_thrust(1e9) == PMAX
    assert c.thrust_from_pulse(PDIS) == 0.0
    assert c.thrust_from_pulse(PMIN - 50.0) == 0.0
    assert c.thrust_from_pulse(PMAX + 100.0) == TMAX
    assert c.disarmed_pulse_us == PDIS
    assert c.disarmed_pulse_us < c.pulse_from_thrust(0.0)


@pytest.mark.parametrize("expo", [0.0, 0.65, 1.0])
def test_monotonic(expo: float) -> None:
    """GIVEN an increasing thrust sweep WHEN mapped to pulses THEN pulses strictly increase (and back)."""
    c = curve(expo)
    thrusts = [TMAX * i / 200 for i in range(201)]
    pulses = [c.pulse_from_thrust(t) for t in thrusts]
    assert all(p1 > p0 for p0, p1 in zip(pulses, pulses[1:]))
    back = [c.thrust_from_pulse(PMIN + (PMAX - PMIN) * i / 200) for i in range(201)]
    assert all(t1 > t0 for t0, t1 in zip(back, back[1:]))


def test_pulses_from_thrusts_keeps_order() -> None:
    """GIVEN four motor thrusts WHEN mapped together THEN each equals the single-motor mapping, in order."""
    c = curve()
    thrusts = (0.0, 1.0, 2.7, 6.0)
    pulses = c.pulses_from_thrusts(thrusts)
    assert isinstance(pulses, tuple)
    assert pulses == tuple(c.pulse_from_thrust(t) for t in thrusts)
    assert pulses[0] == PMIN and pulses[3] == PMAX


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(thrust_max_n=0.0),
        dict(thrust_max_n=-1.0),
        dict(expo=-0.1),
        dict(expo=1.5),
        dict(pulse_min_us=1900.0, pulse_max_us=1900.0),
        dict(pulse_min_us=2000.0, pulse_max_us=1000.0),
        dict(disarmed_pulse_us=1150.0),
        dict(thrust_max_n=float("nan")),
    ],
)
def test_constructor_rejects_bad_parameters(kwargs: dict) -> None:
    """GIVEN an inconsistent parameter WHEN building the curve THEN ValueError."""
    params = dict(thrust_max_n=TMAX, pulse_min_us=PMIN, pulse_max_us=PMAX, disarmed_pulse_us=PDIS, expo=0.65)
    params.update(kwargs)
    with pytest.raises(ValueError):
        ThrustCurve(**params)
