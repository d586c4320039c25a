"""Messages passed between the stages of the stack: frozen dataclasses and NamedTuples, SI units in the field names.

Frames: world NWU (z up), body FLU, quaternions (w, x, y, z) body -> world
(a vector in body components, rotated by q, gives its world components).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class ImuSample(NamedTuple):
    """One burst read of the IMU, scaled to SI and rotated into the body frame (FLU). A NamedTuple, not a frozen
    dataclass: the driver builds one every attitude tick (see the per-tick records below)."""

    t_s: float  # stack clock time of the read
    accel_mps2: Vec3  # specific force (at rest, level: (0, 0, +g))
    gyro_rads: Vec3
    temp_c: float


class Pose(NamedTuple):
    """A motion-capture pose converted to the stack's world frame (NWU). A NamedTuple, not a frozen dataclass: the
    receiver builds one per datagram (120-360 a second), and a frozen dataclass's keyword __init__ costs 1.3 µs
    against a tuple's 0.5 µs here. As immutable (assigning a field raises AttributeError) and as typed."""

    t_s: float  # stack clock time of arrival
    sender_t_s: float  # sender's timestamp (time_usec / 1e6)
    seq: int
    position_m: Vec3
    q_wxyz: Quat


@dataclass(frozen=True, slots=True)
class AttitudeEstimate:
    t_s: float
    q_wxyz: Quat
    euler_rad: Vec3  # roll, pitch, yaw (ZYX)
    rates_rads: Vec3  # bias-corrected body rates
    gyro_bias_rads: Vec3


@dataclass(frozen=True, slots=True)
class AxisState:
    """Measurement of one controlled axis: value and its time derivative."""

    x: float
    x_dot: float


@dataclass(frozen=True, slots=True)
class AxisSetpoint:
    """Desired trajectory of one axis: value, first and second derivative."""

    x: float
    x_dot: float = 0.0
    x_ddot: float = 0.0


# AttitudeSetpoint and PositionSetpoint are built in every position tick (two or three a tick) and stay frozen
# dataclasses (not NamedTuples: a tick record's tuples are flattened into the recorded outputs, and a setpoint inside
# one must stay a single field). Their __init__ is written here (init=False) and stores each field through its slot's
# descriptor, which the generated one does through object.__setattr__ per field: 1.0 against 1.5 µs for a
# PositionSetpoint here. Same signature and defaults as the generated one would have (tests/test_messages_speed.py).


def _slot_setters(cls: type) -> tuple:
    """The `__set__` of each slot of a slots dataclass, in field order: what the written __init__ stores with."""
    return tuple(cls.__dict__[f.name].__set__ for f in fields(cls))


@dataclass(frozen=True, slots=True, init=False)
class AttitudeSetpoint:
    """Output of the position loop, input of the attitude loop (latest-value mailbox).

    ZYX Euler angles [rad], their rates x_dot_d [rad/s] and accelerations x_ddot_d [rad/s^2] (the feed-forward
    x_ddot_d of (6)/(18)); a source that does not know a derivative leaves it 0 (the position loop gives those of
    the setpoint's shaping as rates, 0 for the P-PID and while a limit is active)."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    u1_mps2: float  # collective thrust per unit mass, U1 of (3a)/(16)
    roll_rate_rads: float = 0.0
    pitch_rate_rads: float = 0.0
    yaw_rate_rads: float = 0.0
    roll_accel_rads2: float = 0.0
    pitch_accel_rads2: float = 0.0
    yaw_accel_rads2: float = 0.0

    def __init__(self, t_s: float, roll_rad: float, pitch_rad: float, yaw_rad: float, u1_mps2: float,
                 roll_rate_rads: float = 0.0, pitch_rate_rads: float = 0.0, yaw_rate_rads: float = 0.0,
                 roll_accel_rads2: float = 0.0, pitch_accel_rads2: float = 0.0, yaw_accel_rads2: float = 0.0
                 ) -> None:
        st = _ATTITUDE_SETTERS
        st[0](self, t_s)
        st[1](self, roll_rad)
        st[2](self, pitch_rad)
        st[3](self, yaw_rad)
        st[4](self, u1_mps2)
        st[5](self, roll_rate_rads)
        st[6](self, pitch_rate_rads)
        st[7](self, yaw_rate_rads)
        st[8](self, roll_accel_rads2)
        st[9](self, pitch_accel_rads2)
        st[10](self, yaw_accel_rads2)


_ATTITUDE_SETTERS = _slot_setters(AttitudeSetpoint)
_ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True, init=False)
class PositionSetpoint:
    """Desired position, velocity, acceleration (world NWU) and yaw; a shaped setpoint also gives the jerk and
    snap of its shaping (the position loop turns them into the attitude setpoint's rate and acceleration)."""

    position_m: Vec3
    velocity_mps: Vec3 = (0.0, 0.0, 0.0)
    accel_mps2: Vec3 = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    jerk_mps3: Vec3 = (0.0, 0.0, 0.0)
    snap_mps4: Vec3 = (0.0, 0.0, 0.0)

    def __init__(self, position_m: Vec3, velocity_mps: Vec3 = _ZERO3, accel_mps2: Vec3 = _ZERO3,
                 yaw_rad: float = 0.0, jerk_mps3: Vec3 = _ZERO3, snap_mps4: Vec3 = _ZERO3) -> None:
        st = _POSITION_SETTERS
        st[0](self, position_m)
        st[1](self, velocity_mps)
        st[2](self, accel_mps2)
        st[3](self, yaw_rad)
        st[4](self, jerk_mps3)
        st[5](self, snap_mps4)


_POSITION_SETTERS = _slot_setters(PositionSetpoint)


# ------------------------------------------------------------------------------------------------ the snapshot
# The per-tick records below are NamedTuples, not frozen dataclasses: one is built every tick, and a frozen
# dataclass's __init__ (object.__setattr__ per field) costs ~5x a tuple's (measured here: 2.2 µs against 0.43 µs for
# eight floats) — a cost the Pi pays ten times over in a 5 ms tick. They are as immutable and as typed.


class AxisTrace(NamedTuple):
    """One axis controller's internals after its update: the error of (4), the sliding variable s, its integral
    and filtered derivative (5) (the rate error of (24) for the PID), and the output u."""

    eps: float
    s: float
    s_int: float
    s_dot: float
    u: float


class AttitudeTick(NamedTuple):
    """What one attitude tick (200 Hz) sensed, flew on and commanded."""

    t_s: float  # the tick's time: the IMU sample's, or the tick's own without one
    euler_rad: Vec3  # ZYX angles the loop flew on (the estimate, or the mocap attitude in a failsafe)
    body_rates_rads: Vec3  # the estimator's bias-corrected body rates (FLU)
    q_wxyz: Quat  # the estimator's attitude
    setpoint: AttitudeSetpoint  # the setpoint this tick used
    axes: tuple[AxisTrace, AxisTrace, AxisTrace]  # roll, pitch, yaw
    u: tuple[float, float, float, float]  # U1..U4 achieved by the allocation (3b) [m/s², rad/s²]
    thrust_n: tuple[float, ...]  # per motor
    pulses_us: tuple[float, ...]  # per motor, as written (the disarmed pulse unless armed)
    saturated: bool  # the allocation could not meet U
    accel_mps2: Vec3  # newest specific force read (body FLU)
    gyro_rads: Vec3  # newest gyro read (body FLU), before bias correction
    imu_consecutive_failures: int
    imu_failures: int  # failed reads since start
    attitude_source: int  # flightstack.supervise.failsafe.Source the loop flew on


class PositionTick(NamedTuple):
    """What one position tick (120 Hz) saw and asked for."""

    t_s: float
    pose_position_m: Vec3  # the newest mocap pose as received (NaN before the first)
    pose_age_s: float  # its age at this tick (NaN before the first)
    position_m: Vec3  # the trusted position the loop flew on (a rejected pose or a gap: the observer's)
    velocity_mps: Vec3  # the velocity observer
    setpoint: PositionSetpoint  # from the setpoint source (mission, ground station, failsafe landing)
    axes: tuple[AxisTrace, AxisTrace, AxisTrace]  # x, y, z
    virtual_u_mps2: Vec3  # (6)
    u1_mps2: float  # U1 sent to the attitude loop
    tilt_limited: bool
    thrust_limited: bool
    phase: str  # the setpoint source's phase or mode
    mocap_latency_s: float = math.nan  # the pose delay measured behind the gyro (flightstack/estimate/latency.py)


class Snapshot(NamedTuple):
    """The vehicle after a tick: what telemetry, the flight log, the SITL recorder, the experiments and the run
    summary read, and nothing else of the runtime. `loop` says which tick made it; the other loop's record is its
    latest (so an attitude tick carries the newest position record, and the other way round)."""

    loop: str  # "attitude" | "position"
    t_s: float
    armed: bool
    failsafe: int  # flightstack.supervise.failsafe.Failsafe value (0 = none)
    action: int  # flightstack.supervise.failsafe.Action value
    attitude: AttitudeTick
    position: PositionTick
