"""A setpoint source driven by a ground station: the Mission interface (`update`, `want_armed`, `finished`, `phase`)
with flight modes that MAVLink commands switch between.

Modes (on the wire they are PX4's, `flightstack.mavlink.common.PX4_MODES`, so that MAVSDK and QGC name them):

| mode     | PX4 mode     | what the vehicle does                                                                  |
|----------|--------------|----------------------------------------------------------------------------------------|
| hold     | AUTO.LOITER  | brings the setpoint to rest and holds there; armed on the ground it idles              |
|          |              | (setpoint just below the ground); DO_REPOSITION flies to a point, then holds            |
| offboard | OFFBOARD     | follows SET_POSITION_TARGET_* setpoints (per axis: position, velocity or hold)        |
|          |              | or SET_ATTITUDE_TARGET (attitude + collective thrust)                                 |
| takeoff  | AUTO.TAKEOFF | climbs to the take-off altitude above home, then hold                                  |
| land     | AUTO.LAND    | descends until touchdown, then asks to disarm                                         |
| mission  | AUTO.MISSION | flies the uploaded items (take-off, waypoints, land, return)                          |
| rtl      | AUTO.RTL     | goes to above home at the current height, then lands                                  |

Everything here is in the stack's frames (world NWU, yaw about z up); the endpoint converts MAVLink's NED before
calling in (`flightstack.mavlink.frames`).

Arming is the ground station's decision: `want_armed` is None (no opinion) except after a touchdown in land or
an idle timeout on the ground, when it is False for one tick so that the runtime disarms.

Offboard follows PX4: the mode is refused unless setpoints are streaming; when they stop for `offboard_timeout_s`
the vehicle holds, and lands if nothing else is commanded within `offboard_loss_land_s`. Position setpoints are
approached by a "carrot" at most `offboard_max_speed_mps` and `brake_accel_mps2` that plans its stop on the target
(a step setpoint does not become a full-authority step of the position loop), with the given velocity as
feed-forward once reached; velocity setpoints are integrated into the target, reached at `brake_accel_mps2` too.

**Nothing non-finite or out of bounds reaches a setpoint.** Every input is checked here, whoever calls:

- Targets (offboard positions, DO_REPOSITION, mission waypoints, the take-off altitude) must lie in the *target
  box*: the geofence (safety.geofence_min_m/max_m) shrunk on every side by `fence_margin_m`, and not below the
  ground (z >= 0: the local origin is home, on the ground). The margin is the braking distance at the fastest
  setpoint speed, v^2 / (2 brake_accel_mps2), plus MOCAP_ERROR_M: a vehicle that stops on a target at the box's
  edge, overshooting by at most its braking distance and seen through mocap, stays inside the fence. A target
  outside is **refused** with a reason (not clamped: a substitute destination the client did not ask for is
  worse than a clear "no", and PX4 and ArduPilot refuse the same way). A mission is refused whole, naming the
  item. Velocity-integrated offboard targets have no target to refuse: they are **clamped** at the box (the
  vehicle stops at the boundary, as ArduPilot's fence avoidance does) and the feed-forward on that axis drops to 0.
- Numbers must be finite. None means "not commanded / keep" (the endpoint maps MAVLink's NaN-means-unset fields to
  None where the protocol says so); NaN or +-inf reaching this module is refused. Speeds above the vehicle's
  limits are scaled down to them (velocity to offboard_max_speed_mps, acceleration feed-forward to
  max_accel_ff_mps2, yaw rate to max_yaw_rate_rads, tilt to max_attitude_rad), as PX4's MPC_*_MAX limits do;
  a thrust outside [0, 1] or a yaw beyond +-2 pi is refused.
- A last guard checks every setpoint `update` returns (finite, inside the fence); were one ever to fail, the vehicle
  holds at the last good setpoint and `guard_trips` counts it (the tests assert it stays 0).

**Mode changes keep the setpoint continuous.** HOLD brings the *setpoint* to rest where it is (decelerating at
brake_accel_mps2 along its velocity: position and velocity continuous), never where the vehicle was measured;
RTL, LAND, mission items and repositions start from the current setpoint; a take-off item met in the air climbs
from the setpoint. So a flood of mode changes can at most hold the setpoint back: it cannot make it jump, and the
vehicle cannot swing. Leaving attitude offboard (stream lost, or its predicted stop leaving the fence) is the one
case where the vehicle was not following a position setpoint: there HOLD brakes from the vehicle's own state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from flightstack.messages import PositionSetpoint, Vec3
from flightstack.setpoints.fence import Fence
from flightstack.setpoints.missions import GoTo, Hold, Land, Phase, Takeoff, VehicleView
from flightstack.setpoints.offboard_follow import Brake, OffboardFollower, OffboardTarget

HOLD, OFFBOARD, TAKEOFF, LAND, MISSION, RTL = "hold", "offboard", "takeoff", "land", "mission", "rtl"

#: The flight modes, by name.
MODES: tuple[str, ...] = (HOLD, OFFBOARD, TAKEOFF, LAND, MISSION, RTL)

#: Position error of the mocap system plus the estimator's lag at the speeds flown here (m). Motion-capture
#: systems resolve a marker body to about a millimetre; the stack adds its latency at <= 1 m/s (a few ms).
MOCAP_ERROR_M = 0.05
#: Take-off altitudes accepted (m above home): what the Takeoff phase itself accepts.
TAKEOFF_ALTITUDE_RANGE_M = (0.1, 20.0)
#: Longest hold at a mission waypoint (s); longer values are refused as out of range.
MAX_HOLD_S = 3600.0
#: Setpoints may lie this far below the ground (m): landing and idle press the vehicle down (Land goes to -0.5 m).
BELOW_GROUND_M = 0.5


#: Mission items that fly: take-off, waypoint (a loiter-time is a waypoint with a hold), land, return, and a delay
#: (hold where the vehicle is for hold_s).
FLOWN_COMMANDS = ("takeoff", "waypoint", "land", "rtl", "delay")
#: Items done the moment they are reached, in sequence: "speed" sets the speed of the legs that follow (speed_mps;
#: None: back to cruise_speed_mps); "home" is a planned home position (ArduPilot's seq 0; the local origin stays
#: home); "noop" is an item this vehicle cannot do and may safely skip (a camera or gimbal action).
INSTANT_COMMANDS = ("speed", "home", "noop")


@dataclass(frozen=True)
class MissionItem:
    """One mission item in the stack's frame. command: one of FLOWN_COMMANDS or INSTANT_COMMANDS.

    position_m: NWU target (m), None components keep the current setpoint's; hold_s: time to stay at a waypoint
    (or to wait, for a delay); yaw_rad: None keeps the heading; altitude_m: take-off altitude above home (None: the
    default); speed_mps: a "speed" item's leg speed (m/s; None: cruise_speed_mps)."""

    command: str
    position_m: tuple[float | None, float | None, float | None] = (None, None, None)
    hold_s: float = 0.0
    yaw_rad: float | None = None
    altitude_m: float | None = None
    speed_mps: float | None = None


#: The GcsLimits fields the configuration sets (mavlink.*, same names; the others keep their defaults).
CONFIG_LIMITS = ("offboard_timeout_s", "takeoff_altitude_m", "takeoff_speed_mps", "land_speed_mps", "cruise_speed_mps",
                 "offboard_loss_land_s")


@dataclass(frozen=True)
class GcsLimits:
    """The ground-station source's speeds, timeouts and bounds (units in the names; world NWU).

    takeoff_altitude_m: take-off altitude above home when a command gives none (MAVLink p7 NaN or <= 0).
    takeoff_speed_mps, land_speed_mps: vertical speeds of the take-off ramp and the descent.
    cruise_speed_mps: speed along straight lines (mission waypoints, return, reposition).
    offboard_max_speed_mps: speed at which an offboard position target is approached (and the velocity limit).
    max_yaw_rate_rads: rate at which a yaw setpoint is approached (offboard).
    offboard_timeout_s: setpoints older than this are lost (hold). offboard_loss_land_s: then land after this.
    idle_disarm_s: armed on the ground in hold/offboard this long -> disarm (0 = never).
    ground_idle_depth_m: armed on the ground, the setpoint is this far below the arming position (idle thrust).
    airborne_height_m: above this height (world z, m) the vehicle counts as flying.
    acceptance_radius_m: a waypoint is reached within this distance.
    land_detect_s: on the ground (z < 5 cm, |vz| < 0.15 m/s) this long with a low setpoint -> landed.
    brake_accel_mps2: deceleration of the setpoint when HOLD is entered in motion (m/s^2): well inside the position
        loop's authority (accel_limit_mps2 6, tilt 30 deg -> 5.7 m/s^2), so the vehicle follows it without lag.
    max_accel_ff_mps2: offboard acceleration feed-forward is scaled down to this magnitude (m/s^2).
    max_attitude_rad: an offboard attitude target's tilt is limited to this (the position loop's max_tilt_rad).
    u1_max_mps2: an offboard thrust fraction of 1 is this collective acceleration (control.position.u1_max_mps2).
    """

    takeoff_altitude_m: float = 1.0
    takeoff_speed_mps: float = 0.5
    land_speed_mps: float = 0.4
    cruise_speed_mps: float = 0.5
    offboard_max_speed_mps: float = 1.0
    max_yaw_rate_rads: float = 1.0
    offboard_timeout_s: float = 0.5
    offboard_loss_land_s: float = 3.0
    idle_disarm_s: float = 10.0
    ground_idle_depth_m: float = 0.1
    airborne_height_m: float = 0.2
    acceptance_radius_m: float = 0.1
    land_detect_s: float = 1.0
    brake_accel_mps2: float = 2.0
    max_accel_ff_mps2: float = 3.0
    max_attitude_rad: float = math.radians(35.0)
    u1_max_mps2: float = 16.0

    def __post_init__(self) -> None:
        if not self.brake_accel_mps2 > 0.0:
            raise ValueError(f"brake_accel_mps2 must be > 0, found {self.brake_accel_mps2}")

    @staticmethod
    def config_values(cfg: Any) -> dict[str, float]:
        """The fields a Config sets: the mavlink keys of CONFIG_LIMITS, and the position loop's u1_max_mps2 and
        max_tilt_rad."""
        kw = {key: getattr(cfg.mavlink, key) for key in CONFIG_LIMITS}
        kw["u1_max_mps2"] = cfg.control.position.u1_max_mps2
        kw["max_attitude_rad"] = cfg.control.position.max_tilt_rad
        return kw


class GcsMission:
    """The MAVLink-driven setpoint source. Build it, pass it to the Vehicle as its setpoint source and to the
    endpoint. `limits` (GcsLimits) holds its speeds, timeouts and bounds; `fence` the geofence box (world NWU; None =
    no fence, a tool without a vehicle configuration); `offboard` the OFFBOARD carrot."""

    finished = False  # a ground-station session never ends by itself (the runtime stops on a signal)
    resumes_after_failsafe = True  # a failsafe landing gives the vehicle back to the ground station once down

    def __init__(self, *, fence: Fence | None = None, **limits: float):
        self.limits = GcsLimits(**limits)  # the keyword arguments are GcsLimits' fields
        self.fence = fence
        self.name = "gcs"
        self.mode = HOLD
        self.want_armed: bool | None = None
        self.airborne = False
        self.messages: list[str] = []  # for the ground station (STATUSTEXT); the endpoint drains it
        self.reached: list[int] = []  # mission items reached (MISSION_ITEM_REACHED); the endpoint drains it
        self.items: list[MissionItem] = []
        self.mission_current = 0
        self.mission_started = False  # the uploaded mission has flown an item since it was set (MISSION_CURRENT)
        self.mission_done = False  # ... and its last item is done (mission_state COMPLETE)
        self.mode_changes = 0
        self.guard_trips = 0  # setpoints the last guard had to replace (0 unless a check above has a hole)
        self._armed = False
        self._t = 0.0
        self._last: PositionSetpoint | None = None
        self._phase: Phase | None = None
        self._queue: list[Phase] = []
        self._hold_sp: PositionSetpoint | None = None
        self._ground: Vec3 = (0.0, 0.0, 0.0)
        self._idle_since = 0.0
        self._quiet_since: float | None = None
        self.offboard = OffboardFollower()  # the newest offboard target and the carrot that flies it
        self._ob_lost_t: float | None = None
        self._landed_pending = False
        self.time_scale = 1.0  # the vehicle's clock per wall second (sitl --speedup N: N)

    @classmethod
    def from_config(cls, cfg: Any, **overrides: Any) -> GcsMission:
        """Build from a Config (`GcsLimits.config_values`) and the geofence (safety.geofence_*); `overrides` are
        GcsLimits fields."""
        kw: dict[str, Any] = {"fence": Fence.from_config(cfg), **GcsLimits.config_values(cfg), **overrides}
        return cls(**kw)

    def apply_config(self, cfg: Any) -> None:
        """Take the live values of a new configuration (after a parameter set)."""
        self.limits = replace(self.limits, **GcsLimits.config_values(cfg))

    # ---------------------------------------------------------------------------------------- reporting

    @property
    def phase(self) -> str:
        if not self._armed:
            return "preflight"
        if isinstance(self._phase, Land):
            return "land"
        if isinstance(self._phase, Takeoff):
            return "takeoff"
        if self.mode == HOLD and not self.airborne:
            return "idle"
        return self.mode

    @property
    def landed_state(self) -> str:
        """"on_ground" | "takeoff" | "in_air" | "landing" (EXTENDED_SYS_STATE)."""
        if not self._armed:
            return "on_ground"
        if isinstance(self._phase, Takeoff):
            return "takeoff"
        if isinstance(self._phase, Land):
            return "landing"
        return "in_air" if self.airborne else "on_ground"

    def offboard_fresh(self, t_s: float) -> bool:
        """A setpoint arrived within offboard_timeout_s of wall time (x time_scale in the vehicle's time: a client
        streams at wall-clock rates under `sitl --speedup`)."""
        return t_s - self.offboard.target_t <= self.limits.offboard_timeout_s * self.time_scale

    # ------------------------------------------------------------------------------------------ bounds

    @property
    def fence_margin_m(self) -> float:
        """How far inside the fence targets must lie (m): the braking distance at the fastest setpoint speed,
        v^2 / (2 brake_accel_mps2), plus MOCAP_ERROR_M."""
        v = max(self.limits.cruise_speed_mps, self.limits.offboard_max_speed_mps, self.limits.takeoff_speed_mps, self.limits.land_speed_mps)
        return v * v / (2.0 * self.limits.brake_accel_mps2) + MOCAP_ERROR_M

    @property
    def target_box(self) -> Fence | None:
        """The box targets must lie in: the fence shrunk by fence_margin_m, and not below the ground (z >= 0)."""
        f = self.fence
        if f is None:
            return None
        m = self.fence_margin_m
        lo = [f.min_m[0] + m, f.min_m[1] + m, max(f.min_m[2] + m, 0.0)]
        hi = [f.max_m[0] - m, f.max_m[1] - m, f.max_m[2] - m]
        for i in range(3):
            if lo[i] > hi[i]:  # a fence narrower than twice the margin: only its middle
                lo[i] = hi[i] = 0.5 * (lo[i] + hi[i])
        return Fence((lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2]))

    def check_target(self, position_m: tuple[float | None, float | None, float | None], what: str) -> str:
        """'' if every given component is finite and inside the target box, else the reason (one line)."""
        for i, v in enumerate(position_m):
            if v is not None and not math.isfinite(v):
                return f"{what} refused: {'xyz'[i]} is {v}"
        box = self.target_box
        if box is None:
            return ""
        for i in box.outside_axes(position_m):
            return (f"{what} refused: {'xyz'[i]} = {position_m[i]:.2f} m outside the fence "
                    f"{box.describe(i)} (margin {self.fence_margin_m:.2f} m)")
        return ""

    def _check_altitude(self, altitude_m: float, what: str) -> str:
        lo, hi = TAKEOFF_ALTITUDE_RANGE_M
        if not lo <= altitude_m <= hi:
            return f"{what} refused: altitude {altitude_m:g} m outside [{lo:g}, {hi:g}]"
        return self.check_target((None, None, altitude_m), what)

    def check_item(self, item: MissionItem) -> tuple[str, int]:
        """('', -1) if the item can be flown, else (reason, the offending axis 0/1/2 or -1 for another field)."""
        if item.command not in FLOWN_COMMANDS + INSTANT_COMMANDS:
            return f"unknown command {item.command!r}", -1
        if item.speed_mps is not None and not (math.isfinite(item.speed_mps) and item.speed_mps > 0.0):
            return f"speed {item.speed_mps} m/s: > 0 expected (or no change)", -1
        if item.yaw_rad is not None and not (math.isfinite(item.yaw_rad) and abs(item.yaw_rad) <= 2.0 * math.pi):
            return f"yaw {item.yaw_rad} rad not finite or beyond 2 pi", -1
        if not (math.isfinite(item.hold_s) and 0.0 <= item.hold_s <= MAX_HOLD_S):
            return f"hold {item.hold_s} s outside [0, {MAX_HOLD_S:g}]", -1
        if item.command == "takeoff":
            alt = item.altitude_m if item.altitude_m is not None and item.altitude_m > 0 else self.limits.takeoff_altitude_m
            reason = self._check_altitude(alt, "takeoff")
            if reason:
                return reason, 2
        if item.command == "waypoint":
            box = self.target_box
            for i, v in enumerate(item.position_m):
                if v is not None and not math.isfinite(v):
                    return f"{'xyz'[i]} is {v}", i
            if box is not None:
                axes = box.outside_axes(item.position_m)
                if axes:
                    i = axes[0]
                    return (f"{'xyz'[i]} = {item.position_m[i]:.2f} m outside the fence {box.describe(i)} "
                            f"(margin {self.fence_margin_m:.2f} m)"), i
        return "", -1

    # ----------------------------------------------------------------------------------------- commands

    def can_arm(self, t_s: float) -> tuple[bool, str]:
        """Whether the current mode allows arming (the stack's own readiness is checked by stack.arm())."""
        if self.mode == OFFBOARD and not self.offboard_fresh(t_s):
            return False, "arming in OFFBOARD needs a setpoint stream"
        if self.mode == TAKEOFF:  # arming climbs to the default altitude with no command to refuse: check it here
            reason = self._check_altitude(self.limits.takeoff_altitude_m, "arming in TAKEOFF (mavlink.takeoff_altitude_m)")
            if reason:
                return False, reason
        if self.mode in (LAND, RTL):
            return False, f"cannot arm in {self.mode.upper()}: switch to HOLD"
        if self.mode == MISSION and not self._mission_can_start(on_ground=True):
            return False, "mission: the current item must be a takeoff"
        return True, ""

    def can_disarm(self) -> tuple[bool, str]:
        if self.airborne:
            return False, "in the air: land first (or force-disarm)"
        return True, ""

    def set_mode(self, mode: str, t_s: float, view: VehicleView) -> tuple[bool, str]:
        """Switch mode (DO_SET_MODE / SET_MODE). Returns (accepted, reason if refused). The setpoint stays
        continuous across the switch (module docstring)."""
        if mode not in MODES:
            return False, f"unknown mode {mode!r}"
        armed = view.armed
        if mode == self.mode and mode not in (TAKEOFF, HOLD):
            return True, ""
        if mode == OFFBOARD:
            if not self.offboard_fresh(t_s):
                return False, "OFFBOARD refused: no setpoint stream"
            self._enter_offboard(t_s, view)
        elif mode == HOLD:
            if self.mode == HOLD and not isinstance(self._phase, GoTo):
                return True, ""  # already holding (or braking to a hold): nothing to change
            self._enter_hold(view)
        elif mode == TAKEOFF:
            return self.takeoff(None, t_s, view)
        elif mode == LAND:
            if not armed:
                return False, "LAND refused: disarmed (already on the ground)"
            self._set_mode(LAND)
            self._start_phases([Land(self.limits.land_speed_mps)], t_s, view)
        elif mode == RTL:
            if not (armed and self.airborne):
                return False, "RTL refused: not flying"
            self._set_mode(RTL)
            self._start_phases(self._rtl_phases(view), t_s, view)
        elif mode == MISSION:
            if not self.items:
                return False, "MISSION refused: no mission uploaded"
            if armed and not self.airborne and not self._mission_can_start(on_ground=True):
                return False, "MISSION refused: on the ground and the current item is not a takeoff"
            if self.mission_done:  # a completed mission flown again starts over, as on PX4
                self.mission_current, self.mission_done = 0, False
            self._set_mode(MISSION)
            if armed:
                self._start_item(t_s, view)
        self._ob_lost_t = None
        return True, ""

    def takeoff(self, altitude_m: float | None, t_s: float, view: VehicleView) -> tuple[bool, str]:
        """MAV_CMD_NAV_TAKEOFF: climb to altitude_m above home (None or <= 0: the default; must be finite, in
        TAKEOFF_ALTITUDE_RANGE_M and inside the target box)."""
        if altitude_m is not None and not math.isfinite(altitude_m):
            return False, f"takeoff refused: altitude {altitude_m}"
        alt = self.limits.takeoff_altitude_m if altitude_m is None or not altitude_m > 0.0 else float(altitude_m)
        if not view.armed:
            return False, "takeoff refused: disarmed"
        if self.mode == TAKEOFF and isinstance(self._phase, Takeoff):
            return True, ""  # a resend (confirmation + 1): idempotent
        if self.airborne:
            return False, "takeoff refused: already in the air"
        reason = self._check_altitude(alt, "takeoff")
        if reason:
            return False, reason
        self._set_mode(TAKEOFF)
        self._start_takeoff(alt, t_s, view)
        self._ob_lost_t = None
        return True, ""

    def reposition(self, position_m: tuple[float | None, float | None, float | None], yaw_rad: float | None,
                   speed_mps: float | None, t_s: float, view: VehicleView) -> tuple[bool, str]:
        """MAV_CMD_DO_REPOSITION: fly in a straight line from the current setpoint to position_m (None components:
        keep the setpoint's) at speed_mps (None: cruise; capped at offboard_max_speed_mps), turn to yaw_rad (None:
        keep), then hold there (mode HOLD). Refused on the ground and outside the target box."""
        if not (view.armed and self.airborne):
            return False, "reposition refused: not flying"
        reason = self.check_target(position_m, "reposition")
        if reason:
            return False, reason
        if yaw_rad is not None and not (math.isfinite(yaw_rad) and abs(yaw_rad) <= 2.0 * math.pi):
            return False, f"reposition refused: yaw {yaw_rad} rad"
        if speed_mps is not None and not (math.isfinite(speed_mps) and speed_mps > 0.0):
            return False, f"reposition refused: speed {speed_mps} m/s"
        speed = min(speed_mps or self.limits.cruise_speed_mps, self.limits.offboard_max_speed_mps)
        last = self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        target = tuple(last.position_m[i] if position_m[i] is None else float(position_m[i]) for i in range(3))
        self._set_mode(HOLD)
        self._start_phases([GoTo(target, speed, self.limits.acceptance_radius_m, yaw_rad=yaw_rad)], t_s, view)
        self._ob_lost_t = None
        return True, ""

    def offboard_setpoint(self, t_s: float, target: OffboardTarget) -> tuple[bool, str]:
        """A setpoint message (SET_POSITION_TARGET_*): checked, stored, and counts as proof of life. Refused (with
        the reason) when a value is non-finite, a position is outside the target box or a yaw beyond 2 pi;
        velocity, acceleration and yaw rate are scaled down to the vehicle's limits."""
        values = [v for v in (*target.position_m, *target.velocity_mps, target.yaw_rad, target.yaw_rate_rads)
                  if v is not None] + list(target.accel_mps2 or ())
        if not all(math.isfinite(v) for v in values):
            return False, "setpoint refused: non-finite value"
        if all(p is None for p in target.position_m) and all(v is None for v in target.velocity_mps) and (
                target.yaw_rad is None and target.yaw_rate_rads is None):
            return False, "setpoint refused: nothing this vehicle can follow (acceleration or force only)"
        reason = self.check_target(target.position_m, "setpoint")
        if reason:
            return False, reason
        if target.yaw_rad is not None and abs(target.yaw_rad) > 2.0 * math.pi:
            return False, f"setpoint refused: yaw {target.yaw_rad:g} rad beyond 2 pi"
        vel = _scaled(target.velocity_mps, self.limits.offboard_max_speed_mps)
        acc = target.accel_mps2
        if acc is not None:
            acc = _scaled(acc, self.limits.max_accel_ff_mps2)  # type: ignore[assignment]
        rate = target.yaw_rate_rads
        if rate is not None:
            rate = min(max(rate, -self.limits.max_yaw_rate_rads), self.limits.max_yaw_rate_rads)
        target = OffboardTarget(target.position_m, vel, acc, target.yaw_rad, rate)  # type: ignore[arg-type]
        self.offboard.accept(target, t_s, following=self.mode == OFFBOARD)
        return True, ""

    def attitude_setpoint(self, t_s: float, roll_rad: float, pitch_rad: float, thrust_frac: float) -> tuple[bool, str]:
        """SET_ATTITUDE_TARGET in offboard: roll/pitch (stack frame) and collective thrust as a fraction of
        control.position.u1_max_mps2. Counts as proof of life of the offboard stream. Non-finite values and a
        thrust outside [0, 1] are refused; the tilt is limited to max_attitude_rad (the position loop's limit)."""
        if not all(math.isfinite(v) for v in (roll_rad, pitch_rad, thrust_frac)):
            return False, "attitude setpoint refused: non-finite value"
        if not 0.0 <= thrust_frac <= 1.0:
            return False, f"attitude setpoint refused: thrust {thrust_frac:g} outside [0, 1]"
        lim = self.limits.max_attitude_rad
        roll = max(-lim, min(lim, roll_rad))
        pitch = max(-lim, min(lim, pitch_rad))
        self.offboard.accept_attitude(roll, pitch, thrust_frac, t_s)
        return True, ""

    def _attitude_active(self, t_s: float) -> bool:
        return self.mode == OFFBOARD and self.offboard.attitude_fresh(t_s, self.limits.offboard_timeout_s * self.time_scale)

    def attitude_override(self, t_s: float) -> tuple[float, ...] | None:
        """While offboard with a fresh attitude stream: (roll, pitch, 0, 0, U1) for the runtime."""
        if not self._attitude_active(t_s):
            return None
        roll, pitch, thrust = self.offboard.attitude  # type: ignore[misc]
        return (roll, pitch, 0.0, 0.0, thrust * self.limits.u1_max_mps2)

    def adopt(self, t_s: float, view: VehicleView, last: PositionSetpoint) -> None:
        """Take the vehicle over from another setpoint source (a scripted mission a pilot takes over) whose last
        setpoint was `last`: HOLD from there, braking first if it moves, so the switch is as continuous as any mode
        change here. Armed, the vehicle counts as flying (a scripted mission arms at its take-off): the land detector,
        not a height threshold, decides when it is down. The caller then applies the commanded mode."""
        self._t = t_s
        self._armed = view.armed
        self.airborne = view.armed
        self.want_armed = None
        self._phase = None
        self._queue = []
        self._ob_lost_t = None
        self._landed_pending = False
        self._quiet_since = None
        self._idle_since = t_s
        self._ground = view.position_m
        self._last = last
        self._enter_hold(view)

    def set_items(self, items: list[MissionItem]) -> tuple[bool, str]:
        """A new mission (upload complete), checked whole: one item that cannot be flown refuses all of them (the
        old mission stays). Flying it in mission mode restarts at item 0 -> hold."""
        for i, item in enumerate(items):
            reason, _ = self.check_item(item)
            if reason:
                return False, f"mission refused: item {i}: {reason}"
        self.items = list(items)
        self.mission_current = 0
        self.mission_started = self.mission_done = False
        if self.mode == MISSION and self._armed:
            self._enter_hold(None)
            self.messages.append("mission replaced: hold")
        return True, ""

    def set_current(self, seq: int, t_s: float, view: VehicleView) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.mission_current = seq
        self.mission_done = False
        if self.mode == MISSION and self._armed:
            self._start_item(t_s, view)
        return True

    # ----------------------------------------------------------------------------------- the Mission API

    def update(self, t_s: float, view: VehicleView) -> PositionSetpoint:
        """Setpoint for this position tick (world NWU)."""
        self._t = t_s
        armed = view.armed
        if armed and not self._armed:
            self._on_armed(t_s, view)
        elif not armed and self._armed:
            self._on_disarmed(view)
        self._armed = armed
        if not armed:
            if self.want_armed is False:
                self.want_armed = None
            sp = PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
            self._last = sp
            return sp
        self._supervise(t_s, view)
        sp = self._guard(self._step(t_s, view), view)
        self._last = sp
        return sp

    # --------------------------------------------------------------------------------------- internals

    def _guard(self, sp: PositionSetpoint, view: VehicleView) -> PositionSetpoint:
        """SAFETY: the last check of every setpoint flown: finite, and inside the fence (down to BELOW_GROUND_M
        under the ground). The checks on input make this unreachable; if it ever trips, hold at the last good
        setpoint and count it."""
        values = (*sp.position_m, *sp.velocity_mps, *sp.accel_mps2, sp.yaw_rad)
        f = self.fence
        inside = f is None or all(
            lo <= v <= hi for v, lo, hi in zip(sp.position_m, (f.min_m[0], f.min_m[1],
                                                               min(f.min_m[2], -BELOW_GROUND_M)), f.max_m))
        if inside and all(math.isfinite(v) for v in values):
            return sp
        self.guard_trips += 1
        last = self._last
        if last is None or not all(math.isfinite(v) for v in (*last.position_m, last.yaw_rad)):
            last = PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        pos = f.clamp(last.position_m) if f is not None else last.position_m
        safe = PositionSetpoint(pos, yaw_rad=last.yaw_rad)
        self.messages.append(f"setpoint guard: invalid setpoint in {self.mode.upper()} replaced: hold")
        self._set_mode(HOLD)
        self._hold_sp = safe
        return safe

    def _set_mode(self, mode: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self.mode_changes += 1
        self._phase = None
        self._queue = []

    def _on_armed(self, t_s: float, view: VehicleView) -> None:
        self._armed = True
        self._ground = view.position_m
        self._idle_since = t_s
        self._quiet_since = None
        self._landed_pending = False
        self.airborne = view.position_m[2] > self.limits.airborne_height_m
        self._last = PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        self._hold_sp = None
        if self.mode == TAKEOFF:
            self._start_takeoff(self.limits.takeoff_altitude_m, t_s, view)
        elif self.mode == OFFBOARD:
            self._enter_offboard(t_s, view)
        elif self.mode == MISSION:
            self._start_item(t_s, view)

    def _on_disarmed(self, view: VehicleView) -> None:
        self.airborne = False
        self._phase = None
        self._queue = []
        self._ob_lost_t = None
        if self.mode in (LAND, TAKEOFF, RTL) or self._landed_pending:
            self._set_mode(HOLD)
        self._landed_pending = False
        self._hold_sp = None

    def _start_takeoff(self, altitude_m: float, t_s: float, view: VehicleView) -> None:
        self._start_phases([Takeoff(altitude_m, self.limits.takeoff_speed_mps)], t_s, view)
        # The vehicle is leaving the ground: from now on HOLD holds the setpoint's height (a hover), never the
        # ground idle below it, and the land detector (not a height threshold) decides when it is down again.
        self.airborne = True

    def _enter_hold(self, view: VehicleView | None) -> None:
        """HOLD: bring the current setpoint to rest where it is (Brake), then hold there."""
        self._set_mode(HOLD)
        start = self._last
        if start is None:
            if view is None:
                return
            start = PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        if not _moving(start):
            self._hold_at(start)
            return
        self._phase = Brake(self.limits.brake_accel_mps2, self.fence)
        self._phase.start(self._t, view, start)  # type: ignore[arg-type]
        self._hold_sp = None

    def _hold_at(self, sp: PositionSetpoint) -> None:
        self._set_mode(HOLD)
        self._hold_sp = PositionSetpoint(sp.position_m, yaw_rad=sp.yaw_rad)
        self._idle_since = self._t

    def _enter_offboard(self, t_s: float, view: VehicleView) -> None:
        self._set_mode(OFFBOARD)
        start = view.position_m
        brake = None
        if self.airborne and self._last is not None:
            start = self._last.position_m
            if _moving(self._last):  # brake first, then the carrot leaves from where the setpoint stopped
                brake = Brake(self.limits.brake_accel_mps2, self.fence)
                brake.start(self._t, view, self._last)
                start = brake.stop_m
        yaw = self._last.yaw_rad if self._last is not None and view.armed else view.yaw_rad
        self.offboard.start(t_s, start, yaw, brake)

    def _start_phases(self, phases: list[Phase], t_s: float, view: VehicleView) -> None:
        """Fly `phases` from the current setpoint. If that setpoint is moving, it is first brought to rest (Brake):
        a new leg never starts with the old leg's speed in another direction, so whatever the sequence of mode
        changes, the setpoint's position and velocity stay continuous and it never accelerates harder than
        brake_accel_mps2 except from rest."""
        last = self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        if _moving(last):
            phases = [Brake(self.limits.brake_accel_mps2, self.fence)] + list(phases)
        self._queue = list(phases[1:])
        self._phase = phases[0]
        self._phase.start(t_s, view, last)

    def _rtl_phases(self, view: VehicleView) -> list[Phase]:
        z = self._last.position_m[2] if self._last is not None else view.position_m[2]
        return [GoTo((0.0, 0.0, z), self.limits.cruise_speed_mps, self.limits.acceptance_radius_m), Land(self.limits.land_speed_mps)]

    def _mission_can_start(self, on_ground: bool) -> bool:
        if not self.items:
            return False
        if not on_ground:
            return True
        i = self._next_flown(self.mission_current)
        return i < len(self.items) and self.items[i].command == "takeoff"

    def _next_flown(self, i: int) -> int:
        """The first item at or after `i` that flies (len(items) if none)."""
        while i < len(self.items) and self.items[i].command in INSTANT_COMMANDS:
            i += 1
        return i

    def leg_speed_mps(self, seq: int) -> float:
        """The speed of the legs at item `seq` (m/s): the last "speed" item before it, else cruise_speed_mps; never
        above offboard_max_speed_mps (the speed the fence margin is computed for)."""
        speed = self.limits.cruise_speed_mps
        for item in self.items[:seq]:
            if item.command == "speed":
                speed = self.limits.cruise_speed_mps if item.speed_mps is None else item.speed_mps
        return min(speed, max(self.limits.cruise_speed_mps, self.limits.offboard_max_speed_mps))

    def _start_item(self, t_s: float, view: VehicleView) -> None:
        if self.airborne or (self.mission_current < len(self.items)
                             and self.items[self._next_flown(self.mission_current)].command == "takeoff"):
            while self.mission_current < len(self.items) and self.items[self.mission_current].command in \
                    INSTANT_COMMANDS:  # done as they are reached: MISSION_ITEM_REACHED for each, in order
                self.reached.append(self.mission_current)
                self.mission_current += 1
        if self.mission_current >= len(self.items):
            self.messages.append("mission complete: hold")
            self.mission_current = len(self.items) - 1
            self.mission_done = True
            self._enter_hold(view)
            return
        self.mission_started = True
        item = self.items[self.mission_current]
        if not self.airborne and item.command != "takeoff":
            self.messages.append("mission: on the ground and the current item is not a takeoff: hold")
            self._enter_hold(view)
            return
        self._phase = None
        last = self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        alt = item.altitude_m if item.altitude_m is not None and item.altitude_m > 0 else self.limits.takeoff_altitude_m
        if item.command == "takeoff" and not self.airborne:
            self._start_takeoff(alt, t_s, view)
            return
        if item.command == "takeoff":  # met in the air: climb (or descend) from the setpoint, not from the ground
            x, y, _ = last.position_m
            phases: list[Phase] = [GoTo((x, y, alt), self.limits.takeoff_speed_mps, self.limits.acceptance_radius_m)]
        elif item.command == "waypoint":
            target = tuple(last.position_m[i] if item.position_m[i] is None else item.position_m[i]
                           for i in range(3))
            phases = [GoTo(target, self.leg_speed_mps(self.mission_current), self.limits.acceptance_radius_m,
                           yaw_rad=item.yaw_rad)]
            if item.hold_s > 0.0:
                phases.append(Hold(item.hold_s))
        elif item.command == "delay":
            phases = [Hold(item.hold_s)]
        elif item.command == "land":
            phases = [Land(self.limits.land_speed_mps)]
        else:  # rtl
            phases = self._rtl_phases(view)
        self._start_phases(phases, t_s, view)

    def _supervise(self, t_s: float, view: VehicleView) -> None:
        z = view.position_m[2]
        if not self.airborne and z > self.limits.airborne_height_m:
            self.airborne = True
        if self.mode == OFFBOARD and not self.offboard_fresh(t_s):
            self._leave_offboard(view, "offboard setpoints lost: hold")
            self._ob_lost_t = t_s
        elif self._attitude_active(t_s) and self._stop_leaves_fence(view):
            self._leave_offboard(view, "offboard attitude would leave the fence: hold")
        if (self._ob_lost_t is not None and self.mode == HOLD
                and t_s - self._ob_lost_t >= self.limits.offboard_loss_land_s):
            self._ob_lost_t = None
            if self.airborne:
                self.messages.append("offboard lost: landing")
                self._set_mode(LAND)
                self._start_phases([Land(self.limits.land_speed_mps)], t_s, view)
        # land detector for hold/offboard (the land phase has its own)
        if self.airborne and self.mode in (HOLD, OFFBOARD) and self._last is not None:
            touching = z < 0.05 and abs(view.velocity_mps[2]) < 0.15 and self._last.position_m[2] <= 0.1
            if not touching:
                self._quiet_since = None
            elif self._quiet_since is None:
                self._quiet_since = t_s
            elif t_s - self._quiet_since >= self.limits.land_detect_s:
                self.airborne = False
                self._quiet_since = None
                self._idle_since = t_s
                self._ground = view.position_m
                self._phase = None
                self._hold_sp = None
                self.messages.append("landed")
        if self.airborne or self.mode not in (HOLD, OFFBOARD):
            self._idle_since = t_s
        elif self.limits.idle_disarm_s > 0.0 and t_s - self._idle_since >= self.limits.idle_disarm_s:
            self._idle_since = t_s
            self.want_armed = False
            self.messages.append("auto-disarm: idle on the ground")

    def _leave_offboard(self, view: VehicleView, why: str) -> None:
        """OFFBOARD -> HOLD, braking from the setpoint (in attitude offboard the setpoint is the vehicle's own
        state: `_offboard_step`)."""
        self.offboard.attitude = None
        self._enter_hold(view)
        self.messages.append(why)

    def _stop_leaves_fence(self, view: VehicleView) -> bool:
        """Attitude offboard: would a HOLD now (braking at brake_accel_mps2) stop outside the fence shrunk by the
        mocap error? An attitude target has no position to check on receipt, so the vehicle checks where it goes."""
        f = self.fence
        if f is None:
            return False
        p, v = view.position_m, view.velocity_mps
        speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        k = speed / (2.0 * self.limits.brake_accel_mps2)
        stop = tuple(pi + vi * k for pi, vi in zip(p, v))
        m = MOCAP_ERROR_M
        return any(not lo + m <= s <= hi - m for s, lo, hi in zip(stop[:2], f.min_m[:2], f.max_m[:2])) or \
            stop[2] > f.max_m[2] - m

    def _step(self, t_s: float, view: VehicleView) -> PositionSetpoint:
        if self.mode == OFFBOARD:
            return self._offboard_step(t_s, view)
        if self._phase is not None:
            return self._run_phases(t_s, view)
        # hold
        if not self.airborne:
            gx, gy, gz = self._ground
            yaw = self._last.yaw_rad if self._last is not None else view.yaw_rad
            return PositionSetpoint((gx, gy, gz - self.limits.ground_idle_depth_m), yaw_rad=yaw)
        if self._hold_sp is None:
            last = self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
            self._hold_sp = PositionSetpoint(last.position_m, yaw_rad=last.yaw_rad)
        return self._hold_sp

    def _run_phases(self, t_s: float, view: VehicleView) -> PositionSetpoint:
        phase = self._phase
        assert phase is not None
        while phase.done(t_s, view):
            if isinstance(phase, Takeoff):
                self.airborne = True
            elif isinstance(phase, Land):
                self.airborne = False
                self.want_armed = False
                self._landed_pending = True
                if self.mode == MISSION:
                    self.reached.append(self.mission_current)
                    # what follows a landing cannot fly: the instant items after it (MAVSDK's gimbal release)
                    # are done with it, so the mission reads complete
                    while (self.mission_current + 1 < len(self.items)
                           and self.items[self.mission_current + 1].command in INSTANT_COMMANDS):
                        self.mission_current += 1
                        self.reached.append(self.mission_current)
                    self.mission_done = self.mission_current == len(self.items) - 1
                self.messages.append("landed: disarming")
                return self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
            last = phase.setpoint(t_s, view)  # where this phase ends: the next starts there, at rest
            if self._queue:
                phase = self._phase = self._queue.pop(0)
                phase.start(t_s, view, last)
                continue
            # the sequence is complete
            self._phase = None
            if self.mode == MISSION:
                self.reached.append(self.mission_current)
                self.mission_current += 1
                if self.mission_current < len(self.items):
                    self._last = PositionSetpoint(last.position_m, yaw_rad=last.yaw_rad)
                    self._start_item(t_s, view)
                    if self._phase is not None:
                        phase = self._phase
                        continue
                    return self._step(t_s, view)
                self.messages.append("mission complete: hold")
                self.mission_current = len(self.items) - 1
                self.mission_done = True
            self._hold_at(last)
            return self._hold_sp  # type: ignore[return-value]
        return phase.setpoint(t_s, view)

    def _offboard_step(self, t_s: float, view: VehicleView) -> PositionSetpoint:
        return self.offboard.step(t_s, view, self.target_box, self._attitude_active(t_s), self.limits.offboard_max_speed_mps,
                                  self.limits.brake_accel_mps2, self.limits.max_yaw_rate_rads)


def _moving(sp: PositionSetpoint) -> bool:
    v = sp.velocity_mps
    return v[0] * v[0] + v[1] * v[1] + v[2] * v[2] > 1e-12


def _scaled(v: tuple[float | None, ...], limit: float) -> tuple[float | None, ...]:
    """The given components scaled together so that their norm is at most `limit` (None stays None)."""
    norm = math.hypot(*(c for c in v if c is not None))
    if norm <= limit:
        return v
    k = limit / norm
    return tuple(None if c is None else c * k for c in v)
