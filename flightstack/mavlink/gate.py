"""The one sender gate: every decoded message goes through `Gate.handle` before any handler runs.

Every dispatch entry is a `common.Route` with an `Access` class, required when the tables are built. READ_ONLY
entries (parameter and mission reads, REQUEST_MESSAGE, GET_MESSAGE_INTERVAL, PING, TIMESYNC, FTP's NAK) are
answered to anyone; AUTHORITY entries (every command that acts, every setpoint, mission uploads and edits,
parameter sets, SET_MESSAGE_INTERVAL, and HEARTBEAT, which proves the ground-station link alive) from a system id
outside gcs_system_ids are refused before their handler runs, counted (denied_sender) and answered as their protocol
expects (COMMAND_ACK / MISSION_ACK DENIED, the unchanged PARAM_VALUE) or not at all. So only an allowed sender's
heartbeat keeps the link-loss failsafe away, and only its setpoints keep offboard alive; the handlers need no check
of their own. A message addressed to another system or component, or our own frame echoed back, is not handled;
a handler that raises is counted and said, and the flight loop goes on.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from flightstack.mavlink.common import COMMAND_TYPES, SEV_WARNING, Access, EndpointCounters, Route, build_routes
from flightstack.mavlink.links import Link, Links

RunCommand = Callable[[Link, Any, Route, float], None]


class Gate:
    """Routes each message by name (`routes`), COMMAND_LONG / COMMAND_INT by their command (`commands`, else
    `unknown`), after the sender check. `run_command` decodes and runs a command that passed.

    ids: this vehicle's (system id, component id). gcs_system_ids: who may send AUTHORITY messages."""

    def __init__(self, links: Links, counters: EndpointCounters, *, ids: tuple[int, int],
                 gcs_system_ids: frozenset[int], routes: Mapping[str, Route], commands: Mapping[int, Route],
                 unknown: Route, run_command: RunCommand):
        self._links = links
        self._counters = counters
        self._system_id, self._component_id = ids
        self._allowed = gcs_system_ids
        self.routes: dict[str, Route] = build_routes(routes)
        self.commands: dict[int, Route] = build_routes(commands)
        self._unknown = unknown
        self._run_command = run_command

    def handle(self, link: Link, msg: Any, now: float) -> None:
        mtype = msg.get_type()
        c = self._counters
        if mtype.startswith("UNKNOWN_"):
            c.unknown_msg += 1
            return
        command = mtype in COMMAND_TYPES
        route = self.commands.get(msg.command, self._unknown) if command else self.routes.get(mtype)
        if route is None:
            c.ignored += 1
            return
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", None)
        if (ts is not None and ts not in (0, self._system_id)) or \
                (tc is not None and tc not in (0, self._component_id)):
            c.not_for_us += 1
            return
        if msg.get_srcSystem() == self._system_id and msg.get_srcComponent() == self._component_id:
            c.ignored += 1  # our own frames echoed back (e.g. a broadcast link)
            return
        # SAFETY: the one sender check. Nothing that changes the vehicle or proves the link alive runs for a
        # system id outside gcs_system_ids; the handlers below need no check of their own.
        if route.access is Access.AUTHORITY and msg.get_srcSystem() not in self._allowed:
            self._refuse_sender(link, msg, route, now)
            return
        try:
            if command:
                self._run_command(link, msg, route, now)
            else:
                route.handler(link, msg, now)
        except Exception as exc:  # noqa: BLE001  a handler bug must not take the flight loop down: count it, say it
            c.handler_errors += 1
            self._links.statustext(SEV_WARNING, f"error handling {mtype}: {type(exc).__name__}: {exc}", link)

    def _refuse_sender(self, link: Link, msg: Any, route: Route, now: float) -> None:
        """An authority message from a system id outside gcs_system_ids: counted, answered as its protocol
        expects (COMMAND_ACK / MISSION_ACK DENIED, PARAM_VALUE unchanged) or not at all, and said once a second."""
        self._counters.denied_sender += 1
        if route.refuse is not None:
            route.refuse(link, msg)
        if route.say and now >= link.next_warning_s:  # checked first: a flood costs no string formatting
            what = msg.get_type() + (f" {msg.command}" if msg.get_type() in COMMAND_TYPES else "")
            self._links.warn_limited(link, f"{what} denied: system {msg.get_srcSystem()} is not in "
                                           f"mavlink.gcs_system_ids", now)
