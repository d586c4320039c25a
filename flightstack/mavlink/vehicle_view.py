"""The one place where the MAVLink endpoint reads or acts on the vehicle (`VehicleView`).

The endpoint's parts never touch the vehicle themselves: they ask this adapter, by name. It reads the vehicle's
per-tick `snapshot` (flightstack.messages.Snapshot) and its public API (flightstack/runtime/vehicle.py: arming,
the failsafe state, the link check, the setpoint source that flies, the pose receiver's counters, the loops'
statistics, the control stage's controllers for live gains), never a stage's internals.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from flightstack.messages import AttitudeSetpoint, PositionSetpoint, Vec3
from flightstack.supervise.failsafe import Action, Failsafe

#: A failsafe action at least this strong flies the vehicle itself (a landing, the blind descent, disarm).
_ACTION_LAND = int(Action.LAND)


class VehicleView:
    """What the MAVLink endpoint reads of the vehicle and the few things it may make it do.

    It also satisfies `flightstack.setpoints.missions.VehicleView` (position_m, velocity_mps, yaw_rad, ready,
    armed), so the endpoint hands it to the ground-station setpoint source where that expects the vehicle.

    Vehicle names used (nothing else of the vehicle is read): `cfg`, `now_s()`, `event(text)` and
    `event.since(n)` and `event.total`, `add_reader(fileobj, handler)`, `loop_tasks` (their stats), `armed`, `ready`, `arm()`,
    `disarm(reason)`, `kill(reason)`, `prearm_reasons()`, `last_prearm_reasons`, `failsafe`, `check_link(t, lost)`,
    `setpoint_source`, `setpoints` (can_take_over, take_over, scripted, resume: pilot authority), `position_m`,
    `velocity_mps`, `yaw_rad`, `pulses_us`, `snapshot`, `estimate.yaw_initialized`, `control.controller(loop)` (kind,
    axes) and `control.set_gains`, `hw.pwm.consecutive_failures`, `mocap` (latest, age_s(now), counters.bad_crc).
    """

    def __init__(self, stack: Any):
        self._stack = stack
        self._events_seen = 0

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

    def new_events(self) -> list[tuple[float, str]]:
        """The events (t_s, text) since the last call, oldest first (the vehicle keeps its last 1000)."""
        log = self._stack.event
        if log.total == self._events_seen:  # nothing new (most position ticks): no list built
            return []
        self._events_seen, new = log.since(self._events_seen)
        return new

    def add_reader(self, fileobj: Any, handler: Callable[[], None]) -> None:
        """Have the scheduler call `handler` when `fileobj` is readable, between deadlines."""
        self._stack.add_reader(fileobj, handler)

    @property
    def position_task(self) -> Any:
        """The position loop's task (the one object the scheduler passes after each position tick)."""
        return self._stack.loop_tasks[1]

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
        self._stack.kill(reason)

    def prearm_reasons(self) -> list[str]:
        """What arming would refuse now (empty: armable)."""
        return self._stack.prearm_reasons()

    @property
    def last_prearm_reasons(self) -> list[str]:
        """The pre-arm failures of the last refused arm() (empty if it passed or none was tried)."""
        return self._stack.last_prearm_reasons

    def check_link(self, now: float, lost: bool) -> None:
        """Feed the failsafe monitor's ground-station link check (hold, then land after safety.link_hold_s)."""
        self._stack.check_link(now, lost)

    @property
    def failsafe_active(self) -> bool:
        """A failsafe is in force (any state but NONE)."""
        return self._stack.failsafe[0] != Failsafe.NONE

    @property
    def failsafe_flies(self) -> bool:
        """The failsafe monitor flies the vehicle itself (its action is a landing or stronger): the ground station
        has no control until it is disarmed."""
        return int(self._stack.failsafe[1]) >= _ACTION_LAND

    def failsafe_text(self) -> str:
        """"failsafe <state> (<action>)", lower case, for refusal texts."""
        state, action = self._stack.failsafe
        return f"failsafe {state.name.lower()} ({action.name.lower()})"

    # ---------------------------------------------------------------------------------------- the mission

    @property
    def mission(self) -> Any:
        """The setpoint source flying now (the configured one, or a failsafe's landing)."""
        return self._stack.setpoint_source

    def flies(self, source: Any) -> bool:
        """`source` is the setpoint source flying now (a failsafe may have replaced it with its own landing)."""
        return source is not None and self._stack.setpoint_source is source

    def can_take_over(self, source: Any) -> bool:
        """The ground-station source `source` may take the vehicle from the scripted mission flying now (not from a
        failsafe's or supervisor's landing: `SetpointSelector.can_take_over`)."""
        return self._stack.setpoints.can_take_over(source)

    def take_over(self, source: Any) -> bool:
        """`source` flies from now on; the scripted mission is set aside where it is (False: not allowed now)."""
        return self._stack.setpoints.take_over(source, self.armed)

    @property
    def taken_over(self) -> str | None:
        """The name of the scripted mission a ground station took over and may resume (None: there is none)."""
        m = self._stack.setpoints.scripted
        return None if m is None else m.name

    def resume_scripted(self, source: Any, now: float, lead: list) -> str:
        """Give the vehicle back to the scripted mission `source` took over, from `source`'s last setpoint after
        the `lead` phases. '' or why not."""
        return self._stack.setpoints.resume(source, now, self._stack, self.position_setpoint, lead)

    @property
    def mission_name(self) -> str:
        return self._stack.setpoint_source.name

    @property
    def mission_phase(self) -> str:
        """The flying mission's phase ("preflight", "takeoff", "land", ...)."""
        return self._stack.setpoint_source.phase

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
        return self._stack.snapshot.attitude.euler_rad

    def attitude(self) -> tuple[tuple[float, float, float, float], Vec3]:
        """(attitude quaternion (w, x, y, z), body rates (rad/s, FLU)) of the estimator."""
        a = self._stack.snapshot.attitude
        return a.q_wxyz, a.body_rates_rads

    @property
    def rates_rads(self) -> Vec3:
        """Bias-corrected body rates (rad/s, FLU)."""
        return self._stack.snapshot.attitude.body_rates_rads

    @property
    def last_accel(self) -> Vec3:
        """The last IMU specific force (m/s^2, body FLU)."""
        return self._stack.snapshot.attitude.accel_mps2

    @property
    def thrust_n(self) -> tuple[float, ...]:
        """Per-motor thrust commanded at the last attitude tick (N)."""
        return self._stack.snapshot.attitude.thrust_n

    @property
    def pulses_us(self) -> tuple[float, ...]:
        """Per-motor output pulse widths (µs): the disarmed pulse unless armed."""
        return self._stack.pulses_us

    @property
    def attitude_setpoint(self) -> AttitudeSetpoint:
        """What the attitude loop tracks (the position loop's, or a phase's, attitude setpoint and U1)."""
        return self._stack.snapshot.attitude.setpoint

    @property
    def position_setpoint(self) -> PositionSetpoint:
        """What the position loop tracks (world NWU)."""
        return self._stack.snapshot.position.setpoint

    def axes(self, loop: str) -> tuple[Any, ...]:
        """The controller axes of "attitude" (roll, pitch, yaw) or "position" (x, y, z): each has s, eps, s_int,
        s_dot, u and saturated."""
        return self._stack.control.controller(loop).axes

    def controller_kind(self, loop: str) -> str:
        """The controller "attitude" or "position" runs ("ftsmc", "pid", "asmc")."""
        return self._stack.control.controller(loop).kind

    def set_gains(self, loop: str, axis: str, gains: Any) -> None:
        """New gains for one axis of a running controller (bumpless: the integral output stays continuous)."""
        self._stack.control.set_gains(loop, axis, gains)

    # ------------------------------------------------------------------------------------------- health

    @property
    def yaw_initialized(self) -> bool:
        return bool(self._stack.estimate.yaw_initialized)

    @property
    def imu_failures(self) -> int:
        """Consecutive failed IMU reads (0: reading)."""
        return self._stack.snapshot.attitude.imu_consecutive_failures

    @property
    def imu_total_failures(self) -> int:
        return self._stack.snapshot.attitude.imu_failures

    @property
    def motor_failures(self) -> int:
        """Consecutive failed PWM writes (0: writing)."""
        return self._stack.hw.pwm.consecutive_failures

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
        att, pos = self._stack.loop_tasks
        return att.stats, pos.stats

    @property
    def attitude_ticks(self) -> int:
        """Attitude loop ticks so far (the heartbeat goes out only while this grows)."""
        return self._stack.loop_tasks[0].stats.ticks

    def attitude_finite(self) -> bool:
        return all(math.isfinite(v) for v in self._stack.snapshot.attitude.euler_rad)
