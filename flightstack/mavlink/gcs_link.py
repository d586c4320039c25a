"""The ground-station link: its heartbeat, watched for loss, and the link-level services every client probes
(TIMESYNC, PING, FILE_TRANSFER_PROTOCOL).

Link loss. Only a heartbeat that passed the sender gate (an allowed system id, whatever its MAV_TYPE) proves the
link alive. Once a ground station has been heard, heartbeat_timeout_s without one marks it lost (an event); armed and
flown from the ground station, the vehicle then holds, and the failsafe monitor's link check is fed every tick
(it holds, then lands after safety.link_hold_s, on its own). A vehicle flying a built-in mission without ever
hearing a ground station has no link to lose.

FTP: the read-only server of the component-metadata files (`ftp`: QGroundControl reads the parameter metadata
there); MAVProxy's `@PARAM/param.pck` is NAKed FileNotFound at once, so it falls back to the parameter protocol.
"""

from __future__ import annotations

import math
from typing import Any

from flightstack.mavlink.common import Access, Route
from flightstack.mavlink.ftp import FtpServer
from flightstack.mavlink.links import Link, Links
from flightstack.mavlink.vehicle_view import VehicleView
from flightstack.setpoints.ground_station import HOLD, LAND, GcsMission

class GcsLink:
    """The ground-station heartbeat watch (`lost`, `seen_s`) and the link-level answers.

    gcs: the ground-station setpoint source (held on link loss; None: nothing to hold).
    heartbeat_timeout_s: a ground station is lost after this long without its heartbeat (s; live: a parameter)."""

    def __init__(self, links: Links, view: VehicleView, gcs: GcsMission | None, *, heartbeat_timeout_s: float,
                 ftp: FtpServer | None = None):
        self._links = links
        self._view = view
        self._gcs = gcs
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.ftp = ftp if ftp is not None else FtpServer({})
        self.lost = False
        self.seen_s = -math.inf  # the last allowed heartbeat (s; -inf: none yet)

    def routes(self) -> dict[str, Route]:
        ro = Access.READ_ONLY
        return {
            # only an allowed sender's heartbeat is the GCS link; a stranger's is refused silently (every vehicle
            # and companion on the network sends them)
            "HEARTBEAT": Route(self._on_heartbeat, Access.AUTHORITY, say=False),
            "FILE_TRANSFER_PROTOCOL": Route(self._on_ftp, ro),
            "TIMESYNC": Route(self._on_timesync, ro),
            "PING": Route(self._on_ping, ro),
        }

    def _on_heartbeat(self, link: Link, msg: Any, now: float) -> None:
        """A heartbeat that passed the gate is the GCS link alive."""
        self.seen_s = now
        if self.lost:
            self.lost = False
            self._view.event("GCS heartbeat regained")

    def supervise(self, now: float) -> None:
        """Once per position tick: heartbeat loss (-> hold when flown from the ground station), and the failsafe
        monitor's link check while armed, once a ground station has been heard."""
        v = self._view
        heard = self.seen_s > -math.inf
        if not self.lost and heard and now - self.seen_s > self.heartbeat_timeout_s:
            self.lost = True
            v.event(f"GCS heartbeat lost ({self.heartbeat_timeout_s:g} s)")
            if v.armed and v.flies(self._gcs) and self._gcs.mode != LAND:  # type: ignore[union-attr]
                self._gcs.set_mode(HOLD, now, v)  # type: ignore[union-attr]
        if v.armed and heard:
            v.check_link(now, self.lost)

    def _on_ftp(self, link: Link, msg: Any, now: float) -> None:
        """MAVLink FTP: the read-only metadata server (`ftp.FtpServer`), replies addressed to the sender."""
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        for payload in self.ftp.handle(bytes(msg.payload), sender):
            self._links.send(link, link.mav.file_transfer_protocol_encode(0, sender[0], sender[1], payload))

    def _on_timesync(self, link: Link, msg: Any, now: float) -> None:
        """A request (tc1 = 0) is answered with our time (ns) and its ts1."""
        if msg.tc1 == 0:
            self._links.send(link, link.mav.timesync_encode(int(now * 1e9), msg.ts1))

    def _on_ping(self, link: Link, msg: Any, now: float) -> None:
        """A PING to everyone (target 0) is answered to its sender."""
        if msg.target_system == 0:
            self._links.send(link, link.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                        msg.get_srcComponent()))
