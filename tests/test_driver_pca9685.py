"""PCA9685 driver against the emulated chip on the emulated bus (NXP datasheet set-up and block writes; ESCs that
arm only on a continuous valid minimum pulse)."""

from __future__ import annotations

import errno
import math

import pytest

from drivers.pca9685 import Pca9685, PwmError
from sim.world.i2c import EmulatedBus
from sim.world.pca9685_sim import Pca9685Sim

ADDR = 0x40


class Rig:
    """Fake clock, emulated bus, emulated PCA9685."""

    def __init__(self, osc_true_hz: float = 25e6) -> None:
        self.t = 0.0
        self.sleeps: list[float] = []
        self.pca = Pca9685Sim(self.now, osc_true_hz)
        self.bus = EmulatedBus(now_s=self.now, record=True)
        self.bus.attach(ADDR, self.pca)

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt

    def driver(self, **kw) -> Pca9685:
        kw.setdefault("channels", (0, 1, 2, 3))
        return Pca9685(self.bus, ADDR, sleep_s=self.sleep, **kw)

    def outputs_after_next_period(self) -> tuple[float, ...]:
        return self.pca.pulses_us(self.pca.next_period_start_s(self.t))


def test_constructor_does_not_touch_the_bus():
    rig = Rig()
    rig.driver()
    assert rig.bus.transactions == 0


def test_open_programs_400_hz_and_writes_the_disarmed_pulse():
    # GIVEN a PCA9685 at power-on  WHEN open() with 400 Hz requested
    rig = Rig()
    drv = rig.driver(pwm_rate_hz=400, disarmed_pulse_us=1000.0)
    drv.open()
    # THEN PRE_SCALE = round(25e6 / (4096 * 400)) - 1 = 14 and the real rate is 25e6 / (4096 * 15) = 406.9 Hz
    assert drv.prescale == 14
    assert drv.frequency_hz == pytest.approx(406.9, abs=0.05)
    assert rig.pca.prescale == 14
    # AND the register sequence is sleep -> PRE_SCALE -> wake+AI -> (wait >= 500 us) -> RESTART|AI -> MODE2
    writes = rig.bus.writes(ADDR)
    assert writes[:5] == [(0x00, (0x10,)), (0xFE, (14,)), (0x00, (0x20,)), (0x00, (0xA0,)), (0x01, (0x04,))]
    wake_t = next(t.t_s for t in rig.bus.log if t.kind == "write" and t.data == (0x20,))
    restart_t = next(t.t_s for t in rig.bus.log if t.kind == "write" and t.data == (0xA0,))
    assert restart_t - wake_t >= 500e-6
    # AND the disarmed pulse goes out as one 16-byte block from LED0_ON_L: 1000 us -> 1667 counts
    assert writes[5] == (0x06, (0, 0, 1667 & 0xFF, 1667 >> 8) * 4)
    assert drv.last_counts == (1667,) * 4
    out = rig.outputs_after_next_period()
    assert all(p == pytest.approx(1000.0, abs=0.6) for p in out[:4])  # within one count (0.60 us)
    assert out[4:] == (0.0,) * 12  # unused channels stay full off


def test_write_pulses_reach_the_outputs_after_the_next_period():
    rig = Rig()
    drv = rig.driver()
    drv.open()
    rig.t += 0.01
    cmd = (1100.0, 1500.0, 1800.0, 2000.0)
    rig.bus.log.clear()
    # WHEN the motors are commanded
    assert drv.write_pulses(cmd) is True
    # THEN it is ONE block write of 16 bytes at 0x06
    assert [(t.kind, t.register, len(t.data)) for t in rig.bus.log] == [("write", 0x06, 16)]
    # AND the outputs keep the old pulse until the period boundary, then show the commands within one count
    assert rig.pca.pulses_us(rig.t)[:4] == pytest.approx((1000.0,) * 4, abs=0.6)
    for got, want in zip(rig.outputs_after_next_period()[:4], cmd):
        assert got == pytest.approx(want, abs=0.6)


def test_safe_restores_disarmed_pulses_on_every_channel():
    rig = Rig()
    drv = rig.driver(disarmed_pulse_us=950.0)
    drv.open()
    drv.write_pulses((1700.0, 1600.0, 1500.0, 1400.0))
    rig.t = rig.pca.next_period_start_s(rig.t)
    assert rig.pca.pulses_us(rig.t)[0] == pytest.approx(1700.0, abs=0.6)
    # WHEN safe()  THEN every motor channel is back at 950 us after the next period
    assert drv.safe() is True
    assert rig.outputs_after_next_period()[:4] == pytest.approx((950.0,) * 4, abs=0.6)


def test_close_leaves_the_disarmed_pulse_and_does_not_close_the_bus():
    rig = Rig()
    drv = rig.driver()
    drv.open()
    drv.write_pulses((1500.0,) * 4)
    drv.close()
    assert rig.outputs_after_next_period()[:4] == pytest.approx((1000.0,) * 4, abs=0.6)
    assert rig.bus.read_byte_data(ADDR, 0x01) == 0x04  # bus still usable


def test_channels_4_to_7_start_at_their_register():
    rig = Rig()
    drv = rig.driver(channels=(4, 5, 6, 7))
    drv.open()
    assert rig.bus.writes(ADDR)[-1][0] == 0x06 + 4 * 4
    assert rig.outputs_after_next_period()[4:8] == pytest.approx((1000.0,) * 4, abs=0.6)
    assert rig.outputs_after_next_period()[:4] == (0.0,) * 4


def test_pulses_are_clamped_and_nan_becomes_the_disarmed_pulse():
    rig = Rig()
    drv = rig.driver()
    drv.open()
    drv.write_pulses((3000.0, -5.0, math.nan, 1200.0))
    # 3000 us > period (2458 us): 4095 counts; negative: 0 counts; NaN: disarmed (SAFETY)
    assert drv.last_counts == (4095, 0, 1667, round(1200.0 * 406.901 * 4096 / 1e6))
    assert drv.invalid_pulses == 1


@pytest.mark.parametrize("pulses, counts, invalid", [
    ((math.inf, -math.inf, 1200.0, math.nan), (1667, 1667, round(1200.0 * 406.901 * 4096 / 1e6), 1667), 3),  # each non-finite one: disarmed
    ((1e308, 1e308, -1e308, 1000.0), (4095, 4095, 0, 1667), 0),  # a sum that overflows: finite, clamped, not invalid
    ((1e308, math.nan, 1e308, 1000.0), (4095, 1667, 4095, 1667), 1),
])
def test_the_one_finiteness_test_per_write_keeps_every_per_pulse_verdict(pulses, counts, invalid):
    """write_pulses tests a whole write's finiteness once (the sum) and each pulse only when that fails: the same
    counts and the same invalid-pulse count as a test per pulse, absurd finite pulses whose sum overflows included."""
    rig = Rig()
    drv = rig.driver()
    drv.open()
    assert drv.write_pulses(pulses)
    assert drv.last_counts == counts
    assert drv.invalid_pulses == invalid


def test_nack_is_retried_once_then_counted_as_a_failure():
    rig = Rig()
    drv = rig.driver(retries=1)
    drv.open()
    # GIVEN one NACK  THEN the retry succeeds
    rig.bus.inject_nack(ADDR, 1)
    assert drv.write_pulses((1200.0,) * 4) is True
    assert drv.errors_by_errno[errno.EREMOTEIO] == 1
    assert drv.consecutive_failures == 0
    # GIVEN two NACKs  THEN the call fails, is counted, and the next call recovers
    rig.bus.inject_nack(ADDR, 2)
    assert drv.write_pulses((1300.0,) * 4) is False
    assert (drv.consecutive_failures, drv.total_failures) == (1, 1)
    rig.bus.inject_timeout(ADDR, 2)
    assert drv.write_pulses((1300.0,) * 4) is False
    assert drv.consecutive_failures == 2
    assert drv.errors_by_errno[errno.ETIMEDOUT] == 2
    assert drv.write_pulses((1300.0,) * 4) is True
    assert drv.consecutive_failures == 0


def test_oscillator_error_scales_the_output_pulses():
    # GIVEN a part whose oscillator runs at 26 MHz while the driver assumes 25 MHz (real parts are off by a few per cent)
    rig = Rig(osc_true_hz=26e6)
    drv = rig.driver()
    drv.open()
    drv.write_pulses((1500.0,) * 4)
    # THEN the ESC sees 1500 * 25/26 us: the scale error an ESC calibration through this chip absorbs
    assert rig.outputs_after_next_period()[0] == pytest.approx(1500.0 * 25 / 26, abs=1.0)


def test_open_on_a_missing_chip_raises_pwm_error():
    rig = Rig()
    rig.bus.detach(ADDR)
    with pytest.raises(PwmError) as info:
        rig.driver().open()
    assert "0x40" in str(info.value)


def test_write_before_open_is_refused():
    rig = Rig()
    with pytest.raises(PwmError):
        rig.driver().write_pulses((1000.0,) * 4)


@pytest.mark.parametrize(
    "kw",
    [
        {"channels": (0, 1, 3, 4)},  # not contiguous
        {"channels": (3, 2, 1, 0)},  # not ascending
        {"channels": tuple(range(9))},  # 36 bytes > 32-byte block
        {"channels": (15, 16)},
        {"pwm_rate_hz": 2000.0},  # prescale 2 < 3
        {"pwm_rate_hz": 400.0, "disarmed_pulse_us": 2500.0},  # longer than the 2458 us period
    ],
)
def test_invalid_parameters_are_refused_at_construction(kw):
    with pytest.raises(ValueError):
        Rig().driver(**kw)


def test_reopen_while_running_resumes_the_outputs():
    # GIVEN a running chip with armed values (e.g. the daemon restarted)
    rig = Rig()
    drv = rig.driver()
    drv.open()
    drv.write_pulses((1400.0,) * 4)
    rig.t += 0.01
    # WHEN a new driver opens it (sleep with active channels sets RESTART, datasheet §7.3.1.1)
    drv2 = rig.driver()
    drv2.open()
    # THEN the frequency is unchanged, RESTART is clear and the outputs carry the disarmed pulse
    assert rig.pca.frequency_hz == pytest.approx(406.9, abs=0.05)
    assert rig.bus.read_byte_data(ADDR, 0x00) == 0x20
    assert rig.outputs_after_next_period()[:4] == pytest.approx((1000.0,) * 4, abs=0.6)


def test_the_per_tick_block_reaches_smbus2s_ioctl_byte_for_byte(monkeypatch):
    """The Pi's path: the driver hands write_i2c_block_data the packed bytes (not a list); smbus2 must put exactly
    those bytes, after the length, into the I2C_SMBUS ioctl's block, as it would from a list of ints."""
    smbus2 = pytest.importorskip("smbus2")
    import smbus2.smbus2 as impl

    sent: list[tuple[int, list[int]]] = []

    def fake_ioctl(fd, request, arg=0):  # I2C_SLAVE (an int address) or I2C_SMBUS (the message struct)
        if request == impl.I2C_SMBUS:
            block = arg.data.contents.block
            sent.append((arg.command, list(block[1:block[0] + 1])))

    monkeypatch.setattr(impl, "ioctl", fake_ioctl)
    bus = smbus2.SMBus()  # no device opened: fd None, every transfer goes to fake_ioctl
    rig = Rig()
    pwm = rig.driver()
    pwm.open()
    pwm._bus = bus  # the configured driver, now on smbus2
    assert pwm.write_pulses((1100.0, 1300.5, 1500.0, 1900.0))
    (register, data), = sent
    expected = []
    for count in pwm.last_counts:  # ON = 0, OFF = the count, little-endian
        expected += [0, 0, count & 0xFF, count >> 8]
    assert register == 0x06 and data == expected  # LED0_ON_L, 16 bytes
    # and the same call with a list (what the driver passed before) sends the same bytes
    bus.write_i2c_block_data(0x40, 0x06, list(pwm._block.pack(*pwm.last_counts)))
    assert sent[1] == sent[0]
