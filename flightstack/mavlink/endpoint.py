"""The vehicle's MAVLink 2 endpoint: a small facade over its parts (build, open, readers, on_tick, close).

It is a MAV_AUTOPILOT_GENERIC multirotor for QGroundControl, MAVProxy, MAVSDK and pymavlink clients. What those
clients need of such a vehicle, and where each part of it lives:

- MAVLink 2 framing (MAVLINK20 is set before pymavlink is imported: `flightstack.mavlink`), system id and
  component id from the YAML (component 1: QGroundControl ignores the heartbeats of other components), messages
  addressed to component 0 (broadcast) treated as ours (`gate`).
- HEARTBEAT at 1 Hz from the control loop, only while the attitude loop ticks, type QUADROTOR (HEXA/OCTO by motor
  count), base_mode CUSTOM_MODE_ENABLED | SAFETY_ARMED, PX4-encoded custom_mode (`telemetry`, `builders`,
  `common`). Streams sent by default and unrequested, per link SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL /
  REQUEST_MESSAGE: SYS_STATUS (health bits from the stack's real flags), ATTITUDE, ATTITUDE_QUATERNION,
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT (from the fixed local origin), VFR_HUD, BATTERY_STATUS,
  EXTENDED_SYS_STATE, HOME_POSITION, MISSION_CURRENT, DEBUG_VECT (the sliding variables), optional
  SERVO_OUTPUT_RAW and ODOMETRY; AUTOPILOT_VERSION with the capability bits and a stable nonzero uid.
- Every COMMAND_LONG / COMMAND_INT gets a COMMAND_ACK addressed to the sender; unknown -> UNSUPPORTED (so
  COMPONENT_METADATA gets a fast "no" instead of retries); the standard-modes protocol (AVAILABLE_MODES on
  REQUEST_MESSAGE, CURRENT_MODE on change and at 0.5 Hz, DO_SET_STANDARD_MODE) names the modes for QGroundControl;
  COMPONENT_METADATA points it at the parameter metadata, served by a read-only MAVLink FTP server (`ftp`); NaN means "unset" where MAVLink says so,
  anything else unusable is DENIED with the reason in a STATUSTEXT (`commands`).
- One sender gate for everything (`gate`): only system ids in gcs_system_ids may change anything or count as the
  ground-station link; reads stay open to anyone.
- The parameter protocol (`param_protocol`: REAL32 only, paced list in index order, PARAM_VALUE for every set);
  the mission protocol (`mission_protocol`: MISSION_ITEM_INT and MISSION_ITEM, empty fence and rally lists,
  mission_type echoed); offboard setpoint streams (`offboard`); heartbeat loss, TIMESYNC, PING and FTP
  (`gcs_link`, `ftp`).
- The links (`links`: UDP/TCP, a header pre-filter and flood guard on UDP, the .tlog), and MAVLink 2 signing
  (`signing`) when a key is given (mavlink.signing_key_file): every link signs what it sends and ignores, counting
  them, unsigned frames (except RADIO_STATUS), frames with a wrong signature and replays; the timestamp persists
  in `signing_state.json` next to the parameter overlay, so a frame captured before a restart is refused after it.
- Frames: the stack is NWU/FLU; every conversion goes through `frames` (MAVLink NED/FRD).
- The vehicle is read and acted on only through `vehicle_view.VehicleView`.

Bounded work: `on_tick` (call it after every scheduler tick; it works on position ticks) handles at most
`max_messages_per_tick` messages, and each reader callback registered with the scheduler (`readers()`) at most as
many per call, so a flooding client costs idle time but never a deadline. Parameter validation and every fsync run
off the control thread (`background`); telemetry is queued when due and sent a few messages per tick.

Safety integration (flightstack/supervise/failsafe.py): a ground station whose heartbeat stops while armed feeds
the link-loss failsafe (hold, then the monitor's own landing); force-disarm and flight termination go through the
monitor's kill; while a failsafe lands the vehicle, the heartbeat reports AUTO.LAND / EMERGENCY and mode commands
are refused.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from flightstack.mavlink.background import Offload, SigningCheckpoint
from flightstack.mavlink.builders import TelemetryBuilder
from flightstack.mavlink.commands import Commands
from flightstack.mavlink.common import Access, EndpointCounters, Route, build_routes
from flightstack.mavlink.gate import Gate
from flightstack.config.param_metadata import param_metadata, qgc_json
from flightstack.mavlink.ftp import FtpServer, component_metadata, metadata_files
from flightstack.mavlink.gcs_link import GcsLink
from flightstack.mavlink.links import Link, Links
from flightstack.mavlink.mission_protocol import MissionProtocol
from flightstack.mavlink.offboard import Offboard
from flightstack.mavlink.param_protocol import ParamProtocol
from flightstack.mavlink.params import ParamStore
from flightstack.mavlink.signing import SigningState, key_path_for, load_key, state_path_for
from flightstack.mavlink.telemetry import DEFAULT_STREAMS_HZ, Telemetry, default_intervals
from flightstack.mavlink.vehicle_view import VehicleView
from flightstack.setpoints.ground_station import GcsMission

__all__ = ["DEFAULT_STREAMS_HZ", "Access", "EndpointCounters", "Link", "MavlinkEndpoint", "Route", "attach_endpoint",
           "build_routes"]


def _merged(*tables: Mapping[str, Route]) -> dict[str, Route]:
    """The parts' message routes in one table; a message claimed by two parts is a programming error."""
    out: dict[str, Route] = {}
    for table in tables:
        for name, route in table.items():
            if name in out:
                raise ValueError(f"MAVLink message {name} is routed twice")
            out[name] = route
    return out


class MavlinkEndpoint:
    """MAVLink 2 endpoint of one vehicle. Build it, `open()` it, register `readers()` with the scheduler, call
    `on_tick(task)` after every scheduler tick, `close()` at exit.

    Parameters
    ----------
    stack: the FlightStack (read and acted on through `VehicleView`, whose docstring lists what it uses).
    links: pymavlink connection strings, e.g. "udpout:127.0.0.1:14550", "udpin:0.0.0.0:14555", "tcpin:...".
    params: the parameter store (None: no parameters).
    gcs: the GCS-driven setpoint source if the stack flies one (None: a built-in mission flies; mode commands
        are refused).
    system_id, component_id: this vehicle's ids (the autopilot must be component 1 for QGC).
    gcs_system_ids: system ids allowed to change anything (commands, parameters, missions, setpoints) or to count
        as the ground-station link (heartbeats); the gate refuses the rest.
    heartbeat_timeout_s: a GCS is "lost" after this long without its heartbeat (s).
    max_messages_per_tick: bound on messages handled per tick and per reader call.
    stranger_messages_per_tick: datagrams from system ids outside gcs_system_ids (or not MAVLink) parsed per
        position tick, all links together; the rest is dropped unread. Their read-only requests are answered
        within it.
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
    wall_speedup: the vehicle's clock runs this many times the wall clock (`flightstack sitl --speedup N`). What a
        client counts in wall time is scaled so it stays right for the client: the heartbeat and the telemetry
        rates (per wall second), the ground-station heartbeat timeout, the offboard stream timeout and the mission
        transfer's retry; the vehicle's own behaviour (holds, landings, failsafes) stays in its own time.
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
                 signing_clock: Callable[[], float] | None = None, wall_speedup: float = 1.0):
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(signing_key)}")
        self._new_signing = _signing_factory(signing_key, signing_state_path, signing_clock)
        view = self._view = VehicleView(stack)
        # the position loop's task, compared by identity after every tick (open() sets it: attitude ticks, ~2 of 3
        # calls, then cost one comparison)
        self._position_task: Any = None
        self.params = params
        c = self.counters = EndpointCounters()
        ids = (int(system_id), int(component_id))
        allowed = frozenset(int(s) for s in gcs_system_ids)
        home = (float(home_lat_deg), float(home_lon_deg), float(home_alt_m))
        tick_hz = float(view.cfg.loops.position_hz)
        self.wall_speedup = k = float(wall_speedup)
        default_interval = {mid: (None if v is None else v * k) for mid, v in
                            default_intervals(stream_rates_hz, mission_current=gcs is not None).items()}
        heartbeat_timeout_s *= k
        if gcs is not None and k != 1.0:
            gcs.time_scale = k
        self._links = ln = Links(links, c, ids=ids, gcs_system_ids=allowed,
                                 max_messages_per_tick=max_messages_per_tick,
                                 stranger_messages_per_tick=stranger_messages_per_tick, tick_hz=tick_hz,
                                 tlog_path=tlog_path, event=view.event)
        self._offload = Offload(param_worker, view.event)
        self._signing = SigningCheckpoint(self._offload, ln.statustext)
        builder = TelemetryBuilder(view, gcs, c, system_id=ids[0], home=home, logging=tlog_path is not None)
        self._telemetry = Telemetry(ln, view, builder, default_interval=default_interval,
                                    min_stream_interval_s=min_stream_interval_s,
                                    max_stream_sends_per_tick=max_stream_sends_per_tick)
        self._telemetry.heartbeat_period_s = 1.0 * k
        self._params = ParamProtocol(ln, view, params, c, offload=self._offload, param_stream_hz=param_stream_hz,
                                     tick_hz=tick_hz, apply_mavlink=self._apply_mavlink_config)
        self._missions = MissionProtocol(ln, view, gcs, c, home=home, builder=builder, retry_s=1.5 * k)
        # the component metadata (parameter units, ranges, descriptions) QGroundControl reads over MAVLink FTP
        self.metadata_files = metadata_files(qgc_json(param_metadata(view.cfg)))
        self._gcs_link = GcsLink(ln, view, gcs, heartbeat_timeout_s=heartbeat_timeout_s,
                                 ftp=FtpServer(self.metadata_files))
        commands = Commands(ln, view, gcs, c, home=home, telemetry=self._telemetry, builder=builder,
                            metadata=lambda now: component_metadata(self.metadata_files,
                                                                    lambda: builder.boot_ms(now)))
        offboard = Offboard(ln, view, gcs, c, home=home)
        # COMMAND_LONG / COMMAND_INT are routed by their command (commands.table), everything else by name
        self._gate = Gate(ln, c, ids=ids, gcs_system_ids=allowed,
                          routes=_merged(self._gcs_link.routes(), self._params.routes(), commands.routes(),
                                         offboard.routes(), self._missions.routes()),
                          commands=commands.table, unknown=commands.unknown, run_command=commands.run)
        ln.connect(self._gate.handle)
        self._gcs = gcs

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
        now = self._view.now_s()
        signing = None
        if self._new_signing is not None:  # before any socket: a bad state file is a start-up error
            signing = self._signing.state = self._new_signing()
            signing.open()
        self._links.open(signing)
        self._position_task = self._view.position_task
        self._telemetry.start(now)
        self._params.open()
        if self.params is not None or (signing is not None and signing.path is not None):
            self._offload.start()

    def readers(self) -> list[tuple[Any, Callable[[], None]]]:
        """(file object, handler) pairs for `scheduler.add_reader`: low-latency reads between deadlines."""
        return [(link, self._reader(link)) for link in self._links.links]

    def _reader(self, link: Link) -> Callable[[], None]:
        links, view = self._links, self._view

        def handler() -> None:
            links.read(link, links.max_messages_per_tick, view.now_s())
        return handler

    def close(self) -> None:
        """Finish pending parameter work (the overlay is written before this returns), close links and log."""
        self._offload.shutdown()
        self._signing.close(self._view.event)
        self._params.close(self._view.event)
        self._links.close()

    # --------------------------------------------------------------------------------------------- tick

    def on_tick(self, task: Any) -> None:
        """Call after every scheduler tick; does its (bounded) work after the position loop's ticks."""
        if task is not self._position_task:
            return
        now = self._view.now_s()
        self._links.read_tick(now)
        if self._signing.state is not None:  # signing on (open() sets it)
            self._signing.tick(now)
        self._params.poll(now)
        self._missions.outputs(now)
        self._telemetry.forward_events()
        self._gcs_link.supervise(now)
        self._missions.retry_uploads(now)
        self._telemetry.heartbeat(now)
        self._telemetry.mode_change(now)
        self._telemetry.new_tick()
        for link in self._links.links:
            self._params.stream(link)
            self._telemetry.streams(link, now)
        self._links.flush_tlog(now)

    def _apply_mavlink_config(self, cfg: Any) -> None:
        """The live mavlink.* values of an accepted parameter set."""
        self._gcs_link.heartbeat_timeout_s = cfg.mavlink.heartbeat_timeout_s * self.wall_speedup
        self._links.max_messages_per_tick = cfg.mavlink.max_messages_per_tick
        if self._gcs is not None:
            self._gcs.apply_config(cfg)

    # ------------------------------------------------------------------------ what callers and tests read

    @property
    def links(self) -> list[Link]:
        return self._links.links

    @property
    def max_messages_per_tick(self) -> int:
        return self._links.max_messages_per_tick

    @property
    def gcs_lost(self) -> bool:
        """The ground station's heartbeat has stopped (after one was heard)."""
        return self._gcs_link.lost

    @property
    def _gcs_seen_s(self) -> float:
        return self._gcs_link.seen_s

    @property
    def heartbeats_sent(self) -> int:
        return self._telemetry.heartbeats_sent

    @property
    def saves(self) -> int:
        """Parameter overlay writes completed."""
        return self._params.saves

    @property
    def _routes(self) -> dict[str, Route]:
        return self._gate.routes

    @property
    def _commands(self) -> dict[int, Route]:
        return self._gate.commands


def _signing_factory(key: bytes | None, state_path: str | Path | None,
                     clock: Callable[[], float] | None) -> Callable[[], SigningState] | None:
    """What open() calls to set signing up (None: no signing)."""
    if key is None:
        return None
    kw = {} if clock is None else {"clock": clock}
    secret = bytes(key)
    return lambda: SigningState(secret, state_path, **kw)


def attach_endpoint(stack: Any, cfg: Any, *, links: Sequence[str] | None = None,
                    overlay_path: str | Path | None | bool = True, tlog_path: str | Path | None = None,
                    **kw: Any) -> MavlinkEndpoint:
    """Build, open and register a MAVLink endpoint for a FlightStack (the CLI's wiring in one call).

    links: connection strings (None: cfg.mavlink.links). overlay_path: where parameter sets persist (True: the
    configured mavlink.params_overlay next to the first config file; None/False: not persisted). The stack's mission
    is flown under GCS control when it is a GcsMission; a scripted mission flies until a ground station takes it over
(a mode, take-off or reposition command: pilot authority). Call `on_tick(task)` after every tick and `close()` at exit.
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
    view = VehicleView(stack)
    # The configured setpoint source if it is the ground station's; with a scripted mission, a ground-station source
    # of its own that takes the flight over on the pilot's first mode command (Commands._take_over).
    gcs = view.mission if isinstance(view.mission, GcsMission) else GcsMission.from_config(cfg)
    kw.setdefault("signing_state_path", state_path_for(overlay))  # the signing state lives next to the overlay
    endpoint = MavlinkEndpoint.from_config(stack, cfg, params=ParamStore(cfg, overlay), gcs=gcs, links=links,
                                           tlog_path=tlog_path, **kw)
    endpoint.open()
    for fileobj, handler in endpoint.readers():
        view.add_reader(fileobj, handler)
    return endpoint
