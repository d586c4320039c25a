"""Setpoint sources: a mission is a list of phases that turn time and the vehicle's state into a position setpoint
and an arming request. Built-in missions: demo, hover, step, circle; or a YAML file with a list of phases:

    mission:
      - takeoff: {altitude_m: 1.0, speed_mps: 0.5}
      - hold: {duration_s: 3}
      - goto: {position_m: [0.5, 0.0, 1.0], speed_mps: 0.5}      # a waypoint (world NWU, m)
      - circle: {radius_m: 0.5, frequency_hz: 0.33, turns: 2}   # starts at +x of its centre
      - land: {speed_mps: 0.4}

The vehicle must be ready (pose fresh, IMU and estimator up) before the mission arms it; a mission ends with the
vehicle landed and disarmed. The phase kinds and their arguments: `PHASE_DOC` (takeoff, hold, goto, step, circle,
land, attitude, roll-sine; the README's "Mission files" table). `load_mission` reports every problem of a file at
once (file, phase, key) and, given the configuration, refuses a mission that leaves the geofence or asks more
acceleration than the position loop may give (`mission_limit_problems`), before anything flies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from flightstack.messages import PositionSetpoint, Vec3


class VehicleView(Protocol):
    """What a mission may read of the vehicle (the stack's own estimates, never the simulator's truth)."""

    @property
    def position_m(self) -> Vec3: ...

    @property
    def velocity_mps(self) -> Vec3: ...

    @property
    def yaw_rad(self) -> float: ...

    @property
    def ready(self) -> bool: ...

    @property
    def armed(self) -> bool: ...


class MissionError(ValueError):
    """A mission that cannot be flown. `problems`: one line each (file, phase, key); the message lists them all."""

    def __init__(self, problem: str | list[str]):
        self.problems = [problem] if isinstance(problem, str) else list(problem)
        text = self.problems[0] if len(self.problems) == 1 else (
            f"{len(self.problems)} problems in the mission:\n  " + "\n  ".join(self.problems))
        super().__init__(text)


#: Acceleration limit of the shaped setpoints (take-off, goto, land, the circle's spin-up and spin-down) [m/s^2].
#: ASSUMPTION, gentle (PX4's MPC_ACC_UP_MAX defaults to 4): a phase that starts or stops at full speed steps the
#: velocity setpoint, and the position loop answers a velocity step with a step of tilt or thrust (the demo's roll
#: setpoint jumped by 32.8 deg in one tick at the goto and the circle, U1 dipped to 3.8 m/s^2 at the end of the
#: take-off); a ramp at this acceleration keeps the attitude setpoints continuous.
SHAPE_ACCEL_MPS2 = 0.5


#: Shortest velocity ramp of a shaped move (s). A short move's triangle profile ramps in sqrt(distance / accel),
#: and its jerk and snap (2 pi a / T, 4 pi^2 a / T^2 at ramp time T, which the position loop feeds to the attitude
#: loop as the tilt's rate and acceleration) grow without bound as the distance shrinks: a 1 mm goto (a HOLD <-> RTL
#: flood next to home) gave 10^4 m/s^4 and tipped the vehicle over. Below this ramp time the move is slowed instead:
#: at SHAPE_ACCEL_MPS2 the jerk stays under 6.3 m/s^3 and the snap under 79 m/s^4 (a tilt acceleration of ~8 rad/s^2).
MIN_RAMP_S = 0.5


def _ramp_time(distance: float, speed: float, accel: float) -> tuple[float, float]:
    """(ramp time [s], top speed) of a rest-to-rest move: speed / accel at most `accel`, a triangle when the distance
    is short, and never shorter than MIN_RAMP_S (a shorter move flies slower)."""
    t_acc = speed / accel
    if distance < speed * t_acc:  # triangle: the top speed is never reached
        t_acc = math.sqrt(distance / accel)
        speed = accel * t_acc
    if t_acc < MIN_RAMP_S:
        t_acc = MIN_RAMP_S
        speed = min(speed, distance / MIN_RAMP_S)
    return t_acc, speed


def trapezoid(distance: float, speed: float, accel: float, t: float) -> tuple[float, float, float]:
    """(s, s_dot, s_ddot) at time t [s] of a rest-to-rest move over `distance` (>= 0, math.inf: no stop) at most
    `speed` (> 0): accelerate, cruise, decelerate (a triangle when the distance is short). The units are the
    caller's (m, m/s, m/s^2; or rad, rad/s, rad/s^2). Its duration is `trapezoid_duration`.

    The velocity ramps take speed / accel each, as a trapezoid of acceleration `accel` would, but the acceleration
    is a raised cosine, accel (1 - cos(2 pi t / T)), so it is continuous: the position loop turns the acceleration
    feed-forward into tilt (atan(a / g)), and a step of 1 m/s^2 was a 5.8 deg step of the attitude setpoint."""
    if t <= 0.0 or not distance > 0.0:  # not started, or nowhere to go (a goto to where the vehicle is)
        return (0.0, 0.0, 0.0)
    t_acc, speed = _ramp_time(distance, speed, accel)
    t_cruise_end = distance / speed if math.isfinite(distance) else math.inf  # start of the deceleration
    if t < t_acc:
        return _ramp(speed, t_acc, t)
    if t < t_cruise_end:
        return (speed * (t - 0.5 * t_acc), speed, 0.0)
    left = t_cruise_end + t_acc - t
    if left <= 0.0:
        return (distance, 0.0, 0.0)
    s, v, a = _ramp(speed, t_acc, left)
    return (distance - s, v, -a)


def _ramp(speed: float, period: float, t: float) -> tuple[float, float, float]:
    """(s, v, a) at 0 <= t <= period of the raised-cosine ramp from rest to `speed` in `period`."""
    k = 2.0 * math.pi / period
    c, sn = math.cos(k * t), math.sin(k * t)
    return (speed * (0.5 * t * t / period + (c - 1.0) / (k * k * period)), speed * (t / period - sn / (k * period)),
            speed / period * (1.0 - c))


def trapezoid_jerk_snap(distance: float, speed: float, accel: float, t: float) -> tuple[float, float]:
    """(jerk, snap) at time t of the `trapezoid` move: the first and second derivatives of its raised-cosine
    acceleration, accel (1 - cos(k t)) -> accel k sin(k t), accel k^2 cos(k t) with k = 2 pi / ramp time (0 while
    cruising or at rest). The position loop turns them into the attitude setpoint's rate and acceleration."""
    if t <= 0.0 or not distance > 0.0:
        return (0.0, 0.0)
    t_acc, speed = _ramp_time(distance, speed, accel)
    t_cruise_end = distance / speed if math.isfinite(distance) else math.inf
    if t < t_acc:
        return _ramp_jerk_snap(speed, t_acc, t)
    if t < t_cruise_end:
        return (0.0, 0.0)
    left = t_cruise_end + t_acc - t
    if left <= 0.0:
        return (0.0, 0.0)
    j, s = _ramp_jerk_snap(speed, t_acc, left)
    return (j, -s)  # a(t) = -a_ramp(left), left' = -1


def _ramp_jerk_snap(speed: float, period: float, t: float) -> tuple[float, float]:
    """(jerk, snap) at 0 <= t <= period of `_ramp`."""
    k = 2.0 * math.pi / period
    a = speed / period
    return (a * k * math.sin(k * t), a * k * k * math.cos(k * t))


def trapezoid_duration(distance: float, speed: float, accel: float) -> float:
    """How long `trapezoid` takes [s] to cover `distance`."""
    if not distance > 0.0:
        return 0.0
    t_acc = speed / accel
    if distance < speed * t_acc:
        t_tri = math.sqrt(distance / accel)
        if t_tri >= MIN_RAMP_S:
            return 2.0 * t_tri
    elif t_acc >= MIN_RAMP_S:
        return distance / speed + t_acc
    t_acc, speed = _ramp_time(distance, speed, accel)  # a move slowed to MIN_RAMP_S
    return distance / speed + t_acc


_AT_REST = (0.0, 0.0, 0.0, 0.0, 0.0)


class ShapedMove:
    """One `trapezoid` move with its ramp derived once (at a phase's start), for the position tick.

    `at(t)` is `trapezoid(distance, speed, accel, t) + trapezoid_jerk_snap(distance, speed, accel, t)`, bit for bit:
    (s, s_dot, s_ddot, jerk, snap) at time t [s] since the move began, in the caller's units (m or rad). The two
    functions re-derive the ramp (`_ramp_time`, a sqrt on a short move), the cruise end and the raised cosine's
    k = 2 pi / T on every call and evaluate the cosine and sine twice; here the constants are kept and each
    product is formed in the same order as there (k * k * T is (k * k) * T, a * k * k is (a * k) * k), so the
    floats are the same and the flights do not change (tests/test_setpoint_speed.py compares them)."""

    __slots__ = ("distance", "moving", "speed", "t_acc", "t_cruise_end", "k", "k_period", "kk_period",
                 "speed_per_t", "ak", "akk")

    def __init__(self, distance: float, speed: float, accel: float) -> None:
        self.distance = distance
        self.moving = distance > 0.0  # False: nowhere to go (NaN included), at rest throughout
        t_acc, top = _ramp_time(distance, speed, accel) if self.moving else (1.0, 1.0)  # unused when at rest
        self.speed, self.t_acc = top, t_acc
        # the start of the deceleration [s]
        self.t_cruise_end = distance / top if self.moving and math.isfinite(distance) else math.inf
        k = 2.0 * math.pi / t_acc
        a = top / t_acc
        self.k, self.k_period, self.kk_period = k, k * t_acc, k * k * t_acc
        self.speed_per_t, self.ak, self.akk = a, a * k, a * k * k

    def at(self, t: float) -> tuple[float, float, float, float, float]:
        """(s, s_dot, s_ddot, jerk, snap) at time t [s] (see the class docstring)."""
        if t <= 0.0 or not self.moving:
            return _AT_REST
        t_acc = self.t_acc
        speed = self.speed
        if t < t_acc:
            kt = self.k * t  # `_ramp(t)` written out (the same floats): most ticks of a move are on a ramp
            c, sn = math.cos(kt), math.sin(kt)
            return (speed * (0.5 * t * t / t_acc + (c - 1.0) / self.kk_period),
                    speed * (t / t_acc - sn / self.k_period), self.speed_per_t * (1.0 - c), self.ak * sn,
                    self.akk * c)
        if t < self.t_cruise_end:
            return (speed * (t - 0.5 * t_acc), speed, 0.0, 0.0, 0.0)
        left = self.t_cruise_end + t_acc - t
        if left <= 0.0:
            return (self.distance, 0.0, 0.0, 0.0, 0.0)
        s, v, a, j, sn = self._ramp(left)
        return (self.distance - s, v, -a, j, -sn)  # a(t) = -a_ramp(left), left' = -1

    def _ramp(self, t: float) -> tuple[float, float, float, float, float]:
        """`_ramp` and `_ramp_jerk_snap` at 0 <= t <= T in one, with one cosine and one sine."""
        speed, period = self.speed, self.t_acc
        kt = self.k * t
        c, sn = math.cos(kt), math.sin(kt)
        return (speed * (0.5 * t * t / period + (c - 1.0) / self.kk_period), speed * (t / period - sn / self.k_period),
                self.speed_per_t * (1.0 - c), self.ak * sn, self.akk * c)


@dataclass
class Phase:
    """Base phase; `start` is called once when the phase begins."""

    name: str = "phase"

    def start(self, t_s: float, view: VehicleView, last: PositionSetpoint) -> None:
        self.t0 = t_s
        # Hold where the previous phase ended, at rest: its velocity and acceleration feed-forward must not
        # carry over (a take-off ramp's climb rate would otherwise be held forever).
        self.origin = PositionSetpoint(last.position_m, yaw_rad=last.yaw_rad)

    def setpoint(self, t_s: float, view: VehicleView) -> PositionSetpoint:
        return self.origin

    def done(self, t_s: float, view: VehicleView) -> bool:
        return True


class WaitReady(Phase):
    """Disarmed on the ground until the stack is ready, and at least `min_s`."""

    def __init__(self, min_s: float = 1.0):
        super().__init__("preflight")
        self.min_s = min_s

    def start(self, t_s, view, last):
        super().start(t_s, view, last)

    def setpoint(self, t_s, view):
        return PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)

    def done(self, t_s, view):
        return view.ready and t_s - self.t0 >= self.min_s


class Takeoff(Phase):
    def __init__(self, altitude_m: float = 1.0, speed_mps: float = 0.5):
        super().__init__("takeoff")
        if not (0.1 <= altitude_m <= 20.0 and 0.05 <= speed_mps <= 3.0):
            raise MissionError(f"takeoff: altitude_m in [0.1, 20] and speed_mps in [0.05, 3], "
                               f"found {altitude_m}, {speed_mps}")
        self.altitude_m, self.speed = altitude_m, speed_mps

    def start(self, t_s, view, last):
        super().start(t_s, view, last)
        x, y, z = view.position_m
        self.xy = (x, y)
        self.z0 = z
        self.yaw = view.yaw_rad
        dist = max(0.0, self.altitude_m - self.z0)
        self.move = ShapedMove(dist, self.speed, SHAPE_ACCEL_MPS2)  # the ramp, derived once per start
        self.duration = trapezoid_duration(dist, self.speed, SHAPE_ACCEL_MPS2)

    def setpoint(self, t_s, view):
        h, vz, az, jz, sz = self.move.at(t_s - self.t0)
        # positional arguments (position, velocity, accel, yaw, jerk, snap): a keyword call costs more per tick
        return PositionSetpoint((self.xy[0], self.xy[1], self.z0 + h), (0.0, 0.0, vz), (0.0, 0.0, az), self.yaw,
                                (0.0, 0.0, jz), (0.0, 0.0, sz))

    def done(self, t_s, view):
        return t_s - self.t0 >= self.duration and abs(view.position_m[2] - self.altitude_m) < 0.1


class Hold(Phase):
    def __init__(self, duration_s: float):
        super().__init__("hold")
        self.duration_s = duration_s

    def done(self, t_s, view):
        return t_s - self.t0 >= self.duration_s


class GoTo(Phase):
    """Straight line to a waypoint at a constant speed, then settle until within `tolerance_m`."""

    def __init__(self, position_m: Vec3, speed_mps: float = 0.5, tolerance_m: float = 0.1, yaw_rad: float | None = None):
        super().__init__("goto")
        if len(position_m) != 3 or not all(math.isfinite(v) for v in position_m):
            raise MissionError(f"goto: position_m must be 3 finite numbers, found {position_m!r}")
        self.target = tuple(float(v) for v in position_m)
        self.speed, self.tol, self.yaw = speed_mps, tolerance_m, yaw_rad

    def start(self, t_s, view, last):
        super().start(t_s, view, last)
        self.p0 = last.position_m
        d = [b - a for a, b in zip(self.p0, self.target)]
        self.dist = math.sqrt(sum(c * c for c in d))
        self.dir = tuple(c / self.dist for c in d) if self.dist > 1e-9 else (0.0, 0.0, 0.0)
        self.duration = trapezoid_duration(self.dist, self.speed, SHAPE_ACCEL_MPS2)
        self.move = ShapedMove(self.dist, self.speed, SHAPE_ACCEL_MPS2)  # the ramp, derived once per start
        self.yaw_sp = last.yaw_rad if self.yaw is None else self.yaw

    def setpoint(self, t_s, view):
        s, v, a, j, sn = self.move.at(t_s - self.t0)
        # the line's point and derivatives written out: five tuples from generators cost ~3 µs a tick
        px, py, pz = self.p0
        dx, dy, dz = self.dir
        return PositionSetpoint((px + dx * s, py + dy * s, pz + dz * s), (dx * v, dy * v, dz * v),
                                (dx * a, dy * a, dz * a), self.yaw_sp, (dx * j, dy * j, dz * j),
                                (dx * sn, dy * sn, dz * sn))

    def done(self, t_s, view):
        if t_s - self.t0 < self.duration:
            return False
        err = math.dist(view.position_m, self.target)
        return err < self.tol or t_s - self.t0 > self.duration + 5.0


class Step(Phase):
    """An instantaneous setpoint step (the paper's position-step experiment), held for `duration_s`."""

    def __init__(self, offset_m: Vec3, duration_s: float):
        super().__init__("step")
        self.offset, self.duration_s = tuple(offset_m), duration_s

    def start(self, t_s, view, last):
        super().start(t_s, view, last)
        self.sp = PositionSetpoint(tuple(a + b for a, b in zip(last.position_m, self.offset)), yaw_rad=last.yaw_rad)

    def setpoint(self, t_s, view):
        return self.sp

    def done(self, t_s, view):
        return t_s - self.t0 >= self.duration_s


class Circle(Phase):
    """x = cx + r cos(wt), y = cy + r sin(wt) with velocity and acceleration feed-forward; starts at +x."""

    def __init__(self, radius_m: float = 0.5, frequency_hz: float = 0.33, turns: float = 2.0,
                 center_m: Vec3 | None = None):
        super().__init__("circle")
        if not (0.0 < radius_m <= 10.0 and 0.0 < frequency_hz <= 2.0 and turns > 0):
            raise MissionError(f"circle: radius_m in (0, 10], frequency_hz in (0, 2], turns > 0; found "
                               f"{radius_m}, {frequency_hz}, {turns}")
        self.r, self.f, self.turns, self.center = radius_m, frequency_hz, turns, center_m

    def start(self, t_s, view, last):
        super().start(t_s, view, last)
        x, y, z = last.position_m
        self.c = self.center if self.center is not None else (x - self.r, y, z)
        self.w = 2.0 * math.pi * self.f
        self.yaw = last.yaw_rad
        # The angle on the circle [rad] and its derivatives: spun up and down at SHAPE_ACCEL_MPS2 along the
        # circle, so the setpoint starts and ends at rest (the turns at full speed are turns / f long).
        self.move = ShapedMove(2.0 * math.pi * self.turns, self.w, SHAPE_ACCEL_MPS2 / self.r)
        self.duration = self.duration_s

    def setpoint(self, t_s, view):
        th, w, dw, ddw, dddw = self.move.at(t_s - self.t0)
        r = self.r
        c, s = math.cos(th), math.sin(th)
        v = (-r * w * s, r * w * c, 0.0)
        # with e1 = (cos, sin), e2 = (-sin, cos): a = r dw e2 - r w^2 e1 (tangential plus centripetal), and
        # j = r (ddw - w^3) e2 - 3 r w dw e1, snap = r (dddw - 6 w^2 dw) e2 - r (4 w ddw + 3 dw^2 - w^4) e1
        a = (-r * dw * s - r * w * w * c, r * dw * c - r * w * w * s, 0.0)
        j2, j1 = r * (ddw - w ** 3), -3.0 * r * w * dw
        s2, s1 = r * (dddw - 6.0 * w * w * dw), -r * (4.0 * w * ddw + 3.0 * dw * dw - w ** 4)
        jerk = (j1 * c - j2 * s, j1 * s + j2 * c, 0.0)
        snap = (s1 * c - s2 * s, s1 * s + s2 * c, 0.0)
        cx, cy, cz = self.c
        return PositionSetpoint((cx + r * c, cy + r * s, cz), v, a, self.yaw, jerk, snap)

    @property
    def duration_s(self) -> float:
        """The circle's duration [s]: turns / f at full speed plus the spin-up and spin-down (r w / a)."""
        return trapezoid_duration(2.0 * math.pi * self.turns, 2.0 * math.pi * self.f, SHAPE_ACCEL_MPS2 / self.r)

    def done(self, t_s, view):
        return t_s - self.t0 >= self.duration


class Land(Phase):
    """Descend at `speed_mps` below the ground until touchdown is seen for `settle_s`; then the mission disarms."""

    def __init__(self, speed_mps: float = 0.4, settle_s: float = 0.5):
        super().__init__("land")
        self.speed, self.settle_s = speed_mps, settle_s

    def start(self, t_s, view, last):
        super().start(t_s, view, last)
        self.p0 = last.position_m
        self.yaw = last.yaw_rad
        self.quiet_since: float | None = None
        # down to 0.5 m below the start's ground level (the ground stops the vehicle first), from rest; from
        # below that, nowhere to go (a distance <= 0 stays at rest)
        self.move = ShapedMove(self.p0[2] + 0.5 if self.p0[2] > -0.5 else 0.0, self.speed, SHAPE_ACCEL_MPS2)

    def setpoint(self, t_s, view):
        d, v, a, j, sn = self.move.at(t_s - self.t0)
        x, y, z = self.p0
        return PositionSetpoint((x, y, z - d), (0.0, 0.0, -v), (0.0, 0.0, -a), self.yaw, (0.0, 0.0, -j),
                                (0.0, 0.0, -sn))

    def done(self, t_s, view):
        touching = view.position_m[2] < 0.05 and abs(view.velocity_mps[2]) < 0.15
        if not touching:
            self.quiet_since = None
            return False
        if self.quiet_since is None:
            self.quiet_since = t_s
        return t_s - self.quiet_since >= self.settle_s


class AttitudeStep(Phase):
    """Attitude experiment in flight (the paper's Fig. 7 / Table 3 attitude regulation): hold the attitude
    (roll_deg, pitch_deg) for `lead_s`, then command level and hold for `duration_s`. The position loop keeps only
    the altitude meanwhile; horizontally the vehicle drifts, as on the paper's attitude test."""

    def __init__(self, roll_deg: float = -30.0, pitch_deg: float = 0.0, lead_s: float = 1.5, duration_s: float = 4.0):
        super().__init__("attitude")
        if not (abs(roll_deg) <= 45.0 and abs(pitch_deg) <= 45.0):
            raise MissionError(f"attitude: |roll_deg|, |pitch_deg| <= 45, found {roll_deg}, {pitch_deg}")
        self.r0, self.p0 = math.radians(roll_deg), math.radians(pitch_deg)
        self.lead_s, self.duration_s = lead_s, duration_s

    def start(self, t_s, view, last):
        super().start(t_s, view, last)
        self.alt = last.position_m[2]
        self.yaw = last.yaw_rad

    @property
    def step_time_s(self) -> float:
        return self.t0 + self.lead_s

    def setpoint(self, t_s, view):
        x, y, _ = view.position_m
        vx, vy, _ = view.velocity_mps
        return PositionSetpoint((x, y, self.alt), (vx, vy, 0.0), yaw_rad=self.yaw)

    def attitude(self, t_s: float) -> tuple[float, ...]:
        """(roll, pitch, roll_rate, pitch_rate) setpoint [rad, rad/s] (a step: its derivatives are 0)."""
        if t_s < self.step_time_s:
            return (self.r0, self.p0, 0.0, 0.0)
        return (0.0, 0.0, 0.0, 0.0)

    def done(self, t_s, view):
        return t_s - self.t0 >= self.lead_s + self.duration_s


class AttitudeSine(AttitudeStep):
    """Roll tracking of a sinusoid (the paper's Fig. 8: 2 Hz), pitch and yaw held at zero."""

    def __init__(self, amplitude_deg: float = 10.0, frequency_hz: float = 2.0, duration_s: float = 5.0):
        super().__init__(0.0, 0.0, lead_s=0.0, duration_s=duration_s)
        self.name = "roll-sine"
        if not (0.0 < amplitude_deg <= 30.0 and 0.0 < frequency_hz <= 5.0):
            raise MissionError(f"roll-sine: amplitude_deg in (0, 30], frequency_hz in (0, 5]; found "
                               f"{amplitude_deg}, {frequency_hz}")
        self.amp, self.w = math.radians(amplitude_deg), 2.0 * math.pi * frequency_hz

    def attitude(self, t_s: float) -> tuple[float, ...]:
        """(roll, pitch, roll_rate, pitch_rate, U1 = NaN (the altitude is held), roll_accel, pitch_accel)
        [rad, rad/s, rad/s^2]: A sin(wt) and its two derivatives, analytically (the x_ddot_d of (18); for the
        10 deg, 2 Hz sine its amplitude is A w^2 = 27.6 rad/s^2)."""
        tau = t_s - self.t0
        a, w = self.amp, self.w
        s, c = math.sin(w * tau), math.cos(w * tau)
        return (a * s, 0.0, a * w * c, 0.0, math.nan, -a * w * w * s, 0.0)


class Mission:
    """Runs phases in order; WaitReady is prepended. `want_armed` is true from take-off until touchdown.
    A setpoint source (setpoints/source.py); a scripted mission ends with a failsafe landing."""

    resumes_after_failsafe = False

    def __init__(self, name: str, phases: list[Phase], preflight: bool = True):
        self.name = name
        self.phases: list[Phase] = ([WaitReady()] if preflight else []) + list(phases)
        self.index = -1
        self.phase_log: list[tuple[str, float]] = []
        # False: keep disarmed; True: arm; None: no opinion (a failsafe landing starts while armed in the air)
        self.want_armed: bool | None = False if preflight else None
        self.finished = False
        self._last: PositionSetpoint | None = None

    @property
    def phase(self) -> str:
        if self.finished:
            return "done"
        return self.phases[self.index].name if self.index >= 0 else "init"

    def attitude_override(self, t_s: float) -> tuple[float, ...] | None:
        """The phase's attitude setpoint (AttitudeStep.attitude, setpoints/source.py gives the layout) when the
        current phase commands the attitude directly."""
        if self.finished or self.index < 0:
            return None
        phase = self.phases[self.index]
        return phase.attitude(t_s) if isinstance(phase, AttitudeStep) else None

    def update(self, t_s: float, view: VehicleView) -> PositionSetpoint:
        """The position setpoint at t_s [s] (world NWU), the phases advanced first while the current one is done."""
        if self._last is None:
            self._last = PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        if self.finished:
            return self._last
        if self.index < 0:
            self._advance(t_s, view)
            if self.finished:  # no phase at all
                return self._last
        phase = self.phases[self.index]  # the current phase read once (only _advance changes it)
        while phase.done(t_s, view):
            self._advance(t_s, view)
            if self.finished:
                return self._last
            phase = self.phases[self.index]
        sp = phase.setpoint(t_s, view)
        self._last = sp
        return sp

    def can_resume(self) -> str:
        """'' if the mission can continue in the air after a ground station took it over, else why not."""
        if self.finished:
            return f"mission '{self.name}' is over"
        if self.index < 0 or isinstance(self.phases[self.index], (WaitReady, Takeoff)):
            return f"mission '{self.name}' cannot resume before its take-off ended: it restarts from the ground"
        return ""

    def resume(self, t_s: float, view: VehicleView, last: PositionSetpoint, lead: list[Phase]) -> None:
        """Continue after a ground station flew the vehicle (`can_resume` must be ''): fly the `lead` phases from
        `last` (the ground station's last setpoint), then the interrupted phase again from where they end. A
        hold restarts its full time, a goto or a landing flies its line from there, a circle with a fixed centre is
        rejoined at its start point first; a step or an attitude experiment measured from another point would be
        meaningless, so it is skipped. The phases that follow run as planned."""
        phase = self.phases[self.index]
        rest = self.phases[self.index + 1:]
        if isinstance(phase, (Step, AttitudeStep)):
            again: list[Phase] = []
        elif isinstance(phase, Circle) and phase.center is not None:
            c = phase.center
            again = [GoTo((c[0] + phase.r, c[1], c[2]), 0.4), phase]
        else:
            again = [phase]
        done = self.phases[:self.index]
        self.phases = done + list(lead) + again + (rest or [Land()])  # a mission always ends landed
        self.index = len(done)
        self._last = last
        first = self.phases[self.index]
        first.start(t_s, view, last)
        self.phase_log.append((first.name, t_s))

    def _advance(self, t_s: float, view: VehicleView) -> None:
        if self.index >= 0 and isinstance(self.phases[self.index], Land):
            self.want_armed = False
        self.index += 1
        if self.index >= len(self.phases):
            self.finished = True
            self.want_armed = False
            self.phase_log.append(("done", t_s))
            return
        phase = self.phases[self.index]
        if isinstance(phase, Takeoff):
            self.want_armed = True
        assert self._last is not None
        phase.start(t_s, view, self._last)
        self.phase_log.append((phase.name, t_s))


def builtin_mission(name: str) -> Mission:
    """The built-in missions. `demo` is the README's main job."""
    if name == "demo":
        return Mission("demo", [Takeoff(1.0, 0.5), Hold(3.0), GoTo((0.5, 0.0, 1.0), 0.4), Hold(1.0),
                                Circle(0.5, 0.33, 2.0, center_m=(0.0, 0.0, 1.0)), GoTo((0.0, 0.0, 1.0), 0.4),
                                Hold(2.0), Land(0.4)])
    if name == "hover":
        return Mission("hover", [Takeoff(1.0, 0.5), Hold(10.0), Land(0.4)])
    if name == "step":
        return Mission("step", [Takeoff(1.0, 0.5), Hold(4.0), Step((0.5, 0.0, 0.0), 8.0), Land(0.4)])
    if name == "roll-step":
        return Mission("roll-step", [Takeoff(1.0, 0.5), Hold(2.0), AttitudeStep(-30.0, 0.0, 0.8, 2.0), Hold(2.0),
                                     Land(0.4)])
    if name == "roll-sine":
        return Mission("roll-sine", [Takeoff(1.0, 0.5), Hold(2.0), AttitudeSine(10.0, 2.0, 5.0), Hold(2.0),
                                     Land(0.4)])
    if name == "circle":
        return Mission("circle", [Takeoff(1.0, 0.5), Hold(2.0), GoTo((0.5, 0.0, 1.0), 0.4), Hold(1.0),
                                  Circle(0.5, 0.33, 2.0, center_m=(0.0, 0.0, 1.0)), Land(0.4)])
    raise MissionError(f"unknown mission {name!r}: expected one of {', '.join(BUILTIN)} or a YAML file")


BUILTIN = ("demo", "hover", "step", "circle", "roll-step", "roll-sine")
_PHASES = {"takeoff": Takeoff, "hold": Hold, "goto": GoTo, "circle": Circle, "land": Land, "step": Step,
           "attitude": AttitudeStep, "roll-sine": AttitudeSine}


#: What each phase kind of a mission file takes (the README's "Mission files" documents the same table).
PHASE_DOC = {
    "takeoff": "arm and climb to altitude_m [m] (0.1-20, default 1) at speed_mps [m/s] (0.05-3, default 0.5)",
    "hold": "hold the last setpoint for duration_s [s] (required)",
    "goto": "fly a straight line to position_m [x, y, z] (world NWU, m; required) at speed_mps (default 0.5); "
            "done within tolerance_m (default 0.1); yaw_rad (default: keep)",
    "step": "a position step: offset_m [dx, dy, dz] [m] from the last setpoint, held for duration_s [s]",
    "circle": "radius_m (0-10, default 0.5) at frequency_hz (0-2, default 0.33) for turns (default 2); "
              "center_m [x, y, z] (default: radius_m behind the start)",
    "land": "descend at speed_mps (default 0.4) and disarm after settle_s (default 0.5) on the ground",
    "attitude": "an attitude step: roll_deg, pitch_deg (|.| <= 45; default -30, 0) after lead_s [s] (default 1.5), "
                "held for duration_s [s] (default 4); altitude held",
    "roll-sine": "roll tracks amplitude_deg (0-30, default 10) at frequency_hz (0-5, default 2) for duration_s "
                 "(default 5); altitude held",
}
_VECTOR_KEYS = ("position_m", "offset_m", "center_m")


def _phase_problems(where: str, kind: str, kwargs: object) -> list[str]:
    """What is wrong with one phase's arguments, each naming the key (before the phase is built)."""
    import inspect

    if kwargs is None:
        kwargs = {}
    if not isinstance(kwargs, dict):
        return [f"{where}: expected a mapping of arguments ({PHASE_DOC[kind]}), found {kwargs!r}"]
    params = {n: p for n, p in inspect.signature(_PHASES[kind].__init__).parameters.items() if n != "self"}
    out = []
    for key, value in kwargs.items():
        if key not in params:
            out.append(f"{where}: key {key!r}: not an argument of {kind}; expected one of {', '.join(params)}")
        elif key in _VECTOR_KEYS:
            ok = (isinstance(value, (list, tuple)) and len(value) == 3
                  and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                          for v in value))
            if not ok:
                out.append(f"{where}: key {key!r}: expected 3 finite numbers [m], found {value!r}")
        elif key == "yaw_rad" and value is None:
            continue
        elif not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)):
            out.append(f"{where}: key {key!r}: expected a finite number, found {value!r}")
    for name, p in params.items():
        if p.default is inspect.Parameter.empty and name not in kwargs:
            out.append(f"{where}: key {name!r}: required ({PHASE_DOC[kind]})")
    return out


def load_mission(spec: str, cfg: object = None) -> Mission:
    """A built-in mission name or the path of a mission YAML file. Every problem of a file is reported at once
    (one MissionError, one line per problem: file, phase index and kind, key). With `cfg` the mission is also
    checked against the vehicle (`mission_limit_problems`: the geofence, the position loop's acceleration).

    A built-in name is the built-in mission even where the working directory holds a file or folder of that name
    (a project's `demo/` folder must not turn `flightstack sitl` into "not a regular file"); a file named like a
    built-in mission is flown as `./demo`."""
    path = Path(spec)
    if spec in BUILTIN or not (spec.endswith((".yaml", ".yml")) or path.exists()):
        mission = builtin_mission(spec)
    else:
        mission = _load_mission_file(spec, path)
    if cfg is not None:
        problems = mission_limit_problems(mission, cfg)
        if problems:
            raise MissionError([f"{spec}: {p}" for p in problems])
    return mission


def _load_mission_file(spec: str, path: Path) -> Mission:
    from flightstack.config.errors import ConfigError
    from flightstack.config.reading import read_yaml

    try:  # the configuration's reader: regular file, bounded, UTF-8, duplicate keys refused with their lines
        doc = read_yaml(path)
    except ConfigError as exc:
        raise MissionError(list(exc.problems)) from None
    items = doc.get("mission") if isinstance(doc, dict) else None
    if not isinstance(items, list) or not items:
        raise MissionError(f"{spec}: mission: expected a non-empty list of phases, found {items!r}")
    phases: list[Phase] = []
    problems: list[str] = []
    for i, item in enumerate(items):
        if not (isinstance(item, dict) and len(item) == 1):
            problems.append(f"mission[{i}]: expected one of {', '.join(_PHASES)} with its arguments, found {item!r}")
            continue
        (kind, kwargs), = item.items()
        if kind not in _PHASES:
            problems.append(f"mission[{i}]: expected one of {', '.join(_PHASES)}, found {kind!r}")
            continue
        found = _phase_problems(f"mission[{i}] ({kind})", kind, kwargs)
        if found:
            problems += found
            continue
        try:
            phases.append(_PHASES[kind](**(kwargs or {})))
        except MissionError as exc:
            problems.append(f"mission[{i}] ({kind}): {exc}")
    if not problems and not any(isinstance(p, Takeoff) for p in phases):
        problems.append("mission: expected a takeoff phase (the mission arms at take-off)")
    if problems:
        raise MissionError([f"{spec}: {p}" for p in problems])
    if not isinstance(phases[-1], Land):
        phases.append(Land())
    return Mission(path.stem, phases)


def mission_limit_problems(mission: Mission, cfg: object) -> list[str]:
    """Where the mission's setpoints would leave the geofence (safety.geofence_min_m/max_m, world NWU [m]) or ask
    the position loop for more than it may give (a circle's centripetal acceleration r (2 pi f)^2 above
    control.position.accel_limit_mps2), found by walking the phases from the take-off point (0, 0, 0)."""
    lo, hi = cfg.safety.geofence_min_m, cfg.safety.geofence_max_m  # type: ignore[attr-defined]
    accel = cfg.control.position.accel_limit_mps2  # type: ignore[attr-defined]
    pos = (0.0, 0.0, 0.0)
    out = []

    def check(where: str, *points: tuple[float, ...]) -> None:
        for p in points:  # the first point of the phase outside the fence
            if any(not lo[k] <= p[k] <= hi[k] for k in range(3)):
                shown = ", ".join(f"{v:g}" for v in p)
                out.append(f"{where}: the setpoint ({shown}) m is outside the geofence {list(lo)} .. {list(hi)} m "
                           "(safety.geofence_min_m/max_m)")
                return

    for i, phase in enumerate(p for p in mission.phases if not isinstance(p, WaitReady)):
        where = f"mission[{i}] ({phase.name})"
        if isinstance(phase, Takeoff):
            pos = (pos[0], pos[1], phase.altitude_m)
        elif isinstance(phase, GoTo):
            pos = phase.target
        elif isinstance(phase, Step):
            pos = tuple(a + b for a, b in zip(pos, phase.offset))
        elif isinstance(phase, Circle):
            c = phase.center if phase.center is not None else (pos[0] - phase.r, pos[1], pos[2])
            check(where, *((c[0] + dx, c[1] + dy, c[2])
                           for dx, dy in ((phase.r, 0.0), (-phase.r, 0.0), (0.0, phase.r), (0.0, -phase.r))))
            a = phase.r * (2.0 * math.pi * phase.f) ** 2
            if a > accel:
                out.append(f"{where}: radius_m {phase.r:g} at frequency_hz {phase.f:g} needs {a:.2f} m/s^2, above "
                           f"control.position.accel_limit_mps2 = {accel:g}")
            pos = (c[0] + phase.r, c[1], c[2]) if phase.center is not None else pos
            continue
        elif isinstance(phase, Land):
            pos = (pos[0], pos[1], 0.0)
        check(where, pos)
    return out
