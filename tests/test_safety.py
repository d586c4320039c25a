"""Safety logic on plain numbers: the failsafe state machine, the sliding-variable detector and pre-arm checks."""

from __future__ import annotations

import math

import pytest

from flightstack.config import default_config_path, load_config
from flightstack.runtime.build import safety_params
from flightstack.control.gains import FtsmcGains, reach_time_bound
from flightstack.supervise.failsafe import (Action, Failsafe, FailsafeMonitor, PreArmLimits, SlidingHealth,
                                prearm_failures)

TABLE2_ATT = FtsmcGains(kp1=6.0, alpha=1.0, kp2=10.0, ki=0.5, kd=0.2, beta=0.9)


CFG = load_config([default_config_path()])  # the shipped thresholds; a test overrides what it exercises


def monitor(**kw) -> tuple[FailsafeMonitor, list[str]]:
    said: list[str] = []
    return FailsafeMonitor(safety_params(CFG, **kw), on_event=said.append), said


def test_short_mocap_gap_is_ridden_through_and_clears():
    m, said = monitor(mocap_fresh_s=0.25, mocap_ride_through_s=0.5)
    m.check_mocap(1.0, 0.3)
    assert m.state == Failsafe.MOCAP_GAP and m.action == Action.HOLD
    m.check_mocap(1.1, 0.01)
    assert m.state == Failsafe.NONE and m.action == Action.NONE
    assert any("riding through" in s for s in said) and any("cleared" in s for s in said)


def test_long_mocap_loss_descends_blind_and_latches():
    m, _ = monitor(mocap_fresh_s=0.25, mocap_ride_through_s=0.5)
    m.check_mocap(1.0, 0.6)
    assert m.state == Failsafe.MOCAP_LOST and m.action == Action.BLIND_DESCENT
    m.check_mocap(2.0, 0.01)  # mocap back: the descent is not undone in the air
    assert m.action == Action.BLIND_DESCENT
    m.reset()
    assert m.state == Failsafe.NONE


def test_imu_failure_lands_on_mocap_attitude_or_disarms_without_it():
    m, _ = monitor(imu_max_consecutive_failures=10)
    m.check_imu(1.0, 9, 0, True, mocap_fresh=True)
    assert m.state == Failsafe.NONE
    m.check_imu(1.0, 10, 0, True, mocap_fresh=True)
    assert m.action == Action.LAND and m.attitude_from_mocap
    m2, _ = monitor()
    m2.check_imu(1.0, 0, 0, False, mocap_fresh=False)  # NaN and no mocap: nothing left to fly on
    assert m2.action == Action.DISARM and not m2.attitude_from_mocap
    m3, _ = monitor(imu_stuck_samples=40)
    m3.check_imu(1.0, 0, 40, True, mocap_fresh=True)
    assert m3.state == Failsafe.IMU_FAILED


def test_stronger_action_wins_and_weaker_does_not_downgrade():
    m, _ = monitor()
    m.check_geofence(1.0, (0.0, 0.0, 10.0))
    assert m.action == Action.LAND
    m.kill(1.1)
    assert m.state == Failsafe.KILL and m.action == Action.DISARM
    m.check_geofence(1.2, (0.0, 0.0, 10.0))
    assert m.state == Failsafe.KILL


def test_tipover_needs_the_tilt_to_persist():
    m, _ = monitor(tipover_tilt_rad=math.radians(60), tipover_time_s=0.3)
    m.check_attitude(0.0, math.radians(70), None)
    m.check_attitude(0.2, math.radians(70), None)
    assert m.state == Failsafe.NONE
    m.check_attitude(0.31, math.radians(70), None)
    assert m.state == Failsafe.TIPOVER and m.action == Action.DISARM


def test_estimator_divergence_blames_mocap_only_when_the_accelerometer_disagrees_with_it():
    m, _ = monitor(estimator_divergence_rad=math.radians(15), estimator_divergence_time_s=0.5)
    for t in (0.0, 0.6):
        m.check_attitude(t, 0.1, math.radians(20), mocap_innovation_m=0.0)
    assert m.state == Failsafe.ESTIMATOR_DIVERGED and m.attitude_from_mocap
    m2, _ = monitor(estimator_divergence_rad=math.radians(15), estimator_divergence_time_s=0.5)
    for t in (0.0, 0.6):
        m2.check_attitude(t, 0.1, math.radians(20), mocap_innovation_m=1.0)
    assert m2.state == Failsafe.MOCAP_INCONSISTENT and m2.action == Action.BLIND_DESCENT


def test_sustained_overruns_land_but_a_single_one_does_not():
    m, _ = monitor(overrun_window_s=1.0, overrun_max_per_window=20)
    m.check_overruns(0.0, 1)
    m.check_overruns(0.5, 5)
    assert m.state == Failsafe.NONE
    for i in range(20):
        m.check_overruns(0.6 + i * 0.01, 1)
    assert m.state == Failsafe.LOOP_OVERRUN and m.action == Action.LAND


def test_link_loss_holds_then_lands():
    m, _ = monitor(link_hold_s=2.0)
    m.check_link(0.0, True)
    assert m.action == Action.HOLD
    m.check_link(1.0, False)
    assert m.action == Action.NONE
    m.check_link(2.0, True)
    m.check_link(4.1, True)
    assert m.action == Action.LAND


def test_sliding_health_uses_the_reach_time_bound_15():
    # GIVEN the Table 2 attitude gains WHEN |s| jumps to 3.14 (30 deg) THEN the deadline is bound (15) + slack
    det = SlidingHealth(TABLE2_ATT, trigger=1.0, band=0.2, slack_s=1.0)
    bound = reach_time_bound(TABLE2_ATT, 3.1416)
    assert bound == pytest.approx(1.35, abs=0.01)
    assert not det.update(3.1416, 10.0)
    assert not det.update(2.0, 10.0 + bound + 0.9)
    assert det.update(2.0, 10.0 + bound + 1.1)  # still outside the band after the bound plus slack: fault
    det.reset()
    assert not det.update(3.1416, 20.0)
    assert not det.update(0.1, 21.0)  # reached the band in time: no fault, check disarmed
    assert det.deadline_s is None


def clear(**over):
    args = dict(imu_ok=True, gyro_calibrated=True, accel=(0.0, 0.0, 9.81), gyro=(0.0, 0.0, 0.0),
                est_tilt_rad=0.0, mocap_age_s=0.01, mocap_rate_hz=120.0, mocap_tilt_rad=0.0,
                mocap_yaw_rate_rads=0.0, lateness_p99_us=100.0, overruns_recent=0, failsafe=Failsafe.NONE,
                inside_geofence=True)
    args.update(over)
    return prearm_failures(PreArmLimits(), **args)


def test_prearm_passes_when_everything_is_fine_and_names_each_failure():
    assert clear() == []
    cases = {
        "IMU not healthy": dict(imu_ok=False),
        "gyro not calibrated": dict(gyro_calibrated=False),
        "estimator not converged": dict(est_tilt_rad=math.radians(8)),
        "no fresh mocap pose": dict(mocap_age_s=math.inf),
        "mocap rate": dict(mocap_rate_hz=20.0),
        "mocap tilt": dict(mocap_tilt_rad=math.radians(15)),
        "mocap yaw rate": dict(mocap_yaw_rate_rads=0.5),
        "loop timing": dict(overruns_recent=3),
        "not still and level": dict(gyro=(0.5, 0.0, 0.0), mocap_yaw_rate_rads=None),
        "in failsafe": dict(failsafe=Failsafe.KILL),
        "geofence": dict(inside_geofence=False),
    }
    for text, over in cases.items():
        reasons = clear(**over)
        assert any(text in r for r in reasons), (text, reasons)
