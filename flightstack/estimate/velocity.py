"""Velocity from mocap and the IMU: a per-axis second-order complementary observer (an alpha-beta filter driven
by the accelerometer).

Differencing mocap positions twice for the K_D·s_dot term of (6) amplifies the mocap noise: 0.5 mm of position
noise at 120 Hz becomes ~0.06 m/s of velocity noise and metres per second squared in s_dot. Instead the observer
integrates the IMU's world-frame acceleration a = R f − g·e_z at 200 Hz and pulls the state towards each new mocap
position with gains set by a bandwidth: below it the velocity follows mocap, above it the accelerometer.
World frame NWU; units SI.

The bandwidth and damping trade two errors of v_hat: mocap position noise kicks it by beta = w^2 T times the noise
at every pose (more at a higher bandwidth), an accelerometer bias b offsets it by 2 zeta b / w (more at a lower
one; the bias state below removes that offset). The shipped point (estimator.velocity_bandwidth_hz,
velocity_damping, velocity_bias_tau_s) is the one whose velocity error on the simulated world's true state, over
the experiments' manoeuvres, is nowhere far from the best any swept point gives that manoeuvre (sim/experiments/velocity_sweep.py; the README's observer sweep). For white accelerometer noise
alone (0.05 m/s^2 per 200 Hz sample, 0.5 mm per 120 Hz pose) the steady-state Kalman gain of this model is
1.4 Hz with zeta 0.69-0.71.

Optionally (bias_tau_s > 0; estimator.velocity_bias_tau_s) a third state per axis, the accelerometer bias b_hat
[m/s^2] in the WORLD frame (NWU: the bias of R f - g e_z, which for a level-ish vehicle is the sensor-frame bias
rotated by yaw; a yaw turn moves it, and the slow bias state follows at its time constant). The prediction then
integrates a - b_hat, and the innovation e = p_mocap - p_hat drives b_hat by -gamma e. Gains by pole placement: the
error dynamics keep the pair (w, zeta) and gain a real pole at 1/tau, (s^2 + 2 zeta w s + w^2)(s + 1/tau), i.e.
l1 = 2 zeta w + 1/tau, l2 = w^2 + 2 zeta w / tau, l3 = w^2 / tau (alpha = l1 T, beta = l2 T, gamma = l3 T per
correction interval T). A constant bias is then estimated with time constant ~tau and leaves no velocity offset
(the 2 zeta b / w of the second-order observer). b_hat is clamped to +-bias_max_mps2 per axis so that a glitch
cannot wind it up, and is zeroed by reset(). bias_tau_s = 0: no bias state, the second-order observer exactly.

Optionally (accel_lag_s = tau > 0; estimator.velocity_accel_lag_compensation, tau from imu.accel_dlpf_cfg) the
samples are taken as what they are, the output y of the accelerometer's first-order low-pass y = x / (1 + tau s),
filtered at the chip's 1 kHz internal rate and read at 200 Hz. The integral of the force x over a step is then
the integral of y plus tau times y's change over it; the integral of y, a smooth signal when tau is not far below
the 5 ms step, is the trapezoid of the step's two samples. The velocity increment of a step is therefore
dt (y0 + y1) / 2 + tau (y1 - y0) (less b_hat dt), exact for a force that steps anywhere inside the step as far as
the trapezoid is. Without it (tau = 0) each sample is taken as the acceleration over the step before it (the
rectangle rule, exactly the earlier equations): a force that steps between two reads is integrated from the read
after the step, up to 5 ms late (the random wind redraws its force every 1/120 s), and a low-pass's delay tau is
not taken back. The first sample after a reset or a coast has no predecessor: its change counts as 0.
(tests/test_velocity_observer.py; README "Reproducing the paper", the observer's subsection.)
"""

from __future__ import annotations

import math

from flightstack.messages import Vec3
from flightstack.rotation import Quat, quat_rotate


class VelocityObserver:
    """p_hat, v_hat per axis. `predict(f_body, q, dt)` at the IMU rate, `correct(p_meas, dt)` per new pose.

    bandwidth_hz: crossover between mocap (below) and accelerometer (above); damping: of the error dynamics.
    Discrete gains: alpha = 2·zeta·w·T, beta = w²·T (per correction interval T, the sender's pose period).
    bias_tau_s: the accelerometer-bias state's time constant [s] (0: no bias state); bias_max_mps2: its bound
    per world axis [m/s^2] (module docstring).
    """

    __slots__ = ("_w", "_zeta", "g", "p", "v", "initialized", "corrections", "innovation_m", "gate_m", "rejected",
                 "last_rejected", "_dv", "_dv_t", "_lam", "bias_max_mps2", "b", "accel_lag_s", "_y")

    def __init__(self, bandwidth_hz: float, gravity_mps2: float, damping: float = 0.8, gate_m: float = math.inf,
                 bias_tau_s: float = 0.0, bias_max_mps2: float = 1.0, accel_lag_s: float = 0.0):
        if not bandwidth_hz > 0.0:
            raise ValueError("bandwidth_hz must be > 0")
        if not damping > 0.0:
            raise ValueError("damping must be > 0")
        if not bias_tau_s >= 0.0:
            raise ValueError("bias_tau_s must be >= 0 (0: no bias state)")
        if not bias_max_mps2 > 0.0:
            raise ValueError("bias_max_mps2 must be > 0")
        if not 0.0 <= accel_lag_s < 1.0:
            raise ValueError("accel_lag_s must be >= 0 and < 1 s (0: point samples, the rectangle rule)")
        self.accel_lag_s = accel_lag_s
        # the previous sample's world acceleration R f - g e_z (before the bias), for the lag rule; None: none yet
        self._y: tuple[float, float, float] | None = None
        # the bias pole 1/tau [1/s]; 0 = no bias state (every bias term below is skipped, not multiplied by 0)
        self._lam = 1.0 / bias_tau_s if bias_tau_s > 0.0 else 0.0
        self.bias_max_mps2 = bias_max_mps2
        self.b: list[float] = [0.0, 0.0, 0.0]  # accelerometer bias estimate, world NWU [m/s^2]
        self._w = 2.0 * math.pi * bandwidth_hz
        self._zeta = damping
        self.g = gravity_mps2
        self.p: list[float] = [0.0, 0.0, 0.0]
        self.v: list[float] = [0.0, 0.0, 0.0]
        self.initialized = False
        self.corrections = 0
        self.innovation_m = 0.0  # |mocap - prediction| at the last correction
        self.gate_m = gate_m  # innovation gate: a pose further than this from the prediction is not used
        self.rejected = 0
        self.last_rejected = False
        # the world acceleration integrated since the last take_mean_accel(): velocity increment (m/s) and time (s)
        self._dv = [0.0, 0.0, 0.0]
        self._dv_t = 0.0

    def reset(self, position_m: Vec3, velocity_mps: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self.p = list(position_m)
        self.v = list(velocity_mps)
        self.b = [0.0, 0.0, 0.0]
        self._y = None
        self.initialized = True
        self.last_rejected = False

    def predict(self, f_body: Vec3, q: Quat, dt: float) -> None:
        """Integrate the world acceleration R f - g e_z (less the bias estimate, if any) over dt (f: specific
        force, body FLU)."""
        if not self.initialized:
            return
        ax, ay, az = quat_rotate(q, f_body)
        az -= self.g
        if self.accel_lag_s:
            self._predict_lagged(ax, ay, az, dt)
            return
        if self._lam:
            b = self.b
            ax -= b[0]
            ay -= b[1]
            az -= b[2]
        p, v = self.p, self.v
        h = 0.5 * dt * dt
        p[0] += v[0] * dt + ax * h
        p[1] += v[1] * dt + ay * h
        p[2] += v[2] * dt + az * h
        v[0] += ax * dt
        v[1] += ay * dt
        v[2] += az * dt
        dv = self._dv
        dv[0] += ax * dt
        dv[1] += ay * dt
        dv[2] += az * dt
        self._dv_t += dt

    def _predict_lagged(self, ax: float, ay: float, az: float, dt: float) -> None:
        """`predict` for an accelerometer behind a first-order low-pass y = x / (1 + tau s) (tau = accel_lag_s):
        the velocity increment over the step is the integral of x, the integral of y (the trapezoid of this
        sample and the previous one) plus tau times y's change, less the bias estimate over dt; the first sample
        after a reset or a coast has no previous one (its change counts as 0)."""
        y0 = self._y
        if y0 is None:
            y0 = (ax, ay, az)
        self._y = (ax, ay, az)
        lag, hdt = self.accel_lag_s, 0.5 * dt
        dx = hdt * (y0[0] + ax) + lag * (ax - y0[0])
        dy = hdt * (y0[1] + ay) + lag * (ay - y0[1])
        dz = hdt * (y0[2] + az) + lag * (az - y0[2])
        if self._lam:
            b = self.b
            dx -= b[0] * dt
            dy -= b[1] * dt
            dz -= b[2] * dt
        p, v = self.p, self.v
        p[0] += (v[0] + 0.5 * dx) * dt
        p[1] += (v[1] + 0.5 * dy) * dt
        p[2] += (v[2] + 0.5 * dz) * dt
        v[0] += dx
        v[1] += dy
        v[2] += dz
        dv = self._dv
        dv[0] += dx
        dv[1] += dy
        dv[2] += dz
        self._dv_t += dt

    def take_mean_accel(self) -> Vec3:
        """The mean world acceleration R f - g e_z less the bias estimate (NWU, m/s^2) the predictions integrated since the previous call
        (the IMU samples of one position tick: their mean is the true acceleration's over that interval, with the
        accelerometer noise averaged), then start a new interval. NaN when nothing was integrated (the IMU not
        trusted: the observer coasted)."""
        t = self._dv_t
        dv = self._dv
        if t > 0.0:
            out = (dv[0] / t, dv[1] / t, dv[2] / t)
        else:
            out = (math.nan, math.nan, math.nan)
        dv[0] = dv[1] = dv[2] = 0.0
        self._dv_t = 0.0
        return out

    def coast(self, dt: float) -> None:
        """No accelerometer (IMU failed): propagate at constant velocity (the next sample starts the lag rule
        afresh)."""
        self._y = None
        if self.initialized:
            p, v = self.p, self.v
            p[0] += v[0] * dt
            p[1] += v[1] * dt
            p[2] += v[2] * dt

    def correct(self, position_m: Vec3, interval_s: float, delay_s: float = 0.0) -> bool:
        """Pull the state towards a new mocap position (interval_s: time since the previous pose). A pose outside
        the innovation gate is not used (returns False): the accelerometer cannot explain it.

        delay_s: how long ago (s) the pose was captured. The innovation is then taken against the state at capture
        time, p - v delay_s (constant velocity over the delay: 1.3 mm off at 1 m/s^2 and 50 ms), and applied to
        the state now; 0 compares with the state now."""
        if not self.initialized:
            self.reset(position_m)
            return True
        w, lam = self._w, self._lam
        if lam:
            alpha = min(1.0, (2.0 * self._zeta * w + lam) * interval_s)
            beta = (w * w + 2.0 * self._zeta * w * lam) * interval_s
        else:
            alpha = min(1.0, 2.0 * self._zeta * w * interval_s)
            beta = w * w * interval_s
        p, v = self.p, self.v
        if delay_s > 0.0:
            ref = (p[0] - v[0] * delay_s, p[1] - v[1] * delay_s, p[2] - v[2] * delay_s)
        else:
            ref = p
        # per axis, written out (once per pose): the same operations as a loop over the axes
        ex, ey, ez = position_m[0] - ref[0], position_m[1] - ref[1], position_m[2] - ref[2]
        self.innovation_m = math.sqrt(ex ** 2 + ey ** 2 + ez ** 2)
        if self.innovation_m > self.gate_m:
            self.rejected += 1
            self.last_rejected = True
            return False
        self.last_rejected = False
        p[0] += alpha * ex
        v[0] += beta * ex
        p[1] += alpha * ey
        v[1] += beta * ey
        p[2] += alpha * ez
        v[2] += beta * ez
        if lam:
            gamma = w * w * lam * interval_s
            b, lim = self.b, self.bias_max_mps2
            b[0] = max(-lim, min(lim, b[0] - gamma * ex))
            b[1] = max(-lim, min(lim, b[1] - gamma * ey))
            b[2] = max(-lim, min(lim, b[2] - gamma * ez))
        self.corrections += 1
        return True

    @property
    def damping(self) -> float:
        """The damping ratio zeta of the error dynamics (dimensionless)."""
        return self._zeta

    @property
    def bias_tau_s(self) -> float:
        """The bias state's time constant [s] (0: no bias state)."""
        return 1.0 / self._lam if self._lam else 0.0

    @property
    def bias_mps2(self) -> Vec3:
        """The accelerometer-bias estimate, world NWU [m/s^2] (zeros without a bias state)."""
        b = self.b
        return (b[0], b[1], b[2])

    @property
    def velocity_mps(self) -> Vec3:
        v = self.v
        return (v[0], v[1], v[2])
