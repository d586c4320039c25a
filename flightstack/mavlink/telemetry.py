"""Telemetry: the HEARTBEAT, the stream schedule of each link, and the stack's events as STATUSTEXT.

HEARTBEAT goes out at 1 Hz from the control loop, and only while the attitude loop ticks: a stalled loop must look
dead to the ground station (QGroundControl reports the link lost after 3.5 s without one). The streams are sent by
default and unrequested (QGroundControl's generic-firmware plugin never asks for them), at the rates of
DEFAULT_STREAMS_HZ, which SET_MESSAGE_INTERVAL changes per link (interval in µs: -1 off, 0 the default).

The schedule is absolute (a stream's next time is its last time plus its interval, so its long-run rate is exact)
and starts every default stream at the same instant: their intervals (50 ms, 100 ms, 200 ms, 250 ms, 1 s, 2 s, 5 s)
are all multiples of 50 ms, so the streams due at a tick are those of one 50 ms grid point and share one datagram
(frames concatenated, as routers pack them: one system call instead of one per message). Against the former
schedule, whose first sends were spread 7 ms apart, a message goes out up to ~0.1 s earlier in its period, once
for all; HEARTBEAT, STATUSTEXT, COMMAND_ACK and the other replies are not streams and go out at once. A stream set
by SET_MESSAGE_INTERVAL starts at the request (its first message at the next tick) and keeps that phase.

Bounded: streams that fall due are queued (at most _OUTQ_MAX per link) and at most max_stream_sends_per_tick of
them (the endpoint's default 3) are sent per link and position tick, so a tick where many fall due (the 1 s grid
points: ~13) spreads them over the next ticks instead of taking one long slot: with two links and 8 per tick the
real-time SITL's pre-arm timing check (no overrun in the last second) kept refusing on a loaded machine. With 3,
the default streams take ~38 datagrams a second (~44 with the spread first sends; 21 at 8 per tick). A message
built in a tick is shared by every link (framed per link).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from flightstack.mavlink import mavlink as M
from flightstack.mavlink.builders import TelemetryBuilder
from flightstack.mavlink.common import SEV_NOTICE
from flightstack.mavlink.links import Link, Links
from flightstack.mavlink.vehicle_view import VehicleView

#: msg id -> (name, default rate in Hz; 0 = off until requested). The order spreads the first sends.
DEFAULT_STREAMS_HZ: dict[int, tuple[str, float]] = {
    M.MAVLINK_MSG_ID_SYS_STATUS: ("SYS_STATUS", 1.0),
    M.MAVLINK_MSG_ID_ATTITUDE: ("ATTITUDE", 20.0),
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: ("ATTITUDE_QUATERNION", 10.0),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("LOCAL_POSITION_NED", 20.0),
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: ("GLOBAL_POSITION_INT", 5.0),
    M.MAVLINK_MSG_ID_VFR_HUD: ("VFR_HUD", 4.0),
    M.MAVLINK_MSG_ID_BATTERY_STATUS: ("BATTERY_STATUS", 1.0),
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: ("EXTENDED_SYS_STATE", 1.0),
    M.MAVLINK_MSG_ID_HOME_POSITION: ("HOME_POSITION", 0.2),
    M.MAVLINK_MSG_ID_MISSION_CURRENT: ("MISSION_CURRENT", 1.0),
    M.MAVLINK_MSG_ID_DEBUG_VECT: ("DEBUG_VECT", 5.0),
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: ("SERVO_OUTPUT_RAW", 0.0),
    M.MAVLINK_MSG_ID_ODOMETRY: ("ODOMETRY", 0.0),
    M.MAVLINK_MSG_ID_HIGHRES_IMU: ("HIGHRES_IMU", 10.0),
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: ("ATTITUDE_TARGET", 10.0),
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: ("POSITION_TARGET_LOCAL_NED", 10.0),
    M.MAVLINK_MSG_ID_CURRENT_MODE: ("CURRENT_MODE", 0.5),  # and on every change (Telemetry.mode_change)
}

_OUTQ_MAX = 64  # queued telemetry per link; beyond it due streams are skipped (rates asked beyond capacity)
#: A stream is due at a tick no earlier than this before its time (s). The default streams start together and their
#: intervals are multiples of 50 ms, so their due times coincide on a 50 ms grid; accumulated as floats
#: (0.05 + 0.05 + ... against 0.1 + 0.1 + ...) coinciding times differ by ~1e-15 s per second flown (~1e-8 s after
#: an hour) and a tick landing exactly on them would otherwise send one stream now and the other a tick later, in
#: a datagram of its own.
_DUE_TOLERANCE_S = 1e-6


def default_intervals(stream_rates_hz: Mapping[str, float] | None, mission_current: bool) -> dict[int, float | None]:
    """Interval per stream (s; None = off): DEFAULT_STREAMS_HZ with `stream_rates_hz` (by name; Hz, 0 = off)
    applied; MISSION_CURRENT off without a ground-station mission. An unknown name raises ValueError."""
    rates = {name: hz for name, hz in DEFAULT_STREAMS_HZ.values()}
    for name, hz in (stream_rates_hz or {}).items():
        if name not in rates:
            raise ValueError(f"stream_rates_hz: unknown stream {name!r}; expected one of {sorted(rates)}")
        rates[name] = float(hz)
    out: dict[int, float | None] = {
        mid: (1.0 / rates[name] if rates[name] > 0.0 else None) for mid, (name, _) in DEFAULT_STREAMS_HZ.items()}
    if not mission_current:
        out[M.MAVLINK_MSG_ID_MISSION_CURRENT] = None
    return out


class Telemetry:
    """The heartbeat, the streams and the event texts of every link.

    default_interval: interval per stream (s; None = off; `default_intervals`). min_stream_interval_s: the fastest
    a stream may be set to (s). max_stream_sends_per_tick: telemetry messages sent per link and tick at most."""

    def __init__(self, links: Links, view: VehicleView, builder: TelemetryBuilder, *,
                 default_interval: dict[int, float | None], min_stream_interval_s: float,
                 max_stream_sends_per_tick: int):
        self._links = links
        self._view = view
        self._builder = builder
        self._default_interval = default_interval
        self.min_stream_interval_s = float(min_stream_interval_s)
        self.max_stream_sends_per_tick = int(max_stream_sends_per_tick)
        self._built: dict[int, Any] = {}  # the messages built this tick (shared by the links)
        self._next_hb_s = 0.0
        self.heartbeat_period_s = 1.0  # vehicle time; 1 s of wall time under --speedup (the endpoint sets it)
        self._mode_sent: str | None = None  # the mode the last CURRENT_MODE (or the start) reported
        self._hb_att_ticks = -1
        self.heartbeats_sent = 0

    def start(self, now: float) -> None:
        """At open (s): time_boot_ms counts from `now`; every link gets the default streams, all first due at `now`
        (the grid's origin: the streams whose intervals are multiples of each other stay due together, so they
        share datagrams; the first ticks send the burst max_stream_sends_per_tick at a time)."""
        self._builder.t_boot_s = now
        for link in self._links.links:
            sched = link.streams
            for mid, interval in self._default_interval.items():
                sched.interval_s[mid] = interval
                sched.next_t[mid] = now
            sched.next_due_s = -math.inf

    def forward_events(self) -> None:
        """Every stack event not said yet, as a STATUSTEXT to every link."""
        for _, text in self._view.new_events():
            self._links.statustext(SEV_NOTICE, text)

    def heartbeat(self, now: float) -> None:
        """At 1 Hz, and only while the attitude loop ticks (a stalled loop must look dead to the GCS)."""
        if now < self._next_hb_s:
            return
        self._next_hb_s = now + self.heartbeat_period_s
        ticks = self._view.attitude_ticks
        if ticks == self._hb_att_ticks:
            return
        self._hb_att_ticks = ticks
        self._links.send_all(self._builder.heartbeat(now))
        self.heartbeats_sent += 1

    def mode_change(self, now: float) -> None:
        """CURRENT_MODE to every link when the reported mode changes (the standard-modes protocol: on change, and
        at 0.5 Hz as a stream)."""
        name = self._builder.mode_name()
        if name != self._mode_sent:
            if self._mode_sent is not None:
                self._links.send_all(self._builder.current_mode(now))
            self._mode_sent = name

    def new_tick(self) -> None:
        """Forget the messages built last tick."""
        self._built.clear()

    def streams(self, link: Link, now: float) -> None:
        """Queue the streams that are due (absolute schedule), then send at most max_stream_sends_per_tick."""
        sched = link.streams
        q = sched.outq
        soon = now + _DUE_TOLERANCE_S  # due times up to this are due now (coinciding streams go together)
        if soon < sched.next_due_s:  # nothing due (most position ticks): at most the queue's next share
            n = min(self.max_stream_sends_per_tick, len(q))
            if n > 0:
                self._links.send_many(link, [q.popleft() for _ in range(n)])
            return
        senders = self._builder.streams
        next_t = sched.next_t
        earliest = math.inf
        for mid, interval in sched.interval_s.items():
            if interval is None:
                continue
            due = next_t[mid]
            if soon < due:
                if due < earliest:
                    earliest = due
                continue
            # after a gap, restart from now rather than sending a burst
            nxt = due + interval
            if nxt <= now:
                nxt = now + interval
            next_t[mid] = nxt
            if nxt < earliest:
                earliest = nxt
            if len(q) < _OUTQ_MAX:
                out = self._built.get(mid)
                if out is None:
                    out = self._built[mid] = senders[mid](now) or ()
                if isinstance(out, (list, tuple)):
                    q.extend(out)
                else:
                    q.append(out)
        sched.next_due_s = earliest
        n = min(self.max_stream_sends_per_tick, len(q))
        if n > 0:  # this tick's share in one datagram (Links.send_many)
            self._links.send_many(link, [q.popleft() for _ in range(n)])

    # ----------------------------------------------------------------------- requests (commands.py)

    def has_stream(self, mid: int) -> bool:
        return mid in self._builder.streams

    def send_stream(self, link: Link, mid: int, now: float) -> None:
        """One message of a stream now (REQUEST_MESSAGE)."""
        out = self._builder.streams[mid](now)
        if isinstance(out, list):
            for msg in out:
                self._links.send(link, msg)
        elif out is not None:
            self._links.send(link, out)

    def set_interval(self, link: Link, mid: int, interval_us: float, now: float) -> int:
        """SET_MESSAGE_INTERVAL on this link (µs; -1 off, 0 the default, > 0 at least min_stream_interval_s);
        the MAV_RESULT."""
        if mid not in self._builder.streams:
            return M.MAV_RESULT_UNSUPPORTED
        sched = link.streams
        if interval_us == -1.0:
            sched.interval_s[mid] = None
        elif interval_us == 0.0:
            sched.interval_s[mid] = self._default_interval[mid]
        elif interval_us > 0.0:
            sched.interval_s[mid] = max(interval_us * 1e-6, self.min_stream_interval_s)
        else:
            return M.MAV_RESULT_DENIED
        sched.next_t[mid] = now
        sched.next_due_s = -math.inf
        return M.MAV_RESULT_ACCEPTED

    def interval_us(self, link: Link, mid: int) -> int:
        """MESSAGE_INTERVAL's answer: the interval on this link (µs), -1 off, 0 not available."""
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return 1_000_000
        if mid in self._builder.streams:
            iv = link.streams.interval_s.get(mid)
            return -1 if iv is None else round(iv * 1e6)
        return 0
