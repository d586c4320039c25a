"""PCA9685 register model: numbers from the NXP PCA9685 datasheet (rev 4)."""

from __future__ import annotations

import errno

import pytest

from sim.world.i2c import EmulatedBus
from sim.world.pca9685_sim import Pca9685Sim

ADDR = 0x40


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def make(osc: float = 25e6):
    clock = Clock()
    pca = Pca9685Sim(clock, osc)
    bus = EmulatedBus(now_s=clock)
    bus.attach(ADDR, pca)
    return clock, pca, bus


def wake(bus, prescale: int = 14) -> None:
    """The datasheet's set-up: sleep -> PRE_SCALE (writable only while asleep) -> wake with AI (-> RESTART|AI)."""
    bus.write_byte_data(ADDR, 0x00, 0x10)
    bus.write_byte_data(ADDR, 0xFE, prescale)
    bus.write_byte_data(ADDR, 0x00, 0x20)


def channel_block(*offs: int) -> list[int]:
    out: list[int] = []
    for off in offs:
        out += [0, 0, off & 0xFF, off >> 8]
    return out


def test_power_on_registers():
    # Datasheet: MODE1 0x11 (sleep, allcall), MODE2 0x04, PRE_SCALE 0x1E, LEDn_OFF_H 0x10 (full off, Table 7)
    _, pca, bus = make()
    assert bus.read_byte_data(ADDR, 0x00) == 0x11
    assert bus.read_byte_data(ADDR, 0x01) == 0x04
    assert bus.read_byte_data(ADDR, 0xFE) == 0x1E
    assert [bus.read_byte_data(ADDR, 0x09 + 4 * n) for n in range(16)] == [0x10] * 16
    assert pca.pulses_us(1.0) == (0.0,) * 16


@pytest.mark.parametrize(
    "prescale,hz", [(14, 406.9), (121, 50.03), (30, 196.9), (60, 100.06), (19, 305.2)]  # f = 25e6 / (4096 (PRE_SCALE + 1))
)
def test_prescale_to_frequency(prescale, hz):
    # f = osc / (4096 (prescale + 1)) at 25 MHz
    _, pca, bus = make()
    wake(bus, prescale)
    assert pca.frequency_hz == pytest.approx(hz, abs=0.06)


def test_oscillator_error_shifts_the_frequency():
    # GIVEN a part whose oscillator runs 4 % fast (ArduPilot assumes 1.04 x 25 MHz)
    _, pca, bus = make(26e6)
    wake(bus, 14)
    assert pca.frequency_hz == pytest.approx(406.9 * 1.04, rel=1e-3)


def test_prescale_is_ignored_while_awake():
    # Datasheet Table 3 note [1]: writes to PRE_SCALE are blocked when SLEEP = 0
    _, pca, bus = make()
    wake(bus, 14)
    bus.write_byte_data(ADDR, 0xFE, 121)
    assert bus.read_byte_data(ADDR, 0xFE) == 14
    assert pca.frequency_hz == pytest.approx(406.9, abs=0.05)


def test_prescale_minimum_is_forced_to_3():
    _, _, bus = make()
    bus.write_byte_data(ADDR, 0xFE, 1)
    assert bus.read_byte_data(ADDR, 0xFE) == 3


def test_auto_increment_block_write_sets_four_channels():
    # GIVEN AI = 1  WHEN 16 bytes are written from LED0_ON_L (0x06)
    clock, pca, bus = make()
    wake(bus)
    offs = (1667, 2000, 2500, 3333)  # 1000..2000 us at 406.9 Hz: 1667 -> 3333 counts (0.6 us per count)
    bus.write_i2c_block_data(ADDR, 0x06, channel_block(*offs))
    # THEN LED0..LED3 hold them
    raw = bus.read_i2c_block_data(ADDR, 0x06, 16)
    assert raw == channel_block(*offs)
    # AND after the next period boundary the outputs show the pulse widths
    t = pca.next_period_start_s(clock.t)
    us_per_count = 1e6 / 406.901 / 4096
    for got, off in zip(pca.pulses_us(t)[:4], offs):
        assert got == pytest.approx(off * us_per_count, rel=1e-4)
    assert pca.pulses_us(t)[0] == pytest.approx(1000.2, abs=0.1)
    assert pca.pulses_us(t)[4:] == (0.0,) * 12


def test_without_auto_increment_every_byte_lands_in_the_first_register():
    # GIVEN AI = 0 (MODE1 = 0x00, awake)  WHEN a 4-byte block is written from LED0_ON_L
    _, _, bus = make()
    bus.write_byte_data(ADDR, 0x00, 0x10)
    bus.write_byte_data(ADDR, 0x00, 0x00)
    bus.write_i2c_block_data(ADDR, 0x06, [1, 2, 3, 4])
    # THEN the pointer did not move: 0x06 holds the last byte, 0x07..0x09 keep their power-on values
    assert [bus.read_byte_data(ADDR, r) for r in (0x06, 0x07, 0x08, 0x09)] == [4, 0, 0, 0x10]
    # AND a block read returns the same register repeatedly
    assert bus.read_i2c_block_data(ADDR, 0x06, 3) == [4, 4, 4]


def test_auto_increment_wraps_after_led15_to_mode1():
    # Datasheet Table 3 remark: auto increment past register 69 (0x45) points to MODE1
    _, _, bus = make()
    wake(bus)
    assert bus.read_i2c_block_data(ADDR, 0x44, 3) == [0x00, 0x10, 0x20]


def test_pulses_take_effect_at_the_next_period_boundary():
    # GIVEN awake at t = 0 with channel 0 at 1667 counts
    clock, pca, bus = make()
    wake(bus)
    period = pca.period_s
    bus.write_i2c_block_data(ADDR, 0x06, channel_block(1667))
    clock.t = 1.3 * period
    old = pca.pulses_us(clock.t)[0]
    # WHEN new values are written 0.3 periods into the second period
    bus.write_i2c_block_data(ADDR, 0x06, channel_block(3333))
    # THEN the rest of that period still carries the old pulse, the next one the new
    assert pca.next_period_start_s(clock.t) == pytest.approx(2.0 * period)
    assert pca.pulses_us(1.99 * period)[0] == old
    assert pca.pulses_us(2.0 * period)[0] == pytest.approx(3333 * period * 1e6 / 4096)
    # AND two writes in one period: only the last one is latched at the boundary
    clock.t = 2.2 * period
    bus.write_i2c_block_data(ADDR, 0x06, channel_block(2000))
    clock.t = 2.6 * period
    bus.write_i2c_block_data(ADDR, 0x06, channel_block(2500))
    assert pca.pulses_us(3.01 * period)[0] == pytest.approx(2500 * period * 1e6 / 4096)


def test_all_led_registers_write_every_channel_and_read_zero():
    # Datasheet Table 3: ALL_LED_ON_L..ALL_LED_OFF_H (0xFA..0xFD) load all LEDn registers; read back zero
    clock, pca, bus = make()
    wake(bus)
    bus.write_i2c_block_data(ADDR, 0xFA, [0, 0, 1667 & 0xFF, 1667 >> 8])
    assert [bus.read_byte_data(ADDR, 0x08 + 4 * n) for n in range(16)] == [1667 & 0xFF] * 16
    assert bus.read_i2c_block_data(ADDR, 0xFA, 4) == [0, 0, 0, 0]
    t = pca.next_period_start_s(clock.t)
    assert all(p == pytest.approx(1000.2, abs=0.1) for p in pca.pulses_us(t))
    # AND ALL_LED_OFF_H = 0x10 switches every channel full off (datasheet Fig. 24)
    clock.t = t
    bus.write_byte_data(ADDR, 0xFD, 0x10)
    assert pca.pulses_us(pca.next_period_start_s(clock.t)) == (0.0,) * 16


def test_full_on_and_full_off_bits():
    # LEDn_ON_H bit 4 = full on; LEDn_OFF_H bit 4 = full off and wins over full on
    clock, pca, bus = make()
    wake(bus)
    bus.write_i2c_block_data(ADDR, 0x06, [0, 0x10, 0, 0, 0, 0x10, 0, 0x10])
    p = pca.pulses_us(pca.next_period_start_s(clock.t))
    assert p[0] == pytest.approx(pca.period_s * 1e6)
    assert p[1] == 0.0


def test_restart_bit_after_sleeping_with_active_channels():
    # Datasheet §7.3.1.1: sleeping with active PWM sets RESTART; writing 1 to it after wake-up restarts
    clock, pca, bus = make()
    wake(bus)
    bus.write_byte_data(ADDR, 0x00, 0xA0)
    bus.write_i2c_block_data(ADDR, 0x06, channel_block(1667))
    clock.t = 0.1
    assert pca.pulses_us(clock.t)[0] > 0.0
    # WHEN put to sleep  THEN outputs stop and RESTART (bit 7) reads 1
    bus.write_byte_data(ADDR, 0x00, 0x30)
    assert bus.read_byte_data(ADDR, 0x00) & 0x80
    assert pca.pulses_us(clock.t)[0] == 0.0
    # WHEN woken without RESTART  THEN the outputs stay low
    clock.t = 0.2
    bus.write_byte_data(ADDR, 0x00, 0x20)
    assert pca.pulses_us(0.21)[0] == 0.0
    # WHEN 1 is written to RESTART  THEN the channel runs again and the bit clears
    clock.t = 0.2006
    bus.write_byte_data(ADDR, 0x00, 0xA0)
    assert bus.read_byte_data(ADDR, 0x00) & 0x80 == 0
    assert pca.pulses_us(0.21)[0] == pytest.approx(1000.2, abs=0.1)


def test_reserved_register_is_not_acknowledged():
    # Datasheet Table 3: reserved addresses (0x46..0xF9) will not be acknowledged
    _, _, bus = make()
    with pytest.raises(OSError) as info:
        bus.read_byte_data(ADDR, 0x50)
    assert info.value.errno == errno.EREMOTEIO


def test_the_block_write_fast_path_does_what_the_byte_by_byte_path_does():
    # GIVEN two chips awake at 400 Hz: one with auto-increment (a block write of LED registers takes the fast
    # path), one without (every byte through the general per-register path, one transaction per register)
    clock_a, fast, bus_a = make()
    clock_b, slow, bus_b = make()
    wake(bus_a)
    bus_b.write_byte_data(ADDR, 0x00, 0x10)
    bus_b.write_byte_data(ADDR, 0xFE, 14)
    bus_b.write_byte_data(ADDR, 0x00, 0x00)  # awake, AI = 0
    # WHEN the same bytes are written: counts, reserved bits 7:5 of the _H registers set, full-on and full-off bits
    block = [0x00, 0xE0, 0x34, 0x06] + [0x00, 0x10, 0x00, 0x00] + [0x10, 0x00, 0x00, 0x10] + [0x55, 0xEF, 0xAA, 0xE7]
    first = 0x06 + 4 * 5  # channels 5..8
    for t in (0.0, 0.0123, 0.0301):
        clock_a.t = clock_b.t = t
        bus_a.write_i2c_block_data(ADDR, first, block)
        for i, v in enumerate(block):
            bus_b.write_byte_data(ADDR, first + i, v)
        block = [(v * 7 + 3) & 0xFF for v in block]
        # THEN the LED registers, the next boundary and the outputs latched there are the same
        assert fast.regs[0x06:0x46] == slow.regs[0x06:0x46]
        nxt = fast.next_period_start_s(t)
        assert nxt == slow.next_period_start_s(t)
        assert fast.pulses_us(nxt) == slow.pulses_us(nxt)
        assert fast.pulses_us(nxt)[5:9] != (0.0, 0.0, 0.0, 0.0)


def test_a_new_prescale_or_oscillator_changes_the_frequency_of_the_same_chip():
    # GIVEN a chip running at PRE_SCALE 14 whose frequency has been read (and kept)
    clock, pca, bus = make()
    wake(bus, 14)
    assert pca.frequency_hz == pytest.approx(25e6 / (4096 * 15))
    # WHEN it is put to sleep, given PRE_SCALE 121 and woken again
    bus.write_byte_data(ADDR, 0x00, 0x10)
    bus.write_byte_data(ADDR, 0xFE, 121)
    bus.write_byte_data(ADDR, 0x00, 0x20)
    # THEN its frequency and period are the new ones
    assert pca.frequency_hz == pytest.approx(25e6 / (4096 * 122))
    assert pca.period_s == pytest.approx(4096 * 122 / 25e6)
    # AND an oscillator that is another part's follows as well
    pca.oscillator_hz = 26e6
    assert pca.frequency_hz == pytest.approx(26e6 / (4096 * 122))
