"""Rotations in plain Python floats (faster than NumPy for 3-vectors on a Pi).

Conventions: world frame NWU (z up), body frame FLU, quaternions (w, x, y, z) rotating body
vectors into the world frame, Euler angles ZYX (yaw psi, pitch theta, roll phi) as in the paper's (2):
R = Rz(psi) Ry(theta) Rx(phi).
"""

from __future__ import annotations

import math

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a*b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_normalize(q: Quat) -> Quat:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    return (w / n, x / n, y / n, z / n)


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate body vector v into the world frame: R(q) v."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * cross(q.xyz, v)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_rotate_inv(q: Quat, v: Vec3) -> Vec3:
    """Rotate world vector v into the body frame: R(q)^T v (`quat_rotate` by the conjugate, written out: the
    same operations without a second call and a conjugate tuple; it runs every attitude tick)."""
    w, x, y, z = q
    x, y, z = -x, -y, -z
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_to_matrix(q: Quat) -> tuple[Vec3, Vec3, Vec3]:
    """Rows of R (body -> world)."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def matrix_to_quat(r: tuple[Vec3, Vec3, Vec3]) -> Quat:
    """Rotation matrix (rows) -> unit quaternion with w >= 0 (Shepperd's method)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = r
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return quat_normalize(q)


def euler_to_quat(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX Euler angles (rad) -> quaternion, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(q: Quat) -> Vec3:
    """Quaternion -> ZYX Euler angles (roll, pitch, yaw) in rad; pitch clamped at +-90 deg."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = 2.0 * (w * y - z * x)
    if sp > 1.0:
        sp = 1.0
    elif sp < -1.0:
        sp = -1.0
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def yaw_of(q: Quat) -> float:
    """The ZYX yaw (rad) of q: `quat_to_euler(q)[2]`, the same expression, without the roll and pitch."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def euler_rates_from_body(roll: float, pitch: float, omega: Vec3) -> Vec3:
    """Body rates (p, q, r) -> ZYX Euler angle rates (phi_dot, theta_dot, psi_dot)."""
    p, q, r = omega
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    if abs(cp) < 1e-6:
        cp = 1e-6 if cp >= 0.0 else -1e-6
    tp = math.sin(pitch) / cp
    return (p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp)


def wrap_pi(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def mounting_matrix(rpy_rad: Vec3) -> tuple[Vec3, Vec3, Vec3]:
    """Sensor = M · body, with the sensor axes rotated by (roll, pitch, yaw) relative to the body axes."""
    r = quat_to_matrix(euler_to_quat(*rpy_rad))  # body components of the sensor axes: columns of r
    return tuple(tuple(r[j][i] for j in range(3)) for i in range(3))  # type: ignore[return-value]  # rows of rᵀ


# The clamps below are `max(-1.0, min(1.0, c))` written as the comparisons those builtins make (the first argument
# wins a tie, and a NaN: min(1.0, nan) is 1.0), so the same floats come out without two calls; the supervisor runs
# these every tick.


def tilt_of(q: Quat) -> float:
    """Angle between body z and world z (rad)."""
    w, x, y, z = q
    c = 1.0 - 2.0 * (x * x + y * y)
    c = c if c < 1.0 else 1.0
    return math.acos(c if c > -1.0 else -1.0)


def tilt_between(a: Quat, b: Quat) -> float:
    """Angle (rad) between the body z axes of two attitudes: how far apart they say "up" is (yaw left out)."""
    a0, a1, a2, a3 = a
    b0, b1, b2, b3 = b
    c = (2.0 * (a1 * a3 + a0 * a2) * (2.0 * (b1 * b3 + b0 * b2))
         + 2.0 * (a2 * a3 - a0 * a1) * (2.0 * (b2 * b3 - b0 * b1))
         + (1.0 - 2.0 * (a1 ** 2 + a2 ** 2)) * (1.0 - 2.0 * (b1 ** 2 + b2 ** 2)))
    c = c if c < 1.0 else 1.0
    return math.acos(c if c > -1.0 else -1.0)


def angle_between(a: Quat, b: Quat) -> float:
    """The rotation angle (rad) from one attitude to the other."""
    d = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    return 2.0 * math.acos(d if d < 1.0 else 1.0)
