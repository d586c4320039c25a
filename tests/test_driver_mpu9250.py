"""MPU-9250 driver against the emulated chip on the emulated bus (register map RM-MPU-9250A-00)."""

from __future__ import annotations

import errno
import math
from collections.abc import Callable

import numpy as np
import pytest

from drivers.mpu9250 import (
    ImuConfigError,
    ImuIdentityError,
    ImuNotStillError,
    Mpu9250,
)
from sim.world.i2c import EmulatedBus
from sim.world.mpu9250_sim import Mpu9250Sim

G = 9.80665
ADDR = 0x68
# sensor = M . body with a non-symmetric M (so M and M^T differ): sensor x = body y, y = body z, z = body x
MOUNT = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0))

Vec3 = tuple[float, float, float]


class World:
    """Fake clock + the plant's truth; sleep() advances time and samples the chip at its own rate."""

    def __init__(self, sim_kwargs: dict | None = None, seed: int = 0) -> None:
        self.t = 0.0
        self.sim = Mpu9250Sim(self.now, np.random.default_rng(seed), **(sim_kwargs or {}))
        self.bus = EmulatedBus(now_s=self.now, record=True)
        self.bus.attach(ADDR, self.sim)
        self.specific_force: Callable[[float], Vec3] = lambda t: (0.0, 0.0, G)
        self.omega: Callable[[float], Vec3] = lambda t: (0.0, 0.0, 0.0)
        self._next_sample_t = 0.0
        self.slept = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.slept += dt
        end = self.t + dt
        while self._next_sample_t <= end:
            self.t = self._next_sample_t
            self.sim.sample(self.t, self.specific_force(self.t), self.omega(self.t))
            self._next_sample_t += self.sim.sample_period_s
        self.t = end

    def driver(self, **kw) -> Mpu9250:
        return Mpu9250(self.bus, ADDR, sleep_s=self.sleep, now_s=self.now, **kw)


def test_constructor_does_not_touch_the_bus():
    w = World()
    w.driver()
    assert w.bus.transactions == 0


def test_configure_sequence_leaves_the_registers_as_intended():
    # GIVEN a chip with leftovers from an earlier run (FCHOICE_B set, 250 dps)
    w = World()
    w.bus.write_byte_data(ADDR, 0x1B, 0x03)
    w.bus.log.clear()
    drv = w.driver(dlpf_cfg=2, gyro_fs_dps=2000, accel_fs_g=16, sample_rate_hz=200)
    # WHEN open()
    drv.open()
    # THEN WHO_AM_I was read before anything was written, and the first write is H_RESET
    first = w.bus.log[0]
    assert (first.kind, first.register) == ("read", 0x75)
    writes = w.bus.writes(ADDR)
    assert writes[0] == (0x6B, (0x80,))
    assert writes[1] == (0x6B, (0x01,))
    # AND the registers hold the configuration table's values
    regs = w.sim.regs
    expected = {
        0x6B: 0x01,  # PWR_MGMT_1: CLKSEL = 1 (PLL)
        0x6C: 0x00,  # PWR_MGMT_2: all axes on
        0x1A: 0x02,  # CONFIG: DLPF_CFG = 2 (92 Hz)
        0x19: 0x04,  # SMPLRT_DIV = 1000/200 - 1
        0x1B: 0x18,  # GYRO_CONFIG: +-2000 dps, FCHOICE_B = 00
        0x1C: 0x18,  # ACCEL_CONFIG: +-16 g
        0x1D: 0x02,  # ACCEL_CONFIG2: A_DLPF_CFG = 2 (99 Hz), ACCEL_FCHOICE_B = 0
        0x6A: 0x00,  # USER_CTRL: I2C_MST_EN = 0 (bypass)
        0x37: 0x02,  # INT_PIN_CFG: BYPASS_EN
        0x38: 0x01,  # INT_ENABLE: RAW_RDY_EN
    }
    assert {r: regs[r] for r in expected} == expected
    assert w.sim.sample_rate_hz == 200.0
    # AND it waited >= 100 ms after the reset and 200 ms after the clock select (kriswiner/PX4 sequence)
    assert w.slept >= 0.3
    assert drv.part_name == "MPU-9250" and drv.has_magnetometer
    assert drv.check_config() == []


def test_check_config_names_a_register_that_changed():
    # GIVEN a configured chip  WHEN something (a brown-out, a glitch) changes CONFIG
    w = World()
    drv = w.driver()
    drv.open()
    w.sim.regs[0x1A] = 0x00
    # THEN check_config reports CONFIG with expected and found values
    problems = drv.check_config()
    assert len(problems) == 1
    assert "CONFIG (0x1A)" in problems[0] and "0x02" in problems[0] and "0x00" in problems[0]
    # AND a full power cycle (everything back to reset values) is caught too
    w.sim.power_cycle()
    w.t += 0.2
    assert len(drv.check_config()) >= 5


def test_readback_mismatch_raises_imuconfigerror_naming_the_register():
    # GIVEN a chip whose SMPLRT_DIV does not take writes (a wrapper: the compiled world's chip class is native and
    # takes no interpreted subclass)
    class Broken:
        def __init__(self, chip: Mpu9250Sim):
            self.chip = chip

        def write(self, reg: int, data: list[int]) -> None:
            if reg == 0x19:
                return
            self.chip.write(reg, data)

        def __getattr__(self, name: str):
            return getattr(self.chip, name)

    w = World()
    w.bus.detach(ADDR)
    w.sim = Broken(Mpu9250Sim(w.now, np.random.default_rng(0)))
    w.bus.attach(ADDR, w.sim)
    with pytest.raises(ImuConfigError) as info:
        w.driver().open()
    assert info.value.name == "SMPLRT_DIV"
    assert (info.value.expected, info.value.found) == (4, 0)
    assert "SMPLRT_DIV (0x19)" in str(info.value)


def test_read_returns_si_truth_in_the_body_frame_with_a_rotated_mounting():
    # GIVEN the board mounted rotated (MOUNT) and the driver told so, noise-free chip
    w = World({"mounting": MOUNT, "temp_c": 31.5})
    truth_f = (1.5, -2.0, 9.0)  # m/s^2, body FLU
    truth_w = (0.3, -0.7, 1.1)  # rad/s, body FLU
    w.specific_force = lambda t: truth_f
    w.omega = lambda t: truth_w
    drv = w.driver(mounting=MOUNT)
    drv.open()
    w.sleep(0.05)  # let the DLPF settle
    s = drv.read(w.t)
    # THEN the sample equals the truth within one LSB (+-16 g: 9.80665/2048 m/s^2; +-2000 dps: 1/16.4 deg/s)
    assert s is not None and drv.data_ready
    assert s.t_s == w.t
    for got, want in zip(s.accel_mps2, truth_f):
        assert got == pytest.approx(want, abs=G / 2048)
    for got, want in zip(s.gyro_rads, truth_w):
        assert got == pytest.approx(want, abs=math.radians(1 / 16.4))
    assert s.temp_c == pytest.approx(31.5, abs=1 / 333.87)


def test_read_at_rest_level_is_plus_one_g_on_z():
    w = World()
    drv = w.driver()
    drv.open()
    w.sleep(0.02)
    s = drv.read(w.t)
    assert s.accel_mps2[2] == pytest.approx(G, abs=G / 2048)
    assert abs(s.accel_mps2[0]) < 0.01 and abs(s.accel_mps2[1]) < 0.01


def test_read_is_one_15_byte_burst_from_int_status():
    w = World()
    drv = w.driver()
    drv.open()
    w.bus.log.clear()
    w.sleep(0.005)
    drv.read(w.t)
    assert [(t.kind, t.register, len(t.data)) for t in w.bus.log] == [("read", 0x3A, 15)]


def test_stale_reads_are_counted_when_no_new_sample_arrived():
    w = World()
    drv = w.driver()
    drv.open()
    w.sleep(0.005)
    assert drv.read(w.t) is not None and drv.data_ready
    # WHEN read again before the next 5 ms sample  THEN data_ready is False and stale_reads counts it
    s = drv.read(w.t)
    assert s is not None and not drv.data_ready
    assert drv.stale_reads == 1


def test_nack_burst_retries_counts_and_recovers():
    # GIVEN retries = 1 and 3 NACKs injected
    w = World()
    drv = w.driver(retries=1)
    drv.open()
    w.sleep(0.005)
    w.bus.inject_nack(ADDR, 3)
    # WHEN read twice
    first = drv.read(w.t)
    # THEN the first call fails both attempts
    assert first is None
    assert (drv.consecutive_failures, drv.total_failures) == (1, 1)
    # AND the second fails once and succeeds on the retry
    second = drv.read(w.t)
    assert second is not None
    assert drv.errors_by_errno[errno.EREMOTEIO] == 3
    assert (drv.consecutive_failures, drv.total_failures) == (0, 1)
    # WHEN a longer burst hits  THEN consecutive_failures counts the failed calls, and recovery resets it
    w.bus.inject_nack(ADDR, 6)
    assert [drv.read(w.t) for _ in range(3)] == [None, None, None]
    assert drv.consecutive_failures == 3
    assert drv.read(w.t) is not None
    assert drv.consecutive_failures == 0
    assert drv.total_failures == 4


def test_timeouts_are_counted_separately():
    w = World()
    drv = w.driver(retries=1)
    drv.open()
    w.bus.inject_timeout(ADDR, 1)
    assert drv.read(w.t) is not None
    assert drv.errors_by_errno[errno.ETIMEDOUT] == 1
    assert drv.errors_by_errno[errno.EREMOTEIO] == 0


def test_non_retryable_errors_propagate():
    w = World()
    drv = w.driver()
    drv.open()
    w.bus.inject_error(ADDR, errno.EOPNOTSUPP)
    with pytest.raises(OSError) as info:
        drv.read(w.t)
    assert info.value.errno == errno.EOPNOTSUPP


def test_wrong_who_am_i_raises_identity_error_naming_the_value():
    # GIVEN a chip answering WHO_AM_I = 0x68 (an MPU-6050)
    w = World({"who_am_i": 0x68})
    with pytest.raises(ImuIdentityError) as info:
        w.driver().open()
    assert info.value.found == 0x68
    assert "0x68" in str(info.value)
    # AND nothing was written to the unknown chip
    assert w.bus.writes(ADDR) == []


@pytest.mark.parametrize("who,part,mag", [(0x70, "MPU-6500", False), (0x73, "MPU-9255", True)])
def test_related_parts_are_accepted_with_the_magnetometer_flag(who, part, mag):
    # WHO_AM_I 0x70: an MPU-6500 (no AK8963 magnetometer); 0x73: an MPU-9255
    w = World({"who_am_i": who})
    drv = w.driver()
    drv.open()
    assert (drv.part_name, drv.has_magnetometer, drv.who_am_i) == (part, mag, who)


def test_no_device_raises_identity_error_with_the_address():
    w = World()
    w.bus.detach(ADDR)
    with pytest.raises(ImuIdentityError) as info:
        w.driver().open()
    assert info.value.found is None
    assert "0x68" in str(info.value)


def test_gyro_calibration_removes_a_known_bias():
    # GIVEN a chip with a sensor-frame gyro bias and realistic noise, mounted rotated, vehicle at rest
    bias_sensor = (0.02, -0.03, 0.015)
    w = World({"mounting": MOUNT, "gyro_bias_rads": bias_sensor, "gyro_noise_rads": 0.003,
               "accel_noise_mps2": 0.05}, seed=3)
    drv = w.driver(mounting=MOUNT)
    drv.open()
    # WHEN calibrated
    bias = drv.calibrate_gyro(n_samples=400)
    # THEN the bias is M^T . bias_sensor (body frame): (b_z, b_x, b_y) for MOUNT
    want = (bias_sensor[2], bias_sensor[0], bias_sensor[1])
    for got, exp in zip(bias, want):
        assert got == pytest.approx(exp, abs=0.001)
    # AND later reads at rest average to zero
    sums = [0.0, 0.0, 0.0]
    for _ in range(100):
        w.sleep(0.005)
        s = drv.read(w.t)
        sums = [a + b for a, b in zip(sums, s.gyro_rads)]
    assert max(abs(v / 100) for v in sums) < 0.001


def test_gyro_calibration_rejects_a_moving_vehicle():
    # GIVEN the vehicle rocking at 1 Hz, 0.3 rad/s amplitude, and an earlier stored bias
    w = World()
    w.omega = lambda t: (0.3 * math.sin(2 * math.pi * t), 0.0, 0.0)
    drv = w.driver()
    drv.open()
    drv.set_gyro_bias((0.01, 0.0, 0.0))
    # WHEN calibrated  THEN ImuNotStillError with the measured std (~0.3/sqrt(2) = 0.21 rad/s on x)
    with pytest.raises(ImuNotStillError) as info:
        drv.calibrate_gyro(n_samples=400)
    assert info.value.gyro_std_rads[0] == pytest.approx(0.3 / math.sqrt(2), rel=0.1)
    # AND the old bias is kept
    assert drv.gyro_bias_rads == (0.01, 0.0, 0.0)


def test_gyro_calibration_rejects_a_constant_rotation_and_a_shaken_accelerometer():
    # GIVEN a steady 0.2 rad/s yaw (low std, but beyond the +-5 deg/s zero-rate tolerance)
    w = World()
    w.omega = lambda t: (0.0, 0.0, 0.2)
    drv = w.driver()
    drv.open()
    with pytest.raises(ImuNotStillError):
        drv.calibrate_gyro(n_samples=100)
    # GIVEN the vehicle being carried: 0.2 g vertical accelerations, gyro still
    w.omega = lambda t: (0.0, 0.0, 0.0)
    w.specific_force = lambda t: (0.0, 0.0, G * (1.0 + 0.2 * math.sin(2 * math.pi * 2 * t)))
    with pytest.raises(ImuNotStillError) as info:
        drv.calibrate_gyro(n_samples=100)
    assert info.value.accel_dev_g > 0.1


@pytest.mark.parametrize(
    "kw",
    [
        {"sample_rate_hz": 300},  # 1000/300 - 1 is not an integer
        {"dlpf_cfg": 0},  # SMPLRT_DIV would not act (8 kHz)
        {"gyro_fs_dps": 300},
        {"accel_fs_g": 3},
        {"mounting": ((1, 0, 0), (0, 1, 0), (0, 0, 2))},  # not orthonormal
        {"mounting": ((1, 0, 0), (0, 1, 0), (0, 0, -1))},  # reflection
    ],
)
def test_invalid_parameters_are_refused_at_construction(kw):
    w = World()
    with pytest.raises(ValueError):
        w.driver(**kw)


def test_check_config_uses_three_block_reads_and_reports_a_failed_read():
    # GIVEN a configured chip  WHEN check_config() runs  THEN contiguous registers are read as blocks
    w = World()
    drv = w.driver(retries=0)
    drv.open()
    w.bus.log.clear()
    assert drv.check_config() == []
    assert [(t.register, len(t.data)) for t in w.bus.log] == [(0x19, 5), (0x37, 2), (0x6A, 3)]
    # AND a NACKed read is reported, not raised (the runtime calls this every few seconds)
    w.bus.inject_nack(ADDR, 1)
    problems = drv.check_config()
    assert len(problems) == 1 and "0x19..0x1D" in problems[0] and "read failed" in problems[0]
