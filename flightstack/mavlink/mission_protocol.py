"""The mission protocol: upload (MISSION_COUNT, MISSION_ITEM_INT / MISSION_ITEM answered by MISSION_REQUEST_INT),
download, clear, set current; MISSION_ITEM_REACHED and MISSION_CURRENT as the ground-station source flies.

Items: take-off, waypoint, loiter-time, delay, land and return in local or global frames, and the DO_ items
QGroundControl and MAVSDK plans carry (`mission_items`, which says what each becomes). Fence and rally lists are answered empty, and MISSION_ACK echoes the mission_type (clients ignore an ACK of another
type). Items are checked field by field as they arrive; one item
that cannot be flown (a non-finite or out-of-range field, a target outside the fence: `GcsMission.check_item`)
refuses the whole upload with the MAV_MISSION_RESULT naming the field and a STATUSTEXT naming the item; the
mission flown before stays. A partner that stops answering is asked again every 1.5 s, five times, as
QGroundControl's own transfer does.
"""

from __future__ import annotations

import math
from typing import Any

from flightstack.mavlink import mavlink as M
from flightstack.mavlink.builders import TelemetryBuilder
from flightstack.mavlink.common import (GLOBAL_FRAMES, SEV_INFO, SEV_WARNING, Access, EndpointCounters,
                                        Route, i32)
from flightstack.mavlink.links import Link, Links, Upload
from flightstack.mavlink.mission_items import MAX_MISSION_ITEMS, ItemConverter
from flightstack.mavlink.vehicle_view import VehicleView
from flightstack.setpoints.ground_station import INSTANT_COMMANDS, GcsMission, MissionItem

_RETRY_S = 1.5  # an item not received this long after its request is asked for again ...
_RETRIES = 5  # ... this many times, then the upload is given up

class MissionProtocol:
    """Mission transfers on every link, for the ground-station source `gcs` (None: uploads are UNSUPPORTED).

    home: the local frame's origin (deg, deg, m AMSL). builder: MISSION_CURRENT."""

    def __init__(self, links: Links, view: VehicleView, gcs: GcsMission | None, counters: EndpointCounters, *,
                 home: tuple[float, float, float], builder: TelemetryBuilder, retry_s: float = 1.5):
        self._links = links
        self._view = view
        self._gcs = gcs
        self._counters = counters
        self._home = home
        self._builder = builder
        self._retry_s = retry_s  # _RETRY_S, in the vehicle's time (scaled under --speedup)
        self._raw: list[tuple] = []  # the accepted mission as received, for download
        self._converter = ItemConverter(home, gcs.check_item if gcs is not None else None)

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
            if up is not None and now - up.t_request > self._retry_s:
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
        if msg.count > MAX_MISSION_ITEMS:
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
        item, error, reason = self._converter.convert(raw)
        if msg.seq == 0 and up.count > 1 and raw[1] == M.MAV_CMD_NAV_WAYPOINT and raw[0] in (
                M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):  # perhaps ArduPilot's home: decided at the end
            up.home = (item, error, reason)
            item = MissionItem("home")
        elif item is not None and item.command == "noop":
            up.notes.append(f"{msg.seq} ({raw[1]})")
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
        if up.home is not None and not self._is_home(up.items):
            wp, error, reason = up.home  # item 0 is a waypoint after all: flown, so checked as one
            if wp is None:
                self._counters.bad_mission_item += 1
                self._ack(link, up.partner, error, M.MAV_MISSION_TYPE_MISSION)
                self._links.statustext(SEV_WARNING, f"mission refused: item 0: {reason}", link)
                return
            up.items[0] = wp
        ok, reason = self._gcs.set_items(up.items)  # type: ignore[union-attr]
        if not ok:  # each item passed on its own above: this is a second line of defence
            self._counters.bad_mission_item += 1
            self._ack(link, up.partner, M.MAV_MISSION_INVALID, M.MAV_MISSION_TYPE_MISSION)
            self._links.statustext(SEV_WARNING, reason, link)
            return
        self._raw = up.raw
        self._ack(link, up.partner, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
        home = " (item 0: home, not flown)" if up.items[0].command == "home" else ""
        self._view.event(f"mission of {len(up.items)} items received{home}")
        if up.notes:
            self._links.statustext(SEV_INFO, f"mission: items {', '.join(up.notes)} accepted as no-ops (nothing for this vehicle to do)",
                                   link)

    @staticmethod
    def _is_home(items: list[MissionItem]) -> bool:
        """Item 0 (a global NAV_WAYPOINT) is ArduPilot's home item: the first item that flies after it is the
        take-off (a waypoint before the take-off could not be flown from the ground anyway)."""
        nxt = next((it for it in items[1:] if it.command not in INSTANT_COMMANDS), None)
        return nxt is not None and nxt.command == "takeoff"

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
