"""PCA9685 register addresses, bits and constants (NXP PCA9685 datasheet rev 3/4)."""

from __future__ import annotations

DEFAULT_ADDRESS = 0x40
ALL_CALL_ADDRESS = 0x70  # 7-bit; don't put another device there

MODE1 = 0x00
MODE2 = 0x01
SUBADR1 = 0x02
SUBADR2 = 0x03
SUBADR3 = 0x04
ALLCALLADR = 0x05
LED0_ON_L = 0x06  # LEDn_ON_L = 0x06 + 4n, ON_H +1, OFF_L +2, OFF_H +3 (n = 0..15)
LED15_OFF_H = 0x45
ALL_LED_ON_L = 0xFA
ALL_LED_ON_H = 0xFB
ALL_LED_OFF_L = 0xFC
ALL_LED_OFF_H = 0xFD
PRE_SCALE = 0xFE  # writable only while MODE1.SLEEP = 1 (Table 3 note [1])
TESTMODE = 0xFF  # reserved: "writes to this register may cause unpredictable results"

N_CHANNELS = 16
REGS_PER_CHANNEL = 4

# MODE1 bits
MODE1_RESTART = 0x80
MODE1_EXTCLK = 0x40
MODE1_AI = 0x20  # register auto-increment
MODE1_SLEEP = 0x10  # oscillator off
MODE1_SUB1 = 0x08
MODE1_SUB2 = 0x04
MODE1_SUB3 = 0x02
MODE1_ALLCALL = 0x01

# MODE2 bits
MODE2_INVRT = 0x10
MODE2_OCH = 0x08  # 0 = outputs change on STOP, 1 = on ACK
MODE2_OUTDRV = 0x04  # 1 = totem pole
MODE2_OUTNE_MASK = 0x03

# LEDn_ON_H / LEDn_OFF_H
LED_FULL = 0x10  # bit 4: full on (ON_H) / full off (OFF_H; wins over full on)
LED_COUNT_H_MASK = 0x0F  # 4 MSBs of the 12-bit count; bits 7:5 are reserved, read 0

# Power-on values
MODE1_POWER_ON = 0x11  # SLEEP | ALLCALL
MODE2_POWER_ON = 0x04  # OUTDRV
PRE_SCALE_POWER_ON = 0x1E  # ~200 Hz at 25 MHz
SUBADR1_POWER_ON = 0xE2
SUBADR2_POWER_ON = 0xE4
SUBADR3_POWER_ON = 0xE8
ALLCALLADR_POWER_ON = 0xE0
LED_OFF_H_POWER_ON = 0x10  # every channel full off at power-on

PRE_SCALE_MIN = 3  # "the hardware forces a minimum value ... at 3" (1526 Hz at 25 MHz)
PRE_SCALE_MAX = 255

COUNTS_PER_PERIOD = 4096
MAX_COUNT = 4095

INTERNAL_OSCILLATOR_HZ = 25e6  # nominal; real parts are off by a few % (ArduPilot assumes 1.04 x 25 MHz)
OSCILLATOR_STARTUP_S = 500e-6  # wait after clearing SLEEP before RESTART (datasheet §7.3.1.1)


def led_on_l(channel: int) -> int:
    """Address of LEDn_ON_L for channel n (0..15)."""
    return LED0_ON_L + REGS_PER_CHANNEL * channel


def prescale_for(rate_hz: float, oscillator_hz: float = INTERNAL_OSCILLATOR_HZ) -> int:
    """PRE_SCALE = round(osc / (4096 f)) - 1 (datasheet eq. 1; both the -1 and the rounding were bugs fixed
    in Adafruit's PCA9685 libraries)."""
    return int(round(oscillator_hz / (COUNTS_PER_PERIOD * rate_hz))) - 1


def frequency_for(prescale: int, oscillator_hz: float = INTERNAL_OSCILLATOR_HZ) -> float:
    """PWM frequency (Hz) produced by a PRE_SCALE value: f = osc / (4096 (prescale + 1))."""
    return oscillator_hz / (COUNTS_PER_PERIOD * (prescale + 1))
