"""Shaped setpoints keep their jerk and snap bounded however short the move: the position loop feeds them to the
attitude loop as the tilt's rate and acceleration. A 1 mm goto (a HOLD <-> RTL flood next to home, from the ground
station's own id) once gave a snap of 10^4 m/s^4, lost the motors' authority and tipped the vehicle over."""

from __future__ import annotations

import math

import pytest

from flightstack.setpoints.missions import (MIN_RAMP_S, SHAPE_ACCEL_MPS2, trapezoid, trapezoid_duration,
                                            trapezoid_jerk_snap)


@pytest.mark.parametrize("distance", [1e-6, 1e-3, 0.01, 0.1, 0.125, 0.5, 2.0])
def test_a_move_of_any_length_has_bounded_jerk_and_snap_and_arrives(distance):
    a = SHAPE_ACCEL_MPS2
    dur = trapezoid_duration(distance, 0.5, a)
    ts = [dur * k / 400 for k in range(1, 401)]
    js = [trapezoid_jerk_snap(distance, 0.5, a, t) for t in ts]
    assert max(abs(j) for j, _ in js) <= 2 * math.pi * a / MIN_RAMP_S + 1e-9
    assert max(abs(s) for _, s in js) <= 4 * math.pi ** 2 * a / MIN_RAMP_S ** 2 + 1e-9
    s, v, acc = trapezoid(distance, 0.5, a, dur)
    assert s == pytest.approx(distance, rel=1e-9, abs=1e-12) and abs(v) < 1e-9 and abs(acc) < 1e-9
    assert max(abs(trapezoid(distance, 0.5, a, t)[2]) for t in ts) <= 2 * a + 1e-9  # raised cosine: peak 2 a
    assert dur >= 2 * MIN_RAMP_S - 1e-12


def test_a_long_move_keeps_its_profile():
    # a 2 m move at 0.5 m/s ramps in speed / accel = 1 s (above MIN_RAMP_S): unchanged by the bound
    assert trapezoid_duration(2.0, 0.5, 0.5) == 2.0 / 0.5 + 1.0
    assert trapezoid_duration(0.0, 0.5, 0.5) == 0.0


def test_the_position_loop_drops_a_feed_forward_no_shaped_setpoint_gives():
    from flightstack.config import load_config
    from flightstack.config.build import build_position_controller
    from flightstack.messages import PositionSetpoint
    from pathlib import Path

    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "quad.yaml")
    ctrl = build_position_controller(cfg)
    p = (0.0, 0.0, 1.0)
    calm = PositionSetpoint(p, (0.1, 0.0, 0.0), (0.2, 0.0, 0.0), yaw_rad=0.0, jerk_mps3=(0.5, 0.0, 0.0),
                            snap_mps4=(2.0, 0.0, 0.0))
    wild = PositionSetpoint(p, (0.1, 0.0, 0.0), (0.2, 0.0, 0.0), yaw_rad=0.0, jerk_mps3=(50.0, 90.0, 0.0),
                            snap_mps4=(1e4, -2e4, 0.0))
    sp = ctrl.update(p, (0.1, 0.0, 0.0), calm, 1 / 120, 0.0)
    assert sp.pitch_rate_rads != 0.0  # the shaping's feed-forward (the rate of (17)) is flown
    assert sp.pitch_accel_rads2 != 0.0  # and its acceleration (from the snap)
    sp = ctrl.update(p, (0.1, 0.0, 0.0), wild, 1 / 120, 1 / 120)
    assert (sp.roll_rate_rads, sp.pitch_rate_rads) == (0.0, 0.0)
    assert (sp.roll_accel_rads2, sp.pitch_accel_rads2) == (0.0, 0.0)


def test_the_position_loop_drops_an_acceleration_feed_forward_no_shaped_setpoint_gives():
    """GIVEN a setpoint with a calm jerk (a tilt rate of ~0.05 rad/s, flown) but a snap of 1e4 m/s^4 (a tilt
    acceleration of ~1000 rad/s^2; the shaped ramps give at most 79 m/s^4, ~8 rad/s^2) or a NaN snap WHEN the position
    loop turns it into an attitude setpoint THEN the rate is fed and the acceleration is dropped: the attitude loop
    would add it to the torque as it is. Without FF_MAX_ACCEL_RADS2 the 1000 rad/s^2 would be posted."""
    import math

    from flightstack.config import load_config
    from flightstack.config.build import build_position_controller
    from flightstack.control.position import FF_MAX_ACCEL_RADS2
    from flightstack.messages import PositionSetpoint
    from pathlib import Path

    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "quad.yaml")
    p = (0.0, 0.0, 1.0)
    for snap in ((1e4, -2e4, 0.0), (math.nan, 0.0, 0.0)):
        ctrl = build_position_controller(cfg)
        sp = PositionSetpoint(p, (0.1, 0.0, 0.0), (0.2, 0.0, 0.0), yaw_rad=0.0, jerk_mps3=(0.5, 0.0, 0.0),
                              snap_mps4=snap)
        out = ctrl.update(p, (0.1, 0.0, 0.0), sp, 1 / 120, 0.0)
        assert 0.0 < abs(out.pitch_rate_rads) < 0.1
        assert (out.roll_accel_rads2, out.pitch_accel_rads2) == (0.0, 0.0)
        _, _, ra, pa = ctrl._attitude_derivatives(*ctrl.u_virtual[:2], ctrl.u_virtual[2] + 9.81, ctrl.u1_mps2,
                                                  out.roll_rad, 0.0, 1.0, sp.jerk_mps3, sp.snap_mps4)  # yaw 0
        assert not (abs(ra) <= FF_MAX_ACCEL_RADS2 and abs(pa) <= FF_MAX_ACCEL_RADS2)  # what the bound refused
