"""The telemetry messages, built from the vehicle (`VehicleView`) in MAVLink's frames (NED/FRD, `frames`).

HEARTBEAT: type QUADROTOR (HEXA/OCTO by motor count), autopilot GENERIC, base_mode CUSTOM_MODE_ENABLED |
SAFETY_ARMED when armed, the PX4-encoded custom_mode (`common.custom_mode`). SYS_STATUS: health bits from the
stack's real flags, kept consistent (present, enabled, health), PREARM_CHECK healthy when arming would pass now,
GEOFENCE always healthy (MAVProxy reports a fence breach otherwise). GLOBAL_POSITION_INT and HOME_POSITION from the
fixed origin of the local frame (ground stations place a vehicle on the map only from a global position).
DEBUG_VECT carries the controllers' sliding variables. Every integer field is clamped to its range (`common.i16`,
`i32`): no value of the vehicle makes a builder raise.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from typing import Any

from flightstack.mavlink import frames
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import (STANDARD_MODES, EndpointCounters, clamp_int, custom_mode, i16, i32,
                                        standard_mode_of)
from flightstack.mavlink.fastpack import Encoders
from flightstack.mavlink.vehicle_view import VehicleView
from flightstack.rotation import euler_to_quat, quat_rotate_inv
from flightstack.setpoints.ground_station import LAND, MISSION, GcsMission

VERSION = (0, 1, 0)  # flightstack version reported in AUTOPILOT_VERSION.flight_sw_version

_LANDED = {"on_ground": M.MAV_LANDED_STATE_ON_GROUND, "takeoff": M.MAV_LANDED_STATE_TAKEOFF,
           "in_air": M.MAV_LANDED_STATE_IN_AIR, "landing": M.MAV_LANDED_STATE_LANDING}
_COV_UNKNOWN = [math.nan] + [0.0] * 20
_DEBUG_FIELDS = (("s", "S"), ("eps", "EPS"), ("s_int", "SINT"), ("s_dot", "SDOT"), ("u", "U"), ("saturated", "SAT"))
_DEBUG_ATTRS = tuple(attr for attr, _ in _DEBUG_FIELDS)
#: per loop: its name, the axes' conversion to MAVLink axes, the DEBUG_VECT names (bytes) in _DEBUG_FIELDS' order
_DEBUG_LOOPS = tuple((loop, conv, tuple(f"{tag0}_{tag}".encode() for _, tag in _DEBUG_FIELDS))
                     for loop, tag0, conv in (("attitude", "ATT", frames.attitude_axes_frd),
                                              ("position", "POS", frames.position_axes_ned)))


#: The messages the builders encode (`fastpack.Encoders` names). Each encoder is compiled from its message class
#: (inspect + exec: ~0.6 ms each here, ~6 ms on a Pi); at its first use that happened inside the endpoint's first
#: after-tick hooks, where the default streams all fall due (~10 ms of the loops' time there). The constructor builds
#: them.
_ENCODED = ("attitude", "attitude_quaternion", "attitude_target", "autopilot_version", "available_modes",
            "battery_status", "current_mode", "debug_vect", "extended_sys_state", "global_position_int", "heartbeat",
            "highres_imu", "home_position", "local_position_ned", "mission_current", "odometry",
            "position_target_local_ned", "servo_output_raw", "sys_status", "vfr_hud")


class TelemetryBuilder:
    """Builds each telemetry message for the time `now` (s, the vehicle's clock). `streams` maps the message ids
    that can be streamed to their builder (one message, a list of them, or None: nothing to send). Each message
    is a `fastpack.Packed`: packed straight from its field values, no pymavlink object (the links frame it).

    gcs: the ground-station setpoint source (None: a built-in mission
    flies). home: the local frame's origin (deg, deg, m AMSL). logging: a .tlog is kept (SYS_STATUS LOGGING)."""

    def __init__(self, view: VehicleView, gcs: GcsMission | None, counters: EndpointCounters, *,
                 system_id: int, home: tuple[float, float, float], logging: bool):
        self._enc = Encoders()
        for name in _ENCODED:  # built here, not in the control loop's first ticks (`_ENCODED`)
            getattr(self._enc, name)
        self._view = view
        self._gcs = gcs
        self._counters = counters
        self._home = home
        self._logging = logging
        cfg = view.cfg
        self._mav_type = {4: M.MAV_TYPE_QUADROTOR, 6: M.MAV_TYPE_HEXAROTOR, 8: M.MAV_TYPE_OCTOROTOR}.get(
            len(cfg.vehicle.motors), M.MAV_TYPE_GENERIC_MULTIROTOR)
        # AUTOPILOT_VERSION.uid must be nonzero and stable: a hash of the vehicle's name and system id
        self._uid = zlib.crc32(f"{cfg.vehicle.name}/{system_id}".encode()) | (1 << 32)
        self.t_boot_s = 0.0  # the endpoint's open(): time_boot_ms counts from here
        self.mission_current_sent = -1  # the MISSION_CURRENT seq last built
        self._health_prev: tuple[int, int, int, int] | None = None
        self._load_prev: tuple[float, float] | None = None
        self._debug_round = 0
        self.streams: dict[int, Callable[[float], Any]] = {
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            M.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            M.MAVLINK_MSG_ID_DEBUG_VECT: self.debug_vects,
            M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: self.servo_output,
            M.MAVLINK_MSG_ID_ODOMETRY: self.odometry,
            M.MAVLINK_MSG_ID_HIGHRES_IMU: self.highres_imu,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self.attitude_target,
            M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self.position_target,
            M.MAVLINK_MSG_ID_CURRENT_MODE: self.current_mode,
        }

    def _boot_ms(self, now: float) -> int:
        return int((now - self.t_boot_s) * 1000.0) & 0xFFFFFFFF

    def boot_ms(self, now: float) -> int:
        """time_boot_ms at `now` (ms since the endpoint started, wrapping at 2^32)."""
        return self._boot_ms(now)

    def _gcs_flying(self) -> bool:
        return self._view.flies(self._gcs)

    # ------------------------------------------------------------------------------------ state, health

    def heartbeat(self, now: float) -> Any:
        v = self._view
        armed = v.armed
        base = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                | M.MAV_MODE_FLAG_GUIDED_ENABLED)
        if armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        failsafe_flies = v.failsafe_flies
        name = self.mode_name()
        mode = custom_mode(name)
        if name != "offboard":
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if v.attitude_ticks == 0:
            status = M.MAV_STATE_BOOT
        elif not armed:
            status = M.MAV_STATE_STANDBY
        elif failsafe_flies:
            status = M.MAV_STATE_EMERGENCY
        elif v.failsafe_active or not v.pose_fresh(now) or v.imu_failures:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE
        return self._enc.heartbeat(self._mav_type, M.MAV_AUTOPILOT_GENERIC, base, mode, status, 3)

    def mode_name(self) -> str:
        """The mode HEARTBEAT and CURRENT_MODE report: LAND while a failsafe lands (or descends blind), the ground
        station's mode while it flies, MISSION while a scripted mission does."""
        if self._view.failsafe_flies:
            return LAND
        if self._gcs_flying():
            return self._gcs.mode  # type: ignore[union-attr]
        return MISSION

    def current_mode(self, now: float) -> Any:
        """CURRENT_MODE: the standard mode (or NON_STANDARD), the custom_mode HEARTBEAT carries, and the intended
        custom_mode (the same: a mode change here is immediate)."""
        name = self.mode_name()
        cm = custom_mode(name)
        return self._enc.current_mode(standard_mode_of(name), cm, cm)

    def available_mode(self, index: int) -> Any:
        """AVAILABLE_MODES for mode_index `index` (1-based, common.STANDARD_MODES)."""
        name, std, label, props = STANDARD_MODES[index - 1]
        return self._enc.available_modes(len(STANDARD_MODES), index, std, custom_mode(name), props,
                                                      label.encode())

    def health(self, now: float) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) bitmaps from the stack's real flags."""
        v = self._view
        S = M
        imu_ok = v.imu_failures == 0
        pose_ok = v.pose_fresh(now)
        ahrs_ok = v.yaw_initialized and v.attitude_finite()
        att, pos = v.loop_stats()
        prev = self._health_prev
        self._health_prev = (att.ticks, att.overruns, pos.ticks, pos.overruns)
        if prev is None:
            att_ok = pos_loop_ok = att.ticks > 0
        else:
            d_att, d_pos = att.ticks - prev[0], pos.ticks - prev[2]
            att_ok = d_att > 0 and (att.overruns - prev[1]) * 20 < max(d_att, 1)
            pos_loop_ok = d_pos > 0 and (pos.overruns - prev[3]) * 20 < max(d_pos, 1)
        sensors = S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        control = (S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
                   | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
        motors = S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        present = (sensors | S.MAV_SYS_STATUS_SENSOR_VISION_POSITION | control | motors | S.MAV_SYS_STATUS_AHRS
                   | S.MAV_SYS_STATUS_PREARM_CHECK)
        if self._logging:
            present |= S.MAV_SYS_STATUS_LOGGING
        enabled = present & ~(control | motors)
        if v.armed:
            enabled |= control | motors
        health = S.MAV_SYS_STATUS_GEOFENCE  # no fence: healthy (MAVProxy reports a breach otherwise)
        if imu_ok:
            health |= sensors
        if pose_ok:
            health |= S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        if ahrs_ok:
            health |= S.MAV_SYS_STATUS_AHRS
        if att_ok and ahrs_ok:
            health |= S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
        if pos_loop_ok and pose_ok:
            health |= S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        if v.motor_failures == 0:
            health |= motors
        if v.ready and (v.armed or not v.prearm_reasons()):  # what arming would check now, not only readiness
            health |= S.MAV_SYS_STATUS_PREARM_CHECK
        if self._logging:
            health |= S.MAV_SYS_STATUS_LOGGING
        return present, enabled, health

    def sys_status(self, now: float) -> Any:
        v = self._view
        att, pos = v.loop_stats()
        busy_us = att.compute.total_us + pos.compute.total_us  # loop compute time (µs), for the load in d%
        prev = self._load_prev
        self._load_prev = (now, busy_us)
        load = 0
        if prev is not None and now > prev[0]:
            load = int(min(1000.0, max(0.0, (busy_us - prev[1]) * 1e-6 / (now - prev[0]) * 1000.0)))
        present, enabled, health = self.health(now)
        c = self._counters
        errors = c.bad_crc + c.garbage + c.malformed + c.truncated
        return self._enc.sys_status(present, enabled, health, load, 65535, -1, -1, 0,
                                                 min(errors, 65535), min(v.imu_total_failures, 65535),
                                                 min(att.overruns, 65535), min(pos.overruns, 65535),
                                                 min(v.mocap_bad_crc, 65535))

    def _landed_state(self) -> int:
        if self._gcs_flying():
            return _LANDED[self._gcs.landed_state]  # type: ignore[union-attr]
        if not self._view.armed:
            return M.MAV_LANDED_STATE_ON_GROUND
        phase = self._view.mission_phase
        if phase == "takeoff":
            return M.MAV_LANDED_STATE_TAKEOFF
        if phase == "land":
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def extended_sys_state(self, now: float) -> Any:
        return self._enc.extended_sys_state(M.MAV_VTOL_STATE_UNDEFINED, self._landed_state())

    def battery(self, now: float) -> Any:
        # no battery monitor on this vehicle: every value "unknown" (cells UINT16_MAX, current -1)
        return self._enc.battery_status(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_UNKNOWN,
                                                     32767, [65535] * 10, -1, -1, -1, -1)

    def autopilot_version(self) -> Any:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                | M.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_FTP)  # the metadata server (ftp.py): how clients discover FTP
        major, minor, patch = VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | 255  # FIRMWARE_VERSION_TYPE_OFFICIAL
        return self._enc.autopilot_version(caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                        self._uid)

    # ------------------------------------------------------------------------------ attitude, position

    def attitude(self, now: float) -> Any:
        v = self._view
        roll, pitch, yaw = frames.euler_ned_from_nwu(v.euler)
        p, q, r = frames.frd_from_flu(v.rates_rads)
        return self._enc.attitude(self._boot_ms(now), roll, pitch, yaw, p, q, r)

    def attitude_quaternion(self, now: float) -> Any:
        q_nwu, rates = self._view.attitude()
        w, x, y, z = frames.quat_ned_from_nwu(q_nwu)
        p, q, r = frames.frd_from_flu(rates)
        return self._enc.attitude_quaternion(self._boot_ms(now), w, x, y, z, p, q, r,
                                                          [0.0, 0.0, 0.0, 0.0])

    def local_position(self, now: float) -> Any:
        v = self._view
        x, y, z = frames.ned_from_nwu(v.position_m)
        vx, vy, vz = frames.ned_from_nwu(v.velocity_mps)
        return self._enc.local_position_ned(self._boot_ms(now), x, y, z, vx, vy, vz)

    def global_position(self, now: float) -> Any:
        v = self._view
        lat0, lon0, alt0 = self._home
        pos = v.position_m
        lat, lon, alt = frames.global_from_local(pos, lat0, lon0, alt0)
        vx, vy, vz = frames.ned_from_nwu(v.velocity_mps)
        return self._enc.global_position_int(
            self._boot_ms(now), i32(lat * 1e7), i32(lon * 1e7), i32(alt * 1000.0), i32(pos[2] * 1000.0),
            i16(vx * 100.0), i16(vy * 100.0), i16(vz * 100.0), frames.heading_cdeg(v.yaw_rad))

    def vfr_hud(self, now: float) -> Any:
        v = self._view
        vx, vy, vz = v.velocity_mps
        ground = math.hypot(vx, vy)
        thrust = v.thrust_n
        t_max = v.cfg.vehicle.thrust_max_n
        throttle = clamp_int(100.0 * sum(thrust) / (len(thrust) * t_max), 0, 100) if v.armed else 0
        return self._enc.vfr_hud(ground, ground, frames.heading_deg(v.yaw_rad), throttle,
                                              self._home[2] + v.position_m[2], vz)

    def home_position(self, now: float) -> Any:
        lat0, lon0, alt0 = self._home
        return self._enc.home_position(i32(lat0 * 1e7), i32(lon0 * 1e7), i32(alt0 * 1000.0), 0.0, 0.0,
                                                    0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(now * 1e6))

    def odometry(self, now: float) -> Any:
        v = self._view
        q_nwu, rates = v.attitude()
        x, y, z = frames.ned_from_nwu(v.position_m)
        v_body = frames.frd_from_flu(quat_rotate_inv(q_nwu, v.velocity_mps))
        p, q, r = frames.frd_from_flu(rates)
        return self._enc.odometry(int((now - self.t_boot_s) * 1e6), M.MAV_FRAME_LOCAL_NED,
                                               M.MAV_FRAME_BODY_FRD, x, y, z, list(frames.quat_ned_from_nwu(q_nwu)),
                                               v_body[0], v_body[1], v_body[2], p, q, r, _COV_UNKNOWN,
                                               _COV_UNKNOWN, 0, M.MAV_ESTIMATOR_TYPE_MOCAP, 100)

    def highres_imu(self, now: float) -> Any:
        """The last IMU sample (specific force and bias-corrected rates), body FRD."""
        v = self._view
        ax, ay, az = frames.frd_from_flu(v.last_accel)
        p, q, r = frames.frd_from_flu(v.rates_rads)
        nan = math.nan
        return self._enc.highres_imu(int((now - self.t_boot_s) * 1e6), ax, ay, az, p, q, r, nan, nan,
                                                  nan, nan, nan, nan, nan, 0b111111, 0)

    # ------------------------------------------------------------------------------ setpoints, outputs

    def attitude_target(self, now: float) -> Any:
        """What the attitude loop tracks: the position loop's (or a phase's) attitude setpoint and U1."""
        v = self._view
        sp = v.attitude_setpoint
        q = frames.quat_ned_from_nwu(euler_to_quat(sp.roll_rad, sp.pitch_rad, sp.yaw_rad))
        p, qr, r = frames.frd_from_flu((sp.roll_rate_rads, sp.pitch_rate_rads, sp.yaw_rate_rads))
        u1_max = v.cfg.control.position.u1_max_mps2
        thrust = max(0.0, min(1.0, sp.u1_mps2 / u1_max))
        return self._enc.attitude_target(self._boot_ms(now), 0, list(q), p, qr, r, thrust)

    def position_target(self, now: float) -> Any:
        """What the position loop tracks (position, velocity, acceleration feed-forward, yaw), local NED."""
        sp = self._view.position_setpoint
        x, y, z = frames.ned_from_nwu(sp.position_m)
        vx, vy, vz = frames.ned_from_nwu(sp.velocity_mps)
        ax, ay, az = frames.ned_from_nwu(sp.accel_mps2)
        ignore_yaw_rate = 2048
        return self._enc.position_target_local_ned(self._boot_ms(now), M.MAV_FRAME_LOCAL_NED,
                                                                ignore_yaw_rate, x, y, z, vx, vy, vz, ax, ay, az,
                                                                frames.yaw_ned_from_nwu(sp.yaw_rad), 0.0)

    def servo_output(self, now: float) -> Any:
        pulses = [clamp_int(p, 0, 65535) for p in self._view.pulses_us[:16]]
        pulses += [0] * (16 - len(pulses))
        return self._enc.servo_output_raw(int((now - self.t_boot_s) * 1e6) & 0xFFFFFFFF, 0, *pulses)

    def debug_vects(self, now: float) -> list[Any]:
        """The sliding variables (4) of both loops, in MAVLink axes (frames.*_axes_*): ATT_S and POS_S (s),
        ATT_EPS/POS_EPS (eps) every time; ATT_SINT, ATT_SDOT, ATT_U, ATT_SAT and the POS_ ones every 5th time."""
        t_us = int((now - self.t_boot_s) * 1e6)
        enc = self._enc
        out = []
        self._debug_round = (self._debug_round + 1) % 5
        groups = _DEBUG_ATTRS if self._debug_round == 0 else _DEBUG_ATTRS[:2]
        debug_vect = enc.debug_vect
        for loop, conv, names in _DEBUG_LOOPS:
            a, b, c = self._view.axes(loop)
            for attr, name in zip(groups, names):
                # one of the named fields of every axis (written out: a generator per vector cost ~2 µs here)
                v = (float(getattr(a, attr)), float(getattr(b, attr)), float(getattr(c, attr)))
                if attr != "saturated":
                    v = conv(v)
                out.append(debug_vect(name, t_us, v[0], v[1], v[2]))
        return out

    def mission_current(self, now: float) -> Any:
        gcs = self._gcs
        if gcs is None:
            return None
        n = len(gcs.items)
        if n == 0:
            state = M.MISSION_STATE_NO_MISSION
        elif gcs.mission_done:  # MAVSDK's mission_progress reads this as "finished"
            state = M.MISSION_STATE_COMPLETE
        elif gcs.mode == MISSION:
            state = M.MISSION_STATE_ACTIVE
        elif gcs.mission_started:  # left for another mode (MAVSDK's pause_mission: HOLD) before the end
            state = M.MISSION_STATE_PAUSED
        else:
            state = M.MISSION_STATE_NOT_STARTED
        self.mission_current_sent = gcs.mission_current
        return self._enc.mission_current(gcs.mission_current, n, state, 1 if gcs.mode == MISSION else 0)
