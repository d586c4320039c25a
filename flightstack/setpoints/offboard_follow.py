"""The offboard "carrot": what `GcsMission` flies in OFFBOARD mode, its own object.

A ground station streams SET_POSITION_TARGET_* (per axis: a position, a velocity, or nothing) or SET_ATTITUDE_TARGET.
`GcsMission` checks every field and the fence before it hands a target here (`accept`, `accept_attitude`); this
class only remembers the newest target and when it came, and turns it into a smooth position setpoint each
position tick (`step`):

- a position target is chased by a carrot limited to `max_speed_mps` and `brake_accel_mps2` that plans its stop on
  the target at 80 % of `brake_accel_mps2` (sqrt(2 a d): it stops there instead of passing it), with the target's
  velocity as feed-forward once reached; a step target or a mode change never makes the carrot's velocity jump;
- a velocity target is integrated into the target, reached at `brake_accel_mps2`, slowed on the way to the target
  box and clamped at it (the feed-forward on that axis drops to 0 there);
- a yaw target is approached at `max_yaw_rate_rads`; a yaw rate is integrated;
- while a fresh attitude target is active, the carrot follows the vehicle's own state, so that whatever comes next
  (a position stream, HOLD) starts where the vehicle is.

Frames: world NWU (m, m/s, m/s^2), yaw about z up (rad); times on the vehicle's clock (s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightstack.messages import PositionSetpoint, Vec3
from flightstack.rotation import wrap_pi
from flightstack.setpoints.fence import Fence
from flightstack.setpoints.missions import Phase, VehicleView


@dataclass(frozen=True)
class OffboardTarget:
    """One offboard setpoint in the stack's frame (world NWU). None = the axis (or yaw) is not commanded.

    position_m: absolute target per axis (m); velocity_mps: per axis (m/s), feed-forward where a position is
    given, else integrated into the target; accel_mps2: feed-forward (m/s^2), used once the target is reached;
    yaw_rad: about z up; yaw_rate_rads: integrated when no yaw is given."""

    position_m: tuple[float | None, float | None, float | None] = (None, None, None)
    velocity_mps: tuple[float | None, float | None, float | None] = (None, None, None)
    accel_mps2: Vec3 | None = None
    yaw_rad: float | None = None
    yaw_rate_rads: float | None = None


class Brake(Phase):
    """Bring a moving setpoint to rest along its velocity at a constant deceleration `decel_mps2`:

        p(tau) = p0 + u (v0 tau - a tau^2 / 2),  v(tau) = u (v0 - a tau),  acc = -a u   for tau <= v0 / a,

    then at rest at p0 + u v0^2 / (2 a) (u = v0 / |v0|). Position and velocity start equal to the setpoint it
    takes over (`last`), so entering HOLD in motion makes no jump. A descent is not braked into the ground: z stays
    at or above min(z0, 0) (the ground, or where a landing setpoint already was). With a `box` (the fence) the
    setpoint stops inside it: where the straight stop would leave the box, the deceleration is raised to stop at
    its wall (at the wall already and moving out: at rest at once)."""

    def __init__(self, decel_mps2: float, box: Fence | None = None):
        super().__init__("brake")
        self.decel = decel_mps2
        self.box = box

    def start(self, t_s, view, last):
        super().start(t_s, view, last)
        self.p0 = last.position_m
        self.yaw = last.yaw_rad
        v = last.velocity_mps
        self.speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        self.dir = tuple(c / self.speed for c in v) if self.speed > 1e-9 else (0.0, 0.0, 0.0)
        self.a = self.decel
        room = self._room_m()
        if self.speed * self.speed > 2.0 * self.a * room:  # the straight stop would leave the box
            if room > 1e-6:
                self.a = self.speed * self.speed / (2.0 * room)
            else:
                self.speed, self.dir = 0.0, (0.0, 0.0, 0.0)
        self.duration = self.speed / self.a

    def _room_m(self) -> float:
        """How far (m) the setpoint can travel along its direction before a wall of the box (inf: no box)."""
        box, room = self.box, math.inf
        if box is None:
            return room
        for p0, u, lo, hi in zip(self.p0, self.dir, box.min_m, box.max_m):
            if u > 0.0:
                room = min(room, max(hi - p0, 0.0) / u)
            elif u < 0.0:
                room = min(room, max(p0 - lo, 0.0) / -u)
        return room

    def setpoint(self, t_s, view):
        tau = min(max(t_s - self.t0, 0.0), self.duration)
        s = self.speed * tau - 0.5 * self.a * tau * tau
        v = self.speed - self.a * tau
        u = self.dir
        p = [p0 + c * s for p0, c in zip(self.p0, u)]
        vel = [c * v for c in u]
        floor = min(self.p0[2], 0.0)
        if p[2] < floor:
            p[2], vel[2] = floor, 0.0
        return PositionSetpoint((p[0], p[1], p[2]), (vel[0], vel[1], vel[2]), yaw_rad=self.yaw)

    @property
    def stop_m(self) -> Vec3:
        """Where the setpoint comes to rest (m, world NWU)."""
        return self.setpoint(self.t0 + self.duration, None).position_m  # type: ignore[arg-type]

    def done(self, t_s, view):
        return t_s - self.t0 >= self.duration


class OffboardFollower:
    """The newest offboard target (position or attitude) and the carrot that flies it.

    Attributes read by `GcsMission`: `target_t` (time of the newest setpoint of either kind: proof of life of the
    stream), `attitude` ((roll, pitch, thrust fraction) or None) and `attitude_t` (its time)."""

    def __init__(self) -> None:
        self.target: OffboardTarget | None = None
        self.target_t = -math.inf  # time of the newest offboard setpoint (position or attitude)
        self.attitude: tuple[float, float, float] | None = None  # (roll, pitch, thrust fraction)
        self.attitude_t = -math.inf
        self._prev_t: float | None = None
        self._brake: Brake | None = None  # entering offboard in motion: the setpoint is brought to rest first
        self._carrot: list[float] = [0.0, 0.0, 0.0]
        self._carrot_v: list[float] = [0.0, 0.0, 0.0]  # the carrot's velocity (m/s, NWU)
        self._iv: list[float] = [0.0, 0.0, 0.0]  # velocity-controlled axes: the integrated speed (m/s)
        self._des: list[float] = [0.0, 0.0, 0.0]
        self._yaw_des = 0.0
        self._yaw_sp = 0.0

    def accept(self, target: OffboardTarget, t_s: float, following: bool) -> None:
        """Store a checked target. following: the mode is OFFBOARD already, so an axis that leaves position control
        continues from where the carrot is."""
        if self.target is not None and following:
            for i in range(3):
                if target.position_m[i] is None and self.target.position_m[i] is not None:
                    self._des[i] = self._carrot[i]
        self.target = target
        self.target_t = t_s

    def accept_attitude(self, roll_rad: float, pitch_rad: float, thrust_frac: float, t_s: float) -> None:
        """Store a checked attitude target (it also counts as proof of life of the stream)."""
        self.attitude = (roll_rad, pitch_rad, thrust_frac)
        self.attitude_t = t_s
        self.target_t = t_s

    def attitude_fresh(self, t_s: float, timeout_s: float) -> bool:
        return self.attitude is not None and t_s - self.attitude_t <= timeout_s

    def start(self, t_s: float, start_m: Vec3, yaw_rad: float, brake: Brake | None) -> None:
        """Entering OFFBOARD: the carrot leaves from start_m at rest (after `brake`, already started, if the
        setpoint was moving), heading yaw_rad."""
        self._brake = brake
        self._carrot = list(start_m)
        self._carrot_v = [0.0, 0.0, 0.0]
        self._iv = [0.0, 0.0, 0.0]
        self._des = list(start_m)
        self._yaw_sp = yaw_rad
        self._yaw_des = yaw_rad
        self._prev_t = t_s

    def step(self, t_s: float, view: VehicleView, box: Fence | None, attitude_active: bool, max_speed_mps: float,
             brake_accel_mps2: float, max_yaw_rate_rads: float) -> PositionSetpoint:
        """The setpoint for this position tick. box: the target box velocity targets are clamped at (None: none)."""
        dt = 0.0 if self._prev_t is None else min(max(t_s - self._prev_t, 0.0), 0.1)
        self._prev_t = t_s
        c = self._carrot
        des = self._des
        if attitude_active:
            # The attitude loop flies the attitude target: the position setpoint follows the vehicle, so that
            # whatever comes next (a position stream, HOLD) starts where the vehicle is.
            self._brake = None
            for i in range(3):
                c[i] = des[i] = view.position_m[i]
                self._carrot_v[i] = self._iv[i] = view.velocity_mps[i]
            return PositionSetpoint(view.position_m, view.velocity_mps, yaw_rad=self._yaw_sp)
        if self._brake is not None:
            if not self._brake.done(t_s, view):
                return self._brake.setpoint(t_s, view)
            self._brake = None
        # The deceleration the carrot plans its stops with: 80 % of brake_accel_mps2, so that a carrot limited to
        # brake_accel_mps2 per tick can follow the plan and does not pass its stop.
        profile_accel = 0.8 * brake_accel_mps2
        tgt = self.target
        vff = [0.0, 0.0, 0.0]
        cv = self._carrot_v
        a_dt = brake_accel_mps2 * dt
        if tgt is not None:
            self._follow_axes(tgt, dt, box, vff, a_dt, profile_accel)
        # The carrot: a point that chases the target with a speed limit and an acceleration limit, and slows down
        # on the way in (sqrt(2 a d)) so that it stops on the target instead of passing it.
        d0, d1, d2 = des[0] - c[0], des[1] - c[1], des[2] - c[2]
        n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        speed = math.sqrt(cv[0] * cv[0] + cv[1] * cv[1] + cv[2] * cv[2])
        acc: Vec3 = (0.0, 0.0, 0.0)
        vmax = max_speed_mps
        if n <= max(speed * dt, 1e-4) and all(abs(cv[i] - vff[i]) <= a_dt + 1e-9 for i in range(3)):
            c[0], c[1], c[2] = des  # on the target (within this tick's step): follow it exactly
            cv[0], cv[1], cv[2] = vff
            if tgt is not None and tgt.accel_mps2 is not None:
                acc = tgt.accel_mps2
        else:
            k = min(vmax, math.sqrt(2.0 * profile_accel * n)) / n if n > 1e-9 else 0.0
            want = [vff[0] + d0 * k, vff[1] + d1 * k, vff[2] + d2 * k]
            w = math.sqrt(want[0] ** 2 + want[1] ** 2 + want[2] ** 2)
            if w > vmax:
                want = [x * vmax / w for x in want]
            e0, e1, e2 = want[0] - cv[0], want[1] - cv[1], want[2] - cv[2]
            en = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            g = min(1.0, a_dt / en) if en > 1e-12 else 0.0
            cv[0] += e0 * g
            cv[1] += e1 * g
            cv[2] += e2 * g
            for i in range(3):
                c[i] += cv[i] * dt
            floor = min(des[2], 0.0)  # taken over descending fast (attitude offboard): stop at the ground, not in it
            if c[2] < floor:
                c[2], cv[2] = floor, max(cv[2], 0.0)
            if box is not None:  # a velocity feed-forward pointing out of the box must not carry the carrot out
                _keep_in(box, c, cv, des)
        vel: Vec3 = (cv[0], cv[1], cv[2])
        e = wrap_pi(self._yaw_des - self._yaw_sp)
        r = max_yaw_rate_rads * dt
        self._yaw_sp = wrap_pi(self._yaw_sp + (r if e > r else (max(e, -r))))
        return PositionSetpoint((c[0], c[1], c[2]), vel, acc, yaw_rad=self._yaw_sp)

    def _follow_axes(self, tgt: OffboardTarget, dt: float, box: Fence | None, vff: list[float], a_dt: float,
                     profile_accel: float) -> None:
        """Move the carrot's destination by the target, axis by axis; fill the velocity feed-forward `vff`."""
        des, cv, iv = self._des, self._carrot_v, self._iv
        for i in range(3):
            p, v = tgt.position_m[i], tgt.velocity_mps[i]
            if p is not None:
                des[i] = p
                vff[i] = v if v is not None else 0.0
                iv[i] = cv[i]  # an axis that turns to velocity control starts from the carrot's speed
            elif v is not None:
                # The commanded velocity is reached at brake_accel_mps2 (the carrot can follow without lag),
                # slowed down on the way to the box (sqrt(2 a d): it stops there, not abruptly) and clamped
                # at it: never pushed out of it, nor pulled in from where it already is.
                w = iv[i] + max(-a_dt, min(a_dt, v - iv[i]))
                if box is not None:
                    room = box.max_m[i] - des[i] if w > 0.0 else des[i] - box.min_m[i]
                    w_max = math.sqrt(2.0 * profile_accel * max(room, 0.0))
                    w = max(-w_max, min(w_max, w))
                moved = des[i] + w * dt
                if box is not None:
                    if w > 0.0 and moved > box.max_m[i]:
                        moved, w = max(box.max_m[i], des[i]), 0.0
                    elif w < 0.0 and moved < box.min_m[i]:
                        moved, w = min(box.min_m[i], des[i]), 0.0
                des[i] = moved
                iv[i] = vff[i] = w
            else:
                iv[i] = cv[i]
        if tgt.yaw_rad is not None:
            self._yaw_des = tgt.yaw_rad
        elif tgt.yaw_rate_rads is not None:
            self._yaw_des = wrap_pi(self._yaw_des + tgt.yaw_rate_rads * dt)


def _keep_in(box: Fence, c: list[float], cv: list[float], des: list[float]) -> None:
    """The carrot c (its velocity cv) back inside `box` on each axis where it left it beyond its destination des
    (a destination outside the box is not pulled in): at the wall, its outward speed zeroed."""
    for i in range(3):
        if c[i] > box.max_m[i] and c[i] > des[i]:
            c[i], cv[i] = max(box.max_m[i], des[i]), min(cv[i], 0.0)
        elif c[i] < box.min_m[i] and c[i] < des[i]:
            c[i], cv[i] = min(box.min_m[i], des[i]), max(cv[i], 0.0)
