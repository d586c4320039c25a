"""The attitude loop's fallback source: the mocap attitude, when the estimate is not trusted (flightstack.supervise.failsafe).

Angles: the ZYX Euler angles of the newest pose. Rates, in one of two ways:

- with a healthy IMU (the estimate diverged, the gyro still answers): the gyro, less a bias learned against mocap.
  Each pose interval gives the mocap body rate (the rotation between consecutive poses over the sender's time
  step) and the mean gyro over the same interval; their difference, low-passed with time constant `bias_tau_s`
  (and taken whole from the first interval), is the gyro's bias. A gyro that drifted is what most often makes the
  estimate diverge, and the corrected gyro keeps its low noise and zero lag — rates differenced from 120 Hz poses
  are noisier and later, which the finite-time gains amplify.
- without the IMU (it failed): Euler rates differenced between consecutive poses over the sender's time step,
  low-passed at `rate_cutoff_hz` and held between poses.

Pure: numbers in, numbers out; `reset()` at every switch onto it.
"""

from __future__ import annotations

import math

from flightstack.rotation import euler_rates_from_body, quat_conj, quat_mul, quat_to_euler, wrap_pi

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class MocapAttitude:
    __slots__ = ("rate_cutoff_hz", "bias_tau_s", "euler", "euler_rates", "bias", "_q", "_t", "_seq",
                 "_gsum", "_gn", "_bias_ok", "_gyro")

    def __init__(self, rate_cutoff_hz: float = 15.0, bias_tau_s: float = 0.3):
        self.rate_cutoff_hz = rate_cutoff_hz
        self.bias_tau_s = bias_tau_s
        self.reset()

    def reset(self) -> None:
        self.euler: Vec3 | None = None
        self.euler_rates: Vec3 = (0.0, 0.0, 0.0)  # differenced (no-IMU) rates
        self.bias: Vec3 = (0.0, 0.0, 0.0)
        self._q: Quat | None = None
        self._t = 0.0
        self._seq = -1
        self._gsum = [0.0, 0.0, 0.0]
        self._gn = 0
        self._bias_ok = False
        self._gyro: Vec3 | None = None

    def gyro(self, rates_rads: Vec3) -> None:
        """A gyro sample (body FLU, rad/s) of the healthy IMU; call every attitude tick while it is trusted."""
        g = self._gsum
        g[0] += rates_rads[0]
        g[1] += rates_rads[1]
        g[2] += rates_rads[2]
        self._gn += 1
        self._gyro = rates_rads

    def pose(self, seq: int, q_wxyz: Quat, sender_t_s: float) -> None:
        """A pose (quaternion body -> world NWU, sender time s); repeated sequence numbers are ignored."""
        if seq == self._seq:
            return
        e = quat_to_euler(q_wxyz)
        if self._q is not None and sender_t_s <= self._t:
            # a new time base (a bridge restart): start the differences afresh from this pose, rates held
            self._gsum = [0.0, 0.0, 0.0]
            self._gn = 0
            self._q, self._t, self._seq, self.euler = q_wxyz, sender_t_s, seq, e
            return
        if self._q is not None and self.euler is not None and sender_t_s > self._t:
            h = sender_t_s - self._t
            last = self.euler
            raw = ((e[0] - last[0]) / h, (e[1] - last[1]) / h, wrap_pi(e[2] - last[2]) / h)
            a = min(1.0, h * 2.0 * math.pi * self.rate_cutoff_hz)
            r = self.euler_rates
            self.euler_rates = (r[0] + a * (raw[0] - r[0]), r[1] + a * (raw[1] - r[1]), r[2] + a * (raw[2] - r[2]))
            if self._gn > 0:
                d = quat_mul(quat_conj(self._q), q_wxyz)  # rotation over the interval, in the body frame
                s = 2.0 if d[0] >= 0.0 else -2.0
                wm = (s * d[1] / h, s * d[2] / h, s * d[3] / h)  # small-angle body rate
                n = self._gn
                g = self._gsum
                diff = (g[0] / n - wm[0], g[1] / n - wm[1], g[2] / n - wm[2])
                if self._bias_ok:
                    k = min(1.0, h / self.bias_tau_s)
                    b = self.bias
                    self.bias = (b[0] + k * (diff[0] - b[0]), b[1] + k * (diff[1] - b[1]), b[2] + k * (diff[2] - b[2]))
                else:
                    self.bias, self._bias_ok = diff, True
        self._gsum = [0.0, 0.0, 0.0]
        self._gn = 0
        self._q, self._t, self._seq, self.euler = q_wxyz, sender_t_s, seq, e

    def rates(self, imu_ok: bool) -> Vec3:
        """Euler rates (rad/s) for the attitude loop: the bias-corrected gyro while the IMU is healthy (imu_ok),
        else the differenced mocap rates."""
        if imu_ok and self._gyro is not None and self._bias_ok and self.euler is not None:
            g, b = self._gyro, self.bias
            return euler_rates_from_body(self.euler[0], self.euler[1], (g[0] - b[0], g[1] - b[1], g[2] - b[2]))
        return self.euler_rates
