"""Attitude estimator: a quaternion complementary filter in the style of Mahony et al. (2008).

Frames: quaternion q = (w, x, y, z) rotates body FLU vectors into the world NWU frame (z up). The
accelerometer reads specific force in the body frame, (0, 0, +g) at rest and level, so its direction is
compared with the predicted "up" direction R(q)^T e_z:

    e      = (a / |a|) x (R^T e_z)                  (zero when the tilt estimate agrees with the accel)
    b_dot  = -ki e            (gyro-bias estimate, clamped to +-bias_limit_rads)
    omega  = gyro - b + kp e
    q_dot  = 1/2 q (0, omega)                       (integrated exactly for constant omega over dt)

Small-error dynamics about one tilt axis: delta_ddot + kp delta_dot + ki delta = 0, i.e. natural
frequency sqrt(ki) and damping kp / (2 sqrt(ki)); the bias converges with the slow pole ~ ki / kp.

Yaw is unobservable from the accelerometer; ``correct_yaw`` pulls it to a motion-capture heading by a
rotation about the world z axis only, which leaves roll and pitch (ZYX) unchanged.

Plain Python floats throughout: one ``update`` is the 200 Hz hot path.
"""

from __future__ import annotations

import math

from flightstack.messages import AttitudeEstimate
from flightstack.rotation import euler_to_quat, quat_to_euler, wrap_pi

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class MahonyEstimator:
    """Roll/pitch from gyro + accelerometer, yaw from gyro + mocap heading, gyro bias by integral action.

    Args:
        kp: proportional gain on the accelerometer tilt error [rad/s per unit error, i.e. 1/s], > 0.
        ki: integral (bias) gain [1/s^2], >= 0 (0 disables bias estimation).
        accel_gate_frac: accel correction is used only when | |a| - g | <= accel_gate_frac * g [-], >= 0.
        mocap_yaw_gain: first-order gain of the mocap yaw correction [1/s], >= 0.
        gravity_mps2: local gravity g [m/s^2], > 0.
        bias_limit_rads: clamp of each gyro-bias component [rad/s], >= 0.
    """

    __slots__ = (
        "kp",
        "ki",
        "accel_gate_frac",
        "mocap_yaw_gain",
        "gravity_mps2",
        "bias_limit_rads",
        "_gate_lo",
        "_gate_hi",
        "_qw",
        "_qx",
        "_qy",
        "_qz",
        "_bx",
        "_by",
        "_bz",
        "rates_rads",
        "accel_gated_count",
    )

    def __init__(
        self,
        kp: float,
        ki: float,
        accel_gate_frac: float,
        mocap_yaw_gain: float,
        gravity_mps2: float = 9.81,
        bias_limit_rads: float = 0.2,
    ) -> None:
        checks = (
            ("kp", kp, kp > 0.0),
            ("ki", ki, ki >= 0.0),
            ("accel_gate_frac", accel_gate_frac, accel_gate_frac >= 0.0),
            ("mocap_yaw_gain", mocap_yaw_gain, mocap_yaw_gain >= 0.0),
            ("gravity_mps2", gravity_mps2, gravity_mps2 > 0.0),
            ("bias_limit_rads", bias_limit_rads, bias_limit_rads >= 0.0),
        )
        for name, value, ok in checks:
            if not ok or not math.isfinite(value):
                raise ValueError(f"MahonyEstimator: bad {name} = {value!r}")
        self.kp = float(kp)
        self.ki = float(ki)
        self.accel_gate_frac = float(accel_gate_frac)
        self.mocap_yaw_gain = float(mocap_yaw_gain)
        self.gravity_mps2 = float(gravity_mps2)
        self.bias_limit_rads = float(bias_limit_rads)
        # Gate on |a|^2 to avoid a sqrt for rejected samples: (g(1-f))^2 <= |a|^2 <= (g(1+f))^2.
        lo = max(0.0, self.gravity_mps2 * (1.0 - self.accel_gate_frac))
        self._gate_lo = lo * lo
        self._gate_hi = (self.gravity_mps2 * (1.0 + self.accel_gate_frac)) ** 2
        self.reset()

    def reset(self) -> None:
        """Identity attitude, zero bias, zero rates, gated count 0."""
        self._qw, self._qx, self._qy, self._qz = 1.0, 0.0, 0.0, 0.0
        self._bx = self._by = self._bz = 0.0
        self.rates_rads: Vec3 = (0.0, 0.0, 0.0)
        self.accel_gated_count = 0

    def initialize(self, accel_mps2: Vec3, yaw_rad: float = 0.0) -> None:
        """Align roll/pitch with one (preferably averaged) accelerometer sample [m/s^2], yaw given [rad].

        At rest the specific force in the body is R^T (0, 0, g) = g (-sin(theta), sin(phi) cos(theta),
        cos(phi) cos(theta)) for ZYX angles, hence phi = atan2(ay, az), theta = atan2(-ax, hypot(ay, az)).
        Resets the bias estimate to zero.
        """
        ax, ay, az = accel_mps2
        if ax * ax + ay * ay + az * az == 0.0:
            raise ValueError("MahonyEstimator.initialize: zero accelerometer vector")
        roll = math.atan2(ay, az)
        pitch = math.atan2(-ax, math.sqrt(ay * ay + az * az))
        self._qw, self._qx, self._qy, self._qz = euler_to_quat(roll, pitch, yaw_rad)
        self._bx = self._by = self._bz = 0.0
        self.rates_rads = (0.0, 0.0, 0.0)

    def update(self, gyro_rads: Vec3, accel_mps2: Vec3, dt: float) -> None:
        """One filter step with body-frame gyro [rad/s] and specific force [m/s^2] over dt [s]."""
        gx, gy, gz = gyro_rads
        ax, ay, az = accel_mps2
        w = self._qw
        x = self._qx
        y = self._qy
        z = self._qz
        bx = self._bx
        by = self._by
        bz = self._bz
        n2 = ax * ax + ay * ay + az * az
        if self._gate_lo <= n2 <= self._gate_hi and n2 > 0.0:
            inv = 1.0 / math.sqrt(n2)
            ax *= inv
            ay *= inv
            az *= inv
            # predicted up direction in the body frame: R^T e_z (third row of R)
            vx = 2.0 * (x * z - w * y)
            vy = 2.0 * (y * z + w * x)
            vz = w * w - x * x - y * y + z * z
            ex = ay * vz - az * vy
            ey = az * vx - ax * vz
            ez = ax * vy - ay * vx
            ki = self.ki
            if ki > 0.0:
                lim = self.bias_limit_rads
                kdt = ki * dt
                bx -= kdt * ex
                by -= kdt * ey
                bz -= kdt * ez
                bx = lim if bx > lim else (-lim if bx < -lim else bx)
                by = lim if by > lim else (-lim if by < -lim else by)
                bz = lim if bz > lim else (-lim if bz < -lim else bz)
                self._bx = bx
                self._by = by
                self._bz = bz
            kp = self.kp
            cx = kp * ex
            cy = kp * ey
            cz = kp * ez
        else:
            self.accel_gated_count += 1
            cx = cy = cz = 0.0
        rx = gx - bx
        ry = gy - by
        rz = gz - bz
        self.rates_rads = (rx, ry, rz)
        ox = rx + cx
        oy = ry + cy
        oz = rz + cz
        # q <- q (x) exp(omega dt / 2): exact for omega constant over the step
        om2 = ox * ox + oy * oy + oz * oz
        if om2 > 1e-24:
            om = math.sqrt(om2)
            half = 0.5 * om * dt
            dw = math.cos(half)
            s = math.sin(half) / om
            dx = ox * s
            dy = oy * s
            dz = oz * s
            nw = w * dw - x * dx - y * dy - z * dz
            nx = w * dx + x * dw + y * dz - z * dy
            ny = w * dy - x * dz + y * dw + z * dx
            nz = w * dz + x * dy - y * dx + z * dw
            # renormalise against rounding drift
            inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            self._qw = nw * inv
            self._qx = nx * inv
            self._qy = ny * inv
            self._qz = nz * inv

    def correct_yaw(self, mocap_yaw_rad: float, dt: float) -> None:
        """Pull the yaw towards a fresh mocap heading [rad] (world NWU) over dt [s].

        Rotates the estimate about the world z axis (q <- qz(delta) q), which changes the ZYX yaw by delta
        and leaves roll and pitch untouched. delta = min(gain dt, 1) * wrap(mocap - yaw) never overshoots.
        """
        w, x, y, z = self._qw, self._qx, self._qy, self._qz
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        k = self.mocap_yaw_gain * dt
        if k > 1.0:
            k = 1.0
        delta = k * wrap_pi(mocap_yaw_rad - yaw)
        c = math.cos(0.5 * delta)
        s = math.sin(0.5 * delta)
        # (c, 0, 0, s) (x) (w, x, y, z)
        self._qw = c * w - s * z
        self._qx = c * x - s * y
        self._qy = c * y + s * x
        self._qz = c * z + s * w

    @property
    def q(self) -> Quat:
        """Attitude quaternion (w, x, y, z), body FLU -> world NWU."""
        return (self._qw, self._qx, self._qy, self._qz)

    @property
    def gyro_bias_rads(self) -> Vec3:
        """Estimated gyro bias [rad/s], body frame (subtracted from the raw gyro)."""
        return (self._bx, self._by, self._bz)

    def euler(self) -> Vec3:
        """ZYX Euler angles (roll, pitch, yaw) [rad] of the estimate, as in the paper's (2)."""
        return quat_to_euler((self._qw, self._qx, self._qy, self._qz))

    def estimate(self, t_s: float) -> AttitudeEstimate:
        """Snapshot of the estimate stamped with t_s [s] (stack clock)."""
        q = (self._qw, self._qx, self._qy, self._qz)
        return AttitudeEstimate(
            t_s=t_s,
            q_wxyz=q,
            euler_rad=quat_to_euler(q),
            rates_rads=self.rates_rads,
            gyro_bias_rads=(self._bx, self._by, self._bz),
        )
