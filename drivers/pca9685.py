"""PCA9685 PWM driver for ESCs: one auto-increment block write per update (NXP PCA9685 datasheet).

The constructor does not touch the bus. `open()` programs the PWM frequency (sleep -> PRE_SCALE -> wake with
auto-increment -> wait >= 500 us -> RESTART|AI -> MODE2 totem pole, OCH = 0) and immediately writes the
disarmed pulse to every motor channel, because ESCs arm only on a continuous valid minimum pulse (a BLHeli_S
ESC arms once it sees a signal at zero throttle; without a signal it stops the motor and beeps), and a valid
minimum pulse is the stop command they expect, rather than "full off". Motor channels must be contiguous so that one block write updates them together: with
OCH = 0 all of them latch at the same STOP, at the next PWM period boundary.

SAFETY: `safe()` writes the disarmed pulse to every motor channel; `close()` calls it. Non-finite pulses
are replaced by the disarmed pulse (counted in `invalid_pulses`). The disarmed pulse itself must be below
`DISARMED_PULSE_MAX_US` whatever the caller passes: no configuration, argument or default can make "disarmed"
a throttle command.
"""

from __future__ import annotations

import errno as _errno
import math
import os
import struct
from collections.abc import Callable, Sequence

from drivers import pca9685_registers as P
from drivers.bus import I2C_BLOCK_MAX, RETRYABLE_ERRNOS, I2CBus

_isfinite = math.isfinite
_sum = sum  # plain left-to-right float addition: used only for its finiteness
_MAX_COUNT = P.MAX_COUNT

WAKE_WAIT_S = 2 * P.OSCILLATOR_STARTUP_S  # >= 500 us between clearing SLEEP and RESTART, with margin

#: SAFETY hard limit (µs): the disarmed pulse must be shorter than this, whatever the configuration says.
#: Hobby PWM ESCs are calibrated with a 1000 µs low end (BLHeli_S: 1000–2000 µs) and arm only on a pulse they read
#: as zero throttle, below about 1100 µs; a longer "disarmed" pulse can spin an ESC that kept its factory
#: calibration. 0 (no pulse at all) is not offered: an ESC without a signal stops but does not arm, and a valid
#: minimum pulse is the stop command the ESCs expect.
DISARMED_PULSE_MAX_US = 1100.0


class PwmError(RuntimeError):
    """PCA9685 driver error (open failed, readback mismatch, used before open)."""


def _check_channels(channels: Sequence[int]) -> tuple[int, ...]:
    """The motor channels as ints: non-empty, on the chip, contiguous and ascending (one block write), at most what
    one 32-byte block holds. Raises ValueError."""
    chans = tuple(int(c) for c in channels)
    if not chans:
        raise ValueError("channels must not be empty")
    if any(not 0 <= c < P.N_CHANNELS for c in chans):
        raise ValueError(f"channels must be in 0..{P.N_CHANNELS - 1}")
    if any(b != a + 1 for a, b in zip(chans, chans[1:])):
        raise ValueError(f"channels must be contiguous and ascending for one block write, got {chans}")
    if len(chans) * P.REGS_PER_CHANNEL > I2C_BLOCK_MAX:
        raise ValueError(
            f"at most {I2C_BLOCK_MAX // P.REGS_PER_CHANNEL} channels fit one 32-byte block write"
        )
    return chans


def _check_timing(pwm_rate_hz: float, oscillator_hz: float, retries: int) -> int:
    """The PRE_SCALE for the requested PWM rate (Hz) and oscillator (Hz), checked against the chip's 3..255; the
    retries checked >= 0. Raises ValueError."""
    if not pwm_rate_hz > 0.0 or not oscillator_hz > 0.0:
        raise ValueError("pwm_rate_hz and oscillator_hz must be > 0")
    prescale = P.prescale_for(pwm_rate_hz, oscillator_hz)
    if not P.PRE_SCALE_MIN <= prescale <= P.PRE_SCALE_MAX:
        raise ValueError(f"pwm_rate_hz {pwm_rate_hz} needs PRE_SCALE {prescale}, outside 3..255")
    if retries < 0:
        raise ValueError("retries must be >= 0")
    return prescale


def _check_disarmed(disarmed_pulse_us: float, period_us: float, frequency_hz: float) -> float:
    """SAFETY: the disarmed pulse (µs) inside (0, min(period, DISARMED_PULSE_MAX_US)); NaN refused. Raises
    ValueError."""
    top = min(period_us, DISARMED_PULSE_MAX_US)
    if not 0.0 < disarmed_pulse_us < top:  # SAFETY: also refuses NaN
        raise ValueError(
            f"disarmed_pulse_us must be in (0, {top:.1f}) us (at {frequency_hz:.1f} Hz; a disarmed pulse "
            f"of {DISARMED_PULSE_MAX_US:g} us or more can spin an ESC calibrated to the usual 1000 us low end), "
            f"got {disarmed_pulse_us!r}"
        )
    return float(disarmed_pulse_us)


class Pca9685:
    """PCA9685 driving ESCs.

    bus: an `I2CBus`.
    address: 7-bit I2C address (0x40 with A5..A0 = 0).
    sleep_s: blocking wait (s), used once in open().
    channels: the motor outputs, contiguous and ascending (e.g. (0, 1, 2, 3)); at most 8 (32-byte block).
    pwm_rate_hz: requested PWM frame rate (Hz); the achieved rate is `frequency_hz` (400 -> 406.9 Hz).
    oscillator_hz: the oscillator frequency assumed for the PRE_SCALE and count maths (Hz); 25 MHz nominal,
        calibrate it with a scope, or calibrate the ESCs through this PCA9685 so they learn its error (the
        internal oscillator is off by a few per cent: ArduPilot assumes 1.04 x 25 MHz, Adafruit's examples 27 MHz).
    disarmed_pulse_us: the pulse that keeps ESCs disarmed / motors stopped (us); in (0, DISARMED_PULSE_MAX_US).
    retries: extra attempts per transfer on errno 121/110/5.
    """

    def __init__(
        self,
        bus: I2CBus,
        address: int = P.DEFAULT_ADDRESS,
        *,
        sleep_s: Callable[[float], None],
        channels: Sequence[int],
        pwm_rate_hz: float = 400.0,
        oscillator_hz: float = P.INTERNAL_OSCILLATOR_HZ,
        disarmed_pulse_us: float = 1000.0,
        retries: int = 1,
    ) -> None:
        chans = _check_channels(channels)
        prescale = _check_timing(pwm_rate_hz, oscillator_hz, retries)
        self._bus = bus
        self.address = address
        self._sleep_s = sleep_s
        self.channels = chans
        self.oscillator_hz = float(oscillator_hz)
        self.prescale = prescale
        self.frequency_hz = P.frequency_for(prescale, oscillator_hz)  # what the chip really runs at
        self.period_us = 1e6 / self.frequency_hz
        self._counts_per_us = P.COUNTS_PER_PERIOD * self.frequency_hz / 1e6
        self.disarmed_pulse_us = _check_disarmed(disarmed_pulse_us, self.period_us, self.frequency_hz)
        self._first_register = P.led_on_l(chans[0])
        self._block = struct.Struct("<" + "2xH" * len(chans))  # per channel: ON = 0, OFF = the count
        # the attempts per transfer (1 + retries) as a range: it iterates afresh each time, so the per-tick
        # transfer does not build one per call; len() is the count
        self._tries = range(1 + retries)
        self.is_open = False
        self._init_counters()

    def _init_counters(self) -> None:
        """The health counters, all zero (at construction)."""
        self.errors_by_errno: dict[int, int] = {code: 0 for code in sorted(RETRYABLE_ERRNOS)}
        self.consecutive_failures = 0  # write_pulses() calls in a row that failed
        self.total_failures = 0
        self.writes = 0
        self.invalid_pulses = 0
        self.last_counts: tuple[int, ...] = ()

    def counts_for(self, pulse_us: float) -> int:
        """OFF count for a pulse (us) with ON = 0: round(pulse * f * 4096 / 1e6), clamped to 0..4095."""
        c = int(round(pulse_us * self._counts_per_us))
        return 0 if c < 0 else (P.MAX_COUNT if c > P.MAX_COUNT else c)

    # --- start-up --------------------------------------------------------------------------------------
    def open(self) -> None:
        """Program the frequency and output mode, check them, then write the disarmed pulses."""
        self.is_open = False
        try:
            self._write(P.MODE1, P.MODE1_SLEEP)  # oscillator off: PRE_SCALE is writable only now
            self._write(P.PRE_SCALE, self.prescale)
            self._write(P.MODE1, P.MODE1_AI)  # wake, auto-increment on
            self._sleep_s(WAKE_WAIT_S)
            self._write(P.MODE1, P.MODE1_RESTART | P.MODE1_AI)
            self._write(P.MODE2, P.MODE2_OUTDRV)  # totem pole, OCH = 0: change on STOP
            prescale = self._read(P.PRE_SCALE)
            mode1 = self._read(P.MODE1)
            mode2 = self._read(P.MODE2)
        except OSError as exc:
            raise PwmError(
                f"PCA9685 at 0x{self.address:02X}: no answer during open() (errno {exc.errno}): "
                "check the address, wiring and power"
            ) from exc
        if prescale != self.prescale:
            raise PwmError(f"PCA9685 PRE_SCALE reads back {prescale}, expected {self.prescale}")
        if mode1 & ~P.MODE1_RESTART & 0xFF != P.MODE1_AI:
            raise PwmError(f"PCA9685 MODE1 reads back 0x{mode1:02X}, expected 0x{P.MODE1_AI:02X} (awake, AI)")
        if mode2 & 0x1F != P.MODE2_OUTDRV:
            raise PwmError(f"PCA9685 MODE2 reads back 0x{mode2:02X}, expected 0x{P.MODE2_OUTDRV:02X}")
        self.is_open = True
        if not self.safe():
            self.is_open = False
            raise PwmError("PCA9685: could not write the disarmed pulses after open()")

    # --- the 200 Hz path -------------------------------------------------------------------------------
    def write_pulses(self, pulses_us: Sequence[float]) -> bool:
        """Write one pulse (us) per motor channel, in `channels` order, as ONE block write.

        Returns True if the chip acknowledged (after at most `retries` retries on errno 121/110/5), False
        otherwise; other OSErrors propagate. The outputs change at the next PWM period boundary.
        """
        if not self.is_open:
            raise PwmError("Pca9685.write_pulses() before open()")
        n = len(self.channels)
        if len(pulses_us) != n:
            raise ValueError(f"expected {n} pulses, got {len(pulses_us)}")
        k = self._counts_per_us
        counts = []
        # SAFETY: never turn a NaN into a random pulse. One test for the common write: a sum with a NaN or an
        # infinity in it is not finite (nor is one that overflows, which only absurd pulses can: they take the
        # per-pulse path, whose verdict is the same as before); the per-pulse test runs only then.
        if _isfinite(_sum(pulses_us)):
            for p in pulses_us:
                c = round(p * k)  # round() of a float is an int
                counts.append(0 if c < 0 else (_MAX_COUNT if c > _MAX_COUNT else c))
        else:
            for p in pulses_us:
                if not _isfinite(p):
                    self.invalid_pulses += 1
                    p = self.disarmed_pulse_us
                c = round(p * k)
                counts.append(0 if c < 0 else (_MAX_COUNT if c > _MAX_COUNT else c))
        # ON_L ON_H OFF_L OFF_H per channel: ON = 0 (two zero bytes), OFF = the count, little-endian, full-off
        # bit clear (a count is at most 4095): the block in one precompiled struct, handed over as the bytes it is
        # (smbus2 copies any sequence of ints into its ioctl block; a bytes object holds 0..255 by construction, so
        # no per-byte range check or list copy is needed on either side of the bus call)
        buf = self._block.pack(*counts)
        bus = self._bus
        for _ in self._tries:
            try:
                bus.write_i2c_block_data(self.address, self._first_register, buf)
            except OSError as exc:
                code = exc.errno
                if code not in RETRYABLE_ERRNOS:
                    raise
                self.errors_by_errno[code] += 1
                continue
            self.writes += 1
            self.consecutive_failures = 0
            self.last_counts = tuple(counts)
            return True
        self.total_failures += 1
        self.consecutive_failures += 1
        return False

    def safe(self) -> bool:
        """SAFETY: the disarmed pulse on every motor channel (one block write). Returns True if written."""
        return self.write_pulses((self.disarmed_pulse_us,) * len(self.channels))

    def close(self) -> None:
        """Leave the motors at the disarmed pulse. Does not close the bus (its owner does)."""
        if self.is_open:
            self.safe()

    # --- internals -------------------------------------------------------------------------------------
    def _write(self, register: int, value: int) -> None:
        self._retrying(self._bus.write_byte_data, register, value)

    def _read(self, register: int) -> int:
        return self._retrying(self._bus.read_byte_data, register)  # type: ignore[return-value]

    def _retrying(self, fn: Callable[..., int | None], *args: int) -> int | None:
        last: OSError | None = None
        for _ in self._tries:
            try:
                return fn(self.address, *args)
            except OSError as exc:
                if exc.errno not in RETRYABLE_ERRNOS:
                    raise
                self.errors_by_errno[exc.errno] += 1
                last = exc
        assert last is not None
        name = _errno.errorcode.get(last.errno, "")
        raise OSError(last.errno, f"{os.strerror(last.errno)} ({name})") from last
