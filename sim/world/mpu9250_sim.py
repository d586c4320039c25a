"""Register-level MPU-9250 (accelerometer + gyroscope + temperature) for the emulated I2C bus.

Modelled (register map RM-MPU-9250A-00, product specification PS-MPU-9250A-01):
- 256-byte register file. Reset values: 0x00 everywhere except PWR_MGMT_1 = 0x01 and WHO_AM_I = 0x71
  (register map §3). So after power-on or H_RESET the chip is *awake* (SLEEP = 0) with CLKSEL = 1; the driver
  still writes PWR_MGMT_1 explicitly (CLKSEL = 1 selects the gyro PLL once it is ready).
- PWR_MGMT_1.H_RESET (bit 7): all registers back to their reset values, the bit self-clears, and the chip does
  not answer (NACK, errno 121) for `reset_nack_s`. The register map gives no figure for H_RESET; the default
  is the datasheet's typical "start-up time for register read/write" (11 ms, PS-MPU-9250A-01 §3.4.2). The
  driver waits 100 ms (the maximum), so it never sees the NACK.
- PWR_MGMT_1.SLEEP (bit 6): `sample()` is ignored: data freezes and INT_STATUS.RAW_DATA_RDY is not set.
- Sample rate: the chip samples and filters at its internal rate, 1 kHz when FCHOICE_B = 00 and 0 < DLPF_CFG < 7
  (the accelerometer's rate with ACCEL_FCHOICE_B = 0, register map ACCEL_CONFIG 2), 8 kHz for DLPF_CFG 0 or 7,
  32 kHz when FCHOICE_B != 00 (§1.3); SMPLRT_DIV divides the internal rate into the output data rate,
  1 kHz/(1 + SMPLRT_DIV) ("divides the internal sample rate to generate the sample rate that controls sensor data
  output rate", register map §4.4): the data registers and RAW_DATA_RDY are updated every (1 + SMPLRT_DIV)-th
  internal sample, those at world times that are multiples of the output period (the divider's phase against
  the stack's ticks is not modelled: the output samples lie on the same world-time grid as when the chip was
  sampled at the output rate alone, where the 200 Hz ticks read them). `sample_period_s` is the internal period:
  when the world calls `sample()` (it calls at most at 1 kHz); `sample_rate_hz` the output data rate.
  So the DLPF is the anti-aliasing filter it is on the chip: at 200 Hz out, a force that steps between two output
  samples is seen through the filter from the millisecond it stepped, not at the next output sample.
- DLPF: a first-order low-pass at the bandwidth of the §1.3 table (gyro by DLPF_CFG / FCHOICE_B, accel by
  A_DLPF_CFG / ACCEL_FCHOICE_B), discretised exactly for the interval between `sample()` calls.
  The real filter's group delay (3.9 ms at DLPF_CFG=2) is longer than a first-order filter's; not modelled.
- Noise: white, drawn per internal sample with the density of the configured per-output-sample standard
  deviation (sigma * sqrt(1 + SMPLRT_DIV) per internal sample: sigma^2 / ODR = sigma_i^2 / 1 kHz), so that the
  noise an integral of the output sees (its low-frequency density) is the configured one at any divider.
- Scale: the selected full scale's LSB/g and LSB/(deg/s) (§1.4), rounding to the nearest count, saturating
  at -32768..32767; stored big-endian at 0x3B..0x48 (AX AY AZ TEMP GX GY GZ); TEMP_OUT = (T - 21)*333.87.
- INT_STATUS bit 0 is set by each sample (whatever INT_ENABLE says) and cleared by any read that covers 0x3A
  (a burst from 0x3A too), or by any read at all when INT_PIN_CFG.INT_ANYRD_2CLEAR = 1.
- Read-only registers ignore writes.
Not modelled: FIFO (FIFO_R_W reads 0), self-test, offset registers' effect, PWR_MGMT_2 axis disable, CYCLE,
the AK8963 behind bypass, the accelerometer's 4 kHz rate with ACCEL_FCHOICE_B = 1 (the ODR is the gyro's).
"""

from __future__ import annotations

import errno
import math
import os
import struct
from collections.abc import Callable
from typing import Final

import numpy as np

from drivers import mpu9250_registers as R
from drivers.mpu9250 import check_rotation_matrix

# Register addresses the per-tick read uses, as this module's finals (C constants in the compiled world, where
# R.NAME is an attribute lookup on the interpreted register module).
_INT_STATUS: Final = R.INT_STATUS
_INT_PIN_CFG: Final = R.INT_PIN_CFG
_ANYRD_2CLEAR: Final = R.INT_PIN_CFG_INT_ANYRD_2CLEAR
_PWR_MGMT_1: Final = R.PWR_MGMT_1
_SLEEP: Final = R.PWR_MGMT_1_SLEEP
_ACCEL_XOUT_H: Final = R.ACCEL_XOUT_H
_RAW_DATA_RDY: Final = R.INT_STATUS_RAW_DATA_RDY_INT
_SMPLRT_DIV: Final = R.SMPLRT_DIV
_CONFIG: Final = R.CONFIG
_GYRO_CONFIG: Final = R.GYRO_CONFIG
_ACCEL_CONFIG: Final = R.ACCEL_CONFIG
_ACCEL_CONFIG2: Final = R.ACCEL_CONFIG2
_G: Final = R.STANDARD_GRAVITY_MPS2
_TEMP_OFFSET_C: Final = R.TEMP_OFFSET_C
_TEMP_LSB_PER_C: Final = R.TEMP_SENSITIVITY_LSB_PER_C

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

_IDENTITY: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_DATA = struct.Struct(">7h")
_RAD_TO_DEG = 180.0 / math.pi
_TWO_PI = 2.0 * math.pi
_NOISE_BLOCK: Final = 64  # samples of noise drawn per numpy call

# Registers that are read-only in the register map: writes are ignored.
_READ_ONLY = frozenset(
    [R.I2C_MST_STATUS, R.INT_STATUS, *range(R.ACCEL_XOUT_H, R.EXT_SENS_DATA_23 + 1), 0x61,
     R.FIFO_COUNTH, R.FIFO_COUNTL, R.WHO_AM_I]
)


class Mpu9250Sim:
    """Emulated MPU-9250 at register level.

    now_s: the world clock (s); used for the post-reset NACK window.
    rng: the world's numpy Generator (the only source of noise).
    accel_noise_mps2, gyro_noise_rads: standard deviation of the white noise per output sample, per axis, in the
        sensor frame, *before* the DLPF (m/s^2, rad/s); drawn per internal sample with the same density (above).
    accel_bias_mps2, gyro_bias_rads: constant biases in the sensor frame (m/s^2, rad/s).
    mounting: rotation matrix rows M with sensor = M . body (a proper rotation).
    temp_c: die temperature (degC); may be changed at any time through the attribute.
    who_am_i: WHO_AM_I value (0x71 MPU-9250; 0x73 MPU-9255; 0x70 MPU-6500), kept across H_RESET.
    reset_nack_s: time after H_RESET during which the chip NACKs every transaction (s).
    """

    def __init__(
        self,
        now_s: Callable[[], float],
        rng: np.random.Generator,
        accel_noise_mps2: float = 0.0,
        gyro_noise_rads: float = 0.0,
        accel_bias_mps2: Vec3 = (0.0, 0.0, 0.0),
        gyro_bias_rads: Vec3 = (0.0, 0.0, 0.0),
        mounting: Mat3 = _IDENTITY,
        temp_c: float = 25.0,
        *,
        who_am_i: int = R.WHO_AM_I_MPU9250,
        reset_nack_s: float = R.STARTUP_TYPICAL_S,
    ) -> None:
        if accel_noise_mps2 < 0.0 or gyro_noise_rads < 0.0:
            raise ValueError("noise standard deviations must be >= 0")
        if reset_nack_s < 0.0:
            raise ValueError("reset_nack_s must be >= 0")
        self._now_s = now_s
        self._rng = rng
        # The noise drawn 64 samples at a time and used in order: the same numbers as six draws per sample (the
        # generator fills an array one value after the other, and nothing else draws from this chip's stream),
        # for one numpy call per 64 samples instead of one per sample.
        self._noise: list[float] = []
        self._noise_i = 0
        self.accel_noise_mps2 = float(accel_noise_mps2)
        self.gyro_noise_rads = float(gyro_noise_rads)
        self.accel_bias_mps2: Vec3 = tuple(float(v) for v in accel_bias_mps2)  # type: ignore[assignment]
        self.gyro_bias_rads: Vec3 = tuple(float(v) for v in gyro_bias_rads)  # type: ignore[assignment]
        self.mounting: Mat3 = check_rotation_matrix(mounting)
        self.temp_c = float(temp_c)
        self.reset_nack_s = float(reset_nack_s)
        self.stuck = False  # True: data registers stop changing (INT_STATUS still set: the chip "samples")
        self.regs = bytearray(256)
        self._who_am_i = 0
        self.set_who_am_i(who_am_i)
        self._nack_until_s = -math.inf
        self.samples_taken = 0
        self.resets = 0
        self._last_sample_t_s: float | None = None  # None: no sample since the reset (the DLPF starts there)
        # What the configuration registers decode to (rates, bandwidths, scales), decoded again whenever one of
        # them differs from the bytes it was decoded from (`_decoded`): the per-sample path then reads five
        # register bytes instead of re-decoding them through the register tables every sample. The DLPF's gains
        # are kept for the last interval (the same expression of the same floats: the same gains).
        self._config_key = -1
        self._period_s = 0.0  # the internal sample period (s)
        self._decimation = 1  # internal samples per output sample (1 + SMPLRT_DIV, or 1)
        self._noise_scale = 1.0  # sqrt(_decimation): the per-internal-sample noise of a per-output sigma
        self._internal_hz = 1.0  # the internal sample rate (Hz)
        self._accel_bw_hz = 0.0
        self._gyro_bw_hz = 0.0
        self._accel_counts = 0.0  # counts per m/s^2
        self._gyro_counts = 0.0  # counts per rad/s
        self._dlpf_dt_s = -1.0
        self._ka = 0.0
        self._kg = 0.0
        # the DLPF's state: accelerometer (m/s^2) and gyroscope (rad/s), sensor frame (zeroed by every reset)
        self._fax: float = 0.0
        self._fay: float = 0.0
        self._faz: float = 0.0
        self._fgx: float = 0.0
        self._fgy: float = 0.0
        self._fgz: float = 0.0
        self._reset_registers()

    # --- test hooks ------------------------------------------------------------------------------------
    def set_who_am_i(self, value: int) -> None:
        """Pretend to be another part (or a wrong chip) from now on; survives H_RESET."""
        if not 0 <= value <= 0xFF:
            raise ValueError("WHO_AM_I is one byte")
        self._who_am_i = value
        self.regs[R.WHO_AM_I] = value

    def power_cycle(self) -> None:
        """Brown-out / power cycle: registers to reset values, NACK for `reset_nack_s`."""
        self._reset_registers()
        self.resets += 1
        self._nack_until_s = self._now_s() + self.reset_nack_s

    @property
    def sleeping(self) -> bool:
        return bool(self.regs[R.PWR_MGMT_1] & R.PWR_MGMT_1_SLEEP)

    # --- configuration decoded from the registers ------------------------------------------------------
    @property
    def sample_rate_hz(self) -> float:
        """Output data rate (Hz) selected by CONFIG, GYRO_CONFIG and SMPLRT_DIV (§1.3)."""
        if self.regs[R.GYRO_CONFIG] & R.GYRO_CONFIG_FCHOICE_B_MASK:
            return R.GYRO_FCHOICE_B_RATE_HZ
        dlpf = self.regs[R.CONFIG] & R.CONFIG_DLPF_CFG_MASK
        if dlpf == 0 or dlpf == 7:
            return R.GYRO_DLPF_RATE_HZ[dlpf]
        return R.INTERNAL_RATE_HZ / (1 + self.regs[R.SMPLRT_DIV])

    @property
    def internal_rate_hz(self) -> float:
        """The rate (Hz) the chip samples and filters at (§1.3): 1 kHz when SMPLRT_DIV divides it, else the ODR."""
        if self.regs[R.GYRO_CONFIG] & R.GYRO_CONFIG_FCHOICE_B_MASK:
            return R.GYRO_FCHOICE_B_RATE_HZ
        return R.GYRO_DLPF_RATE_HZ[self.regs[R.CONFIG] & R.CONFIG_DLPF_CFG_MASK]

    @property
    def sample_period_s(self) -> float:
        """Interval (s) at which the world should call `sample()`: the internal sample period (the data registers
        change every `decimation`-th call)."""
        self._decoded()
        return self._period_s

    @property
    def decimation(self) -> int:
        """Internal samples per output sample: 1 + SMPLRT_DIV where it divides (0 < DLPF_CFG < 7), else 1."""
        self._decoded()
        return self._decimation

    def _decoded(self) -> None:
        """Decode the configuration registers again if any of them changed since they were last decoded."""
        regs = self.regs
        key = (regs[_SMPLRT_DIV] | regs[_CONFIG] << 8 | regs[_GYRO_CONFIG] << 16 | regs[_ACCEL_CONFIG] << 24
               | regs[_ACCEL_CONFIG2] << 32)
        if key == self._config_key:
            return
        self._config_key = key
        internal = self.internal_rate_hz
        self._period_s = 1.0 / internal
        self._decimation = max(1, int(round(internal / self.sample_rate_hz)))
        self._noise_scale = math.sqrt(self._decimation)
        self._internal_hz = internal
        self._accel_bw_hz = self.accel_bandwidth_hz
        self._gyro_bw_hz = self.gyro_bandwidth_hz
        self._accel_counts = self.accel_lsb_per_g / _G
        self._gyro_counts = self.gyro_lsb_per_dps * _RAD_TO_DEG
        self._dlpf_dt_s = -1.0  # the gains belong to the old bandwidths

    @property
    def gyro_bandwidth_hz(self) -> float:
        fchoice_b = self.regs[R.GYRO_CONFIG] & R.GYRO_CONFIG_FCHOICE_B_MASK
        if fchoice_b & 0x01:
            return R.GYRO_FCHOICE_B_X1_BW_HZ
        if fchoice_b == 0x02:
            return R.GYRO_FCHOICE_B_10_BW_HZ
        return R.GYRO_DLPF_BW_HZ[self.regs[R.CONFIG] & R.CONFIG_DLPF_CFG_MASK]

    @property
    def accel_bandwidth_hz(self) -> float:
        c2 = self.regs[R.ACCEL_CONFIG2]
        if c2 & R.ACCEL_CONFIG2_FCHOICE_B:
            return R.ACCEL_FCHOICE_B_BW_HZ
        return R.ACCEL_DLPF_BW_HZ[c2 & R.ACCEL_CONFIG2_A_DLPF_CFG_MASK]

    @property
    def gyro_lsb_per_dps(self) -> float:
        return R.GYRO_LSB_PER_DPS[(self.regs[R.GYRO_CONFIG] & R.GYRO_CONFIG_FS_SEL_MASK) >> 3]

    @property
    def accel_lsb_per_g(self) -> float:
        return R.ACCEL_LSB_PER_G[(self.regs[R.ACCEL_CONFIG] & R.ACCEL_CONFIG_FS_SEL_MASK) >> 3]

    # --- the world's side ------------------------------------------------------------------------------
    def sample(self, t_s: float, specific_force_body: Vec3, omega_body: Vec3) -> None:
        """One internal sample at world time t_s (s) from the plant's truth in the body frame (FLU):
        specific force (m/s^2; +g on z at rest, level) and angular rate (rad/s)."""
        if t_s < self._nack_until_s or self.regs[_PWR_MGMT_1] & _SLEEP:
            return
        self._decoded()
        (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = self.mounting
        fx, fy, fz = specific_force_body
        wx, wy, wz = omega_body
        ab = self.accel_bias_mps2
        gb = self.gyro_bias_rads
        ax = m00 * fx + m01 * fy + m02 * fz + ab[0]
        ay = m10 * fx + m11 * fy + m12 * fz + ab[1]
        az = m20 * fx + m21 * fy + m22 * fz + ab[2]
        gx = m00 * wx + m01 * wy + m02 * wz + gb[0]
        gy = m10 * wx + m11 * wy + m12 * wz + gb[1]
        gz = m20 * wx + m21 * wy + m22 * wz + gb[2]
        if self.accel_noise_mps2 > 0.0 or self.gyro_noise_rads > 0.0:
            n = self._noise
            i = self._noise_i
            if i + 6 > len(n):
                n = self._noise = self._rng.standard_normal(6 * _NOISE_BLOCK).tolist()
                i = 0
            self._noise_i = i + 6
            scale = self._noise_scale
            sa, sg = self.accel_noise_mps2 * scale, self.gyro_noise_rads * scale
            ax += sa * n[i]
            ay += sa * n[i + 1]
            az += sa * n[i + 2]
            gx += sg * n[i + 3]
            gy += sg * n[i + 4]
            gz += sg * n[i + 5]

        # DLPF, first order, exact for a piecewise-constant input over dt.
        last = self._last_sample_t_s
        if last is None or t_s <= last:
            fax, fay, faz, fgx, fgy, fgz = ax, ay, az, gx, gy, gz
        else:
            dt = t_s - last
            if dt != self._dlpf_dt_s:
                self._dlpf_dt_s = dt
                self._ka = 1.0 - math.exp(-_TWO_PI * self._accel_bw_hz * dt)
                self._kg = 1.0 - math.exp(-_TWO_PI * self._gyro_bw_hz * dt)
            ka = self._ka
            kg = self._kg
            # the filter's state as six float attributes (unboxed doubles in the compiled world, not list items)
            fax = self._fax
            fay = self._fay
            faz = self._faz
            fgx = self._fgx
            fgy = self._fgy
            fgz = self._fgz
            fax += ka * (ax - fax)
            fay += ka * (ay - fay)
            faz += ka * (az - faz)
            fgx += kg * (gx - fgx)
            fgy += kg * (gy - fgy)
            fgz += kg * (gz - fgz)
        self._fax = fax
        self._fay = fay
        self._faz = faz
        self._fgx = fgx
        self._fgy = fgy
        self._fgz = fgz
        self._last_sample_t_s = t_s
        decimation = self._decimation
        if decimation > 1 and int(round(t_s * self._internal_hz)) % decimation:
            return  # an internal sample: filtered, not output
        self.samples_taken += 1

        if not self.stuck:
            ca = self._accel_counts
            cg = self._gyro_counts
            temp = (self.temp_c - _TEMP_OFFSET_C) * _TEMP_LSB_PER_C
            _DATA.pack_into(
                self.regs,
                _ACCEL_XOUT_H,
                _int16(fax * ca),
                _int16(fay * ca),
                _int16(faz * ca),
                _int16(temp),
                _int16(fgx * cg),
                _int16(fgy * cg),
                _int16(fgz * cg),
            )
        self.regs[_INT_STATUS] |= _RAW_DATA_RDY

    # --- the bus's side --------------------------------------------------------------------------------
    def read(self, reg: int, n: int) -> list[int]:
        self._check_ack()
        regs = self.regs
        if reg + n <= 256:  # no wrap-around: one slice (the per-tick 14-byte burst)
            out = list(regs[reg:reg + n])
        else:
            out = [regs[(reg + i) & 0xFF] for i in range(n)]
        if ((_INT_STATUS - reg) & 0xFF) < n or regs[_INT_PIN_CFG] & _ANYRD_2CLEAR:
            regs[_INT_STATUS] = 0
        return out

    def write(self, reg: int, data: list[int]) -> None:
        self._check_ack()
        for i, v in enumerate(data):
            r = (reg + i) & 0xFF
            if r in _READ_ONLY:
                continue
            if r == R.PWR_MGMT_1 and v & R.PWR_MGMT_1_H_RESET:
                self._reset_registers()
                self.resets += 1
                self._nack_until_s = self._now_s() + self.reset_nack_s
                return  # the chip stops listening mid-transaction
            self.regs[r] = v

    # --- internals -------------------------------------------------------------------------------------
    def _check_ack(self) -> None:
        if self._now_s() < self._nack_until_s:
            raise OSError(errno.EREMOTEIO, os.strerror(errno.EREMOTEIO))

    def _reset_registers(self) -> None:
        self.regs[:] = bytes(256)
        self.regs[R.PWR_MGMT_1] = R.PWR_MGMT_1_RESET_VALUE
        self.regs[R.WHO_AM_I] = self._who_am_i
        self._last_sample_t_s = None
        self._fax = self._fay = self._faz = 0.0
        self._fgx = self._fgy = self._fgz = 0.0


def _int16(x: float) -> int:
    """Round to the nearest count and saturate like the ADC output register."""
    if x != x:  # NaN cannot come out of an ADC
        raise ValueError("NaN reached the MPU-9250 model")
    if x >= 32767.0:
        return 32767
    if x <= -32768.0:
        return -32768
    return int(round(x))
