"""Offboard setpoint streams: SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT, SET_ATTITUDE_TARGET.

A setpoint stream has no acknowledgement: a setpoint that cannot be used is dropped, counted (bad_setpoint) and
said in a STATUSTEXT at most once a second per link. Only the fields the type_mask uses are read (its bits mean
*ignore*: 1/2/4 position, 8/16/32 velocity, 64/128/256 acceleration, 1024 yaw, 2048 yaw rate); an ignored field
may hold anything, NaN included, and reads as 0 so that a frame rotation cannot mix it into a used axis. A used
field must be finite, a target inside the fence, a thrust in [0, 1], a quaternion a unit one: the ground-station
source checks them (`GcsMission.offboard_setpoint`, `attitude_setpoint`) and refuses what cannot be flown.

Frames: MAVLink's NED (and body FRD) are converted here, through `frames`, into the stack's NWU/FLU; local
offset and body frames are taken relative to the vehicle's trusted position and heading.
"""

from __future__ import annotations

import math
from typing import Any

from flightstack.mavlink import frames
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import GLOBAL_FRAMES, Access, EndpointCounters, Route, used
from flightstack.mavlink.links import Link, Links
from flightstack.mavlink.vehicle_view import VehicleView
from flightstack.rotation import quat_to_euler
from flightstack.setpoints.ground_station import GcsMission, OffboardTarget

_NOT_FLOWN = "ignored: not flown from a ground station"


class Offboard:
    """The setpoint streams, for the ground-station source `gcs` (None: ignored, said once per link).

    home: the local frame's origin (deg, deg, m AMSL), for global setpoints."""

    def __init__(self, links: Links, view: VehicleView, gcs: GcsMission | None, counters: EndpointCounters, *,
                 home: tuple[float, float, float]):
        self._links = links
        self._view = view
        self._gcs = gcs
        self._counters = counters
        self._home = home

    def routes(self) -> dict[str, Route]:
        auth = Access.AUTHORITY  # a stranger's setpoints are no offboard proof of life: refused, only counted
        return {
            "SET_POSITION_TARGET_LOCAL_NED": Route(self._on_position_target_local, auth),
            "SET_POSITION_TARGET_GLOBAL_INT": Route(self._on_position_target_global, auth),
            "SET_ATTITUDE_TARGET": Route(self._on_attitude_target, auth),
        }

    def _drop(self, link: Link, reason: str, now: float) -> None:
        self._counters.bad_setpoint += 1
        self._links.warn_limited(link, reason, now)

    def _on_position_target_local(self, link: Link, msg: Any, now: float) -> None:
        if self._gcs is None:
            self._links.warn_once(link, "pos", f"SET_POSITION_TARGET {_NOT_FLOWN}")
            return
        frame = msg.coordinate_frame
        mask = msg.type_mask
        if mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self._drop(link, "setpoint refused: force setpoints are not supported", now)
            return
        v = self._view
        here_ned = frames.ned_from_nwu(v.position_m)
        yaw_ned = frames.yaw_ned_from_nwu(v.yaw_rad)
        # ignored fields read as 0, so that a rotation below cannot mix an ignored NaN into a used axis
        pos = used((msg.x, msg.y, msg.z), mask, 1)
        vel = used((msg.vx, msg.vy, msg.vz), mask, 8)
        acc = used((msg.afx, msg.afy, msg.afz), mask, 64)
        if frame == M.MAV_FRAME_LOCAL_NED:
            pass
        elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = tuple(a + b for a, b in zip(here_ned, pos))
        elif frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD):
            if any(bool(mask & b) != bool(mask & (b << 1)) for b in (1, 8, 64)):
                self._drop(link, "setpoint refused: body-frame x and y must be used together", now)
                return
            off = frames.ned_from_body_yaw(pos, yaw_ned)
            pos = tuple(a + b for a, b in zip(here_ned, off))
            vel = frames.ned_from_body_yaw(vel, yaw_ned)
            acc = frames.ned_from_body_yaw(acc, yaw_ned)
        else:
            self._drop(link, f"setpoint refused: SET_POSITION_TARGET_LOCAL_NED frame {frame} not supported", now)
            return
        self._setpoint(link, mask, frames.nwu_from_ned(pos), frames.nwu_from_ned(vel), frames.nwu_from_ned(acc),
                       msg.yaw, msg.yaw_rate, now)

    def _on_position_target_global(self, link: Link, msg: Any, now: float) -> None:
        if self._gcs is None:
            self._links.warn_once(link, "pos", f"SET_POSITION_TARGET {_NOT_FLOWN}")
            return
        frame = msg.coordinate_frame
        kind = GLOBAL_FRAMES.get(frame)
        mask = msg.type_mask
        if kind is None or mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self._drop(link, f"setpoint refused: SET_POSITION_TARGET_GLOBAL_INT frame {frame} / force not "
                             f"supported", now)
            return
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self._drop(link, f"setpoint refused: latitude/longitude {lat:g}, {lon:g} out of range", now)
            return
        lat0, lon0, alt0 = self._home
        alt = used((0.0, 0.0, msg.alt), mask, 1)[2] + (alt0 if kind == "rel" else 0.0)
        # north depends on the latitude alone, west on the longitude alone: each axis converts on its own
        pos = frames.local_from_global(lat, lon, alt, lat0, lon0, alt0)
        vel = frames.nwu_from_ned(used((msg.vx, msg.vy, msg.vz), mask, 8))
        acc = frames.nwu_from_ned(used((msg.afx, msg.afy, msg.afz), mask, 64))
        self._setpoint(link, mask, pos, vel, acc, msg.yaw, msg.yaw_rate, now)

    def _setpoint(self, link: Link, mask: int, pos: tuple, vel: tuple, acc: tuple, yaw_ned: float,
                  yaw_rate_ned: float, now: float) -> None:
        """A position/velocity/acceleration setpoint in the stack's frame (m, m/s, m/s^2, NWU; yaw rad, NED),
        reduced to what type_mask uses, to the ground-station source."""
        p = tuple(None if mask & (1 << i) else pos[i] for i in range(3))
        v = tuple(None if mask & (8 << i) else vel[i] for i in range(3))
        a = None if (mask & (64 | 128 | 256)) == (64 | 128 | 256) else tuple(
            0.0 if mask & (64 << i) else acc[i] for i in range(3))
        yaw = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE else yaw_ned
        if yaw is not None and math.isfinite(yaw):
            yaw = frames.yaw_nwu_from_ned(yaw) if abs(yaw) <= 2.0 * math.pi else yaw  # out of range: refused below
        rate = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else -yaw_rate_ned
        ok, reason = self._gcs.offboard_setpoint(now, OffboardTarget(p, v, a, yaw, rate))  # type: ignore[union-attr]
        if not ok:
            self._drop(link, reason, now)

    def _on_attitude_target(self, link: Link, msg: Any, now: float) -> None:
        """SET_ATTITUDE_TARGET (offboard): the attitude quaternion (NED/FRD, finite, norm within 10 % of 1) and
        thrust 0..1; body rates are not followed (type_mask must ignore them or they are ignored anyway: the
        attitude loop tracks angles)."""
        if self._gcs is None:
            self._links.warn_once(link, "att", f"SET_ATTITUDE_TARGET {_NOT_FLOWN}")
            return
        if msg.type_mask & 128:  # attitude ignored: nothing this vehicle can follow
            self._drop(link, "attitude setpoint refused: attitude ignored by type_mask", now)
            return
        if msg.type_mask & 64:
            self._drop(link, "attitude setpoint refused: this vehicle needs the thrust (type_mask)", now)
            return
        q = tuple(float(c) for c in msg.q)
        norm = math.sqrt(sum(c * c for c in q)) if all(math.isfinite(c) for c in q) else math.nan
        if not 0.9 <= norm <= 1.1:
            self._drop(link, f"attitude setpoint refused: quaternion norm {norm:g} (1 expected)", now)
            return
        roll, pitch, _ = quat_to_euler(frames.quat_nwu_from_ned(tuple(c / norm for c in q)))
        ok, reason = self._gcs.attitude_setpoint(now, roll, pitch, float(msg.thrust))
        if not ok:
            self._drop(link, reason, now)
