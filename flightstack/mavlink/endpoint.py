"""The vehicle's MAVLink 2 endpoint: links, telemetry streams, commands, parameters, missions, offboard.

What it implements is reference/mavlink.md §1 (the conformance checklist), for QGroundControl, MAVProxy, MAVSDK
and pymavlink clients against a MAV_AUTOPILOT_GENERIC quadrotor:

- HEARTBEAT at 1 Hz from the control loop (only while the attitude loop is ticking), sysid/compid from the YAML,
  type QUADROTOR (HEXA/OCTO by motor count), base_mode CUSTOM_MODE_ENABLED | SAFETY_ARMED, PX4-encoded custom_mode.
- Streams sent by default and unrequested, with SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL / REQUEST_MESSAGE per
  link: SYS_STATUS (health bits from the stack's real flags), ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED,
  GLOBAL_POSITION_INT (from the fixed local origin), VFR_HUD, BATTERY_STATUS, EXTENDED_SYS_STATE, HOME_POSITION,
  MISSION_CURRENT, DEBUG_VECT (the sliding variables), optional SERVO_OUTPUT_RAW and ODOMETRY.
- Every COMMAND_LONG / COMMAND_INT gets a COMMAND_ACK addressed to the sender; unknown -> UNSUPPORTED. Each
  handler states the parameters it reads: NaN means "unset" where MAVLink says so (ARM p2, TAKEOFF p7,
  REPOSITION p1/p4-p7, MISSION_START p1, DO_SET_MODE p3), a required NaN, an inf or an out-of-range value is
  DENIED with the reason in a STATUSTEXT (counted: bad_command).
- One sender gate for everything (`_handle`): every dispatch entry is a `Route` with an `Access` class, required
  when the tables are built. READ_ONLY entries (parameter and mission reads, REQUEST_MESSAGE, GET_MESSAGE_INTERVAL,
  PING, TIMESYNC, FTP's NAK) are answered to anyone; AUTHORITY entries (every command that acts, every setpoint,
  mission uploads and edits, parameter sets, SET_MESSAGE_INTERVAL, and HEARTBEAT, which proves the GCS link
  alive) from a system id
  outside gcs_system_ids are refused before their handler runs, counted (denied_sender) and answered as their
  protocol expects (COMMAND_ACK / MISSION_ACK DENIED, the unchanged PARAM_VALUE) or not at all. So only an
  allowed sender's heartbeat keeps the link-loss failsafe away, and only its setpoints keep offboard alive.
- Setpoint streams (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, SET_ATTITUDE_TARGET) read only the fields their
  type_mask uses; a setpoint that cannot be flown (a used field non-finite, outside the fence, a thrust outside
  [0, 1], a quaternion that is not one) is dropped and counted (bad_setpoint), said at most once a second.
  Mission items are checked field by field as they arrive; one bad item refuses the whole upload with the
  MAV_MISSION_RESULT naming the field and a STATUSTEXT naming the item (GcsMission holds the fence rules).
- The parameter protocol over `params.ParamStore` (REAL32 only, paced list in index order, PARAM_VALUE for every
  set, rejected or not, with a STATUSTEXT giving the reason).
- The mission protocol (MISSION_ITEM_INT and MISSION_ITEM) for local-NED and global items (take-off, waypoint,
  loiter-time, land, return), empty fence and rally lists, MISSION_ACK with the mission_type echoed; DO_REPOSITION.
- FILE_TRANSFER_PROTOCOL: NAK (UnknownCommand) so MAVProxy falls back to the parameter protocol at once.
- STATUSTEXT for the stack's events and for refusals; AUTOPILOT_VERSION; TIMESYNC and PING answers.
- MAVLink 2 signing (`signing.py`) when a key is given (mavlink.signing_key_file): every link signs what it sends
  and ignores, counting them (`unsigned`, `bad_signature`, of which `replayed`), unsigned frames (except
  RADIO_STATUS), frames with a wrong signature and replays (a timestamp not newer than the last of its stream, on
  any link). The timestamp persists in `signing_state.json` next to the parameter overlay (`SigningState`), so a
  frame captured before a restart is refused after it.

Frames: the stack is NWU/FLU; every conversion goes through `frames` (MAVLink NED/FRD).

Non-blocking and bounded: the links are pymavlink `mavutil` connections (UDP/TCP sockets are non-blocking);
`on_tick` (call it after every scheduler tick; it works on position ticks) handles at most `max_messages_per_tick`
messages, and each reader callback registered with the scheduler (`readers()`) at most as many per call, so a
flooding client costs idle time but never a deadline. On UDP links a look at each datagram's raw header sorts it
before anything is parsed: the allowed system ids' frames first, the others within a small budget per tick, the
rest dropped unread and counted; a flood from other ids attaches a kernel socket filter that drops them before
they take buffer space (`_read`, `sockfilter.py`), so the ground station's heartbeats are never crowded out. A
UDP datagram that ends inside a frame is discarded whole (it must not swallow the start of the next datagram),
and so is the rest of a datagram after a corrupt frame.
Parameter validation (the loader's `from_dict`, milliseconds of Python) and the overlay's fsync run in a worker
process (`worker.py`: a thread would hold the GIL the loop needs); results are applied on the control thread at the
next tick. Telemetry is queued when due and sent a few messages per tick.

Safety integration (flightstack/supervise/failsafe.py): a GCS whose heartbeat stops while armed feeds the link-loss failsafe
(hold, then the monitor's own landing); force-disarm and flight termination go through the monitor's kill;
while a failsafe lands the vehicle, the heartbeat reports AUTO.LAND / EMERGENCY and mode commands are refused.
"""

from __future__ import annotations

import collections
import math
import struct
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from flightstack.mavlink import frames

from flightstack.rotation import quat_to_euler
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import (
    GLOBAL_FRAMES as _GLOBAL_FRAMES,
    INT32_MAX,
    SEV_INFO as _SEV_INFO,
    SEV_WARNING as _SEV_WARNING,
    Access,
    EndpointCounters,
    Route,
    build_routes,  # noqa: F401 (callers import it from here)
    i32 as _i32,
    used as _used,
)
from flightstack.setpoints.ground_station import (
    HOLD,
    LAND,
    MAX_HOLD_S,
    GcsMission,
    MissionItem,
    OffboardTarget,
)
from flightstack.mavlink.params import (
    PARAM_ID_BYTES,
    REAL32,
    ParamStore,
    PendingSet,
    Rejection,
    ValidatedSet,
    name_too_long,
    save_overlay,
    validate_data,
)
from flightstack.mavlink.background import Offload, SigningCheckpoint
from flightstack.mavlink.builders import TelemetryBuilder
from flightstack.mavlink.commands import Commands
from flightstack.mavlink.gate import Gate
from flightstack.mavlink.links import Link, Links, Upload
from flightstack.mavlink.signing import SigningState, key_path_for, load_key, state_path_for
from flightstack.mavlink.telemetry import DEFAULT_STREAMS_HZ, Telemetry, default_intervals  # noqa: F401 (callers)
from flightstack.mavlink.vehicle_view import VehicleView
from flightstack.supervise.failsafe import Action

_ACTION_LAND = int(Action.LAND)  # a failsafe at least this strong flies the vehicle itself (land, blind descent)
_ECHOES_MAX = 256  # confirmations waiting for their save (only grows while saving fails)

# FTP (MAVLink file transfer protocol) payload layout: seq u16, session u8, opcode u8, size u8, req_opcode u8,
# burst_complete u8, padding u8, offset u32, data[239].
_FTP_NAK = 129
_FTP_ERR_UNKNOWN_COMMAND = 7

_WAYPOINT_COMMANDS = (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME)
_MISSION_COMMANDS = _WAYPOINT_COMMANDS + (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
#: MISSION_ACK result for a refused target, by the axis GcsMission.check_item names (x, y, z).
_AXIS_RESULT = {0: M.MAV_MISSION_INVALID_PARAM5_X, 1: M.MAV_MISSION_INVALID_PARAM6_Y, 2: M.MAV_MISSION_INVALID_PARAM7}

class MavlinkEndpoint:
    """MAVLink 2 endpoint of one vehicle. Build it, `open()` it, register `readers()` with the scheduler, call
    `on_tick(task)` after every scheduler tick, `close()` at exit.

    Parameters
    ----------
    stack: the FlightStack (read for telemetry; arm()/disarm() for commands; att_ctrl/pos_ctrl.set_gains).
    links: pymavlink connection strings, e.g. "udpout:127.0.0.1:14550", "udpin:0.0.0.0:14555", "tcpin:...".
    params: the parameter store (None: no parameters).
    gcs: the GCS-driven setpoint source if the stack flies one (None: a built-in mission flies; mode commands
        are refused).
    system_id, component_id: this vehicle's ids (the autopilot must be component 1 for QGC).
    gcs_system_ids: system ids allowed to change anything (commands, parameters, missions, setpoints) or to count
        as the ground-station link (heartbeats); the gate in `_handle` refuses the rest.
    heartbeat_timeout_s: a GCS is "lost" after this long without its heartbeat (s).
    max_messages_per_tick: bound on messages handled per tick and per reader call.
    stranger_messages_per_tick: datagrams from system ids outside gcs_system_ids (or not MAVLink) parsed per
        position tick, all links together; the rest is dropped unread (`_read`). Their read-only requests are
        answered within it.
    home_lat_deg, home_lon_deg, home_alt_m: the fixed origin of the local frame (deg, deg, m AMSL).
    param_stream_hz: PARAM_VALUE messages per second while a parameter list is sent (per link).
    stream_rates_hz: overrides of DEFAULT_STREAMS_HZ by message name (Hz, 0 = off).
    min_stream_interval_s: the fastest a stream may be set to (s).
    max_stream_sends_per_tick: telemetry messages sent per link and position tick at most (the rest waits).
    tlog_path: write every frame sent and received there (.tlog); None = no log.
    param_worker: where parameter validation and the overlay's fsync run: "process" (default), "thread" or
        "inline" (the control thread: only for tools).
    signing_key: the 32-byte MAVLink 2 signing secret (None: no signing, everything accepted unsigned).
    signing_state_path: where the signing timestamp persists across restarts (`signing.SigningState`; None: not
        persisted, a frame captured in the minute before a restart could be replayed after it).
    signing_clock: the wall clock for signing, s since the Unix epoch (default time.time).
    """

    def __init__(self, stack: Any, links: Sequence[str], *, params: ParamStore | None = None,
                 gcs: GcsMission | None = None, system_id: int = 1, component_id: int = 1,
                 gcs_system_ids: Iterable[int] = (255, 245, 190), heartbeat_timeout_s: float = 3.0,
                 max_messages_per_tick: int = 20, home_lat_deg: float = 47.397742, home_lon_deg: float = 8.545594,
                 home_alt_m: float = 488.0, param_stream_hz: float = 100.0,
                 stream_rates_hz: dict[str, float] | None = None, min_stream_interval_s: float = 0.02,
                 max_stream_sends_per_tick: int = 3, stranger_messages_per_tick: int = 2,
                 tlog_path: str | Path | None = None, param_worker: str = "process",
                 signing_key: bytes | None = None, signing_state_path: str | Path | None = None,
                 signing_clock: Callable[[], float] | None = None):
        self.stack = stack
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(signing_key)}")
        self.signing_key = None if signing_key is None else bytes(signing_key)
        self._signing_state_path = signing_state_path
        self._signing_clock = signing_clock
        self.params = params
        self.gcs = gcs
        self.system_id = int(system_id)
        self.component_id = int(component_id)
        self.gcs_system_ids = frozenset(int(s) for s in gcs_system_ids)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.home = (float(home_lat_deg), float(home_lon_deg), float(home_alt_m))
        self.param_stream_hz = float(param_stream_hz)
        self.counters = EndpointCounters()
        self._links = Links(links, self.counters, ids=(self.system_id, self.component_id),
                            gcs_system_ids=self.gcs_system_ids, max_messages_per_tick=max_messages_per_tick,
                            stranger_messages_per_tick=stranger_messages_per_tick,
                            tick_hz=float(stack.cfg.loops.position_hz), tlog_path=tlog_path, event=self._event)
        self._offload = Offload(param_worker, self._event)
        self._signing = SigningCheckpoint(self._offload, self._links.statustext)
        self._view = VehicleView(stack)
        self._builder = TelemetryBuilder(self._links, self._view, gcs, self.counters, system_id=self.system_id,
                                         home=self.home, logging=tlog_path is not None)
        intervals = default_intervals(stream_rates_hz, mission_current=gcs is not None)
        self._telemetry = Telemetry(self._links, self._view, self._builder, default_interval=intervals,
                                    min_stream_interval_s=min_stream_interval_s,
                                    max_stream_sends_per_tick=max_stream_sends_per_tick)
        self.gcs_lost = False
        self._gcs_seen_s = -math.inf
        self._set_queue: collections.deque = collections.deque()
        self._validating: tuple[Link, PendingSet, Future] | None = None
        self._saving: tuple[int, Future] | None = None
        self._saved_revision = 0
        self._save_retry_s = -math.inf  # after a failed save, the next attempt not before this time (s)
        # PARAM_VALUE answers to sets, waiting for the overlay revision they report to be on disk:
        # (revision, index, value, note for the sender, sender's link, to every link (an accepted set))
        self._echoes: collections.deque[tuple[int, int, float, str, Link, bool]] = collections.deque()
        self.saves = 0  # overlay writes completed
        self._mission_raw: list[tuple] = []
        cfg = stack.cfg
        self._tick_hz = float(cfg.loops.position_hz)
        commands = Commands(self._links, self._view, gcs, self.counters, home=self.home, telemetry=self._telemetry,
                            builder=self._builder)
        ro, auth = Access.READ_ONLY, Access.AUTHORITY
        routes = {
            "HEARTBEAT": Route(self._on_heartbeat, auth, say=False),  # only an allowed sender's is the GCS link
            "PARAM_REQUEST_LIST": Route(self._on_param_request_list, ro),
            "PARAM_REQUEST_READ": Route(self._on_param_request_read, ro),
            "PARAM_SET": Route(self._on_param_set, auth, self._refuse_param_set),
            "SET_POSITION_TARGET_LOCAL_NED": Route(self._on_position_target_local, auth),
            "SET_POSITION_TARGET_GLOBAL_INT": Route(self._on_position_target_global, auth),
            "SET_ATTITUDE_TARGET": Route(self._on_attitude_target, auth),
            "MISSION_COUNT": Route(self._on_mission_count, auth, self._refuse_mission),
            "MISSION_ITEM_INT": Route(self._on_mission_item, auth),
            "MISSION_ITEM": Route(self._on_mission_item, auth),
            "MISSION_REQUEST_LIST": Route(self._on_mission_request_list, ro),
            "MISSION_REQUEST_INT": Route(self._on_mission_request, ro),
            "MISSION_REQUEST": Route(self._on_mission_request, ro),
            "MISSION_CLEAR_ALL": Route(self._on_mission_clear_all, auth, self._refuse_mission),
            "MISSION_SET_CURRENT": Route(self._on_mission_set_current, auth),
            "MISSION_ACK": Route(self._on_ignore, ro),
            "FILE_TRANSFER_PROTOCOL": Route(self._on_ftp, ro),
            "TIMESYNC": Route(self._on_timesync, ro),
            "PING": Route(self._on_ping, ro),
            **commands.routes(),
        }
        # COMMAND_LONG / COMMAND_INT are routed by their command (commands.table), everything else by name
        self._gate = Gate(self._links, self.counters, ids=(self.system_id, self.component_id),
                          gcs_system_ids=self.gcs_system_ids, routes=routes, commands=commands.table,
                          unknown=commands.unknown, run_command=commands.run)
        self._links.connect(self._gate.handle)

    # ---------------------------------------------------------------------------------------- lifecycle

    @classmethod
    def from_config(cls, stack: Any, cfg: Any, *, params: ParamStore | None = None, gcs: GcsMission | None = None,
                    links: Sequence[str] | None = None, **kw: Any) -> MavlinkEndpoint:
        """Build from the `mavlink:` section of a Config (links may be overridden, e.g. by a CLI option)."""
        m = cfg.mavlink
        if "signing_key" not in kw:
            key_path = key_path_for(cfg)
            kw["signing_key"] = load_key(key_path) if key_path is not None else None
        return cls(stack, tuple(m.links) if links is None else tuple(links), params=params, gcs=gcs,
                   system_id=m.system_id, component_id=m.component_id, gcs_system_ids=m.gcs_system_ids,
                   heartbeat_timeout_s=m.heartbeat_timeout_s, max_messages_per_tick=m.max_messages_per_tick,
                   home_lat_deg=m.home_lat_deg, home_lon_deg=m.home_lon_deg, home_alt_m=m.home_alt_m, **kw)

    def open(self) -> None:
        """Create the sockets (non-blocking) and the log; start the parameter worker."""
        now = self.stack.now_s()
        signing = None
        if self.signing_key is not None:  # before any socket: a bad state file is a start-up error
            kw = {} if self._signing_clock is None else {"clock": self._signing_clock}
            signing = self._signing.state = SigningState(self.signing_key, self._signing_state_path, **kw)
            signing.open()
        self._links.open(signing)
        self._telemetry.start(now)
        if self.params is not None:
            self._saved_revision = self.params.revision
        if self.params is not None or (signing is not None and signing.path is not None):
            self._offload.start()

    def readers(self) -> list[tuple[Any, Callable[[], None]]]:
        """(file object, handler) pairs for `scheduler.add_reader`: low-latency reads between deadlines."""
        return [(link, self._reader(link)) for link in self._links.links]

    def _reader(self, link: Link) -> Callable[[], None]:
        links, stack = self._links, self.stack

        def handler() -> None:
            links.read(link, links.max_messages_per_tick, stack.now_s())
        return handler

    def close(self) -> None:
        """Finish pending parameter work (the overlay is written before this returns), close links and log."""
        if self._offload.shutdown():
            fut = self._saving[1] if self._saving is not None else None
            if fut is not None and fut.done() and not fut.cancelled() and fut.exception() is None:
                self._saved_revision = self._saving[0]  # type: ignore[index]
            self._saving = None
        self._signing.close(self._event)
        p = self.params
        if p is not None and p.overlay_path is not None and self._saved_revision < p.revision:
            try:
                p.save(p.snapshot()[1])  # at exit the control loop is over: writing here blocks nobody
            except OSError as exc:
                self._event(f"parameter save failed at exit: {exc}")
            else:
                self._saved_revision = p.revision
                self.saves += 1
        self._send_echoes()  # what is on disk now is confirmed; the rest never was
        self._links.close()

    @property
    def links(self) -> list[Link]:
        return self._links.links

    @property
    def max_messages_per_tick(self) -> int:
        return self._links.max_messages_per_tick

    @property
    def heartbeats_sent(self) -> int:
        return self._telemetry.heartbeats_sent

    @property
    def _routes(self) -> dict[str, Route]:
        return self._gate.routes

    @property
    def _commands(self) -> dict[int, Route]:
        return self._gate.commands

    # --------------------------------------------------------------------------------------------- tick

    def on_tick(self, task: Any) -> None:
        """Call after every scheduler tick; does its (bounded) work after the position loop's ticks."""
        if task is not self.stack.position_task:
            return
        now = self.stack.now_s()
        self._links.read_tick(now)
        self._signing.tick(now)
        self._poll_params(now)
        self._gcs_outputs(now)
        self._telemetry.forward_events()
        self._supervise(now)
        self._telemetry.heartbeat(now)
        self._telemetry.new_tick()
        for link in self.links:
            self._stream_params(link)
            self._telemetry.streams(link, now)
        self._links.flush_tlog(now)

    # ------------------------------------------------------------------------------------------ reading

    def _refuse_mission(self, link: Link, msg: Any) -> None:
        self._mission_ack(link, (msg.get_srcSystem(), msg.get_srcComponent()), M.MAV_MISSION_DENIED,
                          msg.mission_type)

    def _refuse_param_set(self, link: Link, msg: Any) -> None:
        """PARAM_SET refused: echo the unchanged value (how clients see a failed set)."""
        p = self.params
        index = p.index_of(msg.param_id) if p is not None else None
        if index is not None:
            self._links.send(link, self._param_value(link.mav, index))

    # ------------------------------------------------------------------------------------------ sending

    def _event(self, text: str) -> None:
        """An event for the flight log; forwarded as STATUSTEXT at the end of the tick."""
        self.stack.event(text)

    # -------------------------------------------------------------------------------------- supervision

    def _supervise(self, now: float) -> None:
        if not self.gcs_lost and self._gcs_seen_s > -math.inf and now - self._gcs_seen_s > self.heartbeat_timeout_s:
            self.gcs_lost = True
            self._event(f"GCS heartbeat lost ({self.heartbeat_timeout_s:g} s)")
            if self.stack.armed and self._gcs_flying() and self.gcs.mode != LAND:  # type: ignore[union-attr]
                self.gcs.set_mode(HOLD, now, self.stack)  # type: ignore[union-attr]
        # The safety monitor's link-loss failsafe (hold, then land after safety.link_hold_s) is fed from here,
        # once a GCS has been heard (a vehicle flying a built-in mission without a GCS has no link to lose).
        safety = getattr(self.stack, "safety", None)
        if safety is not None and self.stack.armed and self._gcs_seen_s > -math.inf:
            safety.check_link(now, self.gcs_lost)
        for link in self.links:
            up = link.upload
            if up is not None and now - up.t_request > 1.5:
                up.retries += 1
                if up.retries > 5:
                    link.upload = None
                    self._links.statustext(_SEV_WARNING, "mission upload timed out", link)
                else:
                    self._request_item(link, up, now)

    def _gcs_outputs(self, now: float) -> None:
        gcs = self.gcs
        if gcs is None:
            return
        while gcs.messages:
            self._event(f"gcs: {gcs.messages.pop(0)}")
        if not self.links:
            return
        while gcs.reached:
            self._links.send_all(self._links.mav.mission_item_reached_encode(gcs.reached.pop(0)))
        if gcs.mission_current != self._builder.mission_current_sent:
            self._links.send_all(self._builder.mission_current(now))

    # ------------------------------------------------------------------------------------- parameters

    def _param_value(self, mav: Any, index: int, value: float | None = None) -> Any:
        """PARAM_VALUE of parameter `index` with `value` (default: the current one)."""
        p = self.params
        assert p is not None
        v = p.value(index) if value is None else value
        return mav.param_value_encode(p.table[index].name.encode(), v, REAL32, p.count, index)

    def _on_param_request_list(self, link: Link, msg: Any, now: float) -> None:
        if self.params is not None and self.params.count:
            link.param_next = 0
            link.param_credit = 1.0

    def _stream_params(self, link: Link) -> None:
        """The list in index order, paced at param_stream_hz (the last one is index count-1: MAVSDK's end)."""
        if link.param_next is None or self.params is None:
            return
        link.param_credit = min(link.param_credit + self.param_stream_hz / self._tick_hz, 10.0)  # <= 10 a tick
        while link.param_credit >= 1.0 and link.param_next is not None:
            link.param_credit -= 1.0
            self._links.send(link, self._param_value(link.mav, link.param_next))
            link.param_next += 1
            if link.param_next >= self.params.count:
                link.param_next = None

    def _on_param_request_read(self, link: Link, msg: Any, now: float) -> None:
        p = self.params
        if p is None:
            return
        index = msg.param_index
        if index < 0:
            name = msg.param_id
            if len(name) >= PARAM_ID_BYTES:  # a 16-byte id is a truncated longer name: never answer another one
                self._links.statustext(_SEV_WARNING, name_too_long(name), link)
                return
            found = p.index_of(name)
            if found is None:
                self._links.statustext(_SEV_WARNING, f"unknown parameter {name}", link)
                return
            index = found
        if index >= p.count:
            self._links.statustext(_SEV_WARNING, f"parameter index {index} out of range (0..{p.count - 1})", link)
            return
        self._links.send(link, self._param_value(link.mav, index))

    def _on_param_set(self, link: Link, msg: Any, now: float) -> None:
        p = self.params
        if p is None:
            return
        self.counters.param_sets += 1
        name = msg.param_id
        if len(self._set_queue) >= 16:
            idx = p.index_of(name)
            self._reject_set(link, Rejection(name, -1 if idx is None else idx, f"{name}: busy, try again"))
            return
        self._set_queue.append((link, name, float(msg.param_value), int(msg.param_type)))
        self._poll_params(now)

    def _reject_set(self, link: Link, rejection: Rejection) -> None:
        """Refused: say why now, and echo the unchanged value (how clients detect a failed set) to the sender. If an
        earlier set of the vehicle is still being saved, the echo waits for that save like a confirmation would:
        the value it carries may be that earlier, not yet saved, one."""
        self.counters.param_rejected += 1
        self._links.statustext(_SEV_WARNING, rejection.reason, link)
        p = self.params
        if rejection.index >= 0 and p is not None:
            self._echoes.append((p.revision, rejection.index, p.value(rejection.index), "", link, False))
            self._send_echoes()

    def _poll_params(self, now: float) -> None:
        """Advance the parameter pipeline: one validation in flight at a time, applied here (control thread)."""
        p = self.params
        if p is None:
            return
        if self._validating is not None and self._validating[2].done():
            link, pending, fut = self._validating
            self._validating = None
            try:
                result = p.conclude(pending, fut.result())
            except Exception as exc:  # noqa: BLE001  the worker died or the loader raised: refuse, say why
                result = Rejection(pending.spec.name, pending.index,
                                   f"{pending.spec.name}: validation failed ({type(exc).__name__})")
                self._offload.failed(exc)
            self._finish_set(link, result)
        while self._set_queue and self._validating is None:
            link, name, value, ptype = self._set_queue.popleft()
            checked = p.check(name, value, ptype, bool(self.stack.armed))
            if isinstance(checked, Rejection):
                self._reject_set(link, checked)
                continue
            if self._offload.inline:
                self._finish_set(link, p.validate(checked))
            else:
                fut = self._offload.submit(validate_data, checked.data, tuple(p.cfg.sources))
                self._validating = (link, checked, fut)
        if self._saving is not None and self._saving[1].done():
            revision, fut = self._saving
            self._saving = None
            exc = fut.exception()
            if exc is not None:
                self._links.statustext(_SEV_WARNING, f"parameter save failed ({type(exc).__name__}: {exc}): the value "
                                 "is in use but not saved nor confirmed; retrying")
                self._offload.failed(exc)
                self._save_retry_s = now + 1.0
            else:
                self._saved_revision = revision
                self.saves += 1
                self._send_echoes()
        if self._saved_revision < p.revision and now >= self._save_retry_s:
            self._save()

    def _finish_set(self, link: Link, result: ValidatedSet | Rejection) -> None:
        """An accepted set is committed and applied now; its PARAM_VALUE (the client's confirmation) goes out only
        once the overlay that holds it is on disk (written, fsync'd, renamed): a vehicle killed right after a
        confirmation must still have the value at the next start."""
        p = self.params
        assert p is not None
        if isinstance(result, Rejection):
            self._reject_set(link, result)
            return
        p.commit(result)
        note = self._apply(result)
        index = result.pending.index
        self._echoes.append((p.revision, index, p.value(index), note, link, True))
        if len(self._echoes) > _ECHOES_MAX:  # saving keeps failing and a client keeps setting: forget the oldest
            self._echoes.popleft()
        if p.overlay_path is None:  # nothing to persist: confirmed at once
            self._saved_revision = p.revision
            self._send_echoes()
            return
        self._save()

    def _send_echoes(self) -> None:
        """PARAM_VALUE (to every link, so other ground stations see the change) for each set now on disk."""
        p = self.params
        q = self._echoes
        if p is None or not self.links:
            return
        while q and q[0][0] <= self._saved_revision:
            _, index, value, note, link, to_all = q.popleft()
            if to_all:
                self._links.send_all(self._param_value(self._links.mav, index, value))
            elif link in self.links:
                self._links.send(link, self._param_value(link.mav, index, value))
            if note and link in self.links:
                self._links.statustext(_SEV_INFO, note, link)

    def _save(self) -> None:
        """Persist the newest revision (debounced: one write in flight; the next one takes all that came since)."""
        p = self.params
        if p is None or p.overlay_path is None or self._saving is not None:
            return
        revision, overrides = p.snapshot()
        if self._offload.inline:
            try:
                p.save(overrides)
            except OSError as exc:
                self._links.statustext(_SEV_WARNING, f"parameter save failed ({exc}): the value is in use but not saved "
                                 "nor confirmed; retrying")
                self._save_retry_s = self.stack.now_s() + 1.0
                return
            self._saved_revision = revision
            self.saves += 1
            self._send_echoes()
            return
        self._saving = (revision, self._offload.submit(save_overlay, p.overlay_path, overrides))

    def _apply(self, result: ValidatedSet) -> str:
        """Make a committed value take effect where it can now; returns a note for the GCS ('' if live)."""
        spec = result.pending.spec
        cfg = result.cfg
        path = spec.path
        if path[0] == "control" and spec.apply == "live":
            loop = path[1]
            ctrl = self.stack.att_ctrl if loop == "attitude" else self.stack.pos_ctrl
            section = getattr(cfg.control, loop)
            if path[2] in ("pid", "asmc"):
                kind, axis, gains = path[2], path[3], getattr(getattr(section, path[2]), path[3])
            else:
                kind, axis, gains = "ftsmc", path[2], getattr(section, path[2])
            if kind != ctrl.kind:
                return f"{spec.name} saved ({loop} runs {ctrl.kind}, not {kind})"
            ctrl.set_gains(axis, gains)  # bumpless: the integral output stays continuous
            return ""
        if path[0] == "mavlink" and spec.apply == "live":
            self.heartbeat_timeout_s = cfg.mavlink.heartbeat_timeout_s
            self._links.max_messages_per_tick = cfg.mavlink.max_messages_per_tick
            if self.gcs is not None:
                self.gcs.apply_config(cfg)
            return ""
        return f"{spec.name} saved: applies after restart"

    def _gcs_flying(self) -> bool:
        """The GCS setpoint source is the one flying (a failsafe may have replaced it with its own landing)."""
        return self.gcs is not None and self.stack.mission is self.gcs

    # --------------------------------------------------------------------------------------- offboard
    # A setpoint stream has no acknowledgement: a setpoint that cannot be used is dropped, counted (bad_setpoint)
    # and said in a STATUSTEXT at most once a second. Only the fields the type_mask uses are read: an ignored
    # field may hold anything (NaN included). A used field must be finite (GcsMission checks it, and the fence).

    def _drop_setpoint(self, link: Link, reason: str, now: float) -> None:
        self.counters.bad_setpoint += 1
        self._links.warn_limited(link, reason, now)

    def _on_position_target_local(self, link: Link, msg: Any, now: float) -> None:
        if self.gcs is None:
            self._links.warn_once(link, "pos", "SET_POSITION_TARGET ignored: not flown from a ground station")
            return
        frame = msg.coordinate_frame
        mask = msg.type_mask
        if mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self._drop_setpoint(link, "setpoint refused: force setpoints are not supported", now)
            return
        st = self.stack
        here_ned = frames.ned_from_nwu(st.position_m)
        yaw_ned = frames.yaw_ned_from_nwu(st.yaw_rad)
        # ignored fields read as 0, so that a rotation below cannot mix an ignored NaN into a used axis
        pos = _used((msg.x, msg.y, msg.z), mask, 1)
        vel = _used((msg.vx, msg.vy, msg.vz), mask, 8)
        acc = _used((msg.afx, msg.afy, msg.afz), mask, 64)
        if frame == M.MAV_FRAME_LOCAL_NED:
            pass
        elif frame == M.MAV_FRAME_LOCAL_OFFSET_NED:
            pos = tuple(a + b for a, b in zip(here_ned, pos))
        elif frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD):
            if any(bool(mask & b) != bool(mask & (b << 1)) for b in (1, 8, 64)):
                self._drop_setpoint(link, "setpoint refused: body-frame x and y must be used together", now)
                return
            off = frames.ned_from_body_yaw(pos, yaw_ned)
            pos = tuple(a + b for a, b in zip(here_ned, off))
            vel = frames.ned_from_body_yaw(vel, yaw_ned)
            acc = frames.ned_from_body_yaw(acc, yaw_ned)
        else:
            self._drop_setpoint(link, f"setpoint refused: SET_POSITION_TARGET_LOCAL_NED frame {frame} not "
                                      f"supported", now)
            return
        self._offboard(link, mask, frames.nwu_from_ned(pos), frames.nwu_from_ned(vel), frames.nwu_from_ned(acc),
                       msg.yaw, msg.yaw_rate, now)

    def _on_position_target_global(self, link: Link, msg: Any, now: float) -> None:
        if self.gcs is None:
            self._links.warn_once(link, "pos", "SET_POSITION_TARGET ignored: not flown from a ground station")
            return
        frame = msg.coordinate_frame
        kind = _GLOBAL_FRAMES.get(frame)
        if kind is None or msg.type_mask & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self._drop_setpoint(link, f"setpoint refused: SET_POSITION_TARGET_GLOBAL_INT frame {frame} / force "
                                      f"not supported", now)
            return
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self._drop_setpoint(link, f"setpoint refused: latitude/longitude {lat:g}, {lon:g} out of range", now)
            return
        lat0, lon0, alt0 = self.home
        alt = _used((0.0, 0.0, msg.alt), msg.type_mask, 1)[2] + (alt0 if kind == "rel" else 0.0)
        # north depends on the latitude alone, west on the longitude alone: each axis converts on its own
        x, y, z = frames.local_from_global(lat, lon, alt, lat0, lon0, alt0)
        self._offboard(link, msg.type_mask, (x, y, z), frames.nwu_from_ned(_used((msg.vx, msg.vy, msg.vz),
                       msg.type_mask, 8)), frames.nwu_from_ned(_used((msg.afx, msg.afy, msg.afz), msg.type_mask,
                                                                     64)), msg.yaw, msg.yaw_rate, now)

    def _offboard(self, link: Link, mask: int, pos: tuple, vel: tuple, acc: tuple, yaw_ned: float,
                  yaw_rate_ned: float, now: float) -> None:
        """type_mask bits mean *ignore* (1/2/4 position, 8/16/32 velocity, 64/128/256 acceleration, 1024 yaw,
        2048 yaw rate)."""
        p = tuple(None if mask & (1 << i) else pos[i] for i in range(3))
        v = tuple(None if mask & (8 << i) else vel[i] for i in range(3))
        a = None if (mask & (64 | 128 | 256)) == (64 | 128 | 256) else tuple(
            0.0 if mask & (64 << i) else acc[i] for i in range(3))
        yaw = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE else yaw_ned
        if yaw is not None and math.isfinite(yaw):
            yaw = frames.yaw_nwu_from_ned(yaw) if abs(yaw) <= 2.0 * math.pi else yaw  # out of range: refused below
        rate = None if mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else -yaw_rate_ned
        ok, reason = self.gcs.offboard_setpoint(now, OffboardTarget(p, v, a, yaw, rate))  # type: ignore[union-attr]
        if not ok:
            self._drop_setpoint(link, reason, now)

    def _on_attitude_target(self, link: Link, msg: Any, now: float) -> None:
        """SET_ATTITUDE_TARGET (offboard): the attitude quaternion (NED/FRD, finite, norm within 10 % of 1) and
        thrust 0..1; body rates are not followed (type_mask must ignore them or they are ignored anyway: the
        attitude loop tracks angles)."""
        if self.gcs is None:
            self._links.warn_once(link, "att", "SET_ATTITUDE_TARGET ignored: not flown from a ground station")
            return
        if msg.type_mask & 128:  # attitude ignored: nothing this vehicle can follow
            self._drop_setpoint(link, "attitude setpoint refused: attitude ignored by type_mask", now)
            return
        if msg.type_mask & 64:
            self._drop_setpoint(link, "attitude setpoint refused: this vehicle needs the thrust (type_mask)", now)
            return
        q = tuple(float(c) for c in msg.q)
        norm = math.sqrt(sum(c * c for c in q)) if all(math.isfinite(c) for c in q) else math.nan
        if not 0.9 <= norm <= 1.1:
            self._drop_setpoint(link, f"attitude setpoint refused: quaternion norm {norm:g} (1 expected)", now)
            return
        roll, pitch, _ = quat_to_euler(frames.quat_nwu_from_ned(tuple(c / norm for c in q)))
        ok, reason = self.gcs.attitude_setpoint(now, roll, pitch, float(msg.thrust))
        if not ok:
            self._drop_setpoint(link, reason, now)

    # ---------------------------------------------------------------------------------------- missions

    def _on_mission_count(self, link: Link, msg: Any, now: float) -> None:
        mtype = msg.mission_type
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            self._mission_ack(link, partner, M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED,
                              mtype)
            return
        if self.gcs is None:
            self._mission_ack(link, partner, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if msg.count == 0:
            self._mission_raw = []
            self.gcs.set_items([])
            self._mission_ack(link, partner, M.MAV_MISSION_ACCEPTED, mtype)
            return
        if msg.count > 512:
            self._mission_ack(link, partner, M.MAV_MISSION_NO_SPACE, mtype)
            return
        up = Upload(partner, msg.count)
        link.upload = up
        self._request_item(link, up, now)

    def _request_item(self, link: Link, up: Upload, now: float) -> None:
        up.t_request = now
        self._links.send(link, link.mav.mission_request_int_encode(up.partner[0], up.partner[1], up.next_seq,
                                                             M.MAV_MISSION_TYPE_MISSION))

    def _mission_ack(self, link: Link, partner: tuple[int, int], result: int, mission_type: int) -> None:
        self._links.send(link, link.mav.mission_ack_encode(partner[0], partner[1], result, mission_type))

    def _on_mission_item(self, link: Link, msg: Any, now: float) -> None:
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
            self.counters.bad_mission_item += 1
            self._mission_ack(link, up.partner, error, M.MAV_MISSION_TYPE_MISSION)
            self._links.statustext(_SEV_WARNING, f"mission refused: item {msg.seq} (command {raw[1]}, frame {raw[0]}): "
                                           f"{reason}", link)
            return
        up.raw.append(_storable(raw))
        up.items.append(item)
        up.next_seq += 1
        up.retries = 0
        if up.next_seq < up.count:
            self._request_item(link, up, now)
            return
        link.upload = None
        ok, reason = self.gcs.set_items(up.items)  # type: ignore[union-attr]
        if not ok:  # each item passed on its own above: this is a second line of defence
            self.counters.bad_mission_item += 1
            self._mission_ack(link, up.partner, M.MAV_MISSION_INVALID, M.MAV_MISSION_TYPE_MISSION)
            self._links.statustext(_SEV_WARNING, reason, link)
            return
        self._mission_raw = up.raw
        self._mission_ack(link, up.partner, M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_TYPE_MISSION)
        self._event(f"mission of {len(up.items)} items received")

    def _convert_item(self, raw: tuple) -> tuple[MissionItem | None, int, str]:
        """A received item (frame, command, current, autocontinue, p1..p4, x, y, z; x/y as MISSION_ITEM_INT
        integers, or scaled floats from MISSION_ITEM) -> (MissionItem in the stack frame, ACCEPTED, '') or
        (None, the MAV_MISSION_RESULT naming the field, the reason).

        Fields, per the MAVLink mission protocol: p1 the hold time of a waypoint (s; NaN: 0), p4 the yaw (deg, NED;
        NaN: keep the heading), x/y the position (required for waypoints; not used by take-off, land and return:
        this vehicle takes off and lands where it is), z the altitude (NaN: keep the current one for a waypoint,
        the default for a take-off). p2 (acceptance radius: acceptance_radius_m applies) and p3 are not used.
        Non-finite or out-of-range values are refused; so is a target outside the fence (GcsMission.check_item)."""
        frame, command, _, _, p1, _p2, _p3, p4, x, y, z = raw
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
        up: float | None = None if math.isnan(z) else float(z)  # up/down decided by the frame below
        if frame == M.MAV_FRAME_LOCAL_NED:
            pos: tuple[float | None, float | None, float | None] = (
                x * 1e-4, -y * 1e-4, None if up is None else -up)
            alt = None if up is None else -up
        elif frame in _GLOBAL_FRAMES:
            lat0, lon0, alt0 = self.home
            alt = None if up is None else (up if _GLOBAL_FRAMES[frame] == "rel" else up - alt0)
            if not needs_xy or (x == 0 and y == 0):
                pos = (None, None, alt)
            else:
                lat, lon = x * 1e-7, y * 1e-7
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    return None, M.MAV_MISSION_INVALID_PARAM5_X, f"latitude/longitude {lat:g}, {lon:g} out of range"
                px, py, _ = frames.local_from_global(lat, lon, alt0, lat0, lon0, alt0)
                pos = (px, py, alt)
        elif frame == M.MAV_FRAME_MISSION and command in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            pos, alt = (None, None, None), None
        else:
            return None, M.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {frame} not supported"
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
        reason, axis = self.gcs.check_item(item) if self.gcs is not None else ("", -1)
        if reason:
            return None, _AXIS_RESULT.get(axis, M.MAV_MISSION_INVALID), reason
        return item, M.MAV_MISSION_ACCEPTED, ""

    def _on_mission_request_list(self, link: Link, msg: Any, now: float) -> None:
        mtype = msg.mission_type
        count = len(self._mission_raw) if mtype == M.MAV_MISSION_TYPE_MISSION else 0  # no fence, no rally
        self._links.send(link, link.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), count, mtype))

    def _on_mission_request(self, link: Link, msg: Any, now: float) -> None:
        mtype = msg.mission_type
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype != M.MAV_MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self._mission_raw):
            self._mission_ack(link, partner, M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        frame, command, _, autocontinue, p1, p2, p3, p4, x, y, z = self._mission_raw[msg.seq]
        current = 1 if self.gcs is not None and msg.seq == self.gcs.mission_current else 0
        if msg.get_type() == "MISSION_REQUEST_INT":
            out = link.mav.mission_item_int_encode(partner[0], partner[1], msg.seq, frame, command, current,
                                                   autocontinue, p1, p2, p3, p4, x, y, z, mtype)
        else:
            scale = 1e-7 if frame in _GLOBAL_FRAMES else 1e-4
            out = link.mav.mission_item_encode(partner[0], partner[1], msg.seq, frame, command, current,
                                               autocontinue, p1, p2, p3, p4, x * scale, y * scale, z, mtype)
        self._links.send(link, out)

    def _on_mission_clear_all(self, link: Link, msg: Any, now: float) -> None:
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = msg.mission_type
        if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
            self._mission_raw = []
            if self.gcs is not None:
                self.gcs.set_items([])
        self._mission_ack(link, partner, M.MAV_MISSION_ACCEPTED, mtype)

    def _on_mission_set_current(self, link: Link, msg: Any, now: float) -> None:
        if self.gcs is None:
            return
        if self.gcs.set_current(msg.seq, now, self.stack):
            self._links.send_all(self._builder.mission_current(now))

    # ------------------------------------------------------------------------------------- small ones

    def _on_ignore(self, link: Link, msg: Any, now: float) -> None:
        return None

    def _on_heartbeat(self, link: Link, msg: Any, now: float) -> None:
        """A heartbeat that passed the gate (an allowed system id, whatever its MAV_TYPE) is the GCS link alive."""
        self._gcs_seen_s = now
        if self.gcs_lost:
            self.gcs_lost = False
            self._event("GCS heartbeat regained")

    def _on_ftp(self, link: Link, msg: Any, now: float) -> None:
        """No FTP here: NAK every request (UnknownCommand) so that MAVProxy falls back at once."""
        req = bytes(msg.payload)
        if len(req) < 12:
            return
        seq, session, opcode = struct.unpack_from("<HBB", req, 0)
        payload = bytearray(251)
        struct.pack_into("<HBBBBBBI", payload, 0, (seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0)
        payload[12] = _FTP_ERR_UNKNOWN_COMMAND
        self._links.send(link, link.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                                                list(payload)))

    def _on_timesync(self, link: Link, msg: Any, now: float) -> None:
        if msg.tc1 == 0:
            self._links.send(link, link.mav.timesync_encode(int(now * 1e9), msg.ts1))

    def _on_ping(self, link: Link, msg: Any, now: float) -> None:
        if msg.target_system == 0:
            self._links.send(link, link.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                  msg.get_srcComponent()))


def attach_endpoint(stack: Any, cfg: Any, *, links: Sequence[str] | None = None,
                    overlay_path: str | Path | None | bool = True, tlog_path: str | Path | None = None,
                    **kw: Any) -> MavlinkEndpoint:
    """Build, open and register a MAVLink endpoint for a FlightStack (the CLI's wiring in one call).

    links: connection strings (None: cfg.mavlink.links). overlay_path: where parameter sets persist (True: the
    configured mavlink.params_overlay next to the first config file; None/False: not persisted). The stack's mission
    is flown under GCS control when it is a GcsMission. Call `on_tick(task)` after every tick and `close()` at exit.
    """
    from flightstack.config import ConfigError, link_url_problem
    from flightstack.mavlink.params import overlay_path_for

    for url in links or ():  # links given on the command line: the YAML's were checked by the loader
        reason = link_url_problem(url)
        if reason:
            raise ConfigError([f"command line: --mavlink: expected {reason}, found {url!r}"])
    if overlay_path is True:
        overlay: str | Path | None = overlay_path_for(cfg)
    else:
        overlay = overlay_path or None
    gcs = stack.mission if isinstance(stack.mission, GcsMission) else None
    kw.setdefault("signing_state_path", state_path_for(overlay))  # the signing state lives next to the overlay
    endpoint = MavlinkEndpoint.from_config(stack, cfg, params=ParamStore(cfg, overlay), gcs=gcs, links=links,
                                           tlog_path=tlog_path, **kw)
    endpoint.open()
    for fileobj, handler in endpoint.readers():
        stack.scheduler.add_reader(fileobj, handler)
    return endpoint


def _raw_item(msg: Any, is_int: bool) -> tuple:
    """(frame, command, current, autocontinue, p1..p4, x, y, z) with x/y in MISSION_ITEM_INT units (a MISSION_ITEM's
    floats are scaled, not rounded: a NaN, an inf or an out-of-range value stays visible to _convert_item)."""
    x, y = msg.x, msg.y
    if not is_int:
        scale = 1e7 if msg.frame in _GLOBAL_FRAMES else 1e4
        x, y = float(x) * scale, float(y) * scale
    return (msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4,
            x, y, float(msg.z))


def _storable(raw: tuple) -> tuple:
    """An accepted item as kept for download: x/y as int32 (fields the item does not use, possibly NaN, as 0)."""
    x, y = raw[8], raw[9]
    return raw[:8] + (_i32(x) if math.isfinite(x) else 0, _i32(y) if math.isfinite(y) else 0) + raw[10:]
