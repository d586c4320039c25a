"""The one place where the MAVLink endpoint reads or acts on the vehicle (`VehicleView`).

The endpoint's parts never touch the FlightStack themselves: they ask this adapter, by name. While the runtime has
no public API for some of what they need (the failsafe monitor's state, the controllers' gains, the loop
statistics), the adapter reads the stack's attributes directly; switching it to the runtime's public API and its
per-tick snapshot changes this file only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from flightstack.messages import AttitudeSetpoint, PositionSetpoint, Vec3
from flightstack.supervise.failsafe import Action

#: A failsafe action at least this strong flies the vehicle itself (a landing, the blind descent, disarm).
_ACTION_LAND = int(Action.LAND)


class VehicleView:
    """What the MAVLink endpoint reads of the vehicle and the few things it may make it do.

    It also satisfies `flightstack.setpoints.missions.VehicleView` (position_m, velocity_mps, yaw_rad, ready,
    armed), so the endpoint hands it to the ground-station setpoint source where that expects the vehicle.

    Stack attributes read (nothing else of the stack is used by the endpoint): `cfg` (loops.position_hz,
    vehicle.motors, vehicle.name, vehicle.thrust_max_n, mocap.timeout_s, control.position.u1_max_mps2),
    `now_s()`, `event(text)`, `events`, `scheduler.add_reader(fileobj, handler)`, `armed`, `arm()`,
    `disarm(reason)`, `ready`, `prearm_reasons()`, `last_prearm_reasons`, `safety.action`, `safety.state`,
    `safety.kill(t)`, `safety.check_link(t, lost)`, `mission` (identity), `mission.name`, `mission.phase`,
    `position_m`, `velocity_mps`, `yaw_rad`, `euler`, `estimator.q`, `estimator.rates_rads`, `last_accel`,
    `thrust_n`, `pulses_us`, `mailbox.value` (the attitude setpoint), `position_sp`, `att_ctrl.kind`,
    `att_ctrl.axes`, `att_ctrl.set_gains(axis, gains)`, `pos_ctrl` (the same three), `yaw_initialized`,
    `imu.consecutive_failures`, `imu.total_failures`, `pwm.consecutive_failures`, `mocap.latest`,
    `mocap.age_s(now)`, `mocap.counters.bad_crc`, `attitude_task.stats` and `position_task.stats` (ticks,
    overruns, compute.total_us), `position_task` (identity).
    """

    def __init__(self, stack: Any):
        self._stack = stack

    # ------------------------------------------------------------------------------------------- time, log

    @property
    def cfg(self) -> Any:
        """The vehicle's configuration (flightstack.config.Config)."""
        return self._stack.cfg

    def now_s(self) -> float:
        """The vehicle's clock (s; monotonic, or the simulated clock in SITL)."""
        return self._stack.now_s()

    def event(self, text: str) -> None:
        """An event for the flight log (the endpoint forwards every event as a STATUSTEXT)."""
        self._stack.event(text)

    @property
    def events(self) -> list[tuple[float, str]]:
        """Every event so far, (t_s, text), oldest first (only ever appended to)."""
        return self._stack.events

    def add_reader(self, fileobj: Any, handler: Callable[[], None]) -> None:
        """Have the scheduler call `handler` when `fileobj` is readable, between deadlines."""
        self._stack.scheduler.add_reader(fileobj, handler)

    def is_position_tick(self, task: Any) -> bool:
        """`task` (what the scheduler just ran) is the position loop."""
        return task is self._stack.position_task

    # ------------------------------------------------------------------------------------- arming, safety

    @property
    def armed(self) -> bool:
        return bool(self._stack.armed)

    @property
    def ready(self) -> bool:
        """Fresh pose, yaw initialised, IMU reading: the runtime's readiness (not the pre-arm checks)."""
        return bool(self._stack.ready)

    def arm(self) -> bool:
        """Arm if the runtime's readiness and pre-arm checks pass; False (refused) otherwise."""
        return bool(self._stack.arm())

    def disarm(self, reason: str) -> None:
        self._stack.disarm(reason)

    def kill(self, now: float, reason: str) -> None:
        """SAFETY-CRITICAL: motors off now, and the safety monitor's kill state (latched until re-armed)."""
        if self._stack.armed:
            self._stack.safety.kill(now)
        self._stack.disarm(reason)

    def prearm_reasons(self) -> list[str]:
        """What arming would refuse now (empty: armable)."""
        return self._stack.prearm_reasons()

    @property
    def last_prearm_reasons(self) -> list[str]:
        """The pre-arm failures of the last refused arm() (empty if it passed or none was tried)."""
        return self._stack.last_prearm_reasons

    def check_link(self, now: float, lost: bool) -> None:
        """Feed the failsafe monitor's ground-station link check (hold, then land after safety.link_hold_s)."""
        self._stack.safety.check_link(now, lost)

    @property
    def failsafe_active(self) -> bool:
        """A failsafe is in force (any state but NONE)."""
        return int(self._stack.safety.state) != 0

    @property
    def failsafe_flies(self) -> bool:
        """The failsafe monitor flies the vehicle itself (its action is a landing or stronger): the ground station
        has no control until it is disarmed."""
        return int(self._stack.safety.action) >= _ACTION_LAND

    def failsafe_text(self) -> str:
        """"failsafe <state> (<action>)", lower case, for refusal texts."""
        safety = self._stack.safety
        return f"failsafe {safety.state.name.lower()} ({safety.action.name.lower()})"

    # ---------------------------------------------------------------------------------------- the mission

    @property
    def mission(self) -> Any:
        """The setpoint source flying now (the configured one, or a failsafe's landing)."""
        return self._stack.mission

    def flies(self, source: Any) -> bool:
        """`source` is the setpoint source flying now (a failsafe may have replaced it with its own landing)."""
        return source is not None and self._stack.mission is source

    @property
    def mission_name(self) -> str:
        return self._stack.mission.name

    @property
    def mission_phase(self) -> str:
        """The flying mission's phase ("preflight", "takeoff", "land", ...)."""
        return self._stack.mission.phase

    # -------------------------------------------------------------------------------------------- state

    @property
    def position_m(self) -> Vec3:
        """The trusted position (world NWU, m)."""
        return self._stack.position_m

    @property
    def velocity_mps(self) -> Vec3:
        """Velocity (world NWU, m/s)."""
        return self._stack.velocity_mps

    @property
    def yaw_rad(self) -> float:
        """Heading (rad, about z up, from north towards west)."""
        return self._stack.yaw_rad

    @property
    def euler(self) -> Vec3:
        """Attitude as ZYX Euler angles (roll, pitch, yaw; rad; NWU/FLU)."""
        return self._stack.euler

    def attitude(self) -> tuple[tuple[float, float, float, float], Vec3]:
        """(attitude quaternion (w, x, y, z), body rates (rad/s, FLU)) of the estimator."""
        est = self._stack.estimator
        return est.q, est.rates_rads

    @property
    def rates_rads(self) -> Vec3:
        """Bias-corrected body rates (rad/s, FLU)."""
        return self._stack.estimator.rates_rads

    @property
    def last_accel(self) -> Vec3:
        """The last IMU specific force (m/s^2, body FLU)."""
        return self._stack.last_accel

    @property
    def thrust_n(self) -> tuple[float, ...]:
        """Per-motor thrust commanded at the last attitude tick (N)."""
        return self._stack.thrust_n

    @property
    def pulses_us(self) -> tuple[float, ...]:
        """Per-motor output pulse widths (µs): the disarmed pulse unless armed."""
        return self._stack.pulses_us

    @property
    def attitude_setpoint(self) -> AttitudeSetpoint:
        """What the attitude loop tracks (the position loop's, or a phase's, attitude setpoint and U1)."""
        return self._stack.mailbox.value

    @property
    def position_setpoint(self) -> PositionSetpoint:
        """What the position loop tracks (world NWU)."""
        return self._stack.position_sp

    def axes(self, loop: str) -> tuple[Any, ...]:
        """The controller axes of "attitude" (roll, pitch, yaw) or "position" (x, y, z): each has s, eps, s_int,
        s_dot, u and saturated."""
        return (self._stack.att_ctrl if loop == "attitude" else self._stack.pos_ctrl).axes

    def controller_kind(self, loop: str) -> str:
        """The controller "attitude" or "position" runs ("ftsmc", "pid", "asmc")."""
        return (self._stack.att_ctrl if loop == "attitude" else self._stack.pos_ctrl).kind

    def set_gains(self, loop: str, axis: str, gains: Any) -> None:
        """New gains for one axis of a running controller (bumpless: the integral output stays continuous)."""
        (self._stack.att_ctrl if loop == "attitude" else self._stack.pos_ctrl).set_gains(axis, gains)

    # ------------------------------------------------------------------------------------------- health

    @property
    def yaw_initialized(self) -> bool:
        return bool(self._stack.yaw_initialized)

    @property
    def imu_failures(self) -> int:
        """Consecutive failed IMU reads (0: reading)."""
        return self._stack.imu.consecutive_failures

    @property
    def imu_total_failures(self) -> int:
        return self._stack.imu.total_failures

    @property
    def motor_failures(self) -> int:
        """Consecutive failed PWM writes (0: writing)."""
        return self._stack.pwm.consecutive_failures

    @property
    def has_pose(self) -> bool:
        """A mocap pose has been received."""
        return self._stack.mocap.latest is not None

    def pose_age_s(self, now: float) -> float:
        """Age of the newest mocap pose at `now` (s)."""
        return self._stack.mocap.age_s(now)

    def pose_fresh(self, now: float) -> bool:
        """A pose younger than mocap.timeout_s."""
        st = self._stack
        return st.mocap.latest is not None and st.mocap.age_s(now) < st.cfg.mocap.timeout_s

    @property
    def mocap_bad_crc(self) -> int:
        return self._stack.mocap.counters.bad_crc

    def loop_stats(self) -> tuple[Any, Any]:
        """(attitude, position) loop statistics: ticks, overruns, compute.total_us (µs)."""
        return self._stack.attitude_task.stats, self._stack.position_task.stats

    @property
    def attitude_ticks(self) -> int:
        """Attitude loop ticks so far (the heartbeat goes out only while this grows)."""
        return self._stack.attitude_task.stats.ticks

    def attitude_finite(self) -> bool:
        return all(math.isfinite(v) for v in self._stack.euler)
