"""The control stage: the position loop (120 Hz) and the attitude loop (200 Hz), and the mailbox between them.

Position tick: the setpoint source's `PositionSetpoint` and the trusted position and velocity -> the position
controller ((6), (16), (17)) -> an `AttitudeSetpoint` (roll_d, pitch_d, yaw_d, U1) posted to the mailbox. A setpoint
source may command the attitude itself (`attitude_override`: the paper's roll-step and roll-sine experiments, an
offboard attitude target); the position loop then keeps only the altitude (U1 from u_z of (6) and (2):
u_z + g = cos(phi) cos(theta) U1), or the source gives U1 too. A source that knows the attitude's acceleration
(the roll sine, analytically) gives it as the x_ddot_d of (18); the position loop's carry the rate of the
setpoint's shaping (PositionController).

Attitude tick: the newest attitude setpoint and the attitude the supervisor trusts -> the attitude controller (18)
-> (U2, U3, U4). With control authority lost (flightstack.supervise.failsafe: AUTHORITY_LOST) U4 is dropped, so
the allocation spends every motor's thrust on roll, pitch and collective and lets the yaw spin.

`swap_attitude_controller` is the public hook an experiment uses to fly a different controller from a given
instant (the paper's roll step starts each controller fresh at the level command); it keeps the sliding-variable
health check consistent with the controller that flies (`sliding_s` reads the new one's axes).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from flightstack.control.attitude import AttitudeController
from flightstack.control.position import NO_ACCEL, PositionController
from flightstack.messages import AttitudeSetpoint, AxisTrace, PositionSetpoint, Vec3

_new = tuple.__new__  # builds a NamedTuple from a tuple of its fields (the traces)


class Mailbox:
    """Latest-value mailbox between the loops: the reader never blocks and always gets the newest value."""

    __slots__ = ("value", "writes")

    def __init__(self, initial: AttitudeSetpoint):
        self.value = initial
        self.writes = 0

    def put(self, value: AttitudeSetpoint) -> None:
        self.value = value
        self.writes += 1


class Control:
    """The two loops' controllers and the mailbox. Pure: estimates and setpoints in, commands out."""

    __slots__ = ("attitude_ctrl", "position_ctrl", "mailbox", "gravity_mps2", "sliding_axes")

    def __init__(self, attitude_ctrl: AttitudeController, position_ctrl: PositionController, gravity_mps2: float):
        self.attitude_ctrl = attitude_ctrl
        self.position_ctrl = position_ctrl
        self.gravity_mps2 = gravity_mps2
        self.mailbox = Mailbox(AttitudeSetpoint(0.0, 0.0, 0.0, 0.0, gravity_mps2))
        self.sliding_axes = self._sliding_axes(attitude_ctrl)

    @staticmethod
    def _sliding_axes(ctrl: AttitudeController) -> tuple:
        return tuple(ctrl.axes[:2]) if ctrl.kind == "ftsmc" else ()

    # -------------------------------------------------------------------------------------------- position

    def position(self, t_s: float, dt: float, position_m: Vec3, velocity_mps: Vec3, sp: PositionSetpoint,
                 override: Sequence[float] | None, accel_mps2: Vec3 = NO_ACCEL) -> None:
        """Post the attitude setpoint of this position tick (accel_mps2: the measured world acceleration, NWU
        m/s^2, NaN for none: PositionController.update)."""
        out = self.position_ctrl.update(position_m, velocity_mps, sp, dt, t_s, accel_mps2)
        if override is not None:
            # (roll, pitch, roll_rate, pitch_rate[, U1[, roll_accel, pitch_accel]]); U1 NaN: the altitude's
            roll, pitch, roll_rate, pitch_rate = override[:4]
            u1 = override[4] if len(override) > 4 else math.nan
            if u1 != u1:  # the position loop keeps the altitude: u_z + g = cos(phi) cos(theta) U1 of (2)
                c = max(0.5, math.cos(roll) * math.cos(pitch))
                u1 = (self.position_ctrl.u_virtual[2] + self.gravity_mps2) / c
            roll_acc, pitch_acc = (override[5], override[6]) if len(override) > 6 else (0.0, 0.0)
            out = AttitudeSetpoint(t_s, roll, pitch, sp.yaw_rad, u1, roll_rate, pitch_rate, 0.0, roll_acc, pitch_acc)
        mb = self.mailbox  # Mailbox.put written out (every position tick)
        mb.value = out
        mb.writes += 1

    def idle(self, t_s: float, yaw_rad: float, reset_position: bool = True) -> None:
        """Level, hover thrust: what the attitude loop is given when there is nothing to fly (disarmed, no pose)."""
        if reset_position:
            self.position_ctrl.reset()
        self.mailbox.put(AttitudeSetpoint(t_s, 0.0, 0.0, yaw_rad, self.gravity_mps2))

    def post(self, sp: AttitudeSetpoint) -> None:
        """An attitude setpoint from elsewhere (the blind descent)."""
        self.mailbox.put(sp)

    # -------------------------------------------------------------------------------------------- attitude

    def attitude(self, euler_rad: Vec3, rates_rads: Vec3, dt: float, yaw_released: bool) -> tuple[float, float, float]:
        """(U2, U3, U4) [rad/s^2] of (18) for the newest attitude setpoint; U4 = 0 with the yaw released."""
        out = self.attitude_ctrl.update(euler_rad, rates_rads, self.mailbox.value, dt)
        if yaw_released:
            return (out[0], out[1], 0.0)  # authority lost: every motor's thrust to roll, pitch, collective
        return out

    def sliding_s(self) -> tuple[float, ...]:
        """The sliding variables s of the finite-time roll and pitch axes, () for the other controllers."""
        axes = self.sliding_axes
        return (axes[0].s, axes[1].s) if axes else ()

    def swap_attitude_controller(self, ctrl: AttitudeController) -> None:
        """Fly `ctrl` from the next attitude tick on, reset (integrals 0, filters empty)."""
        ctrl.reset()
        self.attitude_ctrl = ctrl
        self.sliding_axes = self._sliding_axes(ctrl)

    def controller(self, loop: str) -> Any:
        """The controller "attitude" or "position" runs (its kind, axes, set_gains)."""
        return self.attitude_ctrl if loop == "attitude" else self.position_ctrl

    def set_gains(self, loop: str, axis: str, gains: Any) -> None:
        """New gains for one axis of a running controller (bumpless: the integral output stays continuous)."""
        self.controller(loop).set_gains(axis, gains)

    def reset_attitude(self) -> None:
        self.attitude_ctrl.reset()

    def set_max_tilt(self, max_tilt_rad: float) -> None:
        self.position_ctrl.set_max_tilt(max_tilt_rad)

    # -------------------------------------------------------------------------------------------- traces

    # The traces are built twice per tick pair: tuple.__new__ straight, without the NamedTuple's generated __new__
    # (a Python-level call that only forwards its fields to it); the same tuple of the same type.

    def attitude_traces(self) -> tuple[AxisTrace, AxisTrace, AxisTrace]:
        """(roll, pitch, yaw) AxisTrace of the attitude controller's last update."""
        a, b, c = self.attitude_ctrl.axes
        return (_new(AxisTrace, (a.eps, a.s, a.s_int, a.s_dot, a.u)),
                _new(AxisTrace, (b.eps, b.s, b.s_int, b.s_dot, b.u)),
                _new(AxisTrace, (c.eps, c.s, c.s_int, c.s_dot, c.u)))

    def position_traces(self) -> tuple[AxisTrace, AxisTrace, AxisTrace]:
        """(x, y, z) AxisTrace of the position controller's last update."""
        a, b, c = self.position_ctrl.axes
        return (_new(AxisTrace, (a.eps, a.s, a.s_int, a.s_dot, a.u)),
                _new(AxisTrace, (b.eps, b.s, b.s_int, b.s_dot, b.u)),
                _new(AxisTrace, (c.eps, c.s, c.s_int, c.s_dot, c.u)))
