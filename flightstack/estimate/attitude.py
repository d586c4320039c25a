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

How far the accelerometer is trusted adapts to the sample (kp is the gain for a vehicle at rest): a multirotor's
accelerometer reads thrust and drag, not gravity, whenever it accelerates, and reads centripetal terms while it
rotates. The gain is kp * w_norm * w_rate with

    w_norm = 1 - | |a| - g | / (accel_gate_frac g)     (0 outside the gate: the sample is not used)
    w_rate = 1 / (1 + (|omega| / accel_rate_ref_rads)^2)

so a sample at 1 g from a still vehicle gets kp, one in a hard manoeuvre next to nothing.

An external attitude (motion capture, like PX4's external-vision attitude or the Crazyflie's extpose) replaces
the accelerometer while it is fresh (``update(..., ref_q=...)``): the error rotation from the estimate to the
reference, e = 2 vec(q* (x) q_ref) (body frame, small-angle), is split in the world frame into its tilt part
(gain mocap_tilt_gain) and its heading part (gain mocap_yaw_gain), and feeds omega and the bias integral as the
accelerometer error does. The caller compensates the reference's latency (flightstack/estimate/stage.py).
``correct_yaw`` pulls the yaw alone to a heading by a rotation about the world z axis, which leaves roll and
pitch (ZYX) unchanged.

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
        accel_gate_frac: accel correction is used only when | |a| - g | <= accel_gate_frac * g [-], >= 0; its
            weight falls linearly from 1 at |a| = g to 0 at the gate's edge.
        mocap_yaw_gain: first-order gain of the external heading correction [1/s], >= 0.
        gravity_mps2: local gravity g [m/s^2], > 0.
        bias_limit_rads: clamp of each gyro-bias component [rad/s], >= 0.
        mocap_tilt_gain: first-order gain of the external (mocap) tilt correction [1/s], >= 0.
        accel_rate_ref_rads: body rate at which the accelerometer's weight is halved [rad/s], > 0.
    """

    __slots__ = (
        "kp",
        "ki",
        "accel_gate_frac",
        "mocap_yaw_gain",
        "gravity_mps2",
        "bias_limit_rads",
        "mocap_tilt_gain",
        "accel_rate_ref_rads",
        "_gate_lo",
        "_gate_hi",
        "_qw",
        "_qx",
        "_qy",
        "_qz",
        "q",  # (w, x, y, z), body FLU -> world NWU: kept beside the components (read several times a tick)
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
        mocap_tilt_gain: float = 0.0,
        accel_rate_ref_rads: float = math.inf,
    ) -> None:
        checks = (
            ("kp", kp, kp > 0.0),
            ("ki", ki, ki >= 0.0),
            ("accel_gate_frac", accel_gate_frac, accel_gate_frac >= 0.0),
            ("mocap_yaw_gain", mocap_yaw_gain, mocap_yaw_gain >= 0.0),
            ("gravity_mps2", gravity_mps2, gravity_mps2 > 0.0),
            ("bias_limit_rads", bias_limit_rads, bias_limit_rads >= 0.0),
            ("mocap_tilt_gain", mocap_tilt_gain, mocap_tilt_gain >= 0.0),
        )
        if not accel_rate_ref_rads > 0.0:  # inf allowed: no rate weighting
            raise ValueError(f"MahonyEstimator: bad accel_rate_ref_rads = {accel_rate_ref_rads!r}")
        for name, value, ok in checks:
            if not ok or not math.isfinite(value):
                raise ValueError(f"MahonyEstimator: bad {name} = {value!r}")
        self.kp = float(kp)
        self.ki = float(ki)
        self.accel_gate_frac = float(accel_gate_frac)
        self.mocap_yaw_gain = float(mocap_yaw_gain)
        self.gravity_mps2 = float(gravity_mps2)
        self.bias_limit_rads = float(bias_limit_rads)
        self.mocap_tilt_gain = float(mocap_tilt_gain)
        self.accel_rate_ref_rads = float(accel_rate_ref_rads)
        # Gate on |a|^2 to avoid a sqrt for rejected samples: (g(1-f))^2 <= |a|^2 <= (g(1+f))^2.
        lo = max(0.0, self.gravity_mps2 * (1.0 - self.accel_gate_frac))
        self._gate_lo = lo * lo
        self._gate_hi = (self.gravity_mps2 * (1.0 + self.accel_gate_frac)) ** 2
        self.reset()

    def reset(self) -> None:
        """Identity attitude, zero bias, zero rates, gated count 0."""
        self._qw, self._qx, self._qy, self._qz = 1.0, 0.0, 0.0, 0.0
        self.q: Quat = (1.0, 0.0, 0.0, 0.0)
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
        self.q = euler_to_quat(roll, pitch, yaw_rad)
        self._qw, self._qx, self._qy, self._qz = self.q
        self._bx = self._by = self._bz = 0.0
        self.rates_rads = (0.0, 0.0, 0.0)

    def update(self, gyro_rads: Vec3, accel_mps2: Vec3, dt: float, ref_q: Quat | None = None) -> None:
        """One filter step with body-frame gyro [rad/s] and specific force [m/s^2] over dt [s].

        ref_q: an external attitude (body FLU -> world NWU) valid at the time of the estimate before this step (its
        latency already compensated); when given it replaces the accelerometer's correction. Either correction c also feeds the bias integral as
        b_dot = -(ki / kp) c, so the bias converges with the same slow pole ki / kp from either source.
        """
        gx, gy, gz = gyro_rads
        w = self._qw
        x = self._qx
        y = self._qy
        z = self._qz
        bx = self._bx
        by = self._by
        bz = self._bz
        if ref_q is not None:
            cx, cy, cz = self._reference_correction(ref_q)
        else:
            cx, cy, cz = self._accel_correction(accel_mps2, gx - bx, gy - by, gz - bz)
        ki = self.ki
        if ki > 0.0 and (cx != 0.0 or cy != 0.0 or cz != 0.0):
            lim = self.bias_limit_rads
            kdt = ki / self.kp * dt
            bx -= kdt * cx
            by -= kdt * cy
            bz -= kdt * cz
            bx = lim if bx > lim else (-lim if bx < -lim else bx)
            by = lim if by > lim else (-lim if by < -lim else by)
            bz = lim if bz > lim else (-lim if bz < -lim else bz)
            self._bx = bx
            self._by = by
            self._bz = bz
        rx = gx - bx
        ry = gy - by
        rz = gz - bz
        # Trapezoidal rule: the mean of the previous and this rate over the step. The end-point rate alone would
        # integrate to an attitude dt/2 (2.5 ms at 200 Hz) ahead of the vehicle.
        px, py, pz = self.rates_rads
        self.rates_rads = (rx, ry, rz)
        ox = 0.5 * (rx + px) + cx
        oy = 0.5 * (ry + py) + cy
        oz = 0.5 * (rz + pz) + cz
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
            self._qw = nw = nw * inv
            self._qx = nx = nx * inv
            self._qy = ny = ny * inv
            self._qz = nz = nz * inv
            self.q = (nw, nx, ny, nz)

    def _accel_correction(self, accel_mps2: Vec3, px: float, py: float, pz: float) -> Vec3:
        """kp w_norm w_rate (a/|a| x R^T e_z) [rad/s] for the bias-corrected body rate (px, py, pz), or zero
        (counted) for a sample outside the gate."""
        ax, ay, az = accel_mps2
        n2 = ax * ax + ay * ay + az * az
        if not (self._gate_lo <= n2 <= self._gate_hi and n2 > 0.0):
            self.accel_gated_count += 1
            return (0.0, 0.0, 0.0)
        g = self.gravity_mps2
        n = math.sqrt(n2)
        w_norm = 1.0 - abs(n - g) / (self.accel_gate_frac * g) if self.accel_gate_frac > 0.0 else 1.0
        ref = self.accel_rate_ref_rads
        w_rate = 1.0 / (1.0 + (px * px + py * py + pz * pz) / (ref * ref))
        k = self.kp * (w_norm if w_norm > 0.0 else 0.0) * w_rate / n
        ax *= k
        ay *= k
        az *= k
        w, x, y, z = self._qw, self._qx, self._qy, self._qz
        # predicted up direction in the body frame: R^T e_z (third row of R)
        vx = 2.0 * (x * z - w * y)
        vy = 2.0 * (y * z + w * x)
        vz = w * w - x * x - y * y + z * z
        return (ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx)

    def _reference_correction(self, ref_q: Quat) -> Vec3:
        """The external attitude's correction [rad/s], body frame: the small-angle error e = 2 vec(q* (x) ref)
        rotated to the world frame, its x/y (tilt) part times mocap_tilt_gain and its z (heading) part times
        mocap_yaw_gain, rotated back."""
        w, x, y, z = self._qw, self._qx, self._qy, self._qz
        rw, rx, ry, rz = ref_q
        # d = conj(q) (x) ref: the rotation from the estimate to the reference, in the body frame
        dw = w * rw + x * rx + y * ry + z * rz
        dx = w * rx - x * rw - y * rz + z * ry
        dy = w * ry + x * rz - y * rw - z * rx
        dz = w * rz - x * ry + y * rx - z * rw
        s = 2.0 if dw >= 0.0 else -2.0  # the short way round
        ex, ey, ez = s * dx, s * dy, s * dz
        # world-frame error: R e (R from q)
        r00 = 1.0 - 2.0 * (y * y + z * z)
        r01 = 2.0 * (x * y - w * z)
        r02 = 2.0 * (x * z + w * y)
        r10 = 2.0 * (x * y + w * z)
        r11 = 1.0 - 2.0 * (x * x + z * z)
        r12 = 2.0 * (y * z - w * x)
        r20 = 2.0 * (x * z - w * y)
        r21 = 2.0 * (y * z + w * x)
        r22 = 1.0 - 2.0 * (x * x + y * y)
        kt = self.mocap_tilt_gain
        wx = kt * (r00 * ex + r01 * ey + r02 * ez)
        wy = kt * (r10 * ex + r11 * ey + r12 * ez)
        wz = self.mocap_yaw_gain * (r20 * ex + r21 * ey + r22 * ez)
        # back to the body frame: R^T
        return (r00 * wx + r10 * wy + r20 * wz, r01 * wx + r11 * wy + r21 * wz, r02 * wx + r12 * wy + r22 * wz)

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
        self._qw = nw = c * w - s * z
        self._qx = nx = c * x - s * y
        self._qy = ny = c * y + s * x
        self._qz = nz = c * z + s * w
        self.q = (nw, nx, ny, nz)


    @property
    def gyro_bias_rads(self) -> Vec3:
        """Estimated gyro bias [rad/s], body frame (subtracted from the raw gyro)."""
        return (self._bx, self._by, self._bz)

    def euler(self) -> Vec3:
        """ZYX Euler angles (roll, pitch, yaw) [rad] of the estimate, as in the paper's (2)."""
        return quat_to_euler(self.q)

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
