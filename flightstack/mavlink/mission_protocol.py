"""The mission protocol: upload (MISSION_COUNT, MISSION_ITEM_INT / MISSION_ITEM answered by MISSION_REQUEST_INT),
download, clear, set current; MISSION_ITEM_REACHED and MISSION_CURRENT as the ground-station source flies.

Items: take-off, waypoint, loiter-time, land and return, in MAV_FRAME_LOCAL_NED (x/y in 1e-4 m as
MISSION_ITEM_INT integers, z in m, NED) or a global frame (lat/lon in 1e-7 deg, altitude above home or AMSL,
converted from the fixed local origin). Fence and rally lists are answered empty, and MISSION_ACK echoes the
mission_type (clients ignore an ACK of another type). Items are checked field by field as they arrive; one item
that cannot be flown (a non-finite or out-of-range field, a target outside the fence: `GcsMission.check_item`)
refuses the whole upload with the MAV_MISSION_RESULT naming the field and a STATUSTEXT naming the item; the
mission flown before stays. A partner that stops answering is asked again every 1.5 s, five times, as
QGroundControl's own transfer does.
"""

from __future__ import annotations

import math
from typing import Any

from flightstack.mavlink import frames
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.builders import TelemetryBuilder
from flightstack.mavlink.common import GLOBAL_FRAMES, INT32_MAX, SEV_WARNING, Access, EndpointCounters, Route, i32
from flightstack.mavlink.links import Link, Links, Upload
from flightstack.mavlink.vehicle_view import VehicleView
from flightstack.setpoints.ground_station import MAX_HOLD_S, GcsMission, MissionItem

_WAYPOINT_COMMANDS = (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME)
_MISSION_COMMANDS = _WAYPOINT_COMMANDS + (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
#: MISSION_ACK result for a refused target, by the axis GcsMission.check_item names (x, y, z).
_AXIS_RESULT = {0: M.MAV_MISSION_INVALID_PARAM5_X, 1: M.MAV_MISSION_INVALID_PARAM6_Y, 2: M.MAV_MISSION_INVALID_PARAM7}
_MAX_ITEMS = 512
_RETRY_S = 1.5  # an item not received this long after its request is asked for again ...
_RETRIES = 5  # ... this many times, then the upload is given up

Target = tuple[float | None, float | None, float | None]


class MissionProtocol:
    """Mission transfers on every link, for the ground-station source `gcs` (None: uploads are UNSUPPORTED).

    home: the local frame's origin (deg, deg, m AMSL). builder: MISSION_CURRENT."""

    def __init__(self, links: Links, view: VehicleView, gcs: GcsMission | None, counters: EndpointCounters, *,
                 home: tuple[float, float, float], builder: TelemetryBuilder):
        self._links = links
        self._view = view
        self._gcs = gcs
        self._counters = counters
        self._home = home
        self._builder = builder
        self._raw: list[tuple] = []  # the accepted mission as received, for download

    def routes(self) -> dict[str, Route]:
        ro, auth = Access.READ_ONLY, Access.AUTHORITY
        return {
            "MISSION_COUNT": Route(self._on_count, auth, self._refuse),
            "MISSION_ITEM_INT": Route(self._on_item, auth),
            "MISSION_ITEM": Route(self._on_item, auth),
            "MISSION_REQUEST_LIST": Route(self._on_request_list, ro),
            "MISSION_REQUEST_INT": Route(self._on_request, ro),
            "MISSION_REQUEST": Route(self._on_request, ro),
            "MISSION_CLEAR_ALL": Route(self._on_clear_all, auth, self._refuse),
            "MISSION_SET_CURRENT": Route(self._on_set_current, auth),
            "MISSION_ACK": Route(_ignore, ro),
        }

    def _refuse(self, link: Link, msg: Any) -> None:
        self._ack(link, (msg.get_srcSystem(), msg.get_srcComponent()), M.MAV_MISSION_DENIED, msg.mission_type)

    def _ack(self, link: Link, partner: tuple[int, int], result: int, mission_type: int) -> None:
        self._links.send(link, link.mav.mission_ack_encode(partner[0], partner[1], result, mission_type))

    # --------------------------------------------------------------------------------------- per tick

    def outputs(self, now: float) -> None:
        """What the ground-station source says (events), the items it reached, MISSION_CURRENT when it moves on."""
        gcs = self._gcs
        if gcs is None:
            return
        while gcs.messages:
            self._view.event(f"gcs: {gcs.messages.pop(0)}")
        links = self._links
        if not links.links:
            return
        while gcs.reached:
            links.send_all(links.mav.mission_item_reached_encode(gcs.reached.pop(0)))
        if gcs.mission_current != self._builder.mission_current_sent:
            links.send_all(self._builder.mission_current(now))

    def retry_uploads(self, now: float) -> None:
        """Ask again for an item that did not come; give the upload up after _RETRIES."""
        for link in self._links.links:
            up = link.upload
            if up is not None and now - up.t_request > _RETRY_S:
                up.retries += 1
                if up.retries > _RETRIES:
                    link.upload = None
                    self._links.statustext(SEV_WARNING, "mission upload timed out", link)
                else:
                    self._request_item(link, up, now)

    # ----------------------------------------------------------------------------------------- upload

    def _on_count(self, link: Link, msg: Any, now: float) -> None:
        mtype = msg.mission_type
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            self._ack(link, partner, M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self._gcs is None:
            self._ack(link, partner, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if msg.count == 0:
            self._raw = []
            self._gcs.set_items([])
            self._ack(link, partner, M.MAV_MISSION_ACCEPTED, mtype)
            return
        if msg.count > _MAX_ITEMS:
            self._ack(link, partner, M.MAV_MISSION_NO_SPACE, mtype)
            return
        up = Upload(partner, msg.count)
        link.upload = up
        self._request_item(link, up, now)

    def _request_item(self, link: Link, up: Upload, now: float) -> None:
        up.t_request = now
        self._links.send(link, link.mav.mission_request_int_encode(up.partner[0], up.partner[1], up.next_seq,
                                                                   M.MAV_MISSION_TYPE_MISSION))

    def _on_item(self, link: Link, msg: Any, now: float) -> None:
        up = link.upload
        if up is None or (msg.get_srcSystem(), msg.get_srcComponent()) != up.partner:
            return
        if msg.mission_type != M.MAV_MISSION_TYPE_MISSION:
            return
        if msg.seq != up.next_seq:
            if msg.seq < up.next_seq:
                self._request_item(link, up, now)  # a duplicate: ask again for the one we need
            return
        raw = _raw_item(msg, msg.get_type() == "MISSION_ITEM_INT")
        item, error, reason = self._convert_item(raw)
        if item is None:
            # one item that cannot be flown refuses the whole upload (the old mission stays)
            link.upload = None
            self._counters.bad_mission_item += 1
            self._ack(link, up.partner, error, M.MAV_MISSION_TYPE_MISSION)
            self._links.statustext(SEV_WARNING, f"mission refused: item {msg.seq} (command {raw[1]}, frame "
                                                f"{raw[0]}): {reason}", link)
            return
        up.raw.append(_storable(raw))
        up.items.append(item)
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < up.count:
            self._request_item(link, up, now)
            return
        link.upload = None
        ok, reason = self._gcs.set_items(up.items)  # type: ignore[union-attr]
        if not ok:  # each item passed on its own above: this is a second line of defence
            self._counters.bad_mission_item += 1
            self._ack(link, up.partner, M.MAV_MISSION_INVALID, M.MAV_MISSION_TYPE_MISSION)
            self._links.statustext(SEV_WARNING, reason, link)
            return
        self._raw = up.raw
        self._ack(link, up.partner, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
        self._view.event(f"mission of {len(up.items)} items received")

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

    def _convert_item(self, raw: tuple) -> tuple[MissionItem | None, int, str]:
        """A received item (frame, command, current, autocontinue, p1..p4, x, y, z; x/y as MISSION_ITEM_INT
        integers, or scaled floats from MISSION_ITEM) -> (MissionItem in the stack frame, ACCEPTED, '') or
        (None, the MAV_MISSION_RESULT naming the field, the reason).

        Fields, per the MAVLink mission protocol: p1 the hold time of a waypoint (s; NaN: 0), p4 the yaw (deg, NED;
        NaN: keep the heading), x/y the position (required for waypoints; not used by take-off, land and return:
        this vehicle takes off and lands where it is), z the altitude (NaN: keep the current one for a waypoint,
        the default for a take-off). p2 (acceptance radius: acceptance_radius_m applies) and p3 are not used.
        Non-finite or out-of-range values are refused; so is a target outside the fence (GcsMission.check_item)."""
        _, command, _, _, p1, _p2, _p3, p4, x, y, z = raw
        if command not in _MISSION_COMMANDS:
            return None, M.MAV_MISSION_UNSUPPORTED, "command not supported"
        if math.isnan(p4):
            yaw = None
        elif not (math.isfinite(p4) and abs(p4) <= 360.0):
            return None, M.MAV_MISSION_INVALID_PARAM4, f"yaw (param4) {p4:g} deg: NaN (keep) or within +-360"
        else:
            yaw = frames.yaw_nwu_from_ned(math.radians(p4))
        if math.isnan(p1):
            p1 = 0.0
        if not (math.isfinite(p1) and 0.0 <= p1 <= MAX_HOLD_S) and command in _WAYPOINT_COMMANDS:
            return None, M.MAV_MISSION_INVALID_PARAM1, f"hold time (param1) {p1:g} s outside [0, {MAX_HOLD_S:g}]"
        if math.isinf(z):
            return None, M.MAV_MISSION_INVALID_PARAM7, f"z {z}"
        needs_xy = command in _WAYPOINT_COMMANDS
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
        reason, axis = self._gcs.check_item(item) if self._gcs is not None else ("", -1)
        if reason:
            return None, _AXIS_RESULT.get(axis, M.MAV_MISSION_INVALID), reason
        return item, M.MAV_MISSION_ACCEPTED, ""

    # ------------------------------------------------------------------------------- download and edits

    def _on_request_list(self, link: Link, msg: Any, now: float) -> None:
        mtype = msg.mission_type
        count = len(self._raw) if mtype == M.MAV_MISSION_TYPE_MISSION else 0  # no fence, no rally
        self._links.send(link, link.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), count,
                                                             mtype))

    def _on_request(self, link: Link, msg: Any, now: float) -> None:
        mtype = msg.mission_type
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype != M.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self._raw):
            self._ack(link, partner, M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        frame, command, _, autocontinue, p1, p2, p3, p4, x, y, z = self._raw[msg.seq]
        current = 1 if self._gcs is not None and msg.seq == self._gcs.mission_current else 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            out = link.mav.mission_item_int_encode(partner[0], partner[1], msg.seq, frame, command, current,
                                                   autocontinue, p1, p2, p3, p4, x, y, z, mtype)
        else:
            scale = 1e-7 if frame in GLOBAL_FRAMES else 1e-4
            out = link.mav.mission_item_encode(partner[0], partner[1], msg.seq, frame, command, current,
                                               autocontinue, p1, p2, p3, p4, x * scale, y * scale, z, mtype)
        self._links.send(link, out)

    def _on_clear_all(self, link: Link, msg: Any, now: float) -> None:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = msg.mission_type
        if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
            self._raw = []
            if self._gcs is not None:
                self._gcs.set_items([])
        self._ack(link, partner, M.MAV_MISSION_ACCEPTED, mtype)

    def _on_set_current(self, link: Link, msg: Any, now: float) -> None:
        if self._gcs is None:
            return
        if self._gcs.set_current(msg.seq, now, self._view):
            self._links.send_all(self._builder.mission_current(now))


def _ignore(link: Link, msg: Any, now: float) -> None:
    return None


def _raw_item(msg: Any, is_int: bool) -> tuple:
    """(frame, command, current, autocontinue, p1..p4, x, y, z) with x/y in MISSION_ITEM_INT units (a MISSION_ITEM's
    floats are scaled, not rounded: a NaN, an inf or an out-of-range value stays visible to _convert_item)."""
    x, y = msg.x, msg.y
    if not is_int:
        scale = 1e7 if msg.frame in GLOBAL_FRAMES else 1e4
        x, y = float(x) * scale, float(y) * scale
    return (msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4,
            x, y, float(msg.z))


def _storable(raw: tuple) -> tuple:
    """An accepted item as kept for download: x/y as int32 (fields the item does not use, possibly NaN, as 0)."""
    x, y = raw[8], raw[9]
    return raw[:8] + (i32(x) if math.isfinite(x) else 0, i32(y) if math.isfinite(y) else 0) + raw[10:]
