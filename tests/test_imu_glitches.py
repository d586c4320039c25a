"""IMU glitches: a bit flipped on the I2C wire is data to the master (flightstack/sense/imu.py, "Glitches").

Before the check, one read with the sign bits of gyro x and accel z flipped (`--fault imu-glitch@6`, hover, seed 1)
tilted the vehicle to 8 deg and moved it 68 mm off its hold; three in a row ended in ESTIMATOR_DIVERGED."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.messages import ImuSample
from flightstack.sense.imu import ImuSense
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl
from sim.world.faults import FaultSpecError, parse_fault
from sim.world.i2c import EmulatedBus

ROOT = Path(__file__).resolve().parents[1]
LEVEL = ((0.0, 0.0, 9.81), (0.0, 0.0, 0.0))


def sample(t, accel=LEVEL[0], gyro=LEVEL[1]) -> ImuSample:
    return ImuSample(t, accel, gyro, 25.0)


def test_a_lone_outlier_is_not_used_and_the_next_sample_is():
    s = ImuSense()
    assert s.update(sample(0.000), 0).sample_ok
    bad = s.update(sample(0.005, gyro=(-34.9, 0.0, 0.0)), 0)  # the sign bit of gyro x: -2000 deg/s
    assert not bad.sample_ok and bad.finite and bad.consecutive_failures == 1
    assert s.update(sample(0.010, gyro=(0.3, 0.0, 0.0)), 0).sample_ok
    assert s.glitches == 1
    assert not s.update(sample(0.015, accel=(0.0, 0.0, -147.0)), 0).sample_ok  # the sign bit of accel z: -15 g


def test_motion_a_vehicle_can_make_passes_every_sample():
    # 9.9 rad/s of rate change and 79 m/s^2 of specific-force change per sample, back and forth: all used
    s = ImuSense()
    for k in range(100):
        sign = 1.0 if k % 2 else -1.0
        h = s.update(sample(k * 0.005, accel=(0.0, 0.0, 9.81 + sign * 39.5), gyro=(sign * 4.95, 0.0, 0.0)), 0)
        assert h.sample_ok, k
    assert s.glitches == 0


def test_a_failed_read_allows_one_more_sample_of_motion():
    s = ImuSense()
    s.update(sample(0.000), 0)
    s.update(None, 1)
    assert s.update(sample(0.010, gyro=(15.0, 0.0, 0.0)), 0).sample_ok  # 15 <= 2 x 10 rad/s
    s.update(None, 1)
    assert not s.update(sample(0.020, gyro=(40.0, 0.0, 0.0)), 0).sample_ok  # 25 > 2 x 10


def test_a_jump_that_persists_counts_as_failed_reads_up_to_imu_failed():
    s = ImuSense()
    s.update(sample(0.0), 0)
    runs = [s.update(sample(0.005 * (k + 1), gyro=(20.0, 0.0, 0.0)), 0).consecutive_failures for k in range(12)]
    assert runs == list(range(1, 13))  # never "accepted after a while": no real motion makes the step


def test_non_finite_data_is_still_reported_as_such():
    s = ImuSense()
    s.update(sample(0.0), 0)
    h = s.update(sample(0.005, gyro=(float("nan"), 0.0, 0.0)), 0)
    assert not h.finite


class _Regs:
    def read(self, reg, n):
        return [reg + i for i in range(n)]

    def write(self, reg, data):
        pass


def test_the_emulated_bus_flips_the_given_bits_of_exactly_count_reads():
    bus = EmulatedBus()
    bus.attach(0x68, _Regs())
    clean = bus.read_i2c_block_data(0x68, 0x10, 4)
    bus.inject_bitflips(0x68, 3, ((1, 0x80), (3, 0x01)))
    assert bus.read_i2c_block_data(0x68, 0x10, 4) == [clean[0], clean[1] ^ 0x80, clean[2], clean[3] ^ 0x01]
    assert bus.read_i2c_block_data(0x68, 0x10, 2) == [clean[0], clean[1] ^ 0x80]  # a shorter read: its bytes only
    bus.clear_faults(0x68)  # the third is dropped with the address's faults
    assert bus.read_i2c_block_data(0x68, 0x10, 4) == clean
    with pytest.raises(ValueError):
        bus.inject_bitflips(0x68, 1, ((0, 0x100),))


@pytest.mark.parametrize("spec", ["imu-glitch@3::0", "imu-glitch@3::nan", "imu-glitch@3::1e9"])
def test_the_glitch_fault_refuses_a_count_out_of_range(spec):
    with pytest.raises(FaultSpecError):
        parse_fault(spec)


def fly(*faults: str):
    cfg = load_config([ROOT / "config" / "quad.yaml"])
    return Sitl(cfg, builtin_mission("hover"), seed=1, faults=[parse_fault(f) for f in faults]).run(timeout_s=60.0)


@pytest.mark.parametrize("reads", [1, 3])
def test_corrupted_reads_in_flight_leave_the_hover_as_it_was(reads):
    s = fly(f"imu-glitch@6::{reads}")
    assert s["failsafes"] == [] and s["ok"]
    assert s["imu"]["glitches"] == reads
    assert s["tracking_error"]["hold"]["max_m"] < 0.01  # 0.068 m with one such read before the check
    assert s["max_tilt_deg"] < 2.0


def test_a_stream_of_corrupted_reads_is_imu_failed_and_a_landing_on_mocap():
    s = fly("imu-glitch@6::40")
    first = s["failsafes"][0]
    assert first["failsafe"] == "IMU_FAILED" and "implausible" in first["why"]
    assert not s["crashed"] and s["touchdowns"][0]["speed_mps"] < 1.0
