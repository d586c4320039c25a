"""The attitude filter on a standard synthetic IMU stream, IMU only, against a plain Mahony filter.

The stream (the `stream` fixture): 60 s at 200 Hz of a body rotating about its IMU (no linear acceleration, so the
accelerometer reads R^T (0, 0, g) exactly, plus noise): roll +-0.6 rad at 0.9 rad/s, pitch +-0.5 rad at 0.6 rad/s,
yawing; gyro bias (0.01, -0.008, 0.005) rad/s, gyro noise 0.005 rad/s and accelerometer noise 0.05 m/s^2 (1 sigma
per sample: the SITL's MPU-9250 levels, config/quad.yaml sim.imu). The figure is the RMS tilt error (roll and
pitch, ZYX) over the last 40 s, in degrees.

The reference is Mahony et al. (2008)'s filter as textbooks give it (constant gains, end-point rate, no gate). The
sweep that chose the shipped gains (tilt RMS in deg, ours / plain Mahony with the same gains):

    kp, ki      0.05           0.2            0.5
    0.5         0.42 / 0.38    0.11 / 0.08    0.17 / 0.14
    1.0         0.24 / 0.22    0.10 / 0.09    0.12 / 0.10
    2.0         0.15 / 0.15    0.11 / 0.10    0.10 / 0.09

The bias integral decides it: at ki = 0.05 its pole ki/kp is too slow for a 0.01 rad/s residual bias within a
minute. kp = 1, ki = 0.2 is shipped (kp = 2 passes more accelerometer error in a manoeuvre for no gain here). Ours
is ~10 % above the plain filter with the same gains: its accelerometer weight falls with | |a| - g | (noise
included) and with the body rate, which costs a little on this ideal stream and protects it in a real
manoeuvre.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import load_layered
from flightstack.config.build import build_ahrs
from flightstack.rotation import euler_to_quat, quat_mul, quat_normalize, quat_rotate_inv, quat_to_euler, wrap_pi

G = 9.81
DT = 0.005
T_S = 60.0
BIAS = (0.01, -0.008, 0.005)
GYRO_NOISE_RADS = 0.005
ACCEL_NOISE_MPS2 = 0.05
ROOT = Path(__file__).resolve().parents[1]


def _qexp(w, dt):
    n = math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(0.5 * n * dt) / n
    return (math.cos(0.5 * n * dt), w[0] * s, w[1] * s, w[2] * s)


def _rates(t: float):
    """Body rates of a body whose ZYX angles wobble (roll +-0.6, pitch +-0.5 rad) while yawing."""
    phi, th = 0.6 * math.sin(0.9 * t), 0.5 * math.sin(0.6 * t + 1.0)
    dphi, dth, dpsi = 0.54 * math.cos(0.9 * t), 0.3 * math.cos(0.6 * t + 1.0), 0.4 * math.cos(0.3 * t)
    return (dphi - dpsi * math.sin(th), dth * math.cos(phi) + dpsi * math.sin(phi) * math.cos(th),
            -dth * math.sin(phi) + dpsi * math.cos(phi) * math.cos(th))


@pytest.fixture(scope="module")
def stream() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return make_stream()


def make_stream() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gyro [rad/s], accel [m/s^2], true quaternion after each sample), one row per 200 Hz sample. The rate is
    sampled at the middle of each step and held over it, so the truth is exact and neither integration rule
    (end point, trapezoid) is favoured by more than the rate's curvature."""
    rng = np.random.default_rng(2026)
    n = int(T_S / DT)
    gn, an = rng.normal(0.0, GYRO_NOISE_RADS, (n, 3)), rng.normal(0.0, ACCEL_NOISE_MPS2, (n, 3))
    q = euler_to_quat(0.0, 0.5 * math.sin(1.0), 0.0)
    gyro, accel, truth = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 4))
    for k in range(n):
        w = _rates((k + 0.5) * DT)
        q = quat_normalize(quat_mul(q, _qexp(w, DT)))
        gyro[k] = np.add(w, BIAS) + gn[k]
        accel[k] = np.add(quat_rotate_inv(q, (0.0, 0.0, G)), an[k])
        truth[k] = q
    return gyro, accel, truth


class PlainMahony:
    """Mahony's complementary filter with constant gains: omega = gyro - b + kp e, b_dot = -ki e."""

    def __init__(self, kp: float, ki: float) -> None:
        self.kp, self.ki, self.q, self.b = kp, ki, (1.0, 0.0, 0.0, 0.0), np.zeros(3)

    def update(self, gyro, accel, dt) -> None:
        a = np.asarray(accel) / np.linalg.norm(accel)
        w, x, y, z = self.q
        v = np.array([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z])
        e = np.cross(a, v)
        self.b -= self.ki * e * dt
        self.q = quat_normalize(quat_mul(self.q, _qexp(tuple(np.asarray(gyro) - self.b + self.kp * e), dt)))


def tilt_rms_deg(filt, stream) -> float:
    """Run filt (update(gyro, accel, dt), .q) over the stream from the true initial attitude's tilt."""
    gyro, accel, truth = stream
    errs = []
    for k in range(len(gyro)):
        filt.update(tuple(gyro[k]), tuple(accel[k]), DT)
        if k * DT >= T_S - 40.0:
            e, t = quat_to_euler(filt.q), quat_to_euler(tuple(truth[k]))
            errs.append((wrap_pi(e[0] - t[0]), wrap_pi(e[1] - t[1])))
    return math.degrees(float(np.sqrt(np.mean(np.square(errs)))))


def shipped_filter():
    cfg = load_layered([ROOT / "config" / "quad.yaml"], params_overlay=False)
    f = build_ahrs(cfg)
    f.initialize((0.0, 0.0, G))
    return f


def test_shipped_estimator_imu_only_is_as_good_as_plain_mahony(stream) -> None:
    """GIVEN the standard stream WHEN the shipped estimator (IMU only: no mocap) and plain Mahony filters run
    THEN the shipped one scores <= 0.15 deg tilt RMS, within 20 % of the plain filter with its gains, and far
    better than the plain kp = 0.3, ki = 0.05 filter (the gains the stack shipped before)."""
    ours = tilt_rms_deg(shipped_filter(), stream)
    plain_1 = tilt_rms_deg(PlainMahony(1.0, 0.2), stream)
    plain_03 = tilt_rms_deg(PlainMahony(0.3, 0.05), stream)
    print(f"tilt RMS: shipped {ours:.3f} deg, plain kp=1 {plain_1:.3f}, plain kp=0.3 {plain_03:.3f}")
    assert ours <= 0.15
    assert ours <= plain_1 * 1.2
    assert plain_03 > 3.0 * ours
