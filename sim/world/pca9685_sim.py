"""Register-level PCA9685 PWM controller for the emulated I2C bus; the world reads its output pulses.

Modelled (NXP PCA9685 datasheet, rev. 4):
- Power-on: MODE1 0x11 (asleep, ALLCALL), MODE2 0x04, SUBADR1..3 0xE2/0xE4/0xE8, ALLCALLADR 0xE0,
  every LEDn_OFF_H 0x10 (full off), PRE_SCALE 0x1E.
- PRE_SCALE is written only while MODE1.SLEEP = 1; otherwise the write is ignored (Table 3 note [1]).
  Values below 3 are forced to 3.
- MODE1.AI: with AI = 1 the register pointer increments after each byte (past LED15_OFF_H 0x45 it wraps to
  MODE1; ALL_LED_ON_L..PRE_SCALE 0xFA..0xFE also wrap to 0x00, datasheet Table 3 remark). With AI = 0 the
  pointer stays put: every byte of a block write lands in the first register (the last byte wins) and a block
  read returns the first register n times. AI is re-evaluated after every byte, as in datasheet Fig. 21.
- Reserved addresses 0x46..0xF9 are not acknowledged (OSError 121). TestMode 0xFF ignores writes.
- LEDn_ON/OFF: 12-bit counts; ON_H bit 4 = full on, OFF_H bit 4 = full off (wins). Bits 7:5 of the _H
  registers are reserved and read 0. ALL_LED_* (0xFA..0xFD) write every channel and read back 0.
- Output timing: the PWM counter runs from the wake-up time (or the last RESTART) with period
  4096 (prescale + 1) / osc. New ON/OFF values are latched at the first period boundary after the write
  transaction (OCH = 0: "at the end of the LOW cycle", the outputs change on STOP), so all channels of one
  block write change together.
- Sleep / RESTART (datasheet §7.3.1.1): going to sleep with any channel active sets MODE1.RESTART; after
  waking with RESTART set, the outputs stay low until a 1 is written to RESTART (which clears it and restarts
  the counter) or a PWM register is written. Conservative reading of the datasheet: a driver that forgets
  RESTART sees dead outputs here.
- `pulses_us(t)`: high time per channel (us): 0.0 while asleep, for full off, and for ON == OFF; the whole
  period for full on; ((OFF - ON) mod 4096) counts otherwise.
Not modelled: EXTCLK, INVRT/OUTNE/OUTDRV (outputs as seen with INVRT = 0), OCH = 1, the /OE pin, sub-addresses
and all-call, the general-call software reset, the 500 us oscillator start-up jitter.
"""

from __future__ import annotations

import errno
import math
import os
import struct
from collections import deque
from collections.abc import Callable
from typing import Final

from drivers import pca9685_registers as P

_N_LED_REGS = P.N_CHANNELS * P.REGS_PER_CHANNEL  # 64 bytes, 0x06..0x45


class Pca9685Sim:
    """Emulated PCA9685.

    now_s: the world clock (s); writes are timestamped with it.
    oscillator_hz: the *true* oscillator frequency of this part (Hz), including its error
        (the nominal internal oscillator is 25 MHz; real parts are a few % off).
    """

    def __init__(self, now_s: Callable[[], float], oscillator_hz: float = P.INTERNAL_OSCILLATOR_HZ) -> None:
        if not oscillator_hz > 0.0:
            raise ValueError("oscillator_hz must be > 0")
        self._now_s = now_s
        self.oscillator_hz = float(oscillator_hz)
        self.regs = bytearray(256)
        self._restart_flag = False
        self._hold = False  # awake but outputs held low waiting for RESTART
        self._counter_start_s = 0.0
        # (effective time, pulses of the 16 channels) latched at period boundaries, newest last
        self.writes = 0  # register writes received (the world re-plans PWM latches after one)
        self._history: deque[tuple[float, tuple[float, ...]]] = deque(maxlen=64)
        # The PWM frequency (Hz) as decoded from the PRE_SCALE byte and oscillator it was decoded for: decoded
        # again when either differs (a PRE_SCALE write, a power-on, another part), so the per-write path reads one
        # register byte instead of calling the register module's formula two or three times a write.
        self._freq_prescale = -1
        self._freq_osc_hz = 0.0
        self._freq_hz = 0.0
        self.power_on()

    def power_on(self) -> None:
        """Power-on reset: registers to their power-on values, asleep."""
        regs = self.regs
        regs[:] = bytes(256)
        regs[P.MODE1] = P.MODE1_POWER_ON
        regs[P.MODE2] = P.MODE2_POWER_ON
        regs[P.SUBADR1] = P.SUBADR1_POWER_ON
        regs[P.SUBADR2] = P.SUBADR2_POWER_ON
        regs[P.SUBADR3] = P.SUBADR3_POWER_ON
        regs[P.ALLCALLADR] = P.ALLCALLADR_POWER_ON
        for ch in range(P.N_CHANNELS):
            regs[P.led_on_l(ch) + 3] = P.LED_OFF_H_POWER_ON
        regs[P.PRE_SCALE] = P.PRE_SCALE_POWER_ON
        self._restart_flag = False
        self._hold = False
        self._history.clear()

    # --- derived state ---------------------------------------------------------------------------------
    @property
    def asleep(self) -> bool:
        return bool(self.regs[P.MODE1] & P.MODE1_SLEEP)

    @property
    def prescale(self) -> int:
        return self.regs[P.PRE_SCALE]

    @property
    def frequency_hz(self) -> float:
        """True PWM frequency (Hz): osc / (4096 (PRE_SCALE + 1))."""
        prescale = self.regs[_PRE_SCALE]
        osc = self.oscillator_hz
        if prescale != self._freq_prescale or osc != self._freq_osc_hz:
            self._freq_prescale = prescale
            self._freq_osc_hz = osc
            self._freq_hz = P.frequency_for(prescale, osc)
        return self._freq_hz

    @property
    def period_s(self) -> float:
        return 1.0 / self.frequency_hz

    def next_period_start_s(self, t_s: float) -> float:
        """First PWM period boundary strictly after t_s (s); inf while asleep."""
        if self.regs[_MODE1] & _MODE1_SLEEP:
            return math.inf
        period = 1.0 / self.frequency_hz
        k = math.floor((t_s - self._counter_start_s) / period) + 1
        return self._counter_start_s + max(k, 0) * period

    def pulses_us(self, t_s: float) -> tuple[float, ...]:
        """High time (us) of each of the 16 outputs during the PWM period containing t_s (s)."""
        if self.regs[_MODE1] & _MODE1_SLEEP or self._hold:
            return _ZEROS
        for eff_t, pulses in reversed(self._history):
            if eff_t <= t_s:
                return pulses
        return _ZEROS

    # --- the bus's side --------------------------------------------------------------------------------
    def read(self, reg: int, n: int) -> list[int]:
        if _reserved(reg):
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))
        regs = self.regs
        out = []
        r = reg
        for _ in range(n):
            out.append(0 if P.ALL_LED_ON_L <= r <= P.ALL_LED_OFF_H else regs[r])
            if regs[P.MODE1] & P.MODE1_AI:
                r = _next_register(r)
        return out

    def write(self, reg: int, data: list[int]) -> None:
        if _reserved(reg):
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))
        now = self._now_s()
        self.writes += 1
        pwm_written = False
        r = reg
        regs = self.regs
        if regs[_MODE1] & _MODE1_AI and _LED0_ON_L <= reg and reg + len(data) - 1 <= _LED15_OFF_H:
            # The per-tick block write (LED registers only, auto-increment on): what the loop below does for
            # it, as slice operations instead of a dispatch per byte. Odd offsets are ON_H / OFF_H: bits 7:5
            # reserved (read 0), masked by a translation table.
            block = bytearray(data)
            h = 1 - ((reg - _LED0_ON_L) & 1)  # the index of the block's first _H byte
            block[h::2] = block[h::2].translate(_H_MASK_TABLE)
            regs[reg:reg + len(block)] = block
            self._pwm_written(now)
            return
        for v in data:
            if P.LED0_ON_L <= r <= P.LED15_OFF_H:
                # odd offsets are ON_H / OFF_H: bits 7:5 reserved (read 0)
                self.regs[r] = v & (P.LED_FULL | P.LED_COUNT_H_MASK) if (r - P.LED0_ON_L) % 2 else v
                pwm_written = True
            elif P.ALL_LED_ON_L <= r <= P.ALL_LED_OFF_H:
                offset = r - P.ALL_LED_ON_L  # 0 ON_L, 1 ON_H, 2 OFF_L, 3 OFF_H
                value = v & (P.LED_FULL | P.LED_COUNT_H_MASK) if offset % 2 else v
                for ch in range(P.N_CHANNELS):
                    self.regs[P.led_on_l(ch) + offset] = value
                pwm_written = True
            elif r == P.MODE1:
                self._write_mode1(v, now)
            elif r == P.MODE2:
                self.regs[r] = v & 0x1F
            elif r == P.PRE_SCALE:
                if self.regs[P.MODE1] & P.MODE1_SLEEP:
                    self.regs[r] = max(v, P.PRE_SCALE_MIN)
            elif r == P.TESTMODE:
                pass
            else:
                self.regs[r] = v
            if self.regs[P.MODE1] & P.MODE1_AI:
                r = _next_register(r)
        if pwm_written:
            self._pwm_written(now)

    def _pwm_written(self, now: float) -> None:
        """After a write transaction that wrote a PWM register (at now, s)."""
        # Any PWM register write followed by STOP clears RESTART (datasheet §7.3.1.1, OCH = 0).
        self._restart_flag = False
        regs = self.regs
        regs[_MODE1] &= ~_MODE1_RESTART & 0xFF
        if not regs[_MODE1] & _MODE1_SLEEP:
            if self._hold:
                self._hold = False
                self._history.clear()
                self._history.append((now, self._compute_pulses()))
            else:
                self._latch(self.next_period_start_s(now))

    # --- internals -------------------------------------------------------------------------------------
    def _write_mode1(self, v: int, now: float) -> None:
        was_asleep = self.asleep
        restart_requested = bool(v & P.MODE1_RESTART)
        new = v & ~P.MODE1_RESTART & 0xFF
        going_to_sleep = bool(new & P.MODE1_SLEEP) and not was_asleep
        waking = was_asleep and not new & P.MODE1_SLEEP
        if going_to_sleep and any(self.pulses_us(now)):
            self._restart_flag = True
        self.regs[P.MODE1] = new | (P.MODE1_RESTART if self._restart_flag else 0)
        if waking:
            self._counter_start_s = now
            self._hold = self._restart_flag
            self._history.clear()
            self._history.append((now, self._compute_pulses()))
        elif restart_requested and not self.asleep and self._restart_flag:
            # "All PWM channels will restart and the RESTART bit will clear."
            self._restart_flag = False
            self._hold = False
            self.regs[P.MODE1] &= ~P.MODE1_RESTART & 0xFF
            self._counter_start_s = now
            self._history.clear()
            self._history.append((now, self._compute_pulses()))

    def _latch(self, eff_t: float) -> None:
        pulses = self._compute_pulses()
        hist = self._history
        if hist and hist[-1][0] == eff_t:
            hist[-1] = (eff_t, pulses)  # several writes in one period: the last one wins at the boundary
        else:
            hist.append((eff_t, pulses))

    def _compute_pulses(self) -> tuple[float, ...]:
        period_us = 1e6 / self.frequency_hz
        us_per_count = period_us / _COUNTS
        # The 64 LED bytes as 32 little-endian words, (ON, OFF) per channel: bits 11:0 the count, bit 12 the
        # full-on / full-off bit (bit 4 of the _H byte); one C call instead of 64 register reads
        # (typed: the compiled world does the bit tests on machine ints, not on boxed objects)
        words: tuple[int, ...] = _LED_WORDS.unpack_from(self.regs, _LED0_ON_L)
        out: list[float] = []
        for i in range(0, 2 * _N_CHANNELS, 2):
            on: int = words[i]
            off: int = words[i + 1]
            if off & _FULL_WORD:
                out.append(0.0)
            elif on & _FULL_WORD:
                out.append(period_us)
            else:
                out.append((((off & _COUNT_WORD) - (on & _COUNT_WORD)) % _COUNTS) * us_per_count)
        return tuple(out)


_ZEROS: tuple[float, ...] = (0.0,) * P.N_CHANNELS
# The register map's constants as this module's own finals: the compiled world reads them as C constants, where
# every P.NAME is an attribute lookup on the (interpreted) register module.
_MODE1: Final = P.MODE1
_MODE1_AI: Final = P.MODE1_AI
_MODE1_SLEEP: Final = P.MODE1_SLEEP
_MODE1_RESTART: Final = P.MODE1_RESTART
_PRE_SCALE: Final = P.PRE_SCALE
_LED0_ON_L: Final = P.LED0_ON_L
_LED15_OFF_H: Final = P.LED15_OFF_H
_LED_FULL: Final = P.LED_FULL
_LED_COUNT_H_MASK: Final = P.LED_COUNT_H_MASK
_H_MASK_TABLE: Final = bytes(v & (P.LED_FULL | P.LED_COUNT_H_MASK) for v in range(256))  # bytes.translate table
_COUNTS: Final = P.COUNTS_PER_PERIOD
_N_CHANNELS: Final = P.N_CHANNELS
_LED_WORDS: Final = struct.Struct(f"<{2 * P.N_CHANNELS}H")  # LED0_ON_L..LED15_OFF_H as (ON, OFF) words
_FULL_WORD: Final = P.LED_FULL << 8  # the full-on / full-off bit of an _H register, in its 16-bit word
_COUNT_WORD: Final = (P.LED_COUNT_H_MASK << 8) | 0xFF  # the 12-bit count of a word


def _reserved(reg: int) -> bool:
    return P.LED15_OFF_H < reg < P.ALL_LED_ON_L


def _next_register(r: int) -> int:
    """Auto-increment order (datasheet Table 3 remark)."""
    if r == P.LED15_OFF_H or r >= P.PRE_SCALE:
        return P.MODE1
    return r + 1
