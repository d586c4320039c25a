"""Position loop (120 Hz): x, y, z axes -> virtual controls (6) -> thrust U1 (16), roll/pitch setpoints (17).

World frame NWU (z up), as in (2): u_z + g = cos(phi) cos(theta) U1. U1 is collective thrust per unit mass
[m/s^2], so the mass is not needed here (the allocation's Lambda of (3a) carries 1/m).
"""

from __future__ import annotations

import math

from flightstack.control.attitude import AxisController, AxisGains, check_gains, make_axes
from flightstack.messages import AttitudeSetpoint, PositionSetpoint, Vec3


#: Largest tilt-rate feed-forward the position loop hands the attitude loop (rad/s); above it (or NaN) the
#: feed-forward is dropped for that tick. The shaped setpoints stay far inside (missions.MIN_RAMP_S bounds their jerk
#: to 6.3 m/s^3, a tilt rate of ~0.6 rad/s; the Fig. 10 circle's is 0.45 rad/s); a 1 mm goto ramped in 0.045 s
#: before that bound gave ~100 m/s^3, ~10 rad/s.
FF_MAX_RATE_RADS = 3.0

#: Largest tilt-acceleration feed-forward (rad/s^2), dropped above it (or NaN) like the rate's. missions.MIN_RAMP_S
#: bounds the shaped snap to 79 m/s^4, a tilt acceleration of ~8 rad/s^2.
FF_MAX_ACCEL_RADS2 = 30.0

#: Where the finite-time position axes take s_dot from (control.position.sdot_source): 'difference' differences s
#: (the velocity estimate) and low-passes it; 'accel' writes s_dot = x_ddot_d - a_meas + a p'(eps) eps_dot with the
#: measured world acceleration, low-passed by the same filter.
SDOT_SOURCES = ("difference", "accel")

#: Below this [Hz] the accelerometer's s_dot takes its content from the difference (FilteredDerivative.set_trim):
#: an accelerometer bias b (the MPU-9250's zero-g offset, up to 60 mg uncalibrated) otherwise enters s_dot as -b, a
#: constant K_D b on u that the slow integral (K_I 0.1) hardly absorbs (x offset -21.5 mm at 15 s, -19.3 at 35 s).
#: Sweep (seed 1, high-CoM hover with a 0.2 m/s^2 bias, mean offset 15-20 s, x / z mm; windless pulse std; position
#: step): no trim -21.5 / -16.9, 6.31 us, 3.30 s; 0.1 Hz -14.7 / -11.4, 6.35 us, 3.18 s; 0.3 Hz -14.8 / -11.4,
#: 6.41 us, 3.23 s; 1 Hz -14.8 / -11.4, 6.65 us, 3.25 s; differencing -14.8 / -11.4 (the velocity observer's own
#: offset), 9.23 us, 3.29 s. The lowest is shipped: the offsets are the same, and it passes the least of the
#: differenced noise.
ACCEL_SDOT_TRIM_HZ = 0.1
NO_ACCEL: Vec3 = (math.nan, math.nan, math.nan)  # no measured acceleration: the differenced s_dot
_ZERO3: Vec3 = (0.0, 0.0, 0.0)


class PositionController:
    """Three decoupled axis controllers of one kind (6), then (16) (corrected) and (17).

        U1     = sqrt(u_x^2 + u_y^2 + (u_z + g)^2)                                (16), typo corrected
        phi_d  = asin((u_x sin psi_d - u_y cos psi_d) / U1)                       (17)
        theta_d = atan((u_x cos psi_d + u_y sin psi_d) / (u_z + g))               (17)

    with psi_d = sp.yaw_rad (x_6d, Remark 5). These invert (2): with R = Rz(psi) Ry(theta) Rx(phi), U1 R e_z
    equals (u_x, u_y, u_z + g) when no limit is active.

    Limits, in this order (altitude priority):
    1. each virtual control is clamped to +-accel_limit_mps2[i] by its axis controller;
    2. the vertical component u_z + g is floored at 0 (the rotors cannot pull down);
    3. tilt: the horizontal part (u_x, u_y) is scaled down so that atan(|u_h| / (u_z + g)) <= max_tilt_rad,
       keeping u_z + g;
    4. thrust: if |(u_x, u_y, u_z + g)| > u1_max the horizontal part is scaled down first (u_z + g kept,
       itself capped at u1_max); then U1 is floored at u1_min (direction kept).
    The angles come from the limited vector, so the attitude setpoint always reproduces its direction.

    Parameters
    ----------
    kind: 'ftsmc' (6), 'pid' (Fig. 3 / (24)) or 'asmc'.
    gains_x, gains_y, gains_z: gains matching `kind` (m).
    gravity_mps2: g [m/s^2].
    drag: (K1, K2, K3) of (2) [1/s].
    max_tilt_rad: tilt limit of the thrust vector, in (0, pi/2) [rad].
    u1_min_mps2, u1_max_mps2: limits of U1 [m/s^2] (e.g. n F_min / m, n F_max / m).
    accel_limit_mps2: (x, y, z) limits of the virtual controls u_x, u_y, u_z [m/s^2].
    derivative_cutoff_hz: cutoff of the filtered s_dot (or de_r/dt) [Hz]; derivative_order: its order (1 or 2).
    sdot_source: 'difference' or 'accel' (SDOT_SOURCES; the finite-time law only).

    Attributes after update(): u_virtual (u_x, u_y, u_z) as computed by (6) [m/s^2], tilt_limited and
    thrust_limited (bool), u1_mps2.

    The attitude setpoint carries the rate and the acceleration of (17) along the setpoint's shaping (from its jerk
    and snap, `_attitude_derivatives`) for the laws with the feed-forward x_ddot_d of (6), while no limit is active:
    the attitude loop then feeds them as the x_dot_d and x_ddot_d of (18) (a circle's tilt turns at the circle's
    rate) instead of finding them by differencing a setpoint it samples as a 120 Hz staircase. Each is dropped above
    FF_MAX_RATE_RADS / FF_MAX_ACCEL_RADS2 or when not finite. Circle (Fig. 10), seed 1, turns 2-3: 0.083 m with
    neither, 0.029 m with the rate, 0.022 m with both.

    s_dot of the finite-time axes: `sdot_source` 'accel' takes it from the measured world acceleration given to
    update() (FtsmcAxis.update_error's x_ddot), with its content below ACCEL_SDOT_TRIM_HZ from the difference;
    'difference' (or a tick without a measurement) differences s.
    """

    __slots__ = (
        "kind",
        "axes",
        "_x",
        "_y",
        "_z",
        "_g",
        "_tan_tilt",
        "_u1_min",
        "_u1_max",
        "u_virtual",
        "tilt_limited",
        "thrust_limited",
        "u1_mps2",
        "_shaped",
        "_accel_sdot",
    )

    def __init__(
        self,
        kind: str,
        gains_x: AxisGains,
        gains_y: AxisGains,
        gains_z: AxisGains,
        gravity_mps2: float,
        drag: Vec3,
        max_tilt_rad: float,
        u1_min_mps2: float,
        u1_max_mps2: float,
        accel_limit_mps2: Vec3,
        derivative_cutoff_hz: float,
        derivative_order: int = 1,
        sdot_source: str = "difference",
    ) -> None:
        if not (gravity_mps2 > 0.0):
            raise ValueError("gravity_mps2 must be > 0")
        if not (0.0 < max_tilt_rad < 0.5 * math.pi):
            raise ValueError(f"max_tilt_rad = {max_tilt_rad!r}: must be in (0, pi/2)")
        if not (0.0 <= u1_min_mps2 < u1_max_mps2):
            raise ValueError("need 0 <= u1_min_mps2 < u1_max_mps2")
        if sdot_source not in SDOT_SOURCES:
            raise ValueError(f"sdot_source = {sdot_source!r}: expected one of {SDOT_SOURCES}")
        if not (u1_max_mps2 > gravity_mps2):
            raise ValueError("u1_max_mps2 must exceed gravity_mps2 (or the vehicle cannot hover)")
        self.kind = kind
        self._x, self._y, self._z = make_axes(kind, (gains_x, gains_y, gains_z), derivative_cutoff_hz,
                                              accel_limit_mps2, drag, derivative_order)
        self.axes: tuple[AxisController, AxisController, AxisController] = (self._x, self._y, self._z)
        self._g = float(gravity_mps2)
        self._tan_tilt = math.tan(max_tilt_rad)
        self._u1_min = float(u1_min_mps2)
        self._u1_max = float(u1_max_mps2)
        self.u_virtual: Vec3 = (0.0, 0.0, 0.0)
        self.tilt_limited = False
        self.thrust_limited = False
        self.u1_mps2 = self._g
        # The laws with the feed-forward x_ddot_d of (6) (finite-time, ASMC) carry the setpoint's shaping into the
        # attitude setpoint's rate and acceleration; the P-PID of (24) has no x_ddot_d, so its tilt does not follow
        # the shaping and gets none.
        self._shaped = kind != "pid"
        # The finite-time law's s_dot from the measured acceleration (update's accel_mps2) instead of differencing
        # the velocity estimate; the other laws have no s_dot term of their own and ignore it.
        self._accel_sdot = sdot_source == "accel" and kind == "ftsmc"
        if self._accel_sdot:
            for ax in self.axes:
                ax.set_derivative_trim(ACCEL_SDOT_TRIM_HZ)

    def update(
        self, position_m: Vec3, velocity_mps: Vec3, sp: PositionSetpoint, dt: float, t_s: float,
        accel_mps2: Vec3 = NO_ACCEL,
    ) -> AttitudeSetpoint:
        """Attitude setpoint (roll_d, pitch_d, yaw_d = sp.yaw_rad, U1) from position/velocity (world NWU).

        accel_mps2: the measured world acceleration (NWU, m/s^2: the accelerometer's specific force rotated by the
        attitude estimate, less gravity; estimate/stage.py `accel_world_mps2`), NaN where there is none (the IMU
        not trusted). With sdot_source 'accel' the finite-time axes take s_dot from it; a NaN component falls back
        to the differenced s_dot for that tick."""
        # (6) per axis, x_ddot_d = sp.accel_mps2 (the per-axis reads written out: this runs 120 times a second)
        px, py, pz = position_m
        vx, vy, vz = velocity_mps
        rx, ry, rz = sp.position_m
        wx, wy, wz = sp.velocity_mps
        ax, ay, az = sp.accel_mps2
        mx, my, mz = accel_mps2 if self._accel_sdot else NO_ACCEL
        ux = self._x.update_error(rx - px, wx - vx, vx, ax, dt, 0.0, mx)
        uy = self._y.update_error(ry - py, wy - vy, vy, ay, dt, 0.0, my)
        uz = self._z.update_error(rz - pz, wz - vz, vz, az, dt, 0.0, mz)
        self.u_virtual = (ux, uy, uz)
        tz = uz + self._g  # = cos(phi) cos(theta) U1 by (2)
        if tz < 0.0:
            tz = 0.0
        # `_limit` only when a limit is active: its tests, made here first, are the same floats
        h2 = ux * ux + uy * uy
        h_max = tz * self._tan_tilt
        n2 = h2 + tz * tz
        u1_max = self._u1_max
        if h2 > h_max * h_max or n2 > u1_max * u1_max:
            ux, uy, tz, n, tilt_limited, thrust_limited = self._limit(ux, uy, tz)
        else:
            n = math.sqrt(n2)  # (16), corrected
            tilt_limited = thrust_limited = False
        psi = sp.yaw_rad
        sn, cs = math.sin(psi), math.cos(psi)
        roll, pitch = _tilt_angles(ux, uy, tz, n, sn, cs)
        u1 = n
        if u1 < self._u1_min:
            u1 = self._u1_min
            thrust_limited = True
        self.tilt_limited = tilt_limited
        self.thrust_limited = thrust_limited
        self.u1_mps2 = u1
        jerk, snap = sp.jerk_mps3, sp.snap_mps4
        # the feed-forward of the shaping: none without jerk and snap (a hold), where it would be 0
        if self._shaped and not (tilt_limited or thrust_limited) and n > 0.0 and (jerk != _ZERO3 or snap != _ZERO3):
            # SAFETY: a rate or an acceleration beyond what any shaped setpoint gives (or not finite) is dropped,
            # not flown: the attitude loop adds it (times its gain, for the rate) to the torque as it is. The
            # acceleration (from the snap) was once not fed at all: before every ramp lasted MIN_RAMP_S, a ground
            # station flooding HOLD <-> RTL restarted a ramp every tick and the snap steps at each ramp start, fed,
            # pushed the vehicle 0.95 m off its hold (tests/test_mavlink_attacks_sitl.py).
            rr, pr, ra, pa = self._attitude_derivatives(ux, uy, tz, n, roll, sn, cs, jerk, snap)
            if not (abs(rr) <= FF_MAX_RATE_RADS and abs(pr) <= FF_MAX_RATE_RADS):
                return AttitudeSetpoint(t_s, roll, pitch, psi, u1)
            if not (abs(ra) <= FF_MAX_ACCEL_RADS2 and abs(pa) <= FF_MAX_ACCEL_RADS2):
                return AttitudeSetpoint(t_s, roll, pitch, psi, u1, rr, pr)
            return AttitudeSetpoint(t_s, roll, pitch, psi, u1, rr, pr, 0.0, ra, pa)
        return AttitudeSetpoint(t_s, roll, pitch, psi, u1)

    def _limit(self, ux: float, uy: float, tz: float) -> tuple[float, float, float, float, bool, bool]:
        """The tilt limit, then the thrust limit, both keeping the vertical part tz first (altitude priority) [m/s^2]:
        (ux, uy, tz, n = |(ux, uy, tz)| (16), tilt_limited, thrust_limited)."""
        h2 = ux * ux + uy * uy
        h_max = tz * self._tan_tilt
        tilt_limited = h2 > h_max * h_max
        if tilt_limited:
            k = h_max / math.sqrt(h2)
            ux *= k
            uy *= k
            h2 = h_max * h_max
        n2 = h2 + tz * tz
        u1_max = self._u1_max
        thrust_limited = n2 > u1_max * u1_max
        if thrust_limited:
            if tz >= u1_max:
                tz = u1_max
                ux = uy = 0.0
            else:
                k = math.sqrt((u1_max * u1_max - tz * tz) / h2)
                ux *= k
                uy *= k
            n = u1_max
        else:
            n = math.sqrt(n2)  # (16), corrected
        return ux, uy, tz, n, tilt_limited, thrust_limited

    @staticmethod
    def _attitude_derivatives(ux: float, uy: float, tz: float, n: float, roll: float, sn: float, cs: float,
                              jerk: Vec3, snap: Vec3) -> tuple[float, float, float, float]:
        """(roll_rate, pitch_rate, roll_accel, pitch_accel) of (17) [rad/s, rad/s^2] along the setpoint's shaping
        (jerk [m/s^3], snap [m/s^4], world NWU) at yaw psi (sn = sin psi, cs = cos psi): the virtual controls move
        with the feed-forward x_ddot_d of (6), so their derivatives are taken as the setpoint's jerk and snap (the
        feedback part's are unknown, and differencing it would pass the measurement noise); yaw held.
        pitch = atan2(X, Z), roll = asin(Y / n) with X = ux cos psi + uy sin psi, Y = ux sin psi - uy cos psi,
        Z = uz + g, n = |(X, Y, Z)|, differentiated twice. Unbounded: `update` drops what exceeds FF_MAX_*."""
        jx, jy, jz = jerk
        kx, ky, kz = snap
        if not (jx or jy or jz or kx or ky or kz):
            return (0.0, 0.0, 0.0, 0.0)
        x, y, z = ux * cs + uy * sn, ux * sn - uy * cs, tz
        xd, yd, zd = jx * cs + jy * sn, jx * sn - jy * cs, jz
        xdd, ydd, zdd = kx * cs + ky * sn, kx * sn - ky * cs, kz
        # pitch = atan2(x, z): rate N / D, acceleration (N' D - N D') / D^2
        d = x * x + z * z
        num = xd * z - x * zd
        pitch_rate = num / d
        pitch_acc = ((xdd * z - x * zdd) * d - num * 2.0 * (x * xd + z * zd)) / (d * d)
        # roll = asin(q), q = y / n
        nd = (x * xd + y * yd + z * zd) / n
        ndd = (xd * xd + yd * yd + zd * zd + x * xdd + y * ydd + z * zdd - nd * nd) / n
        q = y / n
        qd = (yd - q * nd) / n
        qdd = (ydd - 2.0 * qd * nd - q * ndd) / n
        c = math.cos(roll)
        roll_rate = qd / c
        roll_acc = qdd / c + roll_rate * roll_rate * math.tan(roll)
        return (roll_rate, pitch_rate, roll_acc, pitch_acc)

    def set_max_tilt(self, max_tilt_rad: float) -> None:
        """Change the tilt limit of (17) (a degraded failsafe landing flies gentler than normal flight)."""
        if not (0.0 < max_tilt_rad < 0.5 * math.pi):
            raise ValueError(f"max_tilt_rad = {max_tilt_rad!r}: must be in (0, pi/2)")
        self._tan_tilt = math.tan(max_tilt_rad)

    def reset(self) -> None:
        for ax in self.axes:
            ax.reset()

    def set_gains(self, axis_name: str, gains: AxisGains) -> None:
        """Swap the gains of 'x', 'y' or 'z' in flight (bumpless in the integral term)."""
        names = ("x", "y", "z")
        if axis_name not in names:
            raise ValueError(f"axis_name {axis_name!r}: expected one of {names}")
        check_gains(self.kind, gains)
        self.axes[names.index(axis_name)].set_gains(gains)  # type: ignore[arg-type]


def _tilt_angles(ux: float, uy: float, tz: float, n: float, sp_: float, cp_: float) -> tuple[float, float]:
    """(roll_d, pitch_d) of (17) [rad] from the limited virtual controls at yaw psi (sp_ = sin psi, cp_ = cos psi);
    level when n = 0."""
    if not n > 0.0:
        return 0.0, 0.0
    sr = (ux * sp_ - uy * cp_) / n
    if sr > 1.0:
        sr = 1.0
    elif sr < -1.0:
        sr = -1.0
    roll = math.asin(sr)  # (17)
    pitch = math.atan2(ux * cp_ + uy * sp_, tz)  # (17); tz >= 0 so atan2 = atan
    return roll, pitch
