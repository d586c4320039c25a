"""MPU-9250 register model: numbers from the register map RM-MPU-9250A-00 and the datasheet PS-MPU-9250A-01."""

from __future__ import annotations

import errno
import math
import struct

import numpy as np
import pytest

from sim.world.i2c import EmulatedBus
from sim.world.mpu9250_sim import Mpu9250Sim

G = 9.80665
ADDR = 0x68


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def make(**kw):
    clock = Clock()
    sim = Mpu9250Sim(clock, np.random.default_rng(0), **kw)
    bus = EmulatedBus(now_s=clock)
    bus.attach(ADDR, sim)
    return clock, sim, bus


def data(bus) -> tuple[int, ...]:
    """AX AY AZ TEMP GX GY GZ as int16 from the 14-byte burst at 0x3B (each big-endian)."""
    return struct.unpack(">7h", bytes(bus.read_i2c_block_data(ADDR, 0x3B, 14)))


def configure(bus, *, gyro_fs_sel=3, accel_fs_sel=3, dlpf=1, div=0):
    bus.write_byte_data(ADDR, 0x1A, dlpf)
    bus.write_byte_data(ADDR, 0x19, div)
    bus.write_byte_data(ADDR, 0x1B, gyro_fs_sel << 3)
    bus.write_byte_data(ADDR, 0x1C, accel_fs_sel << 3)


def test_who_am_i_is_0x71():
    # Register map §4.38: WHO_AM_I (0x75) default 0x71 for the MPU-9250
    _, _, bus = make()
    assert bus.read_byte_data(ADDR, 0x75) == 0x71


def test_reset_values_and_h_reset_restores_them_after_a_nack_window():
    # Register map §3: reset value 0x00 for all registers except PWR_MGMT_1 (0x01) and WHO_AM_I (0x71)
    clock, sim, bus = make()
    regs = bus.read_i2c_block_data(ADDR, 0x00, 32)
    assert regs == [0] * 32
    assert bus.read_byte_data(ADDR, 0x6B) == 0x01
    # GIVEN a configured chip
    configure(bus, gyro_fs_sel=2, accel_fs_sel=1, dlpf=3, div=4)
    bus.write_byte_data(ADDR, 0x37, 0x02)
    assert bus.read_byte_data(ADDR, 0x19) == 4
    # WHEN H_RESET (PWR_MGMT_1 bit 7) is written
    bus.write_byte_data(ADDR, 0x6B, 0x80)
    # THEN the chip NACKs during the reset (11 ms: PS-MPU-9250A-01 §3.4.2 typical start-up time)
    clock.t += 0.005
    with pytest.raises(OSError) as info:
        bus.read_byte_data(ADDR, 0x19)
    assert info.value.errno == errno.EREMOTEIO
    # AND afterwards every register is back to its reset value and H_RESET has cleared itself
    clock.t += 0.100
    assert bus.read_i2c_block_data(ADDR, 0x19, 5) == [0, 0, 0, 0, 0]
    assert bus.read_byte_data(ADDR, 0x37) == 0
    assert bus.read_byte_data(ADDR, 0x6B) == 0x01
    assert bus.read_byte_data(ADDR, 0x75) == 0x71


def test_set_who_am_i_survives_reset():
    clock, sim, bus = make()
    sim.set_who_am_i(0x70)
    bus.write_byte_data(ADDR, 0x6B, 0x80)
    clock.t += 0.1
    assert bus.read_byte_data(ADDR, 0x75) == 0x70


def test_read_only_registers_ignore_writes():
    _, _, bus = make()
    bus.write_byte_data(ADDR, 0x75, 0x12)
    bus.write_byte_data(ADDR, 0x3B, 0x12)
    assert bus.read_byte_data(ADDR, 0x75) == 0x71
    assert bus.read_byte_data(ADDR, 0x3B) == 0


@pytest.mark.parametrize(
    "fs_sel,lsb_per_dps,lsb_per_g",
    [(0, 131.0, 16384), (1, 65.5, 8192), (2, 32.8, 4096), (3, 16.4, 2048)],  # 32768 / full scale, the datasheet sensitivities
)
def test_full_scale_selects_the_sensitivity(fs_sel, lsb_per_dps, lsb_per_g):
    # GIVEN GYRO_FS_SEL = ACCEL_FS_SEL = fs_sel  WHEN the truth is 100 deg/s about x and 1 g on z
    clock, sim, bus = make()
    configure(bus, gyro_fs_sel=fs_sel, accel_fs_sel=fs_sel)
    sim.sample(0.0, (0.0, 0.0, G), (math.radians(100.0), 0.0, 0.0))
    ax, ay, az, _, gx, gy, gz = data(bus)
    # THEN counts = value x sensitivity (32768 / full scale)
    assert gx == round(100.0 * lsb_per_dps)
    assert az == lsb_per_g
    assert (ax, ay, gy, gz) == (0, 0, 0, 0)


def test_burst_is_big_endian_in_register_order():
    # GIVEN +-16 g, +-2000 dps  WHEN a = (0, 0, 1 g), w = (0, 0, -100 deg/s)
    _, sim, bus = make()
    configure(bus)
    sim.sample(0.0, (0.0, 0.0, G), (0.0, 0.0, math.radians(-100.0)))
    raw = bus.read_i2c_block_data(ADDR, 0x3B, 14)
    # THEN ACCEL_ZOUT_H/L (0x3F/0x40) = 2048 = 0x0800 and GYRO_ZOUT_H/L (0x47/0x48) = -1640 = 0xF998
    assert raw[4:6] == [0x08, 0x00]
    assert raw[12:14] == [0xF9, 0x98]


def test_temperature_formula():
    # TEMP_OUT = (T - 21) * 333.87 (PS-MPU-9250A-01 §3.4.2: 333.87 LSB/degC, 0 LSB at 21 degC)
    _, sim, bus = make(temp_c=30.0)
    sim.sample(0.0, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    assert data(bus)[3] == round(9.0 * 333.87) == 3005
    sim.temp_c = 21.0
    sim.sample(0.001, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    assert data(bus)[3] == 0


def test_int_status_set_by_a_sample_and_cleared_by_reading_it():
    # INT_STATUS (0x3A) bit 0 RAW_DATA_RDY_INT, cleared by reading it
    _, sim, bus = make()
    assert bus.read_byte_data(ADDR, 0x3A) == 0
    sim.sample(0.0, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    # WHEN the 15-byte burst from 0x3A is read twice
    first = bus.read_i2c_block_data(ADDR, 0x3A, 15)
    second = bus.read_i2c_block_data(ADDR, 0x3A, 15)
    # THEN data-ready is set in the first and cleared in the second; the data is the same
    assert first[0] & 0x01 == 1
    assert second[0] & 0x01 == 0
    assert first[1:] == second[1:]
    # AND a read that does not cover 0x3A does not clear it (INT_ANYRD_2CLEAR = 0)
    sim.sample(0.001, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    data(bus)
    assert bus.read_byte_data(ADDR, 0x3A) == 1


def test_int_anyrd_2clear_clears_on_any_read():
    _, sim, bus = make()
    bus.write_byte_data(ADDR, 0x37, 0x10)
    sim.sample(0.0, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    data(bus)
    assert bus.read_byte_data(ADDR, 0x3A) == 0


def test_sleep_freezes_data_and_data_ready():
    # GIVEN a sample, then PWR_MGMT_1.SLEEP (bit 6) set
    _, sim, bus = make()
    configure(bus)
    sim.sample(0.0, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    before = data(bus)
    bus.read_byte_data(ADDR, 0x3A)
    bus.write_byte_data(ADDR, 0x6B, 0x41)
    # WHEN the world keeps sampling a different truth
    sim.sample(0.001, (G, 0.0, 0.0), (1.0, 0.0, 0.0))
    # THEN nothing changes and data-ready stays clear
    assert data(bus) == before
    assert bus.read_byte_data(ADDR, 0x3A) == 0
    # WHEN woken  THEN samples flow again
    bus.write_byte_data(ADDR, 0x6B, 0x01)
    for k in range(2, 8):
        sim.sample(k * 0.001, (G, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert bus.read_byte_data(ADDR, 0x3A) == 1
    assert data(bus)[0] == 2048


def test_sample_rate_follows_dlpf_fchoice_and_divider():
    # register map: 1 kHz/(1+SMPLRT_DIV) only when FCHOICE_B = 00 and 0 < DLPF_CFG < 7
    _, sim, bus = make()
    configure(bus, dlpf=2, div=4)
    assert sim.sample_rate_hz == pytest.approx(200.0)
    # the chip samples and filters at 1 kHz; every 5th internal sample is output
    assert sim.sample_period_s == pytest.approx(0.001)
    assert sim.decimation == 5
    configure(bus, dlpf=0, div=4)
    assert sim.sample_rate_hz == 8000.0
    configure(bus, dlpf=7, div=4)
    assert sim.sample_rate_hz == 8000.0
    configure(bus, dlpf=2, div=4)
    bus.write_byte_data(ADDR, 0x1B, 0x18 | 0x01)  # FCHOICE_B = 01
    assert sim.sample_rate_hz == 32000.0


def test_divider_outputs_every_nth_internal_sample_of_the_filter_running_at_1khz():
    # GIVEN DLPF_CFG = 2, A_DLPF_CFG = 4 (accel 21.2 Hz), SMPLRT_DIV = 4: 200 Hz out, 1 kHz inside
    _, sim, bus = make()
    configure(bus, dlpf=2, div=4)
    bus.write_byte_data(ADDR, 0x1D, 4)
    sim.sample(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # an output sample (world time a multiple of 5 ms)
    bus.read_byte_data(ADDR, 0x3A)  # clears RAW_DATA_RDY
    # WHEN a 1 g step is in the internal samples from 1 ms after that output sample on (between two outputs)
    for k in range(1, 5):
        sim.sample(k * 0.001, (G, 0.0, 0.0), (0.0, 0.0, 0.0))
        # THEN the internal samples change neither the data registers nor RAW_DATA_RDY
        assert data(bus)[0] == 0
        assert bus.read_byte_data(ADDR, 0x3A) & 0x01 == 0
    sim.sample(0.005, (G, 0.0, 0.0), (0.0, 0.0, 0.0))
    # AND the next output has filtered it over the five 1 ms intervals (each internal sample's input held over the
    # interval before it), not seen it as one sample at 200 Hz
    expected = 1.0 - math.exp(-2.0 * math.pi * 21.2 * 0.005)
    assert bus.read_byte_data(ADDR, 0x3A) & 0x01 == 1
    assert data(bus)[0] / 2048.0 == pytest.approx(expected, abs=2e-3)


def test_dlpf_step_reaches_63_percent_after_one_time_constant():
    # GIVEN DLPF_CFG = A_DLPF_CFG = 5 (gyro 10 Hz, accel 10.2 Hz in the register map's DLPF table) at 1 kHz, settled at zero
    _, sim, bus = make()
    configure(bus, dlpf=5, div=0, gyro_fs_sel=0)
    bus.write_byte_data(ADDR, 0x1D, 5)
    dt = sim.sample_period_s
    rate = math.radians(200.0)
    sim.sample(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    tau = 1.0 / (2.0 * math.pi * 10.0)  # 15.9 ms
    n_tau = round(tau / dt)
    # WHEN a gyro step of 200 deg/s is applied for one time constant
    for k in range(1, n_tau + 1):
        sim.sample(k * dt, (0.0, 0.0, 0.0), (rate, 0.0, 0.0))
    frac = data(bus)[4] / (200.0 * 131.0)
    # THEN about 1 - 1/e = 63 % of the step is seen
    assert 0.58 < frac < 0.68
    # AND after 5 time constants the output has settled
    for k in range(n_tau + 1, 5 * n_tau + 1):
        sim.sample(k * dt, (0.0, 0.0, 0.0), (rate, 0.0, 0.0))
    assert data(bus)[4] / (200.0 * 131.0) > 0.99


def test_wide_dlpf_passes_a_step_within_one_sample():
    # GIVEN DLPF_CFG = 1 (184 Hz, tau 0.87 ms) at 1 kHz  THEN after 5 ms the step is complete
    _, sim, bus = make()
    configure(bus, dlpf=1, div=0, gyro_fs_sel=0)
    sim.sample(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for k in range(1, 6):
        sim.sample(k * 0.001, (0.0, 0.0, 0.0), (math.radians(200.0), 0.0, 0.0))
    assert data(bus)[4] / (200.0 * 131.0) > 0.99


def test_saturation_at_full_scale():
    # GIVEN +-2000 dps, +-16 g  WHEN the truth exceeds the range  THEN int16 saturates at 32767 / -32768
    _, sim, bus = make()
    configure(bus)
    sim.sample(0.0, (20.0 * G, -20.0 * G, 0.0), (math.radians(3000.0), math.radians(-3000.0), 0.0))
    ax, ay, _, _, gx, gy, _ = data(bus)
    assert (ax, ay, gx, gy) == (32767, -32768, 32767, -32768)


def test_mounting_rotates_body_truth_into_the_sensor_frame():
    # GIVEN sensor = M . body with M = 90 deg about z (sensor x = body y, sensor y = -body x)
    m = ((0.0, 1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    _, sim, bus = make(mounting=m)
    configure(bus)
    # WHEN the body rotates at +100 deg/s about body x
    sim.sample(0.0, (0.0, 0.0, G), (math.radians(100.0), 0.0, 0.0))
    _, _, az, _, gx, gy, gz = data(bus)
    # THEN the sensor sees it on -y
    assert (gx, gy, gz) == (0, -1640, 0)
    assert az == 2048


def test_bias_is_added_in_the_sensor_frame():
    _, sim, bus = make(gyro_bias_rads=(math.radians(10.0), 0.0, 0.0), accel_bias_mps2=(0.0, 0.5 * G, 0.0))
    configure(bus)
    sim.sample(0.0, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    ax, ay, az, _, gx, _, _ = data(bus)
    assert gx == 164 and ay == 1024 and az == 2048


def test_stuck_flag_freezes_data_but_still_flags_data_ready():
    _, sim, bus = make()
    configure(bus)
    sim.sample(0.0, (0.0, 0.0, G), (0.0, 0.0, 0.0))
    before = data(bus)
    bus.read_byte_data(ADDR, 0x3A)
    sim.stuck = True
    sim.sample(0.001, (G, 0.0, 0.0), (1.0, 0.0, 0.0))
    assert data(bus) == before
    assert bus.read_byte_data(ADDR, 0x3A) == 1


def test_noise_is_reproducible_from_the_seed_and_has_the_set_size():
    # GIVEN two chips with the same seed and gyro noise 0.02 rad/s, DLPF wide (8 kHz, 250 Hz) so
    # the per-sample noise passes mostly unfiltered at a 1 ms sample interval
    def run(seed: int) -> list[int]:
        clock = Clock()
        sim = Mpu9250Sim(clock, np.random.default_rng(seed), 0.0, 0.02)
        bus = EmulatedBus()
        bus.attach(ADDR, sim)
        configure(bus, dlpf=0, gyro_fs_sel=0)
        out = []
        for k in range(2000):
            sim.sample(k * 0.001, (0.0, 0.0, G), (0.0, 0.0, 0.0))
            out.append(data(bus)[4])
        return out

    a, b, c = run(7), run(7), run(8)
    # THEN identical seeds give identical data, different seeds do not
    assert a == b
    assert a != c
    # AND the spread is of the order of the set noise (first-order filter at 250 Hz, dt 1 ms:
    # k = 1 - exp(-2 pi 250 0.001) = 0.79, std ratio sqrt(k / (2 - k)) = 0.81)
    std_rads = float(np.std(a)) / 131.0 * math.pi / 180.0
    assert 0.02 * 0.81 * 0.9 < std_rads < 0.02 * 0.81 * 1.1


def test_a_configuration_written_between_samples_takes_effect_at_the_next_sample():
    # GIVEN a chip sampling at +-2000 dps / +-16 g, 1 kHz, with its configuration decoded by the samples so far
    clock, sim, bus = make()
    configure(bus, gyro_fs_sel=3, accel_fs_sel=3, dlpf=7, div=0)
    w = (math.radians(100.0), 0.0, 0.0)
    for k in range(3):
        sim.sample(k * 1e-3, (0.0, 0.0, G), w)
    assert data(bus)[4] == round(100.0 * 16.4)
    assert sim.sample_period_s == pytest.approx(1 / 8000)
    # WHEN the full scale, the DLPF and the divider are changed between two samples
    configure(bus, gyro_fs_sel=0, accel_fs_sel=0, dlpf=1, div=4)
    sim.sample(3e-3, (0.0, 0.0, G), w)
    sim.sample(4e-3, (0.0, 0.0, G), w)
    # THEN the internal samples output nothing (the full-scale-2000 count stays) ...
    assert data(bus)[4] == round(100.0 * 16.4)
    sim.sample(5e-3, (0.0, 0.0, G), w)
    # AND the next output sample is scaled by the new sensitivities and the sample period is the new one
    ax, ay, az, _, gx, gy, gz = data(bus)
    assert (gx, az) == (round(100.0 * 131.0), 16384)
    assert sim.sample_rate_hz == pytest.approx(200.0)
    assert sim.sample_period_s == pytest.approx(1e-3)  # the internal rate; every 5th sample is output
