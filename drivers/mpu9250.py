"""MPU-9250 accelerometer/gyroscope driver: one 15-byte burst per sample, SI units, body frame (FLU).

Bus: anything with the `drivers.bus.I2CBus` methods (smbus2.SMBus on the Pi, sim.world.i2c.EmulatedBus in SITL).
The constructor does not touch the bus; `open()` (= `configure()`) identifies the chip, resets it and writes
the configuration table (`config_table`: PLL clock, all axes on, DLPF, SMPLRT_DIV, full scales with FCHOICE_B = 00
so the DLPF acts, I2C master off and bypass on), reading every register back (the init sequence of PX4's and
kriswiner's MPU-9250 drivers: H_RESET, wait 100 ms, CLKSEL = 1, wait, then the table).

Identity (WHO_AM_I at 0x75; the values are ArduPilot's MPU_WHOAMI_*), decided here:
- 0x71 MPU-9250 and 0x73 MPU-9255: accepted, `has_magnetometer = True`.
- 0x70 MPU-6500 (the same accel/gyro die without the AK8963, often sold as "MPU-9250"): accepted, because
  this driver reads only accel/gyro/temperature, with `has_magnetometer = False` so a magnetometer user can
  refuse it.
- anything else, or no answer: `ImuIdentityError` naming the value found (wrong address, wiring or chip).
WHO_AM_I is checked *before* the reset, so nothing is written into an unknown chip's register 0x6B.

Frames: the chip measures in its sensor frame; `mounting` M gives sensor = M . body, so body = M^T . sensor.
Accelerometer output is specific force: (0, 0, +g) at rest, level.
"""

from __future__ import annotations

import errno as _errno
import math
import os
import struct
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from drivers import mpu9250_registers as R
from drivers.bus import RETRYABLE_ERRNOS, I2CBus
from flightstack.messages import ImuSample

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

IDENTITY_MOUNTING: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

RESET_WAIT_S = R.STARTUP_MAX_S  # after H_RESET (kriswiner/PX4: 100 ms)
CLOCK_WAIT_S = 0.200  # after selecting the PLL clock (kriswiner initMPU9250)

# WHO_AM_I -> (part name, has AK8963)
KNOWN_PARTS: dict[int, tuple[str, bool]] = {
    R.WHO_AM_I_MPU9250: ("MPU-9250", True),
    R.WHO_AM_I_MPU9255: ("MPU-9255", True),
    R.WHO_AM_I_MPU6500: ("MPU-6500", False),
}

_BURST = struct.Struct(">B7h")  # INT_STATUS, AX AY AZ TEMP GX GY GZ (each a big-endian int16)
# The 200 Hz read's constants as module names (a global is one lookup; R.X is two) and the sample built by
# tuple.__new__ (ImuSample is a NamedTuple: the same record, without the generated __new__'s extra call).
_unpack_burst = _BURST.unpack
_RAW_DATA_RDY = R.INT_STATUS_RAW_DATA_RDY_INT
_TEMP_LSB_PER_C = R.TEMP_SENSITIVITY_LSB_PER_C
_TEMP_OFFSET_C = R.TEMP_OFFSET_C
_new_sample = tuple.__new__
_INT_STATUS = R.INT_STATUS
_BURST_LENGTH = R.BURST_LENGTH


class ImuError(RuntimeError):
    """Base class of MPU-9250 driver errors."""


class ImuIdentityError(ImuError):
    """WHO_AM_I is not a supported part, or the address does not answer (found is None)."""

    def __init__(self, message: str, found: int | None) -> None:
        super().__init__(message)
        self.found = found


class ImuConfigError(ImuError):
    """A configuration register did not read back as written."""

    def __init__(self, name: str, register: int, expected: int, found: int) -> None:
        super().__init__(
            f"MPU-9250 {name} (0x{register:02X}) reads back 0x{found:02X}, expected 0x{expected:02X}"
        )
        self.name = name
        self.register = register
        self.expected = expected
        self.found = found


class ImuBusError(ImuError):
    """A transfer kept failing after the retries (during open/configure/calibrate)."""

    def __init__(self, message: str, errno: int | None) -> None:
        super().__init__(message)
        self.errno = errno


class ImuNotStillError(ImuError):
    """Gyro calibration rejected: the vehicle moved (or the sensor is broken)."""

    def __init__(self, message: str, gyro_std_rads: Vec3, gyro_mean_rads: Vec3, accel_dev_g: float) -> None:
        super().__init__(message)
        self.gyro_std_rads = gyro_std_rads
        self.gyro_mean_rads = gyro_mean_rads
        self.accel_dev_g = accel_dev_g


@dataclass(frozen=True, slots=True)
class ConfigEntry:
    """One row of the configuration table: the bits of `register` under `mask` must equal `value`."""

    name: str
    register: int
    value: int
    mask: int = 0xFF
    read_modify_write: bool = False  # keep the bits outside `mask` (reserved bits)


def check_rotation_matrix(m: Sequence[Sequence[float]], tol: float = 1e-6) -> Mat3:
    """Validate a 3x3 proper rotation (rows) and return it as float tuples. Raises ValueError."""
    rows = tuple(tuple(float(v) for v in row) for row in m)
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        raise ValueError("mounting must be 3 rows of 3 numbers")
    for i in range(3):
        for j in range(3):
            dot = sum(rows[i][k] * rows[j][k] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > tol:
                raise ValueError(f"mounting is not orthonormal (row {i} . row {j} = {dot:.6g})")
    (a, b, c), (d, e, f), (g, h, k) = rows
    det = a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)
    if det < 0.0:
        raise ValueError("mounting is a reflection (det = -1), not a rotation")
    return rows  # type: ignore[return-value]


@dataclass(frozen=True)
class Mpu9250Settings:
    """What the driver's arguments fix, checked and derived once: the filter and range settings, the sample rate
    (SMPLRT_DIV), the mounting, the configuration table open() writes and check_config() reads back, and the
    counts-to-SI scales folded into the mounting (body = M^T k counts; accel k = g / LSB per g, gyro k = rad per
    LSB)."""

    dlpf_cfg: int
    accel_dlpf_cfg: int
    gyro_fs_dps: int
    accel_fs_g: int
    smplrt_div: int
    sample_rate_hz: float  # 1000 / (1 + SMPLRT_DIV)
    sample_period_s: float
    mounting: Mat3
    #: in the order open() writes it (PX4's and kriswiner's init sequence)
    config_table: tuple[ConfigEntry, ...]
    #: check_config() reads contiguous registers as one block each (3 transfers instead of 10): (start, count)
    check_runs: tuple[tuple[int, int], ...]
    accel_lsb_mps2: float
    gyro_lsb_rads: float
    accel_m: tuple[float, ...]
    gyro_m: tuple[float, ...]

    @classmethod
    def of(cls, dlpf_cfg: int, accel_dlpf_cfg: int | None, gyro_fs_dps: int, accel_fs_g: int,
           sample_rate_hz: float, mounting: Sequence[Sequence[float]], retries: int) -> Mpu9250Settings:
        """Check the arguments (ValueError naming the one that is wrong) and derive the rest."""
        accel_dlpf_cfg = dlpf_cfg if accel_dlpf_cfg is None else accel_dlpf_cfg
        div = _check_settings(dlpf_cfg, accel_dlpf_cfg, gyro_fs_dps, accel_fs_g, sample_rate_hz, retries)
        m = check_rotation_matrix(mounting)
        gyro_sel = R.GYRO_FS_SEL_BY_DPS[gyro_fs_dps]
        accel_sel = R.ACCEL_FS_SEL_BY_G[accel_fs_g]
        table = _config_table(dlpf_cfg, accel_dlpf_cfg, div, gyro_sel, accel_sel)
        ka = R.STANDARD_GRAVITY_MPS2 / R.ACCEL_LSB_PER_G[accel_sel]
        kg = math.radians(1.0) / R.GYRO_LSB_PER_DPS[gyro_sel]
        rate = R.INTERNAL_RATE_HZ / (1 + div)
        return cls(dlpf_cfg, accel_dlpf_cfg, gyro_fs_dps, accel_fs_g, div, rate, 1.0 / rate, m, table,
                   _contiguous_runs(e.register for e in table), ka, kg, _scaled_transpose(m, ka),
                   _scaled_transpose(m, kg))


class Mpu9250:
    """MPU-9250 driver.

    bus: an `I2CBus`.
    address: 7-bit I2C address (0x68 with AD0 low, 0x69 high).
    sleep_s: blocking wait (s) used during open() and calibration (time.sleep on the Pi, the simulated
        clock in SITL).
    now_s: clock (s) used to timestamp calibration samples.
    dlpf_cfg: gyro DLPF_CFG 1..6 (bandwidths in `mpu9250_registers.GYRO_DLPF_BW_HZ`; 2 = 92 Hz, 3.9 ms delay,
        the lowest-delay setting that still anti-aliases a 200 Hz rate). 0 and 7 run at 8 kHz, where SMPLRT_DIV
        does not act.
    accel_dlpf_cfg: A_DLPF_CFG 0..7 (2 = 99 Hz); None = same as dlpf_cfg.
    gyro_fs_dps: gyro full scale, 250/500/1000/2000 deg/s (131 ... 16.4 LSB per deg/s).
    accel_fs_g: accelerometer full scale, 2/4/8/16 g (16384 ... 2048 LSB per g).
    sample_rate_hz: output data rate (Hz); must be 1000/(1 + SMPLRT_DIV) for an integer divider 0..255.
    mounting: rows of M with sensor = M . body.
    retries: extra attempts per transfer on errno 121/110/5.

    `settings` (Mpu9250Settings) holds what these fix: the checked settings, the sample rate and period, the
    configuration table, the scales.
    """

    def __init__(
        self,
        bus: I2CBus,
        address: int = R.ADDRESS_AD0_LOW,
        *,
        sleep_s: Callable[[float], None],
        now_s: Callable[[], float],
        dlpf_cfg: int = 2,
        accel_dlpf_cfg: int | None = None,
        gyro_fs_dps: int = 2000,
        accel_fs_g: int = 16,
        sample_rate_hz: float = 200.0,
        mounting: Sequence[Sequence[float]] = IDENTITY_MOUNTING,
        retries: int = 1,
    ) -> None:
        self.settings = Mpu9250Settings.of(dlpf_cfg, accel_dlpf_cfg, gyro_fs_dps, accel_fs_g, sample_rate_hz,
                                           mounting, retries)
        self._bus = bus
        self.address = address
        self._sleep_s = sleep_s
        self._now_s = now_s
        # the attempts per transfer (1 + retries) as a range: it iterates afresh each time, so the per-tick
        # transfer does not build one per call; len() is the count
        self._tries = range(1 + retries)
        # body = M^T (scale * counts), the scales folded into the transposed matrix: the per-tick read's copies
        self._accel_m = self.settings.accel_m
        self._gyro_m = self.settings.gyro_m

        self.gyro_bias_rads: Vec3 = (0.0, 0.0, 0.0)  # body frame, subtracted in read()
        self.who_am_i: int | None = None
        self.part_name: str | None = None
        self.has_magnetometer = False
        self.is_open = False
        self._init_counters()

    def _init_counters(self) -> None:
        """The health counters, all zero (at construction)."""
        self.errors_by_errno: dict[int, int] = {code: 0 for code in sorted(RETRYABLE_ERRNOS)}
        self.consecutive_failures = 0  # read() calls in a row that returned None
        self.total_failures = 0  # read() calls that returned None
        self.samples = 0  # read() calls that returned a sample
        self.data_ready = False  # INT_STATUS.RAW_DATA_RDY of the last successful read
        self.stale_reads = 0  # successful reads with no new sample since the previous read
        self.repeated_reads = 0  # data-ready reads whose 14 data bytes equal the previous read (frozen?)
        self._last_raw: bytes | None = None  # the 14 data bytes of the last read

    # --- start-up --------------------------------------------------------------------------------------
    def open(self) -> None:
        """Identify, reset and configure the chip (`config_table`). Blocks ~0.3 s through sleep_s.

        Raises ImuIdentityError, ImuConfigError or ImuBusError.
        """
        self.is_open = False
        self._identify()
        self._write(R.PWR_MGMT_1, R.PWR_MGMT_1_H_RESET, "PWR_MGMT_1 (H_RESET)")
        self._sleep_s(RESET_WAIT_S)
        for entry in self.settings.config_table:
            if entry.read_modify_write:
                current = self._read_byte(entry.register, entry.name)
                value = (current & ~entry.mask & 0xFF) | entry.value
            else:
                value = entry.value
            self._write(entry.register, value, entry.name)
            if entry.register == R.PWR_MGMT_1:
                self._sleep_s(CLOCK_WAIT_S)  # let the PLL lock
            found = self._read_byte(entry.register, entry.name)
            if found & entry.mask != entry.value:
                raise ImuConfigError(entry.name, entry.register, entry.value, found)
        self._last_raw = None
        self.data_ready = False
        self.is_open = True

    configure = open

    def check_config(self) -> list[str]:
        """Re-read the configuration table (periodic re-check). Returns one message per mismatch or failed
        read; an empty list means the chip is configured as intended (a brown-out reset shows up here)."""
        problems: list[str] = []
        values: dict[int, int] = {}
        for start, n in self.settings.check_runs:
            try:
                block = self._retrying(
                    f"read of 0x{start:02X}..0x{start + n - 1:02X}", self._bus.read_i2c_block_data, start, n
                )
            except ImuBusError as exc:
                problems.append(f"registers 0x{start:02X}..0x{start + n - 1:02X}: read failed: {exc}")
                continue
            values.update(zip(range(start, start + n), block))
        for entry in self.settings.config_table:
            found = values.get(entry.register)
            if found is None:
                continue
            if found & entry.mask != entry.value:
                problems.append(
                    f"{entry.name} (0x{entry.register:02X}): expected 0x{entry.value:02X} under mask "
                    f"0x{entry.mask:02X}, found 0x{found:02X}"
                )
        return problems

    # --- the 200 Hz path -------------------------------------------------------------------------------
    def read(self, t_s: float) -> ImuSample | None:
        """One 15-byte burst from INT_STATUS (0x3A): status + accel, temp, gyro in one transaction.

        t_s: the stack clock time of the read (s), copied into the sample.
        Returns the sample in SI units in the body frame, gyro bias removed; None if every attempt failed
        (errno 121/110/5, counted in errors_by_errno). Other OSErrors propagate. `data_ready` tells whether
        the chip had a new sample since the previous read (else `stale_reads` counts it).
        """
        if not self.is_open:
            raise ImuError("Mpu9250.read() before open()")
        bus = self._bus
        for _ in self._tries:
            try:
                buf = bus.read_i2c_block_data(self.address, _INT_STATUS, _BURST_LENGTH)
            except OSError as exc:
                code = exc.errno
                if code not in RETRYABLE_ERRNOS:
                    raise
                self.errors_by_errno[code] += 1
                continue
            data = bytes(buf)
            status, ax, ay, az, traw, gx, gy, gz = _unpack_burst(data)
            self.samples += 1
            self.consecutive_failures = 0
            # The 14 data bytes compared as they came: equal bytes are equal readings (frozen data?).
            raw = data[1:]
            if status & _RAW_DATA_RDY:
                self.data_ready = True
                if raw == self._last_raw:
                    self.repeated_reads += 1
            else:
                self.data_ready = False
                self.stale_reads += 1
            self._last_raw = raw
            a0, a1, a2, a3, a4, a5, a6, a7, a8 = self._accel_m
            g0, g1, g2, g3, g4, g5, g6, g7, g8 = self._gyro_m
            bx, by, bz = self.gyro_bias_rads
            return _new_sample(ImuSample, (
                t_s,
                (a0 * ax + a1 * ay + a2 * az, a3 * ax + a4 * ay + a5 * az, a6 * ax + a7 * ay + a8 * az),
                (
                    g0 * gx + g1 * gy + g2 * gz - bx,
                    g3 * gx + g4 * gy + g5 * gz - by,
                    g6 * gx + g7 * gy + g8 * gz - bz,
                ),
                traw / _TEMP_LSB_PER_C + _TEMP_OFFSET_C,
            ))
        self.total_failures += 1
        self.consecutive_failures += 1
        self.data_ready = False
        return None

    # --- calibration -----------------------------------------------------------------------------------
    def calibrate_gyro(
        self,
        n_samples: int = 400,
        max_gyro_std_rads: float = 0.01,
        max_accel_dev_g: float = 0.05,
        *,
        max_gyro_bias_rads: float = math.radians(5.0),
    ) -> Vec3:
        """Estimate the gyro bias at rest and subtract it in software in read() from then on (the chip's offset
        registers are not used: the bias is applied where it is measured, at the flight full scale and DLPF).

        Reads n_samples new samples (waiting one sample period with sleep_s between reads; 400 at 200 Hz
        = 2 s). Rejects the run with ImuNotStillError if any axis' gyro standard deviation exceeds
        max_gyro_std_rads, if any sample's |accel| deviates from 1 g by more than max_accel_dev_g, or if the
        mean rate exceeds max_gyro_bias_rads (default 5 deg/s, the datasheet's initial zero-rate tolerance;
        more is a constant rotation, not a bias). The previous bias is kept when the run is rejected.
        Returns the bias (rad/s, body frame).
        """
        if n_samples < 2:
            raise ValueError("n_samples must be >= 2")
        if not self.is_open:
            raise ImuError("calibrate_gyro() before open()")
        previous = self.gyro_bias_rads
        self.gyro_bias_rads = (0.0, 0.0, 0.0)
        try:
            gyros: list[Vec3] = []
            worst_dev_g = 0.0
            attempts = 0
            max_attempts = 3 * n_samples + 10
            while len(gyros) < n_samples:
                if attempts >= max_attempts:
                    raise ImuBusError(
                        f"gyro calibration got {len(gyros)} of {n_samples} samples in {attempts} reads", None
                    )
                attempts += 1
                self._sleep_s(self.settings.sample_period_s)
                s = self.read(self._now_s())
                if s is None or not self.data_ready:
                    continue
                gyros.append(s.gyro_rads)
                ax, ay, az = s.accel_mps2
                dev = abs(math.sqrt(ax * ax + ay * ay + az * az) / R.STANDARD_GRAVITY_MPS2 - 1.0)
                worst_dev_g = max(worst_dev_g, dev)
            n = len(gyros)
            mean = tuple(sum(g[i] for g in gyros) / n for i in range(3))
            std = tuple(math.sqrt(sum((g[i] - mean[i]) ** 2 for g in gyros) / n) for i in range(3))
            mean3: Vec3 = (mean[0], mean[1], mean[2])
            std3: Vec3 = (std[0], std[1], std[2])
            if max(std3) > max_gyro_std_rads or worst_dev_g > max_accel_dev_g or max(map(abs, mean3)) > (
                max_gyro_bias_rads
            ):
                raise ImuNotStillError(
                    "vehicle not still during gyro calibration: gyro std "
                    f"({std3[0]:.4f}, {std3[1]:.4f}, {std3[2]:.4f}) rad/s (limit {max_gyro_std_rads}), "
                    f"mean ({mean3[0]:.4f}, {mean3[1]:.4f}, {mean3[2]:.4f}) rad/s "
                    f"(limit {max_gyro_bias_rads:.4f}), "
                    f"worst |a|/g - 1 = {worst_dev_g:.4f} (limit {max_accel_dev_g})",
                    std3,
                    mean3,
                    worst_dev_g,
                )
        except BaseException:
            self.gyro_bias_rads = previous
            raise
        self.gyro_bias_rads = mean3
        return mean3

    def set_gyro_bias(self, bias_rads: Vec3) -> None:
        """Use a stored gyro bias (rad/s, body frame)."""
        self.gyro_bias_rads = (float(bias_rads[0]), float(bias_rads[1]), float(bias_rads[2]))

    # --- internals -------------------------------------------------------------------------------------
    def _identify(self) -> None:
        try:
            who = self._read_byte(R.WHO_AM_I, "WHO_AM_I")
        except ImuBusError as exc:
            raise ImuIdentityError(
                f"no answer from an MPU-9250 at I2C address 0x{self.address:02X} ({exc}); "
                "check the address (AD0 pin: 0x68/0x69), wiring and power",
                None,
            ) from exc
        part = KNOWN_PARTS.get(who)
        if part is None:
            raise ImuIdentityError(
                f"WHO_AM_I (0x75) at address 0x{self.address:02X} reads 0x{who:02X}; "
                "expected 0x71 (MPU-9250), "
                "0x73 (MPU-9255) or 0x70 (MPU-6500): wrong address, wiring or chip",
                who,
            )
        self.who_am_i = who
        self.part_name, self.has_magnetometer = part

    def _read_byte(self, register: int, name: str) -> int:
        return self._retrying(f"read of {name} (0x{register:02X})", self._bus.read_byte_data, register)

    def _write(self, register: int, value: int, name: str) -> None:
        self._retrying(f"write of {name} (0x{register:02X})", self._bus.write_byte_data, register, value)

    def _retrying(self, what: str, fn: Callable[..., object], *args: int) -> Any:
        last: OSError | None = None
        for _ in self._tries:
            try:
                return fn(self.address, *args)
            except OSError as exc:
                if exc.errno not in RETRYABLE_ERRNOS:
                    raise
                self.errors_by_errno[exc.errno] += 1
                last = exc
        code = last.errno if last is not None else None
        reason = os.strerror(code) if code is not None else "?"
        raise ImuBusError(
            f"MPU-9250 at 0x{self.address:02X}: {what} failed {len(self._tries)} times "
            f"(errno {code} {_errno.errorcode.get(code or 0, '')}: {reason})",
            code,
        ) from last


def _check_settings(dlpf_cfg: int, accel_dlpf_cfg: int, gyro_fs_dps: int, accel_fs_g: int, sample_rate_hz: float,
                    retries: int) -> int:
    """Validate the constructor's chip settings (ValueError naming the one that is wrong); returns SMPLRT_DIV."""
    if not 1 <= dlpf_cfg <= 6:
        raise ValueError("dlpf_cfg must be 1..6 (SMPLRT_DIV only acts when 0 < DLPF_CFG < 7)")
    if not 0 <= accel_dlpf_cfg <= 7:
        raise ValueError("accel_dlpf_cfg must be 0..7")
    if gyro_fs_dps not in R.GYRO_FS_SEL_BY_DPS:
        raise ValueError(f"gyro_fs_dps must be one of {sorted(R.GYRO_FS_SEL_BY_DPS)}")
    if accel_fs_g not in R.ACCEL_FS_SEL_BY_G:
        raise ValueError(f"accel_fs_g must be one of {sorted(R.ACCEL_FS_SEL_BY_G)}")
    if not sample_rate_hz > 0.0:
        raise ValueError("sample_rate_hz must be > 0")
    div = int(round(R.INTERNAL_RATE_HZ / sample_rate_hz)) - 1
    achieved_hz = R.INTERNAL_RATE_HZ / (1 + div) if div >= 0 else math.inf
    if not 0 <= div <= 255 or abs(achieved_hz - sample_rate_hz) > 1e-6 * sample_rate_hz:
        raise ValueError(
            f"sample_rate_hz {sample_rate_hz} is not 1000/(1+n) Hz for an integer n in 0..255"
        )
    if retries < 0:
        raise ValueError("retries must be >= 0")
    return div


def _config_table(dlpf_cfg: int, accel_dlpf_cfg: int, div: int, gyro_sel: int,
                  accel_sel: int) -> tuple[ConfigEntry, ...]:
    """The configuration registers in the order open() writes them (PX4's and kriswiner's init sequence)."""
    return (
        ConfigEntry("PWR_MGMT_1", R.PWR_MGMT_1, R.PWR_MGMT_1_CLKSEL_PLL),
        ConfigEntry("PWR_MGMT_2", R.PWR_MGMT_2, 0x00),
        ConfigEntry("CONFIG", R.CONFIG, dlpf_cfg, 0x7F, True),
        ConfigEntry("SMPLRT_DIV", R.SMPLRT_DIV, div),
        # self-test off, FS_SEL, FCHOICE_B = 00 (DLPF on); bit 2 reserved, kept
        ConfigEntry("GYRO_CONFIG", R.GYRO_CONFIG, gyro_sel << R.GYRO_CONFIG_FS_SEL_SHIFT, 0xFB, True),
        ConfigEntry("ACCEL_CONFIG", R.ACCEL_CONFIG, accel_sel << R.ACCEL_CONFIG_FS_SEL_SHIFT, 0xF8, True),
        ConfigEntry("ACCEL_CONFIG2", R.ACCEL_CONFIG2, accel_dlpf_cfg, 0x0F, True),  # ACCEL_FCHOICE_B = 0
        ConfigEntry("USER_CTRL", R.USER_CTRL, 0x00),  # I2C_MST_EN = 0, needed for bypass
        ConfigEntry("INT_PIN_CFG", R.INT_PIN_CFG, R.INT_PIN_CFG_BYPASS_EN),
        ConfigEntry("INT_ENABLE", R.INT_ENABLE, R.INT_ENABLE_RAW_RDY_EN),
    )


def _contiguous_runs(registers: Iterable[int]) -> tuple[tuple[int, int], ...]:
    """(first register, count) of each run of consecutive register addresses, ascending."""
    runs: list[list[int]] = []
    for reg in sorted(registers):
        if runs and reg == runs[-1][0] + runs[-1][1]:
            runs[-1][1] += 1
        else:
            runs.append([reg, 1])
    return tuple((a, n) for a, n in runs)


def _scaled_transpose(m: Mat3, k: float) -> tuple[float, ...]:
    """M^T times k, row-major as 9 floats: body = M^T (k counts) (sensor = M body)."""
    return tuple(m[j][i] * k for i in range(3) for j in range(3))
