"""ESC calibration on the emulated PCA9685: the pulses the ESCs see, in order (BLHeli_S: max with the ESCs
unpowered, power, beeps, min, beeps)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from drivers import pca9685_registers as P
from drivers.pca9685 import WAKE_WAIT_S, Pca9685
from flightstack.tools.cli_common import config_from_args
from flightstack.tools.deploy_cli import EXIT_FAIL, EXIT_OK, cmd_esc_calibrate
from flightstack.tools.esc_calibrate import PROMPT_POWER, PROMPT_PROPS, PROMPT_UNPOWERED, calibrate, console_confirm
from sim.world.i2c import EmulatedBus
from sim.world.pca9685_sim import Pca9685Sim

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"
CHANNELS = (0, 1, 2, 3)
DISARMED, LO, HI = 1000.0, 1100.0, 1900.0
US_PER_COUNT = 1e6 / (406.9 * 4096)  # 400 Hz -> PRE_SCALE 14 -> 406.9 Hz actual at 25 MHz: 0.6 µs per count


class Rig:
    """Emulated PCA9685 on a fake clock; records what the motor outputs carry at each prompt and each wait."""

    def __init__(self, answers: dict[str, bool] | None = None):
        self.t = 0.0
        self.bus = EmulatedBus(record=True)
        self.chip = Pca9685Sim(now_s=lambda: self.t)
        self.bus.attach(P.DEFAULT_ADDRESS, self.chip)
        self.pwm = Pca9685(self.bus, P.DEFAULT_ADDRESS, sleep_s=self.sleep, channels=CHANNELS, pwm_rate_hz=400.0,
                           disarmed_pulse_us=DISARMED)
        self.answers = answers or {}
        self.seen: list[tuple[str, tuple[float, ...]]] = []
        self.said: list[str] = []

    def outputs(self) -> tuple[float, ...]:
        """Motor pulse widths during the next PWM period (new values latch at the period boundary)."""
        nxt = self.chip.next_period_start_s(self.t)
        t = (self.t if nxt == float("inf") else nxt) + 1e-6
        out = self.chip.pulses_us(t)
        return tuple(round(out[c], 0) for c in CHANNELS)

    def sleep(self, s: float) -> None:
        self.seen.append((f"wait {s:g}", self.outputs()))
        self.t += s

    def confirm(self, prompt: str) -> bool:
        self.seen.append((prompt, self.outputs()))
        self.t += 0.1
        return self.answers.get(prompt, True)

    def written_pulses(self) -> list[float]:
        """Pulse (µs, channel 0) of every block write to the motor channels, in order."""
        out = []
        for reg, data in self.bus.writes(P.DEFAULT_ADDRESS):
            if reg == P.led_on_l(0) and len(data) == 16:
                counts = [data[i + 2] | data[i + 3] << 8 for i in range(0, 16, 4)]
                assert len(set(counts)) == 1  # all four motors get the same pulse
                out.append(round(counts[0] * US_PER_COUNT, 0))
        return out


def q(p: float) -> float:
    return round(round(p / US_PER_COUNT) * US_PER_COUNT, 0)


def test_sequence_max_then_power_then_min_then_disarmed():
    rig = Rig()
    res = calibrate(rig.pwm, LO, HI, rig.confirm, rig.sleep, rig.said.append)
    assert res.ok and not res.refused
    off = (0.0,) * 4
    # BLHeli_S calibration: nothing before the operator confirmed props off and ESCs unpowered;
    # max is on the outputs before power is applied; min after the calibration beeps; disarmed at the end.
    # (the driver's own oscillator wait inside open() is left out)
    assert [(label, out) for label, out in rig.seen if label != f"wait {WAKE_WAIT_S:g}"] == [
        (PROMPT_PROPS, off), (PROMPT_UNPOWERED, off),
        ("wait 0.5", (q(HI),) * 4), (PROMPT_POWER, (q(HI),) * 4),
        ("wait 4", (q(LO),) * 4)]
    assert rig.outputs() == (q(DISARMED),) * 4
    # the writes themselves: open() (disarmed, ESCs unpowered), max, min, safe()
    assert rig.written_pulses() == [q(DISARMED), q(HI), q(LO), q(DISARMED)]
    assert any("1900 us" in s for s in rig.said) and any("1100 us" in s for s in rig.said)


def test_refused_props_off_writes_nothing():
    rig = Rig({PROMPT_PROPS: False})
    res = calibrate(rig.pwm, LO, HI, rig.confirm, rig.sleep, rig.said.append)
    assert res.refused and not res.ok and "props off" in res.reason
    assert rig.bus.writes(P.DEFAULT_ADDRESS) == [] and not rig.pwm.is_open


def test_no_beeps_aborts_before_min_and_ends_disarmed():
    # GIVEN the operator did not hear the calibration beeps THEN min is never taught and the outputs end disarmed
    rig = Rig({PROMPT_POWER: False})
    res = calibrate(rig.pwm, LO, HI, rig.confirm, rig.sleep, rig.said.append)
    assert res.refused and not res.ok
    assert rig.written_pulses() == [q(DISARMED), q(HI), q(DISARMED)]
    assert rig.outputs() == (q(DISARMED),) * 4


def test_interrupt_at_max_still_ends_disarmed():
    # GIVEN Ctrl-C while the max pulse is out WHEN it propagates THEN the try/finally wrote the disarmed pulse
    rig = Rig()

    def confirm(prompt: str) -> bool:
        if prompt == PROMPT_POWER:
            raise KeyboardInterrupt
        return True

    with pytest.raises(KeyboardInterrupt):
        calibrate(rig.pwm, LO, HI, confirm, rig.sleep, rig.said.append)
    assert rig.written_pulses()[-1] == q(DISARMED) and rig.outputs() == (q(DISARMED),) * 4


def test_dry_run_touches_no_hardware_and_prints_each_pulse():
    rig = Rig()
    res = calibrate(rig.pwm, LO, HI, rig.confirm, rig.sleep, rig.said.append, dry_run=True)
    assert res.ok
    assert rig.bus.transactions == 0 and not any(label.startswith("wait") for label, _ in rig.seen)
    text = "\n".join(rig.said)
    for pulse in ("1900 us", "1100 us", "1000 us"):
        assert pulse in text
    assert [s for s, p in res.steps if p is not None] == ["max pulse", "min pulse", "disarmed pulse"]


@pytest.mark.parametrize("lo, hi", [(1100.0, 1200.0), (1500.0, 1400.0), (1000.0, 2500.0)])
def test_impossible_range_is_refused_before_any_write(lo, hi):
    # BLHeli_S needs max - min >= 140 µs; max must fit the 2458 µs period at 406.9 Hz
    rig = Rig()
    with pytest.raises(ValueError):
        calibrate(rig.pwm, lo, hi, rig.confirm, rig.sleep, rig.said.append)
    assert rig.bus.transactions == 0


def test_console_confirm_needs_the_exact_words():
    assert console_confirm(lambda p: " Props OFF ")(PROMPT_PROPS)
    assert not console_confirm(lambda p: "yes")(PROMPT_PROPS)
    assert console_confirm(lambda p: "beeps")(PROMPT_POWER)

    def eof(prompt: str) -> str:
        raise EOFError

    assert not console_confirm(eof)(PROMPT_UNPOWERED)


def _call(**kw):
    """(args, cfg) as the command line hands them to the subcommand (it loads the configuration once)."""
    base = {"config": [str(QUAD)], "dry_run": False, "yes_props_off": False, "min_us": None, "max_us": None}
    base.update(kw)
    args = argparse.Namespace(**base)
    return args, config_from_args(args)


def test_cli_dry_run_needs_no_bus(capsys):
    # --yes-props-off skips the typed confirmation; the dry run never opens /dev/i2c-1
    assert cmd_esc_calibrate(*_call(dry_run=True, yes_props_off=True), confirm=lambda p: True) == EXIT_OK
    out = capsys.readouterr().out
    assert "[dry-run] max pulse: 1900 us" in out and "[dry-run] min pulse: 1100 us" in out  # config/quad.yaml


def test_cli_on_the_emulated_bus_and_refusal():
    rig = Rig()
    assert cmd_esc_calibrate(*_call(), bus=rig.bus, confirm=lambda p: True, sleep_s=rig.sleep) == EXIT_OK
    assert rig.outputs() == (q(DISARMED),) * 4
    rig2 = Rig()
    assert cmd_esc_calibrate(*_call(), bus=rig2.bus, confirm=lambda p: False, sleep_s=rig2.sleep) == EXIT_FAIL
    assert rig2.bus.transactions == 0
