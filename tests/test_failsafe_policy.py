"""The failsafe policy on plain numbers: composition of simultaneous failsafes by the trust table
(flightstack.supervise.failsafe), the loss-of-authority detector, the blind descent and the mocap-attitude fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.config import default_config_path, load_config
from flightstack.runtime.build import safety_params
from flightstack.supervise.descent import BlindDescent, DescentParams
from flightstack.estimate.mocap_attitude import MocapAttitude
from flightstack.rotation import euler_to_quat
from flightstack.supervise.failsafe import (POLICY, Action, AuthorityMonitor, AuthorityParams, Failsafe, FailsafeMonitor,
                                Source)


CFG = load_config([default_config_path()])  # the shipped thresholds; a test overrides what it exercises


def monitor(**kw) -> tuple[FailsafeMonitor, list[str]]:
    said: list[str] = []
    return FailsafeMonitor(safety_params(CFG, **kw), on_event=said.append), said


# ---------------------------------------------------------------------------------------------- composition

def lose_imu(m, t):
    m.check_imu(t, 10, 0, True, mocap_fresh=True)


def lose_mocap(m, t):
    m.check_mocap(t, 1.0)


def inconsistent_mocap(m, t):
    m.check_mocap_rate(t, 100.0)


def diverge_estimate(m, t):
    for dt in (0.0, 0.6):
        m.check_attitude(t + dt, 0.05, math.radians(30), mocap_innovation_m=0.0)


def lose_authority(m, t):
    m.check_authority(t, True)


def breach_fence(m, t):
    m.check_geofence(t, (50.0, 0.0, 1.0))


FAULTS = {"imu": lose_imu, "mocap": lose_mocap, "mocap-inconsistent": inconsistent_mocap,
          "estimate": diverge_estimate, "authority": lose_authority, "fence": breach_fence}
ATTITUDE_GONE = {"imu", "estimate"}
MOCAP_GONE = {"mocap", "mocap-inconsistent"}


@pytest.mark.parametrize("first", sorted(FAULTS))
@pytest.mark.parametrize("second", sorted(FAULTS))
def test_every_pair_of_failsafes_composes_to_an_action_its_sources_can_fly(first, second):
    # GIVEN one failsafe active WHEN a second one comes THEN the action is the strongest that the sources still
    # trusted can fly, and it never needs a source that either fault declared bad
    m, said = monitor()
    FAULTS[first](m, 1.0)
    FAULTS[second](m, 2.0)
    lost = {first, second}
    if second == "estimate" and first in MOCAP_GONE:
        lost = {first}  # nothing trusted left to compare the estimate with: no divergence can be seen
    if lost & ATTITUDE_GONE and lost & MOCAP_GONE:
        # nothing says which way is up: disarm, and say why
        assert m.state == Failsafe.NO_ATTITUDE and m.action == Action.DISARM
        assert m.attitude_source == Source.NONE
        assert any("cannot run on the trusted sources" in s for s in said)
    elif lost & MOCAP_GONE:
        assert m.action == Action.BLIND_DESCENT and m.attitude_source == Source.ESTIMATE
    elif lost & ATTITUDE_GONE:
        assert m.action == Action.LAND and m.attitude_source == Source.MOCAP
    else:
        assert m.action == Action.LAND and m.attitude_source == Source.ESTIMATE
    wanted = max(POLICY[k][0] for k in m.active)
    assert m.action >= wanted  # the worst wins
    if m.action in (Action.HOLD, Action.LAND):
        assert m.trusts(Source.MOCAP) and m.attitude_source != Source.NONE
    if m.action == Action.BLIND_DESCENT:
        assert m.trusts(Source.IMU | Source.ESTIMATE)


def test_a_disarm_for_want_of_an_attitude_latches_when_a_source_returns():
    m, _ = monitor()
    lose_imu(m, 1.0)
    m.check_mocap(1.5, 0.3)  # poses late: the mocap attitude is not fresh, nothing to fly on
    assert m.action == Action.DISARM and m.state == Failsafe.NO_ATTITUDE
    m.check_mocap(1.6, 0.01)  # the poses come back: a disarm in the air is not undone
    assert m.action == Action.DISARM
    m.reset()
    assert m.action == Action.NONE and m.trusted == Source.IMU | Source.ESTIMATE | Source.MOCAP | Source.ACTUATORS


def test_a_source_once_bad_stays_bad_until_disarmed_on_the_ground():
    m, _ = monitor()
    inconsistent_mocap(m, 1.0)
    m.check_mocap(2.0, 0.01)  # fresh, well-formed poses again
    assert not m.trusts(Source.MOCAP) and m.action == Action.BLIND_DESCENT
    lose_imu(m, 3.0)
    assert m.action == Action.DISARM  # the IMU is gone and mocap is not taken back


def test_self_clearing_failsafes_reveal_the_next_worst():
    m, _ = monitor(link_hold_s=2.0)
    m.check_link(0.0, True)
    m.check_mocap(0.1, 0.3)  # a mocap gap on top of a link loss: both hold
    assert m.action == Action.HOLD
    breach_fence(m, 0.2)
    assert m.action == Action.LAND and m.state == Failsafe.GEOFENCE
    m.check_mocap(0.3, 0.01)
    m.check_link(0.4, False)  # both hold-level conditions clear; the fence landing stays
    assert m.action == Action.LAND and m.state == Failsafe.GEOFENCE


def test_history_records_each_new_failsafe_once():
    m, _ = monitor()
    for t in (1.0, 1.1, 1.2):
        breach_fence(m, t)
    lose_authority(m, 1.3)
    assert [h[1] for h in m.history] == ["GEOFENCE", "AUTHORITY_LOST"]
    assert m.yaw_released


# ------------------------------------------------------------------------------------------------ authority

def run_authority(residual_rads2, saturated, noise_rads=0.0, seconds=1.0, seed=1):
    """A plant that does what the motors allow: measured angular acceleration = lagged command - residual."""
    rng = np.random.default_rng(seed)
    mon = AuthorityMonitor(AuthorityParams(), motor_columns=[(3.6, -3.6), (-3.6, -3.6), (-3.6, 3.6), (3.6, 3.6)])
    dt, w, lag, fired = 0.005, 0.0, 0.0, None
    for k in range(int(seconds / dt)):
        t = k * dt
        u = 5.0 * math.sin(2 * math.pi * 1.5 * t)
        lag += dt / (0.03 + dt) * (u - lag)
        r = residual_rads2 if t >= 0.5 else 0.0
        w += (lag - r) * dt
        if mon.update(u, 0.0, w + rng.normal(0.0, noise_rads), 0.0, saturated and t >= 0.5, dt) and fired is None:
            fired = t - 0.5
    return fired, mon


def test_authority_loss_is_caught_within_0_3_s_while_saturated():
    fired, mon = run_authority(14.0, saturated=True)
    assert fired is not None and fired <= 0.3


def test_an_unexplained_torque_without_saturation_is_flown_on():
    # a weaker motor that the integrators compensate: the controller still has margin
    fired, _ = run_authority(14.0, saturated=False)
    assert fired is None


def test_gyro_vibration_does_not_trip_it_and_stronger_vibration_raises_the_threshold():
    # the Fig. 6b vibration level (0.47 rad/s per sample) with the controller saturating all the time
    fired, _ = run_authority(0.0, saturated=True, noise_rads=0.47, seconds=6.0)
    assert fired is None
    fired, mon = run_authority(0.0, saturated=True, noise_rads=2.0, seconds=6.0)
    assert fired is None and mon.threshold > 2.0 * AuthorityParams().residual_rads2


def test_the_suspect_motor_is_the_one_whose_deficit_explains_the_residual():
    _, mon = run_authority(14.0, saturated=True)
    mon.residual = (-4.0, 4.0)  # roll down, pitch up: motor 2's column (-3.6, 3.6) lost thrust
    assert mon.suspect_motor() == 2


# -------------------------------------------------------------------------------------------- blind descent

def test_blind_descent_descends_damps_drift_and_detects_touchdown_by_probing():
    g = 9.81
    d = BlindDescent(DescentParams(rate_mps=0.5), g)
    d.start(0.0, 1.0)  # 1 m up: the probe starts at 1 / 0.5 + 1 = 3 s
    cmd = d.update(0.1, (0.4, 0.0, 0.0), (0.0, 0.0, g), 0.0)
    assert cmd.u1_mps2 == pytest.approx(g + 2.0 * (-0.5))  # not yet descending at the rate: less thrust
    assert cmd.pitch_rad < 0.0 and abs(cmd.roll_rad) < 1e-12  # drifting +x (forward): pitch back
    assert abs(cmd.pitch_rad) <= math.radians(15.0) + 1e-12
    cmd = d.update(3.0, (0.0, 0.0, -0.5), (0.0, 0.0, 0.7 * g), 0.0)  # probe, and the accelerometer reads less
    assert cmd.u1_mps2 == pytest.approx(0.85 * g) and not cmd.touchdown
    cmd = d.update(3.1, (0.0, 0.0, -0.5), (0.0, 0.0, 0.7 * g), 0.0)  # still in the air: descend, retry in 1 s
    assert cmd.u1_mps2 != pytest.approx(0.85 * g)
    t, down = 4.0, False
    while t < 5.0 and not down:  # on the ground: 1 g whatever the thrust
        down = d.update(t, (0.0, 0.0, 0.0), (0.0, 0.0, g), 0.0).touchdown
        t += 0.01
    assert down and 4.5 <= t <= 4.6


# ------------------------------------------------------------------------------------- mocap-attitude source

def test_mocap_attitude_learns_the_gyro_bias_and_flies_on_the_corrected_gyro():
    # GIVEN a vehicle rolling at 0.3 rad/s, a gyro with a 1 rad/s bias on x, poses at 120 Hz
    ma = MocapAttitude(rate_cutoff_hz=15.0, bias_tau_s=0.3)
    t, seq, roll = 0.0, 0, 0.0
    for k in range(240):  # 2 s of attitude ticks at 200 Hz
        t = k * 0.005
        roll = 0.3 * t
        ma.gyro((0.3 + 1.0, 0.0, 0.0))
        if int(t * 120) != seq:
            seq = int(t * 120)
            ma.pose(seq, euler_to_quat(0.3 * seq / 120, 0.0, 0.0), seq / 120)
    assert ma.bias[0] == pytest.approx(1.0, abs=0.02)
    assert ma.rates(imu_ok=True)[0] == pytest.approx(0.3, abs=0.02)
    assert ma.rates(imu_ok=False)[0] == pytest.approx(0.3, abs=0.05)  # differenced poses without the IMU


def test_mocap_attitude_rates_continue_after_a_new_time_base():
    # GIVEN poses of a vehicle rolling at 0.3 rad/s WHEN the bridge restarts and its timestamps start again at 0
    # THEN the differenced rates pick up again from the new time base (they froze before)
    ma = MocapAttitude()
    for k in range(60):
        ma.pose(k, euler_to_quat(0.3 * k / 120, 0.0, 0.0), 100.0 + k / 120)
    for k in range(60, 120):
        ma.pose(k, euler_to_quat(0.3 * k / 120, 0.0, 0.0), (k - 60) / 120)
    assert ma.rates(imu_ok=False)[0] == pytest.approx(0.3, abs=0.02)
    assert ma.euler[0] == pytest.approx(0.3 * 119 / 120)
