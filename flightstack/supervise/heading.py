"""The mocap heading against the gyro, in flight: a rigid body whose heading turns while the vehicle does not.

The pre-arm check compares the poses' yaw rate with the gyro on the ground (supervise/failsafe.py
`prearm_failures`). In flight nothing else would see a heading that drifts or spins (a wrong or re-defined rigid
body, markers re-labelled): the estimator pulls its yaw towards the mocap heading, the estimator-divergence check
compares *tilt*, and the attitude-jump check (`safety.mocap_max_rate_rads`) only sees jumps. The position loop
then turns its tilt commands by the heading error; measured before this check (`flightstack sitl --lockstep
--mission hover --fault mocap-spin@6`, 0.5 rad/s, seed 1): the divergence check blamed the *estimate* 5.5 s later
and landed on the spinning mocap attitude, the geofence fired, and the vehicle hit the ground at 6.1 m/s.

What is compared: the change of the ZYX heading between consecutive poses, against the gyro's heading rate
    psi_dot = (w_y sin(roll) + w_z cos(roll)) / cos(pitch)
(the ZYX Euler-rate relation, body rates w from the ground-calibrated gyro, roll and pitch from the estimate)
integrated over the attitude ticks between the poses' arrivals, carried back by the pose latency the estimator
flies on (`latency_s`: the gyro heading at capture time, G - psi_dot latency; without it a vehicle spinning at
15 rad/s with yaw released, AUTHORITY_LOST, read 3.4 deg of disagreement at 4 ms, which a 20 ms lab would make
17). The difference is accumulated with a 10 s memory
(HEADING_MEMORY_S: D <- D exp(-dt / tau) + d), so a transient cannot trip it (the pose latency of a few ms against
a yaw manoeuvre adds at most latency x the change of yaw rate, ~0.01 rad) and neither can the mocap attitude
noise (the per-pose differences telescope: ~2 x 2 mrad), while a constant disagreement r reaches |D| = r t early
on and r tau at most. Over `safety.mocap_heading_error_deg` (10 deg) -> MOCAP_INCONSISTENT: mocap is blamed and
the vehicle descends on the IMU estimate. The slowest spin caught is error / tau = 1 deg/s; a 0.5 rad/s spin is
caught after ~0.35 s (10 deg of it). A gyro whose z axis drifted by more than that after the ground calibration
would be blamed on mocap: the MPU-9250's in-run drift is far below 1 deg/s, a wrong rigid body is not.

A noisy gyro's own random walk is not a spin: the limit is at least NOISE_SIGMAS standard deviations of it
(`noise_floor_rad`, from a running estimate of the heading rate's noise, half the mean square of its sample-to-sample
change). The emulated chip's noise leaves it far below 10 deg; the Fig. 6b experiments' gyro noise (0.47 rad/s per
sample) raises it to ~21 deg — before the floor that noise alone reached 11 deg in a 10 s roll-step flight (seed 2)
and blamed mocap. The slowest spin caught grows with the floor (a spin must outrun the gyro's own drift).

Only compared while both are trusted and the vehicle is armed with fresh, consecutive poses (a gap longer than
`mocap.timeout_s` restarts the comparison; a rejected pose is not used); with either source already distrusted
there is nothing left to compare.
"""

from __future__ import annotations

import math

from flightstack.messages import Quat, Vec3
from flightstack.rotation import wrap_pi, yaw_of

#: Memory of the accumulated heading disagreement [s] (module docstring).
HEADING_MEMORY_S = 10.0
#: The gyro's own noise integrates into the disagreement as a random walk, std sigma sqrt(tau dt / 2) for white
#: rate noise sigma at step dt under the memory tau; the limit is at least this many of those std (`noise_floor_rad`)
NOISE_SIGMAS = 5.0
#: time constant of the running estimate of the heading rate's noise variance [s]
NOISE_TAU_S = 2.0


class HeadingCheck:
    """`gyro` each armed attitude tick with a trusted, finite sample; `pose` each pose that corrected the observer.

    `pose` returns the accumulated disagreement D (rad; + when mocap turns further left than the gyro) or None
    when it only (re)started the comparison."""

    __slots__ = ("gap_s", "gyro_yaw", "gyro_yaw_rate", "latency_s", "disagreement", "_prev", "_noise_var", "_dt")

    def __init__(self, gap_s: float):
        self.gap_s = gap_s  # poses further apart than this (sender time, s) restart the comparison
        self.gyro_yaw = 0.0  # the gyro's heading rate integrated since the start (rad; only differences matter)
        self.gyro_yaw_rate = 0.0  # its latest rate (rad/s)
        self.latency_s = 0.0  # capture to arrival of a pose (s): set by the runtime to the latency it flies on
        self.disagreement = 0.0
        self._prev: tuple[float, float, float] | None = None  # (mocap yaw, gyro_yaw, sender t) of the last pose
        self._noise_var = 0.0  # running estimate of the heading rate's white-noise variance ((rad/s)^2)
        self._dt = 0.005  # running mean of the gyro steps (s)

    def reset(self) -> None:
        self.disagreement = 0.0
        self._prev = None

    def gyro(self, gyro_rads: Vec3, roll_rad: float, pitch_rad: float, dt: float) -> None:
        c = math.cos(pitch_rad)
        if c < 0.1:  # near +-90 deg of pitch the heading is not defined: no multirotor flies there
            c = 0.1
        rate = (gyro_rads[1] * math.sin(roll_rad) + gyro_rads[2] * math.cos(roll_rad)) / c
        step = rate - self.gyro_yaw_rate
        k = dt / NOISE_TAU_S if dt < NOISE_TAU_S else 1.0
        self._noise_var += k * (0.5 * step * step - self._noise_var)
        self._dt += k * (dt - self._dt)
        self.gyro_yaw_rate = rate
        self.gyro_yaw += rate * dt

    @property
    def noise_floor_rad(self) -> float:
        """NOISE_SIGMAS standard deviations of the gyro noise's random walk in the disagreement (rad)."""
        return NOISE_SIGMAS * math.sqrt(self._noise_var * HEADING_MEMORY_S * self._dt * 0.5)

    def pose(self, q: Quat, sender_t_s: float) -> float | None:
        yaw = yaw_of(q)
        prev = self._prev
        g = self.gyro_yaw - self.gyro_yaw_rate * self.latency_s  # the gyro's heading when the pose was captured
        self._prev = (yaw, g, sender_t_s)
        if prev is None:
            return None
        h = sender_t_s - prev[2]
        if not 0.0 < h <= self.gap_s:
            self.disagreement = 0.0
            return None
        d = wrap_pi(yaw - prev[0])
        self.disagreement = self.disagreement * math.exp(-h / HEADING_MEMORY_S) + d - (g - prev[1])
        return self.disagreement
