"""The sense stage: what one IMU read says about the sensor itself.

The driver (drivers/mpu9250.py) does the I2C burst read and counts its own consecutive failures; this stage turns
each read (a sample, or None when the read failed) into an `ImuHealth`: whether a sample came, whether it is finite,
how many reads in a row returned bit-identical data (a stuck sensor or a frozen bus returns the same bytes), and the
failed reads since start. The failsafe monitor decides what follows (flightstack/supervise/failsafe.py: IMU_FAILED).

Pure: a sample in, a health record out; no I/O.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flightstack.messages import ImuSample, Vec3


class ImuHealth(NamedTuple):
    """One attitude tick's verdict on the IMU."""

    sample_ok: bool  # this tick's read returned a sample
    finite: bool  # every value of it is finite (True without a sample: nothing non-finite was read)
    consecutive_failures: int  # failed reads in a row (the driver's count)
    same_samples: int  # reads in a row that returned exactly the previous sample
    failures: int  # failed reads since start


class ImuSense:
    """Counts what makes an IMU untrustworthy; `update` once per attitude tick."""

    __slots__ = ("failures", "same_samples", "_last_accel", "_last_gyro")

    def __init__(self) -> None:
        self.failures = 0
        self.same_samples = 0
        self._last_accel: Vec3 = (0.0, 0.0, 0.0)
        self._last_gyro: Vec3 = (0.0, 0.0, 0.0)

    def update(self, sample: ImuSample | None, consecutive_failures: int) -> ImuHealth:
        if sample is None:
            self.failures += 1
            return ImuHealth(False, True, consecutive_failures, self.same_samples, self.failures)
        accel, gyro = sample.accel_mps2, sample.gyro_rads
        ax, ay, az = accel
        gx, gy, gz = gyro
        finite = _isfinite(ax + ay + az + (gx + gy + gz))  # NaN or inf anywhere makes the sum non-finite
        if accel == self._last_accel and gyro == self._last_gyro:
            self.same_samples += 1
        else:
            self.same_samples = 0
        self._last_gyro = gyro
        self._last_accel = accel
        return _new(ImuHealth, (True, finite, consecutive_failures, self.same_samples, self.failures))


_isfinite = math.isfinite
_new = tuple.__new__  # the NamedTuple built without its generated __new__'s extra call (once per attitude tick)
