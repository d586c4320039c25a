"""Attitude loop (200 Hz): roll, pitch, yaw axes -> angular-acceleration commands U2, U3, U4 of (3a)/(18).

Angles are the ZYX Euler angles of (2) (roll phi, pitch theta, yaw psi) and their time derivatives
(x10, x11, x12), not body rates. U2..U4 are angular accelerations [rad/s^2]: U = Lambda F of (3a) divides the
torques by the inertias, so the allocation multiplies back.
"""

from __future__ import annotations

import math

from flightstack.control.asmc import AsmcAxis
from flightstack.control.ftsmc import FtsmcAxis
from flightstack.control.gains import AsmcGains, FtsmcGains, PidGains
from flightstack.control.kinds import CONTROLLER_KINDS
from flightstack.control.pid import PidAxis
from flightstack.messages import AttitudeSetpoint, Vec3

_PI = math.pi
_TWO_PI = 2.0 * math.pi  # wrap_pi's (2.0 * math.pi), the same float

AxisController = FtsmcAxis | PidAxis | AsmcAxis
AxisGains = FtsmcGains | PidGains | AsmcGains

_GAIN_TYPES = {"ftsmc": FtsmcGains, "pid": PidGains, "asmc": AsmcGains}


def check_gains(kind: str, gains: AxisGains) -> None:
    """Raise unless `kind` is one of CONTROLLER_KINDS and `gains` is its gain type."""
    if kind not in _GAIN_TYPES:
        raise ValueError(f"controller kind {kind!r}: expected one of {CONTROLLER_KINDS}")
    if not isinstance(gains, _GAIN_TYPES[kind]):
        raise TypeError(f"kind {kind!r} needs {_GAIN_TYPES[kind].__name__}, got {type(gains).__name__}")


def make_axis(
    kind: str, gains: AxisGains, derivative_cutoff_hz: float, out_limit: float, drag: float,
    derivative_order: int = 1,
) -> AxisController:
    """Build one axis controller of `kind` ('ftsmc' | 'pid' | 'asmc') with gains of the matching type; its
    derivative filter has cutoff `derivative_cutoff_hz` [Hz] and order `derivative_order` (1 or 2)."""
    check_gains(kind, gains)
    n = derivative_order
    if kind == "ftsmc":
        return FtsmcAxis(gains, derivative_cutoff_hz, out_limit, drag, n)  # type: ignore[arg-type]
    if kind == "pid":
        return PidAxis(gains, derivative_cutoff_hz, out_limit, drag, derivative_order=n)  # type: ignore[arg-type]
    return AsmcAxis(gains, derivative_cutoff_hz, out_limit, drag, n)  # type: ignore[arg-type]


def make_axes(
    kind: str, gains: tuple[AxisGains, AxisGains, AxisGains], derivative_cutoff_hz: float,
    out_limits: tuple[float, float, float], drag: tuple[float, float, float], derivative_order: int = 1,
) -> tuple[AxisController, AxisController, AxisController]:
    """The three axis controllers of one loop (`make_axis` per axis, same kind, cutoff and filter order)."""
    a, b, c = (make_axis(kind, g, derivative_cutoff_hz, lim, k, derivative_order)
               for g, lim, k in zip(gains, out_limits, drag))
    return a, b, c


#: Where the finite-time attitude axes take s_dot from (control.attitude.sdot_source): 'difference' differences s;
#: 'rate' differences the measured rate only, s_dot = x_ddot_d - d/dt(x_dot) + a p'(eps) eps_dot.
ATTITUDE_SDOT_SOURCES = ("difference", "rate")


class AttitudeController:
    """Three decoupled axis controllers of one kind, with the gyroscopic feedforward of (18) for 'ftsmc'.

    Parameters
    ----------
    kind: 'ftsmc' (18), 'pid' (Fig. 3 / (24)) or 'asmc' (asmc.py).
    gains_roll, gains_pitch, gains_yaw: FtsmcGains | PidGains | AsmcGains matching `kind` (rad).
    inertia_kgm2: (Ixx, Iyy, Izz) [kg m^2], used for zeta of (3d) only.
    drag: (K4, K5, K6) of (2) [1/s].
    out_limit_rads2: (U2, U3, U4) limits [rad/s^2] (e.g. torque limit / inertia).
    derivative_cutoff_hz: cutoff of the filtered s_dot (or de_r/dt) [Hz]; derivative_order: its order (1 or 2).

    For 'ftsmc' the feedforward is -zeta of (3d) with the paper's typo corrected (the printed zeta4 uses
    x10 x12; Euler's equations give x11 x12, theta' psi'), from the measured Euler
    rates: zeta4 = (Iyy - Izz) x11 x12 / Ixx, zeta5 = (Izz - Ixx) x10 x12 / Iyy,
    zeta6 = (Ixx - Iyy) x10 x11 / Izz.
    The PID and ASMC baselines get no model feedforward. The yaw error is wrapped to [-pi, pi).
    Setpoint rates come from sp.*_rate_rads (x_dot_d), accelerations from sp.*_accel_rads2 (x_ddot_d of (18)):
    the finite-time law (18) and the ASMC's law add x_ddot_d; the P-PID of Fig. 3 / (24) has no such term and
    flies without it (PidAxis.accel_feedforward stays off: the baseline is the paper's).
    """

    __slots__ = ("kind", "axes", "_roll", "_pitch", "_yaw", "_gyro", "_z4", "_z5", "_z6", "_nz", "_rate_sdot",
                 "_prev_rates")

    def __init__(
        self,
        kind: str,
        gains_roll: AxisGains,
        gains_pitch: AxisGains,
        gains_yaw: AxisGains,
        inertia_kgm2: Vec3,
        drag: Vec3,
        out_limit_rads2: Vec3,
        derivative_cutoff_hz: float,
        derivative_order: int = 1,
        sdot_source: str = "difference",
    ) -> None:
        if sdot_source not in ATTITUDE_SDOT_SOURCES:
            raise ValueError(f"sdot_source = {sdot_source!r}: expected one of {ATTITUDE_SDOT_SOURCES}")
        ixx, iyy, izz = (float(v) for v in inertia_kgm2)
        if not (ixx > 0.0 and iyy > 0.0 and izz > 0.0):
            raise ValueError(f"inertia_kgm2 = {inertia_kgm2!r}: must be > 0")
        self.kind = kind
        self._roll, self._pitch, self._yaw = make_axes(kind, (gains_roll, gains_pitch, gains_yaw), derivative_cutoff_hz,
                                                       out_limit_rads2, drag, derivative_order)
        self.axes: tuple[AxisController, AxisController, AxisController] = (
            self._roll,
            self._pitch,
            self._yaw,
        )
        self._gyro = kind == "ftsmc"
        # (3d), corrected: coefficients of the products of the Euler rates
        self._z4 = (iyy - izz) / ixx
        self._z5 = (izz - ixx) / iyy
        self._z6 = (ixx - iyy) / izz
        # -zeta's coefficients for update(): `-z4 * q * r` is `((-z4) * q) * r`, and negating is exact
        self._nz = (-self._z4, -self._z5, -self._z6)
        # 'rate': the finite-time axes' s_dot differences the measured rate only (x_ddot_d of the setpoint given):
        # the setpoint's own rate, a 120 Hz staircase sampled at 200 Hz, is not differenced
        self._rate_sdot = sdot_source == "rate" and kind == "ftsmc"
        self._prev_rates: Vec3 | None = None

    def zeta(self, euler_rate_rads: Vec3) -> Vec3:
        """(zeta4, zeta5, zeta6) of (3d), corrected, [rad/s^2]."""
        p, q, r = euler_rate_rads
        return (self._z4 * q * r, self._z5 * p * r, self._z6 * p * q)

    def update(
        self, euler_rad: Vec3, euler_rate_rads: Vec3, sp: AttitudeSetpoint, dt: float
    ) -> tuple[float, float, float]:
        """(U2, U3, U4) [rad/s^2] from the measured ZYX Euler angles [rad] and their rates [rad/s]."""
        phi, theta, psi = euler_rad
        p, q, r = euler_rate_rads
        if self._gyro:
            n4, n5, n6 = self._nz
            f4 = n4 * q * r  # -zeta4 (18)
            f5 = n5 * p * r  # -zeta5
            f6 = n6 * p * q  # -zeta6
        else:
            f4 = f5 = f6 = 0.0
        mp = mq = mr = math.nan
        if self._rate_sdot:
            prev = self._prev_rates
            if prev is not None and dt > 0.0:
                mp, mq, mr = (p - prev[0]) / dt, (q - prev[1]) / dt, (r - prev[2]) / dt
            self._prev_rates = euler_rate_rads
        u2 = self._roll.update_error(sp.roll_rad - phi, sp.roll_rate_rads - p, p, sp.roll_accel_rads2, dt, f4, mp)
        u3 = self._pitch.update_error(sp.pitch_rad - theta, sp.pitch_rate_rads - q, q, sp.pitch_accel_rads2, dt, f5,
                                      mq)
        # rotation.wrap_pi written out (the same three operations): the yaw error in [-pi, pi)
        u4 = self._yaw.update_error((sp.yaw_rad - psi + _PI) % _TWO_PI - _PI, sp.yaw_rate_rads - r, r,
                                    sp.yaw_accel_rads2, dt, f6, mr)
        return (u2, u3, u4)

    def reset(self) -> None:
        self._prev_rates = None
        for ax in self.axes:
            ax.reset()

    def set_gains(self, axis_name: str, gains: AxisGains) -> None:
        """Swap the gains of 'roll', 'pitch' or 'yaw' in flight (bumpless in the integral term)."""
        names = ("roll", "pitch", "yaw")
        if axis_name not in names:
            raise ValueError(f"axis_name {axis_name!r}: expected one of {names}")
        check_gains(self.kind, gains)
        self.axes[names.index(axis_name)].set_gains(gains)  # type: ignore[arg-type]
