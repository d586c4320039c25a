"""COMMAND_LONG / COMMAND_INT (and the legacy SET_MODE): the command table the sender gate routes by, each
command's handler, and the COMMAND_ACK every command gets, addressed to its sender.

Every handler states the parameters it reads; parameters it does not name are not used, whatever they hold. NaN
means "unset" where MAVLink says so (ARM p2, TAKEOFF p7, REPOSITION p1/p4-p7, MISSION_START p1, DO_SET_MODE p3);
a required NaN, an inf or an out-of-range value is DENIED with the reason in a STATUSTEXT (counted: bad_command).
An unknown command is UNSUPPORTED. COMMAND_INT's x/y are scaled integers (1e-7 deg in global frames, 1e-4 m in
local ones; INT32_MAX: unused, read as NaN).

Modes come in PX4's encoding, or as unambiguous ArduCopter numbers (`common.mode_from_set_mode`); a mode change, a
take-off or a reposition is the ground-station setpoint source's decision (`GcsMission`); while a scripted mission
flies, the first such command takes the flight over (`_take_over`: pilot authority); while a failsafe flies the
vehicle (a landing or stronger) every mode command is refused. Force-disarm (ARM_DISARM p1 0, p2 21196) and DO_FLIGHTTERMINATION stop
the motors at once, whatever the vehicle is doing, and latch the failsafe monitor's kill state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from flightstack.mavlink import frames
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.builders import TelemetryBuilder
from flightstack.mavlink.common import (
    GLOBAL_FRAMES,
    INT32_MAX,
    SEV_INFO,
    SEV_WARNING,
    Access,
    CommandRefused,
    EndpointCounters,
    Route,
    build_routes,
    command_name,
    mode_from_custom_mode,
    STANDARD_MODES,
    mode_from_set_mode,
    mode_from_standard,
    param_int,
    param_opt,
    param_req,
)
from flightstack.mavlink.links import Link, Links
from flightstack.mavlink.telemetry import Telemetry
from flightstack.mavlink.vehicle_view import VehicleView
from flightstack.setpoints.ground_station import LAND, MISSION, RTL, Brake, GcsMission

FORCE_MAGIC = 21196.0  # ARM_DISARM p2: force (MAVLink spec); QGC's force-arm sends 2989
QGC_FORCE_ARM = 2989.0

#: A handler's answer: MAV_RESULT, a STATUSTEXT ('' for none), and what to send after the ACK (None: nothing).
Outcome = tuple[int, str, Callable[[], None] | None]


class Commands:
    """The command table (`table`: command id -> Route; `unknown`: the route of every other command) and the
    handlers. `run` is what the gate calls for a COMMAND_LONG / COMMAND_INT that passed it.

    gcs: the ground-station setpoint source (None: a built-in mission flies and every command that would fly
    the vehicle is refused). home: the local frame's origin (deg, deg, m AMSL)."""

    def __init__(self, links: Links, view: VehicleView, gcs: GcsMission | None, counters: EndpointCounters, *,
                 home: tuple[float, float, float], telemetry: Telemetry, builder: TelemetryBuilder,
                 metadata: Callable[[float], Any] | None = None):
        self._links = links
        self._view = view
        self._gcs = gcs
        self._counters = counters
        self._home = home
        self._telemetry = telemetry
        self._builder = builder
        self._metadata = metadata  # COMPONENT_METADATA at a time (None: not offered)
        self._frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT  # the frame of the command being handled
        ro, auth = Access.READ_ONLY, Access.AUTHORITY
        refuse = self._refuse
        self.table: dict[int, Route] = build_routes({
            M.MAV_CMD_COMPONENT_ARM_DISARM: Route(self._arm, auth, refuse),
            M.MAV_CMD_NAV_TAKEOFF: Route(self._takeoff, auth, refuse),
            M.MAV_CMD_NAV_LAND: Route(self._land, auth, refuse),
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Route(self._rtl, auth, refuse),
            M.MAV_CMD_DO_SET_MODE: Route(self._set_mode, auth, refuse),
            M.MAV_CMD_DO_SET_STANDARD_MODE: Route(self._set_standard_mode, auth, refuse),
            M.MAV_CMD_DO_REPOSITION: Route(self._reposition, auth, refuse),
            M.MAV_CMD_MISSION_START: Route(self._mission_start, auth, refuse),
            M.MAV_CMD_DO_FLIGHTTERMINATION: Route(self._terminate, auth, refuse),
            # a link is shared by whoever talks on it: a stranger must not switch the real GCS's telemetry off
            M.MAV_CMD_SET_MESSAGE_INTERVAL: Route(self._set_interval, auth, refuse),
            M.MAV_CMD_GET_MESSAGE_INTERVAL: Route(self._get_interval, ro),
            M.MAV_CMD_REQUEST_MESSAGE: Route(self._request_message, ro),
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Route(self._request_version, ro),
            M.MAV_CMD_GET_HOME_POSITION: Route(self._get_home, ro),
        })
        self.unknown = Route(self._unsupported, ro)  # UNSUPPORTED, to anyone: it changes nothing

    def routes(self) -> dict[str, Route]:
        """The message routes of this part (by name): the legacy SET_MODE."""
        return {"SET_MODE": Route(self._on_set_mode, Access.AUTHORITY, self._refuse_set_mode)}

    def _refuse(self, link: Link, msg: Any) -> None:
        self._links.ack(link, msg, msg.command, M.MAV_RESULT_DENIED)

    def _refuse_set_mode(self, link: Link, msg: Any) -> None:
        self._links.ack(link, msg, M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_DENIED)

    def run(self, link: Link, msg: Any, route: Route, now: float) -> None:
        """A COMMAND_LONG / COMMAND_INT that passed the gate: decode the 7 parameters, run the command's handler,
        ACK. A parameter the handler cannot use (CommandRefused) -> DENIED with the reason."""
        self._counters.commands += 1
        cmd = msg.command
        if msg.get_type() == "COMMAND_INT":
            frame = msg.frame
            scale = 1e-7 if frame in GLOBAL_FRAMES or frame == M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT else 1e-4
            p5 = math.nan if msg.x == INT32_MAX else msg.x * scale  # INT32_MAX: unused (MAVLink)
            p6 = math.nan if msg.y == INT32_MAX else msg.y * scale
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(p5), float(p6), msg.z)
            self._frame = frame
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self._frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT
        try:
            result, text, after = route.handler(link, params, now)
        except CommandRefused as exc:
            self._counters.bad_command += 1
            result, text, after = M.MAV_RESULT_DENIED, f"{command_name(cmd)} refused: {exc}", None
        self._links.ack(link, msg, cmd, result)
        if after is not None:
            after()
        if text:
            self._links.statustext(SEV_WARNING if result != M.MAV_RESULT_ACCEPTED else SEV_INFO, text, link)

    # ------------------------------------------------------------------------------------------ helpers

    def _unsupported(self, link: Link, p: tuple, now: float) -> Outcome:
        return M.MAV_RESULT_UNSUPPORTED, "", None

    def _gcs_flying(self) -> bool:
        return self._view.flies(self._gcs)

    def _no_gcs(self) -> Outcome:
        if self._gcs is not None and self._view.failsafe_flies:
            return M.MAV_RESULT_DENIED, f"{self._view.failsafe_text()}: no GCS control until disarmed", None
        if self._gcs is not None and self._view.taken_over is None and not self._gcs_flying():
            return (M.MAV_RESULT_DENIED, f"mission '{self._view.mission_name}' is flying: take it over with a mode "
                    "first (HOLD, LAND, RTL)", None)
        if self._gcs is not None:
            return M.MAV_RESULT_DENIED, f"{self._view.failsafe_text()}: no GCS control until disarmed", None
        return M.MAV_RESULT_DENIED, f"mission '{self._view.mission_name}' is flying: no GCS control", None

    def _take_over(self, action: Callable[[], tuple[bool, str]], now: float) -> Outcome:
        """Pilot authority: a mode, take-off or reposition command while a scripted mission flies takes the vehicle
        from it (README, "Pilot authority"). The ground-station source adopts the mission's last setpoint (HOLD
        there, braking first), then `action` applies the command; refused, nothing changes hands. A failsafe's or a
        supervisor's landing is never taken over."""
        v, gcs = self._view, self._gcs
        assert gcs is not None
        if v.failsafe_flies or not v.can_take_over(gcs):
            return M.MAV_RESULT_DENIED, f"{v.failsafe_text()}: the vehicle is landing by itself", None
        name = v.mission_name
        gcs.adopt(now, v, v.position_setpoint)
        ok, reason = action()
        if not ok or not v.take_over(gcs):
            return M.MAV_RESULT_DENIED, reason or "take-over refused", None
        v.event(f"ground station took over from mission '{name}' ({gcs.mode.upper()})")
        return M.MAV_RESULT_ACCEPTED, "", None

    def _resume(self, now: float) -> Outcome:
        """MISSION while the ground station flies a scripted mission it took over (and has no uploaded mission of
        its own): the scripted mission continues from its interrupted phase (Mission.resume)."""
        v, gcs = self._view, self._gcs
        assert gcs is not None
        name = v.taken_over
        sp = v.position_setpoint
        lead = [Brake(gcs.limits.brake_accel_mps2)] if any(abs(c) > 1e-6 for c in sp.velocity_mps) else []
        reason = v.resume_scripted(gcs, now, lead)
        if reason:
            return M.MAV_RESULT_DENIED, reason, None
        v.event(f"mission '{name}' resumed")
        return M.MAV_RESULT_ACCEPTED, "", None

    def _not_ready_reason(self) -> str:
        v = self._view
        pre = v.last_prearm_reasons
        if pre and v.ready:
            return "arming denied: " + "; ".join(pre)
        now = v.now_s()
        reasons = []
        if not v.has_pose:
            reasons.append("no mocap pose")
        elif v.pose_age_s(now) >= v.cfg.mocap.timeout_s:
            reasons.append(f"mocap pose stale ({v.pose_age_s(now):.2f} s)")
        if not v.yaw_initialized:
            reasons.append("yaw not initialised")
        if v.imu_failures:
            reasons.append(f"IMU failing ({v.imu_failures} reads)")
        return "arming denied: " + (", ".join(reasons) if reasons else "not ready")

    def mode(self, mode: str, now: float) -> Outcome:
        """Switch the ground-station source to `mode` (refused while a failsafe flies the vehicle)."""
        if self._gcs is None:
            return self._no_gcs()
        if not self._gcs_flying():
            return self._take_over(lambda: self._gcs.set_mode(mode, now, self._view), now)  # type: ignore[union-attr]
        if self._view.failsafe_flies:
            return M.MAV_RESULT_DENIED, f"{self._view.failsafe_text()}: the vehicle is landing by itself", None
        if mode == MISSION and self._view.taken_over is not None and not self._gcs.items:
            return self._resume(now)
        ok, reason = self._gcs.set_mode(mode, now, self._view)
        return (M.MAV_RESULT_ACCEPTED, "", None) if ok else (M.MAV_RESULT_DENIED, reason, None)

    # ------------------------------------------------------------------------------------ flying commands

    def _arm(self, link: Link, p: tuple, now: float) -> Outcome:
        """ARM_DISARM: p1 1 arm / 0 disarm (required); p2 21196 force (disarm in the air: the kill switch), 2989
        QGC's force-arm (no bypass here), NaN unset."""
        arm = param_int(p, 0, "arm", 0, 1) == 1
        magic = param_opt(p, 1, "force") or 0.0
        force = magic in (FORCE_MAGIC, QGC_FORCE_ARM)
        v = self._view
        if not arm:
            if not v.armed:
                return M.MAV_RESULT_ACCEPTED, "", None
            if magic == FORCE_MAGIC:  # SAFETY-CRITICAL: the emergency stop always disarms
                v.kill(now, "force-disarm (MAVLink)")
                return M.MAV_RESULT_ACCEPTED, "", None
            if self._gcs is not None and self._gcs_flying():
                ok, reason = self._gcs.can_disarm()
            else:
                ok, reason = v.position_m[2] < 0.1, "in the air: land first (or force-disarm)"
            if not ok:
                return M.MAV_RESULT_DENIED, f"disarm denied: {reason}", None
            v.disarm("MAVLink")
            return M.MAV_RESULT_ACCEPTED, "", None
        if v.armed:
            return M.MAV_RESULT_ACCEPTED, "", None
        if self._gcs is None or not self._gcs_flying():
            return self._no_gcs()
        ok, reason = self._gcs.can_arm(now)
        if not ok:
            return M.MAV_RESULT_DENIED, f"arming denied: {reason}", None
        if not v.arm():  # the runtime's readiness and pre-arm checks decide; there is no force-arm
            return M.MAV_RESULT_DENIED, self._not_ready_reason() + (" (force does not bypass)" if force else ""), None
        return M.MAV_RESULT_ACCEPTED, "", None

    def _takeoff(self, link: Link, p: tuple, now: float) -> Outcome:
        """NAV_TAKEOFF: p7 altitude (m above home; COMMAND_INT in an AMSL frame: AMSL), NaN or <= 0 the default.
        p1 (pitch), p4 (yaw) and p5/p6 (position) are not used: the vehicle climbs straight up at its heading."""
        if self._gcs is None:
            return self._no_gcs()
        z = param_opt(p, 6, "altitude")
        if z is not None and GLOBAL_FRAMES.get(self._frame) == "amsl":
            z -= self._home[2]
        alt = z if z is not None and z > 0.0 else None
        if not self._gcs_flying():
            return self._take_over(lambda: self._gcs.takeoff(alt, now, self._view), now)  # type: ignore[union-attr]
        ok, reason = self._gcs.takeoff(alt, now, self._view)
        return (M.MAV_RESULT_ACCEPTED, "", None) if ok else (M.MAV_RESULT_DENIED, reason, None)

    def _land(self, link: Link, p: tuple, now: float) -> Outcome:
        """NAV_LAND: lands where the vehicle is (p4 yaw and p5-p7 position are not used)."""
        return self.mode(LAND, now)

    def _rtl(self, link: Link, p: tuple, now: float) -> Outcome:
        return self.mode(RTL, now)

    def _set_mode(self, link: Link, p: tuple, now: float) -> Outcome:
        """DO_SET_MODE: p1 base mode (needs CUSTOM_MODE_ENABLED; SAFETY_ARMED there is never an arm request: MAVSDK
        sends 129), p2 PX4 main mode, p3 sub mode (NaN: 0); integers 0..255. An ArduCopter mode number with p3 0
        (MAVProxy's `mode LAND`) where it is unambiguous (common.COPTER_MODES)."""
        base = param_int(p, 0, "base mode", 0, 255)
        if not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED, "DO_SET_MODE needs MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (PX4 modes)", None
        main, sub = param_int(p, 1, "main mode", 0, 255), param_int(p, 2, "sub mode", 0, 255, unset=0)
        mode = mode_from_set_mode(main, sub)
        if mode is None:
            return M.MAV_RESULT_DENIED, f"mode {main}/{sub} not supported", None
        return self.mode(mode, now)

    def _set_standard_mode(self, link: Link, p: tuple, now: float) -> Outcome:
        """DO_SET_STANDARD_MODE: p1 MAV_STANDARD_MODE (POSITION_HOLD, MISSION, TAKEOFF, LAND here); another is FAILED,
        as the standard-modes protocol says."""
        std = param_int(p, 0, "standard mode", 0, 255)
        mode = mode_from_standard(std)
        if mode is None:
            return M.MAV_RESULT_FAILED, f"standard mode {std} not supported", None
        return self.mode(mode, now)

    def _on_set_mode(self, link: Link, msg: Any, now: float) -> None:
        """Legacy SET_MODE: ACKed as COMMAND_ACK(command = SET_MODE's message id), as ArduPilot does."""
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._links.ack(link, msg, M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_DENIED)
            return
        mode = mode_from_custom_mode(msg.custom_mode)
        if mode is None:
            result, text = M.MAV_RESULT_DENIED, f"custom_mode 0x{msg.custom_mode:08x} not supported"
        else:
            result, text, _ = self.mode(mode, now)
        self._links.ack(link, msg, M.MAVLINK_MSG_ID_SET_MODE, result)
        if text:
            self._links.statustext(SEV_WARNING, text, link)

    def _reposition_target(self, p: tuple) -> tuple[float | None, float | None, float | None]:
        """DO_REPOSITION's p5-p7 as a target in the stack's frame (m, NWU; None: keep that axis)."""
        a, b, c = param_opt(p, 4, "x/latitude"), param_opt(p, 5, "y/longitude"), param_opt(p, 6, "z/altitude")
        if (a is None) != (b is None):
            raise CommandRefused("the horizontal position (param5, param6) must be given whole or not at all")
        frame = self._frame
        kind = GLOBAL_FRAMES.get(frame)
        if kind is not None:
            lat0, lon0, alt0 = self._home
            x = y = None
            if a is not None:
                if not (-90.0 <= a <= 90.0 and -180.0 <= b <= 180.0):  # type: ignore[operator]
                    raise CommandRefused(f"latitude/longitude {a:g}, {b:g} out of range")
                x, y, _ = frames.local_from_global(a, b, alt0, lat0, lon0, alt0)  # type: ignore[arg-type]
            up = None if c is None else (c if kind == "rel" else c - alt0)
            return (x, y, up)
        if frame == M.MAV_FRAME_LOCAL_NED:
            return (a, None if b is None else -b, None if c is None else -c)
        raise CommandRefused(f"frame {frame} not supported (global frames or MAV_FRAME_LOCAL_NED)")

    def _reposition(self, link: Link, p: tuple, now: float) -> Outcome:
        """DO_REPOSITION: fly to a point and hold there (mode HOLD, as PX4's Loiter). p1 ground speed (m/s; -1,
        0 or NaN: the cruise speed), p4 yaw (deg, NED; NaN: keep the heading), p5/p6 latitude/longitude (deg; both
        NaN: stay over the current setpoint; one alone is refused), p7 altitude (m above home, or AMSL in an AMSL
        COMMAND_INT frame; NaN: keep). COMMAND_INT in MAV_FRAME_LOCAL_NED: x/y in 1e-4 m, z in m, NED. The target
        must lie inside the fence by its margin (GcsMission.check_target)."""
        if self._gcs is None:
            return self._no_gcs()
        speed = param_opt(p, 0, "ground speed")
        speed = speed if speed is not None and speed > 0.0 else None
        yaw_deg = param_opt(p, 3, "yaw")
        if yaw_deg is not None and abs(yaw_deg) > 360.0:
            raise CommandRefused(f"yaw (param4) = {yaw_deg:g} deg outside [-360, 360]")
        target = self._reposition_target(p)
        yaw = None if yaw_deg is None else frames.yaw_nwu_from_ned(math.radians(yaw_deg))
        if not self._gcs_flying():
            return self._take_over(lambda: self._gcs.reposition(  # type: ignore[union-attr]
                target, yaw, speed, now, self._view), now)
        if self._view.failsafe_flies:
            return M.MAV_RESULT_DENIED, f"{self._view.failsafe_text()}: the vehicle is landing by itself", None
        ok, reason = self._gcs.reposition(target, yaw, speed, now, self._view)
        if not ok:
            self._counters.bad_command += 1
            return M.MAV_RESULT_DENIED, reason, None
        return M.MAV_RESULT_ACCEPTED, "", None

    def _mission_start(self, link: Link, p: tuple, now: float) -> Outcome:
        """MISSION_START: p1 first item (NaN or negative: the current one); p2 (last item) is not used."""
        if self._gcs is None:
            return self._no_gcs()
        first = param_int(p, 0, "first item", -1, 65535, unset=-1)
        if first >= 0 and not self._gcs.set_current(first, now, self._view):
            return M.MAV_RESULT_DENIED, f"mission start: no item {first}", None
        return self.mode(MISSION, now)

    def _terminate(self, link: Link, p: tuple, now: float) -> Outcome:
        """DO_FLIGHTTERMINATION: p1 > 0.5 terminates (motors off: the kill switch); p1 must be finite."""
        if param_req(p, 0, "terminate") > 0.5:
            self._view.kill(now, "flight termination (MAVLink)")
        return M.MAV_RESULT_ACCEPTED, "", None

    # ---------------------------------------------------------------------------------- message requests

    def _set_interval(self, link: Link, p: tuple, now: float) -> Outcome:
        """SET_MESSAGE_INTERVAL: p1 message id, p2 interval (us; -1 off, 0 the default). This link only."""
        mid = param_int(p, 0, "message id", 0, 0xFFFFFF)
        interval_us = param_req(p, 1, "interval")
        return self._telemetry.set_interval(link, mid, interval_us, now), "", None

    def _get_interval(self, link: Link, p: tuple, now: float) -> Outcome:
        """GET_MESSAGE_INTERVAL: p1 message id; ACK, then MESSAGE_INTERVAL."""
        mid = param_int(p, 0, "message id", 0, 0xFFFFFF)
        us = self._telemetry.interval_us(link, mid)
        return M.MAV_RESULT_ACCEPTED, "", lambda: self._links.send(link, link.mav.message_interval_encode(mid, us))

    def _request_message(self, link: Link, p: tuple, now: float) -> Outcome:
        """REQUEST_MESSAGE: p1 message id; ACK, then the message (p2.. of MESSAGE_INTERVAL: its message id)."""
        mid = param_int(p, 0, "message id", 0, 0xFFFFFF)
        send = self._links.send
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAV_RESULT_ACCEPTED, "", lambda: send(link, self._builder.autopilot_version())
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return M.MAV_RESULT_ACCEPTED, "", lambda: send(link, self._builder.heartbeat(now))
        if mid == M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:
            return self._get_interval(link, (p[1],) + p[2:], now)
        if mid == 397 and self._metadata is not None:  # COMPONENT_METADATA (in no bundled dialect: ftp.py)
            return M.MAV_RESULT_ACCEPTED, "", lambda: send(link, self._metadata(now))  # type: ignore[misc]
        if mid == M.MAVLINK_MSG_ID_AVAILABLE_MODES:  # p2: mode_index 1..N, or 0 for all (QGC walks 1, 2, ...)
            index = param_int(p, 1, "mode index", 0, 255, unset=0)
            n = len(STANDARD_MODES)
            if index > n:
                return M.MAV_RESULT_DENIED, f"AVAILABLE_MODES: no mode index {index} (1..{n})", None
            wanted = range(1, n + 1) if index == 0 else (index,)
            return M.MAV_RESULT_ACCEPTED, "", lambda: [send(link, self._builder.available_mode(i)) for i in wanted]
        if self._telemetry.has_stream(mid):
            return M.MAV_RESULT_ACCEPTED, "", lambda: self._telemetry.send_stream(link, mid, now)
        # PROTOCOL_VERSION (absent here), COMPONENT_INFORMATION (deprecated), ...: a fast "no"
        return M.MAV_RESULT_UNSUPPORTED, "", None

    def _request_version(self, link: Link, p: tuple, now: float) -> Outcome:
        return M.MAV_RESULT_ACCEPTED, "", lambda: self._links.send(link, self._builder.autopilot_version())

    def _get_home(self, link: Link, p: tuple, now: float) -> Outcome:
        return M.MAV_RESULT_ACCEPTED, "", lambda: self._links.send(link, self._builder.home_position(now))
