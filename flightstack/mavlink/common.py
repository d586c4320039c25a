"""What the endpoint's parts share: the counters, the sender gate's access classes, the helpers that read MAVLink's
NaN-means-unset fields, integer clamps, the frames tables, and PX4's custom_mode encoding of the flight modes.

Every part of the endpoint (links, gate, telemetry, commands, parameters, missions, offboard) imports from here and
from nowhere else in the package but `links` (the per-link state), so none imports another in a loop.

PX4 mode encoding. The vehicle reports and accepts its flight modes (the mode names of
`flightstack.setpoints.ground_station`) in PX4's custom_mode encoding, because that is what MAVSDK and
QGroundControl decode for a MAV_AUTOPILOT_GENERIC vehicle: HEARTBEAT.custom_mode = main << 16 | sub << 24 (main mode
in byte 2, sub mode in byte 3, PX4's px4_custom_mode.h), DO_SET_MODE carries main and sub as p2 and p3, SET_MODE the
encoded custom_mode. POSCTL (main 3) is accepted as hold: this vehicle has no sticks.

ArduCopter mode numbers. MAVProxy and pymavlink's `set_mode("LAND")` give a non-PX4 quadrotor ArduCopter's mode
numbers (pymavlink `mode_mapping_bynumber`: 5 LOITER, 9 LAND, 16 POSHOLD, 17 BRAKE, 4 GUIDED ...) and send
DO_SET_MODE(p1 CUSTOM_MODE_ENABLED, p2 number, p3 0). Where a number cannot be mistaken for a PX4 mode this vehicle
flies, it is accepted too (`COPTER_MODES`): LAND lands, LOITER / POSHOLD / BRAKE / GUIDED hold. RTL (6) and AUTO (3)
collide with PX4's OFFBOARD and POSCTL, which win; MAVProxy's `rtl` command sends NAV_RETURN_TO_LAUNCH instead.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from flightstack.mavlink import mavlink as M
from flightstack.setpoints.ground_station import HOLD, LAND, MISSION, OFFBOARD, RTL, TAKEOFF

# ------------------------------------------------------------------------------------------- PX4 modes

PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_AUTO_TAKEOFF = 2
PX4_AUTO_LOITER = 3
PX4_AUTO_MISSION = 4
PX4_AUTO_RTL = 5
PX4_AUTO_LAND = 6

#: mode name -> PX4 (main mode, sub mode).
PX4_MODES: dict[str, tuple[int, int]] = {
    HOLD: (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
    OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
    TAKEOFF: (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
    LAND: (PX4_MAIN_AUTO, PX4_AUTO_LAND),
    MISSION: (PX4_MAIN_AUTO, PX4_AUTO_MISSION),
    RTL: (PX4_MAIN_AUTO, PX4_AUTO_RTL),
}


def custom_mode(mode: str) -> int:
    """HEARTBEAT.custom_mode of a mode in PX4's encoding: main << 16 | sub << 24."""
    main, sub = PX4_MODES[mode]
    return (main << 16) | (sub << 24)


def mode_from_px4(main: int, sub: int) -> str | None:
    """The mode for DO_SET_MODE(p2 = main, p3 = sub) or SET_MODE's custom_mode; None if not supported."""
    if main == PX4_MAIN_POSCTL:
        return HOLD
    for name, (m, s) in PX4_MODES.items():
        if m == main and s == sub:
            return name
    return None


#: ArduCopter mode number -> mode, for the numbers that are no PX4 mode here (module docstring).
COPTER_MODES: dict[int, str] = {4: HOLD, 5: HOLD, 9: LAND, 16: HOLD, 17: HOLD}


def mode_from_set_mode(main: int, sub: int) -> str | None:
    """DO_SET_MODE's p2/p3: PX4's (main, sub), else an ArduCopter number with sub 0; None if not supported."""
    mode = mode_from_px4(main, sub)
    if mode is None and sub == 0:
        mode = COPTER_MODES.get(main)
    return mode


def mode_from_custom_mode(value: int) -> str | None:
    """Decode SET_MODE's custom_mode: PX4-encoded, or a small ArduCopter number (COPTER_MODES)."""
    if value < 1 << 16:
        return COPTER_MODES.get(value)
    return mode_from_px4((value >> 16) & 0xFF, (value >> 24) & 0xFF)


# ------------------------------------------------------------------------------------------ standard modes

#: The modes as the standard-modes protocol lists them (AVAILABLE_MODES, mode_index = position + 1): (mode,
#: MAV_STANDARD_MODE, name for a non-standard mode, MAV_MODE_PROPERTY bits). QGroundControl labels standard modes
#: itself ("Position", "Mission", "Takeoff", "Land") and shows `mode_name` for the others; custom_mode is each mode's
#: unique PX4 encoding, the value HEARTBEAT carries while it is active. OFFBOARD is not user-selectable: it needs a
#: setpoint stream, which a menu cannot give.
STANDARD_MODES: tuple[tuple[str, int, str, int], ...] = (
    (HOLD, M.MAV_STANDARD_MODE_POSITION_HOLD, "", 0),
    (MISSION, M.MAV_STANDARD_MODE_MISSION, "", 0),
    (TAKEOFF, M.MAV_STANDARD_MODE_TAKEOFF, "", 0),
    (LAND, M.MAV_STANDARD_MODE_LAND, "", 0),
    (RTL, M.MAV_STANDARD_MODE_NON_STANDARD, "Return", 0),
    (OFFBOARD, M.MAV_STANDARD_MODE_NON_STANDARD, "Offboard", M.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE),
)


def standard_mode_of(mode: str) -> int:
    """MAV_STANDARD_MODE of a mode (NON_STANDARD for return and offboard)."""
    return next(std for name, std, _, _ in STANDARD_MODES if name == mode)


def mode_from_standard(standard: int) -> str | None:
    """DO_SET_STANDARD_MODE's p1 -> the mode; None if this vehicle has no such standard mode."""
    return next((name for name, std, _, _ in STANDARD_MODES if std == standard and std), None)


# ------------------------------------------------------------------------------------------- constants

SEV_WARNING = M.MAV_SEVERITY_WARNING
SEV_NOTICE = M.MAV_SEVERITY_NOTICE
SEV_INFO = M.MAV_SEVERITY_INFO

#: The messages routed by their `command` field (the command table) rather than by their name.
COMMAND_TYPES = ("COMMAND_LONG", "COMMAND_INT")

#: Global frames: "amsl" altitudes are above mean sea level, "rel" ones above home.
GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL: "amsl", M.MAV_FRAME_GLOBAL_INT: "amsl",
                 M.MAV_FRAME_GLOBAL_RELATIVE_ALT: "rel", M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: "rel"}

INT32_MAX = 2147483647  # COMMAND_INT x/y: "unused" (MAVLink), read as NaN


def command_name(cmd: int) -> str:
    """MAV_CMD_NAV_TAKEOFF -> "NAV_TAKEOFF" (for refusal texts); an unknown id -> "command <id>"."""
    entry = M.enums["MAV_CMD"].get(cmd)
    return entry.name[len("MAV_CMD_"):] if entry is not None else f"command {cmd}"


# ------------------------------------------------------------------------------------------ numbers

def clamp_int(value: float, lo: int, hi: int) -> int:
    """The nearest integer in [lo, hi]; NaN -> 0 (a telemetry field never raises)."""
    if math.isnan(value):
        return 0
    v = round(value)
    return lo if v < lo else (min(v, hi))


def i16(v: float) -> int:
    return clamp_int(v, -32768, 32767)


def i32(v: float) -> int:
    return clamp_int(v, -2147483648, 2147483647)


def used(v: tuple[float, float, float], mask: int, bit: int) -> tuple[float, float, float]:
    """The components of a SET_POSITION_TARGET vector the type_mask uses (bit, bit << 1, bit << 2 = ignore x, y,
    z); ignored ones read as 0.0."""
    return tuple(0.0 if mask & (bit << i) else float(v[i]) for i in range(3))  # type: ignore[return-value]


class CommandRefused(Exception):
    """A command parameter cannot be used: COMMAND_ACK DENIED, the reason in a STATUSTEXT."""


def param_opt(p: Sequence[float], i: int, what: str) -> float | None:
    """Command parameter i: NaN -> None ("unset", MAVLink); +-inf refused; else the value."""
    v = p[i]
    if math.isnan(v):
        return None
    if not math.isfinite(v):
        raise CommandRefused(f"{what} (param{i + 1}) is {v}")
    return float(v)


def param_req(p: Sequence[float], i: int, what: str) -> float:
    """Command parameter i, required finite."""
    v = param_opt(p, i, what)
    if v is None:
        raise CommandRefused(f"{what} (param{i + 1}) is NaN")
    return v


def param_int(p: Sequence[float], i: int, what: str, lo: int, hi: int, unset: int | None = None) -> int:
    """Command parameter i as an integer in [lo, hi]; NaN -> `unset` (refused if None)."""
    v = param_req(p, i, what) if unset is None else param_opt(p, i, what)
    if v is None:
        return unset  # type: ignore[return-value]
    if v != int(v) or not lo <= v <= hi:
        raise CommandRefused(f"{what} (param{i + 1}) = {v:g}: an integer in [{lo}, {hi}] expected")
    return int(v)


# ------------------------------------------------------------------------------------------ the gate

class Access(enum.Enum):
    """Who may send a message (or a COMMAND) that the endpoint handles. Every dispatch entry has one."""

    #: Answered to anyone: it changes nothing on the vehicle (parameter and mission reads, REQUEST_MESSAGE,
    #: GET_MESSAGE_INTERVAL, PING, TIMESYNC, FTP's NAK).
    READ_ONLY = "read-only"
    #: Changes the vehicle's state, or proves the ground-station link or the offboard stream alive (commands,
    #: setpoints of every kind, mission uploads, parameter sets, heartbeats; SET_MESSAGE_INTERVAL too, since the
    #: link's telemetry is the real GCS's): system ids in gcs_system_ids only.
    AUTHORITY = "authority"


@dataclass(frozen=True)
class Route:
    """One entry of a dispatch table: the handler, its access class (required: an entry cannot be unclassified),
    the answer a refused sender gets (None: the frame is only counted), and whether a refusal is said in a
    STATUSTEXT (not for heartbeats: other vehicles and companions on the network send them all the time)."""

    handler: Callable[..., Any]
    access: Access
    refuse: Callable[[Any, Any], None] | None = None
    say: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.access, Access):
            raise TypeError(f"route {getattr(self.handler, '__name__', self.handler)!r}: access must be "
                            f"Access.READ_ONLY or Access.AUTHORITY, found {self.access!r}")


def build_routes(entries: Mapping[Any, Route]) -> dict[Any, Route]:
    """A dispatch table (message name or command id -> Route). Every entry must be a classified Route: a bare
    handler raises TypeError, so a new handler cannot skip the sender check by being forgotten."""
    table: dict[Any, Route] = {}
    for key, route in entries.items():
        if not isinstance(route, Route):
            raise TypeError(f"dispatch entry {key!r}: expected Route(handler, Access.READ_ONLY | Access.AUTHORITY), "
                            f"found {route!r}")
        table[key] = route
    return table


# ------------------------------------------------------------------------------------------ counters

@dataclass
class EndpointCounters:
    """What the endpoint did, counted since open (tests, logs and the hostile-input checks read these)."""

    received: int = 0  # decoded messages (including unknown ids)
    sent: int = 0
    bad_crc: int = 0
    garbage: int = 0  # bytes that do not start a frame
    malformed: int = 0  # other decoder errors (bad length, bad incompat flags, ...)
    truncated: int = 0  # UDP datagrams that ended inside a frame
    oversize: int = 0  # UDP datagrams longer than links.MAX_DATAGRAM_BYTES (dropped unparsed)
    unknown_msg: int = 0  # message ids the common dialect does not have
    not_for_us: int = 0  # addressed to another system/component
    ignored: int = 0  # valid messages this vehicle does not handle
    denied_sender: int = 0  # authority messages from a system id not in gcs_system_ids (refused by the gate)
    bad_setpoint: int = 0  # offboard setpoints dropped: non-finite, out of range, outside the fence, bad frame
    bad_command: int = 0  # commands refused for a parameter (non-finite, out of range, outside the fence)
    bad_mission_item: int = 0  # mission uploads refused at an item that cannot be flown
    prefiltered: int = 0  # datagrams from other system ids (or not MAVLink) dropped unparsed: over their budget
    kernel_dropped: int = 0  # datagrams the kernel dropped on a link's socket: the flood filter's, buffer overflows
    floods: int = 0  # times a flood from other system ids attached the kernel filter
    backlog_dropped: int = 0  # datagrams from allowed system ids dropped unparsed: links.INBOX_MAX waiting already
    unsigned: int = 0  # signing on: unsigned frames ignored (all but RADIO_STATUS)
    bad_signature: int = 0  # signing on: wrong key, altered frame, or replay (timestamp not newer)
    replayed: int = 0  # of bad_signature: the right key but a stale timestamp (a replay, also across a restart)
    handler_errors: int = 0  # a handler raised (logged, the loop goes on)
    send_errors: int = 0
    io_errors: int = 0
    commands: int = 0
    param_sets: int = 0
    param_rejected: int = 0
    budget_exhausted: int = 0  # ticks that stopped reading because the budget was used up
    max_per_tick: int = 0  # most messages handled in one tick
