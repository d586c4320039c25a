"""The sense stage: what one IMU read says about the sensor itself.

The driver (drivers/mpu9250.py) does the I2C burst read and counts its own consecutive failures; this stage turns
each read (a sample, or None when the read failed) into an `ImuHealth`: whether a sample came, whether it is finite,
how many reads in a row returned bit-identical data (a stuck sensor or a frozen bus returns the same bytes), and the
failed reads since start. The failsafe monitor decides what follows (flightstack/supervise/failsafe.py: IMU_FAILED).

**Glitches.** I2C has no checksum: a bit flipped on the wire (EMI from the motors' wires, a marginal pull-up) is
read as data. A flipped high bit of a gyro register is ~1000-2000 deg/s for one sample; measured before this check
(hover, seed 1, the sign bit of gyro x flipped in one read, `--fault imu-glitch`): the estimate jumped ~10 deg, the
vehicle tilted to 8 deg and left its hold by 68 mm; three such reads in a row: ESTIMATOR_DIVERGED and a landing; the
accelerometer's z sign bit for one read kicked the velocity observer by 0.8 m/s (72 mm off the hold). No vehicle can
change its body rate by more than `imu.max_gyro_step_rads` (10 rad/s: 2000 rad/s^2 at 200 Hz, ten times what a
small multirotor's torque gives) or its specific force by more than `imu.max_accel_step_mps2` (80 m/s^2, 8 g) from
one sample to the next, so a sample that differs from the last one used by more (times one plus the failed reads
between them) is not used: the tick runs as if the read had failed (the estimate and the observer coast over it) and
`glitches` counts it. Since no real motion makes such a step, a jump that persists is not "accepted after a while":
rejected samples in a row count as failed reads (`consecutive_failures`), and `safety.imu_max_consecutive_failures`
of them (50 ms) are IMU_FAILED, the IMU's data no longer believable.

Pure: a sample in, a health record out; no I/O.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flightstack.messages import ImuSample, Vec3


class ImuHealth(NamedTuple):
    """One attitude tick's verdict on the IMU."""

    sample_ok: bool  # this tick's read returned a sample worth using (False: failed, or a glitch)
    finite: bool  # every value of it is finite (True without a sample: nothing non-finite was read)
    consecutive_failures: int  # failed reads in a row (the driver's count, or the glitches in a row if more)
    same_samples: int  # reads in a row that returned exactly the previous sample
    failures: int  # failed reads since start


class ImuSense:
    """Counts what makes an IMU untrustworthy; `update` once per attitude tick.

    max_gyro_step_rads / max_accel_step_mps2: the largest change of any gyro / accelerometer axis from one sample to
    the next that a vehicle can make (module docstring, "Glitches")."""

    __slots__ = ("failures", "same_samples", "_last_accel", "_last_gyro", "max_gyro_step", "max_accel_step",
                 "glitches", "_glitch_run", "_ref", "_gstep", "_astep")

    def __init__(self, max_gyro_step_rads: float = 10.0, max_accel_step_mps2: float = 80.0) -> None:
        self.failures = 0
        self.same_samples = 0
        self._last_accel: Vec3 = (0.0, 0.0, 0.0)
        self._last_gyro: Vec3 = (0.0, 0.0, 0.0)
        self.max_gyro_step = max_gyro_step_rads
        self.max_accel_step = max_accel_step_mps2
        self.glitches = 0  # samples not used since start
        self._glitch_run = 0  # ... in a row
        # the last sample used as (ax, ay, az, gx, gy, gz), and the steps allowed from it (one sample's worth more
        # for every failed read since)
        self._ref: tuple[float, float, float, float, float, float] | None = None
        self._gstep = max_gyro_step_rads
        self._astep = max_accel_step_mps2

    def update(self, sample: ImuSample | None, consecutive_failures: int) -> ImuHealth:
        if sample is None:
            self.failures += 1
            self._gstep += self.max_gyro_step
            self._astep += self.max_accel_step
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
        if finite:
            r = self._ref
            if r is not None:
                g, a = self._gstep, self._astep
                if (abs(gx - r[3]) > g or abs(gy - r[4]) > g or abs(gz - r[5]) > g
                        or abs(ax - r[0]) > a or abs(ay - r[1]) > a or abs(az - r[2]) > a):
                    # a glitch (module docstring): not used, and counted as a failed read in a row
                    self.glitches += 1
                    run = self._glitch_run = self._glitch_run + 1
                    return _new(ImuHealth, (False, True, run if run > consecutive_failures else consecutive_failures,
                                            self.same_samples, self.failures))
                if g != self.max_gyro_step or a != self.max_accel_step:
                    self._gstep, self._astep = self.max_gyro_step, self.max_accel_step
            self._ref = (ax, ay, az, gx, gy, gz)
            self._glitch_run = 0
        return _new(ImuHealth, (True, finite, consecutive_failures, self.same_samples, self.failures))


_isfinite = math.isfinite
_new = tuple.__new__  # the NamedTuple built without its generated __new__'s extra call (once per attitude tick)
