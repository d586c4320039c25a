"""Mission items as MAVLink carries them -> the ground-station source's MissionItem (the stack's frame), one
converter for uploads (`mission_protocol`) and QGroundControl plan files (`flightstack.setpoints.qgc_plan`).

Items: take-off, waypoint, loiter-time, land and return, in MAV_FRAME_LOCAL_NED (x/y in 1e-4 m as
MISSION_ITEM_INT integers, z in m, NED) or a global frame (lat/lon in 1e-7 deg, altitude above home or AMSL,
converted from the fixed local origin). The items QGroundControl and MAVSDK's mission plugin put in plans are
accepted as they come (MAV_FRAME_MISSION for the DO_ items, NaN in unused fields):

- DO_CHANGE_SPEED (178): p1 0 airspeed / 1 ground speed, p2 m/s (-1 no change, -2 back to the default) sets the
  speed of the legs that follow (at most the vehicle's offboard_max_speed_mps); climb and descent speeds (p1 2, 3)
  are not used (a no-op, said);
- NAV_DELAY (93): p1 s (MAVSDK's loiter time) holds where the vehicle is; NAV_LOITER_TIME (19): p1 s at the point;
- ArduPilot's home item (seq 0, a NAV_WAYPOINT in MAV_FRAME_GLOBAL followed by the take-off; MAVProxy sends it):
  accepted and not flown (the local origin, mavlink.home_*, stays home);
- camera and gimbal items (2000, 2001, 2500, 2501, 206, 1000, 1001, 202, 203, 204, 205, 530-532): this vehicle has
  neither, and skipping them changes no path: accepted as no-ops, said in one STATUSTEXT per upload;
- every other command (DO_JUMP, NAV_LOITER_UNLIM / TURNS, conditions, DO_SET_ROI, ...) would fly a different path
  if skipped: the upload is refused (MAV_MISSION_UNSUPPORTED) with the item, the command and why.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from flightstack.mavlink import frames
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import GLOBAL_FRAMES, INT32_MAX
from flightstack.setpoints.ground_station import MAX_HOLD_S, MissionItem

#: The most mission items the vehicle holds, uploaded over MAVLink or read from a plan file (a QGC plan of 512
#: pretty-printed items is ~180 kB).
MAX_MISSION_ITEMS = 512

WAYPOINT_COMMANDS = (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME)
MISSION_COMMANDS = WAYPOINT_COMMANDS + (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
#: Camera and gimbal commands: no camera or gimbal here, and skipping them changes no flight path (no-ops).
_PAYLOAD_COMMANDS = frozenset((2000, 2001, 2500, 2501, 206, 1000, 1001, 202, 203, 204, 205, 530, 531, 532))
#: Why a command that is not flown is refused rather than skipped (the default: "not supported").
_REFUSED_WHY = {177: "DO_JUMP: skipping the loop would fly another path", 17: "NAV_LOITER_UNLIM: not supported",
                18: "NAV_LOITER_TURNS: no orbit mode", 201: "DO_SET_ROI: the heading would differ"}
#: MISSION_ACK result for a refused target, by the axis GcsMission.check_item names (x, y, z).
_AXIS_RESULT = {0: M.MAV_MISSION_INVALID_PARAM5_X, 1: M.MAV_MISSION_INVALID_PARAM6_Y, 2: M.MAV_MISSION_INVALID_PARAM7}
Target = tuple[float | None, float | None, float | None]
#: A raw item: (frame, command, current, autocontinue, p1, p2, p3, p4, x, y, z), x/y as MISSION_ITEM_INT integers
#: (1e-7 deg in global frames, 1e-4 m in local ones), z in m.
RawItem = tuple


class ItemConverter:
    """Converts raw items to MissionItems. home: the local frame's origin (deg, deg, m AMSL). check_item: the
    setpoint source's own check of a converted item ((reason, axis); None: no check)."""

    def __init__(self, home: tuple[float, float, float],
                 check_item: Callable[[MissionItem], tuple[str, int]] | None = None):
        self._home = home
        self._check_item = check_item

    def _item_position(self, raw: tuple, needs_xy: bool) -> tuple[Target | None, float | None, int, str]:
        """(the item's target (m, NWU; None: keep that axis), its altitude (m above home), ACCEPTED, ''), by its
        frame; or (None, None, the MAV_MISSION_RESULT, the reason) for a frame or position that cannot be used."""
        frame, command, _, _, _, _, _, _, x, y, z = raw
        ok = M.MAV_MISSION_ACCEPTED
        up: float | None = None if math.isnan(z) else float(z)  # up/down decided by the frame below
        if frame == M.MAV_FRAME_LOCAL_NED:
            return (x * 1e-4, -y * 1e-4, None if up is None else -up), (None if up is None else -up), ok, ""
        if frame in GLOBAL_FRAMES:
            lat0, lon0, alt0 = self._home
            alt = None if up is None else (up if GLOBAL_FRAMES[frame] == "rel" else up - alt0)
            if not needs_xy or (x == 0 and y == 0):
                return (None, None, alt), alt, ok, ""
            lat, lon = x * 1e-7, y * 1e-7
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return None, None, M.MAV_MISSION_INVALID_PARAM5_X, f"latitude/longitude {lat:g}, {lon:g} out of range"
            px, py, _ = frames.local_from_global(lat, lon, alt0, lat0, lon0, alt0)
            return (px, py, alt), alt, ok, ""
        if frame == M.MAV_FRAME_MISSION and command in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            return (None, None, None), None, ok, ""
        return None, None, M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {frame} not supported"

    def convert(self, raw: RawItem) -> tuple[MissionItem | None, int, str]:
        """A received item (frame, command, current, autocontinue, p1..p4, x, y, z; x/y as MISSION_ITEM_INT
        integers, or scaled floats from MISSION_ITEM) -> (MissionItem in the stack frame, ACCEPTED, '') or
        (None, the MAV_MISSION_RESULT naming the field, the reason).

        Fields, per the MAVLink mission protocol: p1 the hold time of a waypoint (s; NaN: 0), p4 the yaw (deg, NED;
        NaN: keep the heading), x/y the position (required for waypoints; not used by take-off, land and return:
        this vehicle takes off and lands where it is), z the altitude (NaN: keep the current one for a waypoint,
        the default for a take-off). p2 (acceptance radius: acceptance_radius_m applies) and p3 are not used.
        Non-finite or out-of-range values are refused; so is a target outside the fence (GcsMission.check_item)."""
        _, command, _, _, p1, p2, _p3, p4, x, y, z = raw
        if command not in MISSION_COMMANDS:
            return self._convert_other(command, p1, p2)
        if math.isnan(p4):
            yaw = None
        elif not (math.isfinite(p4) and abs(p4) <= 360.0):
            return None, M.MAV_MISSION_INVALID_PARAM4, f"yaw (param4) {p4:g} deg: NaN (keep) or within +-360"
        else:
            yaw = frames.yaw_nwu_from_ned(math.radians(p4))
        if math.isnan(p1):
            p1 = 0.0
        if not (math.isfinite(p1) and 0.0 <= p1 <= MAX_HOLD_S) and command in WAYPOINT_COMMANDS:
            return None, M.MAV_MISSION_INVALID_PARAM1, f"hold time (param1) {p1:g} s outside [0, {MAX_HOLD_S:g}]"
        if math.isinf(z):
            return None, M.MAV_MISSION_INVALID_PARAM7, f"z {z}"
        needs_xy = command in WAYPOINT_COMMANDS
        if needs_xy:
            for v, code, name in ((x, M.MAV_MISSION_INVALID_PARAM5_X, "x"), (y, M.MAV_MISSION_INVALID_PARAM6_Y, "y")):
                if not (math.isfinite(v) and abs(v) <= INT32_MAX):
                    return None, code, f"{name} {v:g} (a finite position is needed)"
        pos, alt, error, reason = self._item_position(raw, needs_xy)
        if pos is None:
            return None, error, reason
        if needs_xy:
            if pos[0] is None or pos[1] is None:
                return None, M.MAV_MISSION_INVALID_PARAM5_X, "a waypoint needs x and y"
            item = MissionItem("waypoint", pos, hold_s=p1, yaw_rad=yaw)
        elif command == M.MAV_CMD_NAV_TAKEOFF:
            item = MissionItem("takeoff", altitude_m=alt, yaw_rad=yaw)
        elif command == M.MAV_CMD_NAV_LAND:
            item = MissionItem("land")
        else:
            item = MissionItem("rtl")
        reason, axis = self._check_item(item) if self._check_item is not None else ("", -1)
        if reason:
            return None, _AXIS_RESULT.get(axis, M.MAV_MISSION_INVALID), reason
        return item, M.MAV_MISSION_ACCEPTED, ""

    def _convert_other(self, command: int, p1: float, p2: float) -> tuple[MissionItem | None, int, str]:
        """The items that are not positions (module docstring): DO_CHANGE_SPEED, NAV_DELAY, camera and gimbal
        no-ops; everything else refused with why."""
        if command == M.MAV_CMD_DO_CHANGE_SPEED:
            if p1 in (2.0, 3.0):
                return MissionItem("noop"), M.MAV_MISSION_ACCEPTED, ""  # climb / descent speed: not used
            if not (p1 in (0.0, 1.0) or math.isnan(p1)):
                return None, M.MAV_MISSION_INVALID_PARAM1, f"speed type (param1) {p1:g}: 0, 1, 2 or 3"
            if p2 == -1.0 or math.isnan(p2):
                return MissionItem("noop"), M.MAV_MISSION_ACCEPTED, ""  # no change
            if p2 == -2.0:
                return MissionItem("speed", speed_mps=None), M.MAV_MISSION_ACCEPTED, ""
            if not (math.isfinite(p2) and p2 > 0.0):
                return None, M.MAV_MISSION_INVALID_PARAM2, f"speed (param2) {p2:g} m/s: > 0, -1 or -2"
            return MissionItem("speed", speed_mps=float(p2)), M.MAV_MISSION_ACCEPTED, ""
        if command == M.MAV_CMD_NAV_DELAY:
            if not (math.isfinite(p1) and 0.0 <= p1 <= MAX_HOLD_S):
                return None, M.MAV_MISSION_INVALID_PARAM1, (f"delay (param1) {p1:g} s outside [0, {MAX_HOLD_S:g}] "
                                                            "(a time of day is not supported)")
            return MissionItem("delay", hold_s=float(p1)), M.MAV_MISSION_ACCEPTED, ""
        if command in _PAYLOAD_COMMANDS:
            return MissionItem("noop"), M.MAV_MISSION_ACCEPTED, ""
        return None, M.MAV_MISSION_UNSUPPORTED, _REFUSED_WHY.get(command, "command not supported")

