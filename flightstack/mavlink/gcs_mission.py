"""A setpoint source driven by a ground station: the Mission interface (`update`, `want_armed`, `finished`, `phase`)
with flight modes that MAVLink commands switch between.

Modes, with PX4's custom_mode encoding (main mode in byte 2, sub mode in byte 3) so that MAVSDK and QGC decode
them (reference/mavlink.md §0.4, §4):

| mode     | PX4 (main, sub)     | what the vehicle does                                                           |
|----------|---------------------|---------------------------------------------------------------------------------|
| hold     | AUTO.LOITER (4, 3)  | holds where it is; armed on the ground it idles (setpoint just below the ground)  |
| offboard | OFFBOARD (6, 0)     | follows SET_POSITION_TARGET_* setpoints (per axis: position, velocity or hold)  |
| takeoff  | AUTO.TAKEOFF (4, 2) | climbs to the take-off altitude above home, then hold                            |
| land     | AUTO.LAND (4, 6)    | descends until touchdown, then asks to disarm                                   |
| mission  | AUTO.MISSION (4, 4) | flies the uploaded items (take-off, waypoints, land, return)                    |
| rtl      | AUTO.RTL (4, 5)     | goes to above home at the current height, then lands                            |

POSCTL (3) is accepted as hold (there are no sticks). Everything here is in the stack's frames (world NWU, yaw
about z up); the endpoint converts MAVLink's NED before calling in (`frames`).

Arming is the ground station's decision: `want_armed` is None (no opinion) except after a touchdown in land or
an idle timeout on the ground, when it is False for one tick so that the runtime disarms.

Offboard follows PX4 (reference/mavlink.md §4): the mode is refused unless setpoints are streaming; when they stop
for `offboard_timeout_s` the vehicle holds, and lands if nothing else is commanded within `offboard_loss_land_s`.
Position setpoints are approached along a straight line at most `offboard_max_speed_mps` (a step setpoint does
not become a full-authority step of the position loop), with the given velocity as feed-forward once reached.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from flightstack.messages import PositionSetpoint, Vec3
from flightstack.missions import GoTo, Hold, Land, Phase, Takeoff, VehicleView
from flightstack.rotation import wrap_pi

# PX4 main modes (px4_custom_mode.h) and AUTO sub modes.
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6

HOLD, OFFBOARD, TAKEOFF, LAND, MISSION, RTL = "hold", "offboard", "takeoff", "land", "mission", "rtl"

MODES: dict[str, tuple[int, int]] = {
    HOLD: (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
    OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
    TAKEOFF: (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
    LAND: (PX4_MAIN_AUTO, PX4_AUTO_LAND),
    MISSION: (PX4_MAIN_AUTO, PX4_AUTO_MISSION),
    RTL: (PX4_MAIN_AUTO, PX4_AUTO_RTL),
}


def custom_mode(mode: str) -> int:
    """HEARTBEAT.custom_mode of a mode in PX4's encoding: main << 16 | sub << 24."""
    main, sub = MODES[mode]
    return (main << 16) | (sub << 24)


def mode_from_px4(main: int, sub: int) -> str | None:
    """The mode for DO_SET_MODE(p2 = main, p3 = sub) or SET_MODE's custom_mode; None if not supported."""
    if main == PX4_MAIN_POSCTL:
        return HOLD
    for name, (m, s) in MODES.items():
        if m == main and s == sub:
            return name
    return None


def mode_from_custom_mode(value: int) -> str | None:
    """Decode a PX4-encoded custom_mode (SET_MODE)."""
    return mode_from_px4((value >> 16) & 0xFF, (value >> 24) & 0xFF)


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


@dataclass(frozen=True)
class MissionItem:
    """One mission item in the stack's frame. command: "takeoff" | "waypoint" | "land" | "rtl".

    position_m: NWU target (m), None components keep the current setpoint's; hold_s: time to stay at a waypoint;
    yaw_rad: None keeps the heading; altitude_m: take-off altitude above home (None: the default)."""

    command: str
    position_m: tuple[float | None, float | None, float | None] = (None, None, None)
    hold_s: float = 0.0
    yaw_rad: float | None = None
    altitude_m: float | None = None


class GcsMission:
    """The MAVLink-driven setpoint source. Build it, pass it to the FlightStack as its mission and to the endpoint.

    Parameters (units in the names)
    ----------
    takeoff_altitude_m: take-off altitude above home when a command gives none (MAVLink p7 NaN or <= 0).
    takeoff_speed_mps, land_speed_mps: vertical speeds of the take-off ramp and the descent.
    cruise_speed_mps: speed along straight lines (mission waypoints, return).
    offboard_max_speed_mps: speed at which an offboard position target is approached.
    max_yaw_rate_rads: rate at which a yaw setpoint is approached (offboard).
    offboard_timeout_s: setpoints older than this are lost (hold). offboard_loss_land_s: then land after this.
    idle_disarm_s: armed on the ground in hold/offboard this long -> disarm (0 = never).
    ground_idle_depth_m: armed on the ground, the setpoint is this far below the arming position (idle thrust).
    airborne_height_m: above this height (world z, m) the vehicle counts as flying.
    acceptance_radius_m: a waypoint is reached within this distance.
    land_detect_s: on the ground (z < 5 cm, |vz| < 0.15 m/s) this long with a low setpoint -> landed.
    """

    finished = False  # a ground-station session never ends by itself (the runtime stops on a signal)

    def __init__(self, *, takeoff_altitude_m: float = 1.0, takeoff_speed_mps: float = 0.5,
                 land_speed_mps: float = 0.4, cruise_speed_mps: float = 0.5, offboard_max_speed_mps: float = 1.0,
                 max_yaw_rate_rads: float = 1.0, offboard_timeout_s: float = 0.5,
                 offboard_loss_land_s: float = 3.0, idle_disarm_s: float = 10.0, ground_idle_depth_m: float = 0.1,
                 airborne_height_m: float = 0.2, acceptance_radius_m: float = 0.1, land_detect_s: float = 1.0):
        self.takeoff_altitude_m = takeoff_altitude_m
        self.takeoff_speed_mps = takeoff_speed_mps
        self.land_speed_mps = land_speed_mps
        self.cruise_speed_mps = cruise_speed_mps
        self.offboard_max_speed_mps = offboard_max_speed_mps
        self.max_yaw_rate_rads = max_yaw_rate_rads
        self.offboard_timeout_s = offboard_timeout_s
        self.offboard_loss_land_s = offboard_loss_land_s
        self.idle_disarm_s = idle_disarm_s
        self.ground_idle_depth_m = ground_idle_depth_m
        self.airborne_height_m = airborne_height_m
        self.acceptance_radius_m = acceptance_radius_m
        self.land_detect_s = land_detect_s
        self.name = "gcs"
        self.mode = HOLD
        self.want_armed: bool | None = None
        self.airborne = False
        self.messages: list[str] = []  # for the ground station (STATUSTEXT); the endpoint drains it
        self.reached: list[int] = []  # mission items reached (MISSION_ITEM_REACHED); the endpoint drains it
        self.items: list[MissionItem] = []
        self.mission_current = 0
        self.mode_changes = 0
        self._armed = False
        self._t = 0.0
        self._last: PositionSetpoint | None = None
        self._phase: Phase | None = None
        self._queue: list[Phase] = []
        self._hold_sp: PositionSetpoint | None = None
        self._ground: Vec3 = (0.0, 0.0, 0.0)
        self._idle_since = 0.0
        self._quiet_since: float | None = None
        self._ob: OffboardTarget | None = None
        self._ob_t = -math.inf  # time of the newest offboard setpoint
        self._att: tuple[float, float, float] | None = None  # offboard attitude target (roll, pitch, thrust)
        self._att_t = -math.inf
        self.max_attitude_rad = math.radians(35.0)
        self.u1_max_mps2 = 16.0
        self._ob_lost_t: float | None = None
        self._ob_prev_t: float | None = None
        self._carrot: list[float] = [0.0, 0.0, 0.0]
        self._ob_des: list[float] = [0.0, 0.0, 0.0]
        self._ob_yaw_des = 0.0
        self._yaw_sp = 0.0
        self._landed_pending = False

    @classmethod
    def from_config(cls, cfg: Any, **overrides: Any) -> GcsMission:
        """Build from a Config: mavlink.offboard_timeout_s, plus the optional mavlink keys of params.OPTIONAL."""
        kw: dict[str, Any] = {"offboard_timeout_s": cfg.mavlink.offboard_timeout_s}
        for key in ("takeoff_altitude_m", "takeoff_speed_mps", "land_speed_mps", "cruise_speed_mps",
                    "offboard_loss_land_s"):
            if hasattr(cfg.mavlink, key):
                kw[key] = getattr(cfg.mavlink, key)
        kw.update(overrides)
        mission = cls(**kw)
        mission.u1_max_mps2 = cfg.control.position.u1_max_mps2
        mission.max_attitude_rad = cfg.control.position.max_tilt_rad
        return mission

    def apply_config(self, cfg: Any) -> None:
        """Take the live values of a new configuration (after a parameter set)."""
        self.offboard_timeout_s = cfg.mavlink.offboard_timeout_s
        for key in ("takeoff_altitude_m", "takeoff_speed_mps", "land_speed_mps", "cruise_speed_mps",
                    "offboard_loss_land_s"):
            if hasattr(cfg.mavlink, key):
                setattr(self, key, getattr(cfg.mavlink, key))

    # ---------------------------------------------------------------------------------------- reporting

    @property
    def custom_mode(self) -> int:
        return custom_mode(self.mode)

    @property
    def phase_log(self) -> list[tuple[str, float]]:
        """The built-in Mission's (phase name, start time s) log, read by the SITL summary. A ground-station session
        has no fixed phase list (the modes are reported in HEARTBEAT), so it is empty."""
        return []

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
        return t_s - self._ob_t <= self.offboard_timeout_s

    # ----------------------------------------------------------------------------------------- commands

    def can_arm(self, t_s: float) -> tuple[bool, str]:
        """Whether the current mode allows arming (the stack's own readiness is checked by stack.arm())."""
        if self.mode == OFFBOARD and not self.offboard_fresh(t_s):
            return False, "arming in OFFBOARD needs a setpoint stream"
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
        """Switch mode (DO_SET_MODE / SET_MODE). Returns (accepted, reason if refused)."""
        if mode not in MODES:
            return False, f"unknown mode {mode!r}"
        armed = view.armed
        if mode == self.mode and mode != TAKEOFF:
            return True, ""
        if mode == OFFBOARD:
            if not self.offboard_fresh(t_s):
                return False, "OFFBOARD refused: no setpoint stream"
            self._enter_offboard(t_s, view)
        elif mode == HOLD:
            self._enter_hold(view)
        elif mode == TAKEOFF:
            return self.takeoff(None, t_s, view)
        elif mode == LAND:
            if not armed:
                return False, "LAND refused: disarmed (already on the ground)"
            self._set_mode(LAND)
            self._start_phases([Land(self.land_speed_mps)], t_s, view)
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
            self._set_mode(MISSION)
            if armed:
                self._start_item(t_s, view)
        self._ob_lost_t = None
        return True, ""

    def takeoff(self, altitude_m: float | None, t_s: float, view: VehicleView) -> tuple[bool, str]:
        """MAV_CMD_NAV_TAKEOFF: climb to altitude_m above home (None, NaN or <= 0: the default)."""
        alt = self.takeoff_altitude_m if altitude_m is None or not altitude_m > 0.0 else float(altitude_m)
        if not view.armed:
            return False, "takeoff refused: disarmed"
        if self.mode == TAKEOFF and isinstance(self._phase, Takeoff):
            return True, ""  # a resend (confirmation + 1): idempotent
        if self.airborne:
            return False, "takeoff refused: already in the air"
        if not 0.1 <= alt <= 20.0:
            return False, f"takeoff refused: altitude {alt:g} m outside [0.1, 20]"
        self._set_mode(TAKEOFF)
        self._start_phases([Takeoff(alt, self.takeoff_speed_mps)], t_s, view)
        self._ob_lost_t = None
        return True, ""

    def offboard_setpoint(self, t_s: float, target: OffboardTarget) -> tuple[bool, str]:
        """A setpoint message (SET_POSITION_TARGET_*): stored, and counts as proof of life."""
        values = [v for v in (*target.position_m, *target.velocity_mps, target.yaw_rad, target.yaw_rate_rads)
                  if v is not None] + list(target.accel_mps2 or ())
        if not all(math.isfinite(v) for v in values):
            return False, "setpoint refused: non-finite value"
        if all(p is None for p in target.position_m) and all(v is None for v in target.velocity_mps) and (
                target.yaw_rad is None and target.yaw_rate_rads is None):
            return False, "setpoint refused: nothing this vehicle can follow (acceleration or force only)"
        vmax = self.offboard_max_speed_mps
        vel = target.velocity_mps
        speed = math.sqrt(sum(v * v for v in vel if v is not None))
        if speed > vmax:
            k = vmax / speed
            target = OffboardTarget(target.position_m, tuple(None if v is None else v * k for v in vel),
                                    target.accel_mps2, target.yaw_rad, target.yaw_rate_rads)
        if self._ob is not None and self.mode == OFFBOARD:
            # an axis that leaves position control continues from where the setpoint is
            for i in range(3):
                if target.position_m[i] is None and self._ob.position_m[i] is not None:
                    self._ob_des[i] = self._carrot[i]
        self._ob = target
        self._ob_t = t_s
        return True, ""

    def attitude_setpoint(self, t_s: float, roll_rad: float, pitch_rad: float, thrust_frac: float) -> tuple[bool, str]:
        """SET_ATTITUDE_TARGET in offboard: roll/pitch (stack frame) and collective thrust as a fraction of
        control.position.u1_max_mps2. Counts as proof of life of the offboard stream."""
        if not all(math.isfinite(v) for v in (roll_rad, pitch_rad, thrust_frac)):
            return False, "attitude setpoint refused: non-finite value"
        lim = self.max_attitude_rad
        roll = max(-lim, min(lim, roll_rad))
        pitch = max(-lim, min(lim, pitch_rad))
        self._att = (roll, pitch, max(0.0, min(1.0, thrust_frac)))
        self._att_t = t_s
        self._ob_t = t_s
        return True, ""

    def attitude_override(self, t_s: float) -> tuple[float, ...] | None:
        """While offboard with a fresh attitude stream: (roll, pitch, 0, 0, U1) for the runtime."""
        if self.mode != OFFBOARD or self._att is None or t_s - self._att_t > self.offboard_timeout_s:
            return None
        roll, pitch, thrust = self._att
        return (roll, pitch, 0.0, 0.0, thrust * self.u1_max_mps2)

    def set_items(self, items: list[MissionItem]) -> None:
        """A new mission (upload complete). Flying it in mission mode restarts at item 0 -> hold."""
        self.items = list(items)
        self.mission_current = 0
        if self.mode == MISSION and self._armed:
            self._enter_hold(None)
            self.messages.append("mission replaced: hold")

    def set_current(self, seq: int, t_s: float, view: VehicleView) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.mission_current = seq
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
        sp = self._step(t_s, view)
        self._last = sp
        return sp

    # --------------------------------------------------------------------------------------- internals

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
        self.airborne = view.position_m[2] > self.airborne_height_m
        self._last = PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        self._hold_sp = None
        if self.mode == TAKEOFF:
            self._start_phases([Takeoff(self.takeoff_altitude_m, self.takeoff_speed_mps)], t_s, view)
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

    def _enter_hold(self, view: VehicleView | None, at: PositionSetpoint | None = None) -> None:
        self._set_mode(HOLD)
        if at is not None:
            self._hold_sp = PositionSetpoint(at.position_m, yaw_rad=at.yaw_rad)
        elif view is not None:
            self._hold_sp = PositionSetpoint(view.position_m, yaw_rad=self._last.yaw_rad if self._last else
                                             view.yaw_rad)
        elif self._last is not None:
            self._hold_sp = PositionSetpoint(self._last.position_m, yaw_rad=self._last.yaw_rad)
        self._idle_since = self._t

    def _enter_offboard(self, t_s: float, view: VehicleView) -> None:
        self._set_mode(OFFBOARD)
        start = view.position_m
        if self.airborne and self._last is not None:
            start = self._last.position_m
        self._carrot = list(start)
        self._ob_des = list(start)
        self._yaw_sp = self._last.yaw_rad if self._last is not None and view.armed else view.yaw_rad
        self._ob_yaw_des = self._yaw_sp
        self._ob_prev_t = t_s

    def _start_phases(self, phases: list[Phase], t_s: float, view: VehicleView) -> None:
        self._queue = list(phases[1:])
        self._phase = phases[0]
        last = self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        self._phase.start(t_s, view, last)

    def _rtl_phases(self, view: VehicleView) -> list[Phase]:
        z = self._last.position_m[2] if self._last is not None else view.position_m[2]
        return [GoTo((0.0, 0.0, z), self.cruise_speed_mps, self.acceptance_radius_m), Land(self.land_speed_mps)]

    def _mission_can_start(self, on_ground: bool) -> bool:
        if not self.items:
            return False
        if not on_ground:
            return True
        return self.items[self.mission_current].command == "takeoff"

    def _start_item(self, t_s: float, view: VehicleView) -> None:
        if self.mission_current >= len(self.items):
            self._enter_hold(view)
            return
        item = self.items[self.mission_current]
        if not self.airborne and item.command != "takeoff":
            self.messages.append("mission: on the ground and the current item is not a takeoff: hold")
            self._enter_hold(view)
            return
        self._phase = None
        last = self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
        if item.command == "takeoff":
            alt = item.altitude_m if item.altitude_m is not None and item.altitude_m > 0 else self.takeoff_altitude_m
            alt = min(max(alt, 0.1), 20.0)
            phases: list[Phase] = [Takeoff(alt, self.takeoff_speed_mps)]
        elif item.command == "waypoint":
            target = tuple(last.position_m[i] if item.position_m[i] is None else item.position_m[i]
                           for i in range(3))
            phases = [GoTo(target, self.cruise_speed_mps, self.acceptance_radius_m, yaw_rad=item.yaw_rad)]
            if item.hold_s > 0.0:
                phases.append(Hold(item.hold_s))
        elif item.command == "land":
            phases = [Land(self.land_speed_mps)]
        else:  # rtl
            phases = self._rtl_phases(view)
        self._start_phases(phases, t_s, view)

    def _supervise(self, t_s: float, view: VehicleView) -> None:
        z = view.position_m[2]
        if not self.airborne and z > self.airborne_height_m:
            self.airborne = True
        if self.mode == OFFBOARD and not self.offboard_fresh(t_s):
            self._enter_hold(view)
            self._ob_lost_t = t_s
            self.messages.append("offboard setpoints lost: hold")
        if (self._ob_lost_t is not None and self.mode == HOLD
                and t_s - self._ob_lost_t >= self.offboard_loss_land_s):
            self._ob_lost_t = None
            if self.airborne:
                self.messages.append("offboard lost: landing")
                self._set_mode(LAND)
                self._start_phases([Land(self.land_speed_mps)], t_s, view)
        # land detector for hold/offboard (the land phase has its own)
        if self.airborne and self.mode in (HOLD, OFFBOARD) and self._last is not None:
            touching = z < 0.05 and abs(view.velocity_mps[2]) < 0.15 and self._last.position_m[2] <= 0.1
            if not touching:
                self._quiet_since = None
            elif self._quiet_since is None:
                self._quiet_since = t_s
            elif t_s - self._quiet_since >= self.land_detect_s:
                self.airborne = False
                self._quiet_since = None
                self._idle_since = t_s
                self._ground = view.position_m
                self._hold_sp = None
                self.messages.append("landed")
        if self.airborne or self.mode not in (HOLD, OFFBOARD):
            self._idle_since = t_s
        elif self.idle_disarm_s > 0.0 and t_s - self._idle_since >= self.idle_disarm_s:
            self._idle_since = t_s
            self.want_armed = False
            self.messages.append("auto-disarm: idle on the ground")

    def _step(self, t_s: float, view: VehicleView) -> PositionSetpoint:
        if self.mode == OFFBOARD:
            return self._offboard_step(t_s)
        if self._phase is not None:
            return self._run_phases(t_s, view)
        # hold
        if not self.airborne:
            gx, gy, gz = self._ground
            yaw = self._last.yaw_rad if self._last is not None else view.yaw_rad
            return PositionSetpoint((gx, gy, gz - self.ground_idle_depth_m), yaw_rad=yaw)
        if self._hold_sp is None:
            self._hold_sp = PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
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
                self.messages.append("landed: disarming")
                return self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
            last = self._last or PositionSetpoint(view.position_m, yaw_rad=view.yaw_rad)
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
                    self._start_item(t_s, view)
                    if self._phase is not None:
                        phase = self._phase
                        continue
                    return self._step(t_s, view)
                self.messages.append("mission complete: hold")
                self.mission_current = len(self.items) - 1
            self._enter_hold(None, at=last)
            return self._hold_sp  # type: ignore[return-value]
        return phase.setpoint(t_s, view)

    def _offboard_step(self, t_s: float) -> PositionSetpoint:
        dt = 0.0 if self._ob_prev_t is None else min(max(t_s - self._ob_prev_t, 0.0), 0.1)
        self._ob_prev_t = t_s
        tgt = self._ob
        des = self._ob_des
        vff = [0.0, 0.0, 0.0]
        if tgt is not None:
            for i in range(3):
                p, v = tgt.position_m[i], tgt.velocity_mps[i]
                if p is not None:
                    des[i] = p
                    vff[i] = v if v is not None else 0.0
                elif v is not None:
                    des[i] += v * dt
                    vff[i] = v
            if tgt.yaw_rad is not None:
                self._ob_yaw_des = tgt.yaw_rad
            elif tgt.yaw_rate_rads is not None:
                self._ob_yaw_des = wrap_pi(self._ob_yaw_des + tgt.yaw_rate_rads * dt)
        c = self._carrot
        d0, d1, d2 = des[0] - c[0], des[1] - c[1], des[2] - c[2]
        n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        step = self.offboard_max_speed_mps * dt
        acc: Vec3 = (0.0, 0.0, 0.0)
        if n > step and n > 1e-9:
            k = step / n
            c[0] += d0 * k
            c[1] += d1 * k
            c[2] += d2 * k
            s = self.offboard_max_speed_mps / n
            vel: Vec3 = (d0 * s, d1 * s, d2 * s)
        else:
            c[0], c[1], c[2] = des
            vel = (vff[0], vff[1], vff[2])
            if tgt is not None and tgt.accel_mps2 is not None:
                acc = tgt.accel_mps2
        e = wrap_pi(self._ob_yaw_des - self._yaw_sp)
        r = self.max_yaw_rate_rads * dt
        self._yaw_sp = wrap_pi(self._yaw_sp + (r if e > r else (max(e, -r))))
        return PositionSetpoint((c[0], c[1], c[2]), vel, acc, yaw_rad=self._yaw_sp)
