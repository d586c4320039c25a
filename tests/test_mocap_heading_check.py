"""The mocap heading against the gyro in flight (flightstack/supervise/heading.py), unit by unit and in SITL.

Before the check, a mocap heading turning at 0.5 rad/s while the vehicle did not (`--fault mocap-spin@6`, a wrong
rigid body) was caught 5.5 s later by the estimator-divergence check, which blamed the estimate, landed on the
spinning mocap attitude, left the geofence and hit the ground at 6.1 m/s (hover, seed 1)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import load_config
from flightstack.rotation import euler_to_quat
from flightstack.setpoints.missions import builtin_mission
from flightstack.supervise.heading import HEADING_MEMORY_S, HeadingCheck
from sim.sitl import Sitl
from sim.world.faults import parse_fault

ROOT = Path(__file__).resolve().parents[1]
POSE_DT, TICK_DT = 1.0 / 120.0, 1.0 / 200.0


def fly_check(seconds: float, mocap_yaw, gyro_yaw_rate, roll=0.0, pitch=0.0, latency_s=0.0, noise_rad=0.0,
              seed=0) -> list[float]:
    """Feed a HeadingCheck a vehicle whose true heading rate is gyro_yaw_rate(t) (the gyro's body rates for that
    Euler rate at the given roll / pitch) and poses whose heading is mocap_yaw(t - latency_s) (+ noise)."""
    rng = np.random.default_rng(seed)
    chk = HeadingCheck(gap_s=0.25)
    chk.latency_s = latency_s
    out, t, next_pose = [], 0.0, 0.0
    while t < seconds:
        # body rates whose ZYX heading rate is r at this roll and pitch (w_y = 0 here: psi_dot = w_z cos(roll) / cos(pitch))
        r = gyro_yaw_rate(t)
        chk.gyro((0.0, 0.0, r * math.cos(pitch) / math.cos(roll)), roll, pitch, TICK_DT)
        t += TICK_DT
        if t >= next_pose:
            q = euler_to_quat(roll, pitch, mocap_yaw(t - latency_s) + noise_rad * rng.standard_normal())
            d = chk.pose(q, t)
            if d is not None:
                out.append(d)
            next_pose += POSE_DT
    return out


def test_a_heading_both_agree_on_accumulates_nothing_whatever_the_tilt_and_the_turns():
    # a vehicle rolled 20 deg, pitched 10 deg, turning at 2 rad/s through many full turns (the wrap at +-pi)
    d = fly_check(8.0, lambda t: 2.0 * t, lambda t: 2.0, roll=math.radians(20), pitch=math.radians(10))
    assert max(abs(x) for x in d) < 1e-6


def test_a_spin_the_gyro_does_not_see_accumulates_at_its_rate_and_saturates_at_rate_times_memory():
    r = 0.05
    d = fly_check(40.0, lambda t: r * t, lambda t: 0.0)
    assert d[-1] == pytest.approx(r * HEADING_MEMORY_S * (1.0 - math.exp(-40.0 / HEADING_MEMORY_S)), rel=1e-3)
    early = fly_check(1.0, lambda t: -0.5 * t, lambda t: 0.0)
    assert early[-1] == pytest.approx(-0.5 * 1.0 * math.exp(-0.5 / HEADING_MEMORY_S), rel=0.02)  # sign kept


def test_mocap_noise_telescopes_instead_of_adding_up():
    # 2 mrad of heading noise per pose for 60 s: the accumulated disagreement stays at the noise's own scale
    d = fly_check(60.0, lambda t: 0.0, lambda t: 0.0, noise_rad=0.002, seed=3)
    assert max(abs(x) for x in d) < 0.015  # far below the 10 deg (0.17 rad) default


def test_the_pose_latency_is_carried_back_on_the_gyro():
    # poses 20 ms late while the yaw rate steps 0 -> 15 rad/s (a vehicle spinning up with yaw released): without
    # the compensation the step leaves 15 x 0.02 = 0.3 rad (17 deg) in the sum; with it, only the step's own edge
    rate = lambda t: 0.0 if t < 1.0 else 15.0
    yaw = lambda t: 0.0 if t < 1.0 else 15.0 * (t - 1.0)
    uncompensated = fly_check(2.0, lambda t: yaw(t - 0.02), rate)
    compensated = fly_check(2.0, yaw, rate, latency_s=0.02)
    assert abs(uncompensated[-1]) > 0.25
    assert abs(compensated[-1]) < 0.08


def test_a_gap_restarts_the_comparison():
    chk = HeadingCheck(gap_s=0.25)
    assert chk.pose(euler_to_quat(0, 0, 0.0), 1.0) is None
    chk.gyro((0.0, 0.0, 0.0), 0.0, 0.0, 0.5)
    assert chk.pose(euler_to_quat(0, 0, 1.0), 1.5) is None  # 0.5 s later: a gap, not a 1 rad disagreement
    assert chk.pose(euler_to_quat(0, 0, 1.0), 1.51) == pytest.approx(0.0)


def fly(*faults: str, seed: int = 1):
    cfg = load_config([ROOT / "config" / "quad.yaml"])
    sitl = Sitl(cfg, builtin_mission("hover"), seed=seed, faults=[parse_fault(f) for f in faults])
    return sitl.run(timeout_s=60.0)


@pytest.mark.parametrize("rate, within_s", [(0.5, 0.6), (-3.0, 0.3), (0.05, 4.5)])
def test_a_mocap_heading_spinning_in_flight_is_blamed_on_mocap_and_the_vehicle_descends_softly(rate, within_s):
    s = fly(f"mocap-spin@6::{rate}")
    onset = next(f["t_s"] for f in s["faults"] if f["event"] == "mocap-spin started")
    first = s["failsafes"][0]
    assert first["failsafe"] == "MOCAP_INCONSISTENT" and "heading" in first["why"], s["failsafes"]
    assert first["t_s"] - onset <= within_s
    assert not s["crashed"] and not s["armed_at_end"]
    assert s["touchdowns"][0]["speed_mps"] < 1.0


def test_a_vehicle_spinning_with_yaw_released_is_not_blamed_on_mocap():
    # a motor at 30 %: AUTHORITY_LOST lands with yaw released and the vehicle spins; mocap sees what the gyro sees
    s = fly("motor-efficiency@6::0.3")
    assert [f["failsafe"] for f in s["failsafes"]] == ["AUTHORITY_LOST"]


@pytest.mark.parametrize("sigma", [0.005, 0.47])
def test_a_noisy_gyro_raises_the_limit_instead_of_blaming_mocap(sigma):
    # white rate noise sigma (rad/s per 200 Hz sample; 0.47: the Fig. 6b experiments' gyro), no spin: the noise's own
    # random walk stays under the noise floor, and the floor is sigma's 5 x sqrt(tau dt / 2) (0.37 rad for 0.47;
    # before the floor, that noise reached 11 deg in a 10 s roll-step experiment and blamed mocap)
    rng = np.random.default_rng(7)
    chk = HeadingCheck(gap_s=0.25)
    worst, t, next_pose = 0.0, 0.0, 0.0
    while t < 60.0:
        chk.gyro((0.0, 0.0, sigma * rng.standard_normal()), 0.0, 0.0, TICK_DT)
        t += TICK_DT
        if t >= next_pose:
            d = chk.pose(euler_to_quat(0.0, 0.0, 0.0), t)
            if d is not None and t > 5.0:  # after the noise estimate settled
                worst = max(worst, abs(d) / max(math.radians(10.0), chk.noise_floor_rad))
            next_pose += POSE_DT
    expected = 5.0 * sigma * math.sqrt(HEADING_MEMORY_S * TICK_DT / 2.0)
    assert chk.noise_floor_rad == pytest.approx(expected, rel=0.1)
    assert worst < 1.0
    if sigma < 0.01:
        assert chk.noise_floor_rad < math.radians(1.0)  # a real MPU-9250's noise leaves the 10 deg limit in charge
