"""`python -m flightstack.tools.safe_stop [--config F ...]`: put the disarmed pulse on every motor output and exit.

The systemd unit runs this as ExecStopPost=, which systemd runs after *every* end of the service: a clean stop,
a crash, a watchdog kill (SIGABRT) or a SIGKILL after TimeoutStopSec=. The flight process may have died between
two PWM writes with the motors at flight thrust; the PCA9685 keeps generating whatever it was last told, so
something outside the dead process has to tell it to stop (systemd runs ExecStopPost= even after a crash).

What is written: the disarmed pulse (`output.disarmed_pulse_us`, a valid minimum pulse: ESCs take it as the stop
command and stay armed-but-stopped on it, while "full off" is no signal at all: the motor stops and the ESC
then beeps as a lost-model beacon) on the configured motor channels, as one auto-increment block, the
same write the runtime makes. Only the motor block, not ALL_LED: other channels may drive other things. SAFETY: the
driver refuses a disarmed pulse at or above its hard limit (1100 µs, `DISARMED_PULSE_MAX_US`); handed one (only a
Config built by hand can hold it), this writes `FALLBACK_PULSE_US` = 1000 µs instead and says so.
If the chip is not running at the configured PWM rate (asleep after a power cycle, another prescale), the pulse
counts would be wrong, so the chip is re-initialised first with the driver's `open()` (which itself ends with
the disarmed pulses). The block is read back and compared.

Configuration: a missing file among `--config` (the tuned overlay in the StateDirectory may not exist yet) is
skipped with a note; if the files do not load at all, the packaged default is used, loudly — stopping the motors
matters more than a perfect configuration.
Exit status: 0 = disarmed pulses written and read back; 1 = not done (the message says why).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers import pca9685_registers as P
from drivers.pca9685 import Pca9685, PwmError

ATTEMPTS = 3  # the last line of defence: retry a glitchy bus a few times
RETRY_PAUSE_S = 0.01


@dataclass(frozen=True)
class SafeStopResult:
    ok: bool
    method: str  # "block" (chip was running: one block write) | "reopen" (re-initialised) | "failed"
    pulse_us: float
    channels: tuple[int, ...]
    message: str


#: The pulse written when the configuration's own is refused by the driver (above DISARMED_PULSE_MAX_US: only a
#: Config built by hand can hold one, the loader refuses it): the usual ESC low end.
FALLBACK_PULSE_US = 1000.0


def _make_pwm(bus: Any, cfg: Any, sleep_s: Callable[[float], None]) -> tuple[Pca9685, str]:
    """The driver with the configured disarmed pulse, or with FALLBACK_PULSE_US if the driver refuses that pulse
    (SAFETY: the driver never takes a disarmed pulse at or above its hard limit); the note says which."""
    kw = dict(sleep_s=sleep_s, channels=[m.channel for m in cfg.vehicle.motors], pwm_rate_hz=cfg.output.pwm_rate_hz,
              oscillator_hz=cfg.pwm.oscillator_hz)
    try:
        return Pca9685(bus, cfg.pwm.address, disarmed_pulse_us=cfg.output.disarmed_pulse_us, **kw), ""
    except ValueError as exc:
        pwm = Pca9685(bus, cfg.pwm.address, disarmed_pulse_us=FALLBACK_PULSE_US, **kw)
        return pwm, f" (the configured pulse was refused: {exc}; wrote {FALLBACK_PULSE_US:g} us instead)"


def _block(pwm: Pca9685) -> list[int]:
    c = pwm.counts_for(pwm.disarmed_pulse_us)
    out: list[int] = []
    for _ in pwm.channels:
        out += [0, 0, c & 0xFF, c >> 8]  # ON = 0, OFF = c, full-on/full-off bits clear
    return out


def safe_stop(bus: Any, cfg: Any, *, sleep_s: Callable[[float], None] = time.sleep) -> SafeStopResult:
    """Write the disarmed pulse to every motor channel of the PCA9685 on `bus` and read it back.

    bus: an `I2CBus` (smbus2 on the Pi, `sim.world.i2c.EmulatedBus` in tests). cfg: a `Config`.
    sleep_s: blocking wait (s) for retries and the oscillator start-up of a re-initialisation.
    Never raises for bus errors: the result says what happened.
    """
    pwm, note = _make_pwm(bus, cfg, sleep_s)
    addr = pwm.address
    block = _block(pwm)
    first = P.led_on_l(pwm.channels[0])
    last_error = ""
    for attempt in range(ATTEMPTS):
        if attempt:
            sleep_s(RETRY_PAUSE_S)
        try:
            mode1 = bus.read_byte_data(addr, P.MODE1)
            prescale = bus.read_byte_data(addr, P.PRE_SCALE)
            running = not mode1 & P.MODE1_SLEEP and prescale == pwm.prescale and mode1 & P.MODE1_AI
            if running:
                method = "block"
                bus.write_i2c_block_data(addr, first, block)
            else:
                # asleep (power cycle), other prescale or no auto-increment: counts would be wrong -> re-initialise
                method = "reopen"
                pwm.open()  # sleep -> PRE_SCALE -> wake -> RESTART, then the disarmed pulses
            back = bus.read_i2c_block_data(addr, first, len(block))
        except (OSError, PwmError) as exc:
            last_error = str(exc)
            continue
        if list(back) == block:
            return SafeStopResult(True, method, pwm.disarmed_pulse_us, pwm.channels,
                                  f"PCA9685 0x{addr:02X}: disarmed pulse {pwm.disarmed_pulse_us:g} us on channels "
                                  f"{','.join(map(str, pwm.channels))} ({method}, {pwm.frequency_hz:.1f} Hz)"
                                  f"{note}")
        last_error = f"read back {list(back)} instead of {block}"
    return SafeStopResult(False, "failed", pwm.disarmed_pulse_us, pwm.channels,
                          f"PCA9685 0x{addr:02X}: could not write the disarmed pulse after {ATTEMPTS} attempts: "
                          f"{last_error}")


def load_config_for_stop(paths: Sequence[str] | None, say: Callable[[str], None]) -> Any:
    """The configuration, tolerant: missing files skipped, and the packaged default if nothing loads."""
    from flightstack.config import ConfigError, default_config_path, load_config

    given = list(paths or [])
    present = [p for p in given if Path(p).exists()]
    for p in given:
        if p not in present:
            say(f"safe_stop: {p} does not exist, skipped")
    if present:
        try:
            return load_config(present)
        except ConfigError as exc:
            say(f"safe_stop: configuration error ({'; '.join(exc.problems)}); using the packaged default")
    return load_config([str(default_config_path())])


def main(argv: Sequence[str] | None = None) -> int:
    from drivers.bus import BusUnavailableError, open_smbus
    from flightstack.config import ConfigError

    parser = argparse.ArgumentParser(prog="python -m flightstack.tools.safe_stop",
                                     description="Write the disarmed pulse on every motor channel (ExecStopPost).")
    parser.add_argument("--config", action="append", metavar="FILE", help="YAML file; repeat to overlay")
    args = parser.parse_args(argv)

    def say(text: str) -> None:
        print(text, file=sys.stderr)

    try:
        cfg = load_config_for_stop(args.config, say)
    except ConfigError as exc:
        say(f"safe_stop: no usable configuration: {'; '.join(exc.problems)}")
        return 1
    try:
        bus = open_smbus(cfg.pwm.bus)
    except BusUnavailableError as exc:
        say(f"safe_stop: {exc}")
        return 1
    try:
        result = safe_stop(bus, cfg)
    finally:
        bus.close()
    say(f"safe_stop: {result.message}")
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
