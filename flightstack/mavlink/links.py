"""The endpoint's links: the pymavlink connections, the raw read loop (header pre-filter, flood guard), sending,
STATUSTEXT, and the .tlog of every frame.

Non-blocking and bounded: the links are pymavlink `mavutil` connections (UDP/TCP sockets are non-blocking); a read
handles at most the budget it is given (a decoded message or a rejected frame is one unit), so a flooding client
costs idle time but never a deadline. On UDP links a look at each datagram's raw header sorts it before anything is
parsed (`Links._prefilter`): the allowed system ids' frames first, the others within a small budget per position
tick, the rest dropped unread and counted; a flood from other ids attaches a kernel socket filter that drops them
before they take buffer space (`sockfilter.FloodGuard`), so the ground station's heartbeats are never crowded out.
A UDP datagram that ends inside a frame is discarded whole (it must not swallow the start of the next datagram),
and so is the rest of a datagram after a corrupt frame.

A decoded message goes to the dispatcher given to `connect` (the sender gate, `gate.Gate.handle`).
"""

from __future__ import annotations

import collections
import math
import select
import socket
import struct
import time
import unicodedata
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightstack.mavlink import mavlink as M
from flightstack.mavlink import mavutil
from flightstack.mavlink.common import SEV_WARNING, EndpointCounters
from flightstack.mavlink.fastpack import Framer
from flightstack.mavlink.signing import SigningState, is_signed_frame
from flightstack.mavlink.sockfilter import FloodGuard
from flightstack.mavlink.tlog import TlogWriter
from flightstack.setpoints.ground_station import MissionItem

#: A MAVLink 2 frame is at most 280 bytes; routers may pack a few per datagram. Longer datagrams are junk.
MAX_DATAGRAM_BYTES = 2048
#: Datagrams read from a socket per read call at most (the cheap part: a recv and a look at the header, ~2 µs
#: each here); the reader runs again while time is left before the next deadline, so a flood is drained at up to
#: ~1e5 datagrams/s of idle time without one call taking more than ~0.2 ms.
READ_BATCH = 96
#: Allowed senders' datagrams waiting to be parsed, per link at most (beyond: dropped, `backlog_dropped`).
INBOX_MAX = 512
_RCVBUF_BYTES = 4 * 1024 * 1024
_MAGIC_V2, _MAGIC_V1 = 0xFD, 0xFE
_STATUSTEXT_BYTES = 50  # STATUSTEXT.text; longer texts go out in chunks of this size (id, chunk_seq), 8 at most
#: STATUSTEXT.text is a char array that the clients read as ASCII: pymavlink (MAVProxy, scripts) decodes it with
#: ``decode("ascii", errors="replace")``, so a UTF-8 "µs" showed as two replacement characters, and a chunk
#: boundary could cut a multi-byte character in two. The stack's texts are folded to ASCII before they are sent
#: (the flight log keeps them as written): its units and symbols by this table, anything else by its Unicode
#: decomposition (é -> e), then "?".
_ASCII_FOLD = str.maketrans({
    "µ": "u", "μ": "u", "°": " deg", "±": "+/-", "≤": "<=", "≥": ">=", "≠": "!=", "→": "->", "←": "<-",
    "×": "x", "·": "*", "−": "-", "–": "-", "—": "-", "…": "...", "‘": "'", "’": "'", "“": '"', "”": '"',
    "²": "^2", "³": "^3", "√": "sqrt", "∞": "inf", "≈": "~", "Δ": "d", "δ": "delta", "ε": "eps", "β": "beta",
    "α": "alpha", "ω": "omega", "σ": "sigma", "ṡ": "sdot", "\u00a0": " ",
})


def ascii_text(text: str) -> bytes:
    """`text` as the ASCII bytes a STATUSTEXT carries (see `_ASCII_FOLD`); control characters become spaces."""
    folded = unicodedata.normalize("NFKD", text.translate(_ASCII_FOLD))
    data = "".join(c for c in folded if not unicodedata.combining(c)).encode("ascii", "replace")
    return bytes(b if 32 <= b < 127 else 32 for b in data)


Dispatch = Callable[["Link", Any, float], None]


@dataclass
class StreamSchedule:
    """A link's telemetry schedule: interval (s; None = off) and next due time (s) per message id, and the stream
    messages due but not sent yet (a few go out per tick)."""

    interval_s: dict[int, float | None] = field(default_factory=dict)
    next_t: dict[int, float] = field(default_factory=dict)
    outq: collections.deque = field(default_factory=collections.deque)
    # the earliest next_t of a stream that is on (s): before it, with nothing queued, a tick has nothing to do;
    # -inf makes the next tick look at every stream (after a change of the schedule)
    next_due_s: float = -math.inf


@dataclass
class Upload:
    """A mission upload in progress on a link: the partner (system, component), the item count, the next item
    wanted, what arrived so far (raw for download, converted for the setpoint source), the last request (s)."""

    partner: tuple[int, int]
    count: int
    next_seq: int = 0
    raw: list[tuple] = field(default_factory=list)
    items: list[MissionItem] = field(default_factory=list)
    t_request: float = 0.0
    retries: int = 0
    #: item 0 if it may be ArduPilot's home item: (the waypoint it would otherwise be or None, the MAV_MISSION_RESULT
    #: and reason if that waypoint cannot be flown); decided when the upload is complete
    home: tuple[MissionItem | None, int, str] | None = None
    notes: list[str] = field(default_factory=list)  # items accepted as no-ops, said once the upload is accepted


class Link:
    """One MAVLink connection (a pymavlink mavfile) and its per-link state: the pre-filter's queues and flood
    guard, the stream schedule, the parameter list position, a mission transfer, the refusal-text rate limit."""

    def __init__(self, url: str, conn: Any, datagram: bool, allowed_ids: Iterable[int], tick_hz: float):
        self.url = url
        self.conn = conn
        self.mav = conn.mav
        self.datagram = datagram
        # datagrams read and sorted by the header pre-filter, waiting to be parsed: (bytes, sender address)
        self.inbox: collections.deque[tuple[bytes, Any]] = collections.deque()  # from allowed system ids
        self.strangers: collections.deque[tuple[bytes, Any]] = collections.deque()  # the others, within budget
        port_out = getattr(conn, "port_out", None)  # mavmcast sends from its own socket and hears itself on it
        self.own_port = port_out.getsockname()[1] if port_out is not None else -1
        self.flood = FloodGuard(conn.port, url, allowed_ids, tick_hz) if datagram else None
        # a datagram socket is read only when a poll(0) says something (or an error) waits: most position ticks
        # find nothing, and a poll is cheaper than a recvfrom that raises BlockingIOError
        self.poller: Any = None
        if datagram:
            self.poller = select.poll()
            self.poller.register(conn.port.fileno(), select.POLLIN)
        self.streams = StreamSchedule()
        self.param_next: int | None = None  # the parameter list being sent: next index (None: not sending)
        self.param_credit = 0.0
        self.upload: Upload | None = None
        self.warned: set[str] = set()  # refusals said once per link
        self.next_warning_s = -math.inf  # rate limit of refusal STATUSTEXTs on this link

    @property
    def interval_s(self) -> dict[int, float | None]:
        """Stream interval per message id on this link (s; None = off)."""
        return self.streams.interval_s

    @property
    def kernel_filter(self) -> bool:
        """The flood guard's kernel socket filter is attached."""
        return self.flood is not None and self.flood.attached

    def fileno(self) -> int:
        return self.conn.fd

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


class Links:
    """The vehicle's links: open, read (bounded), send, close; every frame to the .tlog if one is kept.

    urls: pymavlink connection strings, e.g. "udpout:127.0.0.1:14550", "udpin:0.0.0.0:14555", "tcpin:...".
    ids: this vehicle's (system id, component id). gcs_system_ids: whose datagrams the pre-filter puts first.
    max_messages_per_tick: the budget of a position tick's reads and of each reader call (live: a parameter).
    stranger_messages_per_tick: datagrams from other system ids (or not MAVLink) parsed per position tick, all
        links together; the rest is dropped unread.
    tick_hz: the position loop's rate (Hz). tlog_path: the .tlog (None: none). event: the vehicle's event log.
    """

    def __init__(self, urls: Iterable[str], counters: EndpointCounters, *, ids: tuple[int, int],
                 gcs_system_ids: frozenset[int], max_messages_per_tick: int, stranger_messages_per_tick: int,
                 tick_hz: float, tlog_path: str | Path | None, event: Callable[[str], None]):
        self.urls = tuple(urls)
        self.counters = counters
        self._ids = ids
        self._allowed = gcs_system_ids
        self._tick_hz = tick_hz
        self.max_messages_per_tick = int(max_messages_per_tick)
        self.stranger_messages_per_tick = int(stranger_messages_per_tick)
        self._stranger_left = self.stranger_messages_per_tick
        self.tlog = TlogWriter(tlog_path) if tlog_path is not None else None
        self._logged: set[tuple[int, bytes]] = set()  # messages sent since the last tick, for the .tlog
        self._event = event
        self.links: list[Link] = []
        self._dispatch: Dispatch | None = None
        self._rr = 0  # which link reads first this tick
        self._statustext_id = 0
        self._next_flush_s = 0.0
        self._framer = Framer()  # pymavlink's framing, byte for byte, in a fraction of its time (fastpack)

    def connect(self, dispatch: Dispatch) -> None:
        """Where decoded messages go (the sender gate)."""
        self._dispatch = dispatch

    @property
    def mav(self) -> Any:
        """The first link's pymavlink MAVLink object: the encoder of messages sent to every link."""
        return self.links[0].mav

    # ---------------------------------------------------------------------------------------- lifecycle

    def open(self, signing: SigningState | None) -> None:
        """Create the sockets (non-blocking) and the log. A link that cannot be opened closes the others and
        raises flightstack.config.BindError naming it."""
        system_id, component_id = self._ids
        for url in self.urls:
            try:
                conn = mavutil.mavlink_connection(url, source_system=system_id, source_component=component_id,
                                                  dialect="development")
            except (OSError, ValueError) as exc:  # address not on this host, port in use, a form pymavlink refuses
                import errno

                from flightstack.config import BindError

                self.close_links()
                code = getattr(exc, "errno", None) or errno.EINVAL
                raise BindError(code, f"MAVLink link {url!r} (mavlink.links or --mavlink): cannot open it: "
                                      f"{getattr(exc, 'strerror', None) or exc}") from None
            conn.mav.robust_parsing = True
            if signing is not None:
                signing.attach(conn.mav, len(self.links))
            datagram = isinstance(conn, (mavutil.mavudp, mavutil.mavmcast))
            if datagram:
                # room for bursts between drains (best effort: the kernel caps it at net.core.rmem_max)
                try:
                    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
                except OSError:
                    pass  # the default buffer still works; it only absorbs shorter bursts
            self.links.append(Link(url, conn, datagram, self._allowed, self._tick_hz))
        if self.tlog is not None:
            self.tlog.open()

    def close_links(self) -> None:
        for link in self.links:
            link.close()
        self.links = []

    def close(self) -> None:
        self.close_links()
        if self.tlog is not None:
            self.tlog.close()

    def flush_tlog(self, now: float) -> None:
        """Write the .tlog's buffer out, about once a second (call after every tick: it also ends the tick's
        de-duplication of messages sent on several links)."""
        self._logged.clear()
        if self.tlog is not None and now >= self._next_flush_s:
            self._next_flush_s = now + 1.0
            self.tlog.flush()

    # ------------------------------------------------------------------------------------------ reading

    def read_tick(self, now: float) -> None:
        """A position tick's reads: a new budget for other system ids, the flood guards, then every link within
        max_messages_per_tick (a different link first each tick: none can starve another)."""
        c = self.counters
        links = self.links
        self._stranger_left = self.stranger_messages_per_tick
        for link in links:
            if link.strangers:  # admitted last tick but never reached (allowed traffic came first): dropped
                c.prefiltered += len(link.strangers)
                link.strangers.clear()
            if link.flood is not None:
                link.flood.once_per_tick(now, c, self._event)
        budget = self.max_messages_per_tick
        used = 0
        n = len(links)
        self._rr = (self._rr + 1) % n if n else 0
        for i in range(n):
            used += self.read(links[(self._rr + i) % n], budget - used, now)
            if used >= budget:
                c.budget_exhausted += 1
                break
        if used > c.max_per_tick:
            c.max_per_tick = used

    def read(self, link: Link, budget: int, now: float) -> int:
        """Handle up to `budget` units of input from one link (a decoded message or a rejected frame is one unit);
        returns the units used.

        Datagram links (UDP) first drain up to READ_BATCH datagrams and sort them by their raw header (`_prefilter`):
        frames from `gcs_system_ids` are parsed first; anything else (other system ids, our own echoes, a radio's
        RADIO_STATUS, bytes that are not MAVLink) gets `stranger_messages_per_tick` parses per position tick in all,
        the rest is dropped unread (`prefiltered`). So a flood from a system id that may not command costs a recv
        per datagram instead of a parse. The pre-filter only schedules: what a sender may do is still decided per
        message (the gate), and with signing a forged header still has to carry a valid signature."""
        mav = link.mav
        datagram = link.datagram
        c = self.counters
        dispatch = self._dispatch
        assert dispatch is not None, "Links.connect(dispatch) first"
        handled = 0
        if datagram:
            if link.poller.poll(0):
                self._prefilter(link)
            if not link.inbox and not link.strangers and len(mav.buf) == mav.buf_index:  # = mav.buf_len() == 0
                return 0  # nothing arrived, nothing waiting (most position ticks)
        while handled < budget:
            msg = mav.parse_char(b"") if mav.buf_len() > 0 else None
            if msg is None:
                if datagram:
                    if mav.buf_len() > 0:
                        # the datagram ended inside a frame: drop the fragment so the next one parses cleanly
                        c.truncated += 1
                        _reset_parser(mav)
                    box = link.inbox or link.strangers
                    if not box:
                        break
                    data, addr = box.popleft()
                    _learn_address(link, addr)
                else:
                    try:
                        data = link.conn.recv(4096)
                    except OSError:
                        c.io_errors += 1
                        break
                    if isinstance(data, str) or not data:  # pymavlink returns "" when nothing is waiting
                        break
                msg = mav.parse_char(data)
                if msg is None:
                    handled += 1
                    continue
            handled += 1
            if msg.get_type() == "BAD_DATA":
                self._count_bad(msg, mav)
                if datagram:
                    # legitimate senders put whole frames in a datagram: drop the rest of a corrupt one at once
                    # (scanning junk byte by byte would cost the loop far more than the junk is worth)
                    _reset_parser(mav)
                continue
            c.received += 1
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())
            dispatch(link, msg, now)
        return handled

    def _prefilter(self, link: Link) -> None:
        """(When the link's poll says something waits.) Read up to READ_BATCH datagrams and sort them by the sender's system id in the raw header (MAVLink 2:
        magic 0xFD, sysid at byte 5; MAVLink 1: magic 0xFE, sysid at byte 3) into the link's inbox (allowed ids)
        or, within the stranger budget, its strangers queue; drop the rest, counted."""
        sock = link.conn.port
        allowed = self._allowed
        inbox, strangers = link.inbox, link.strangers
        c = self.counters
        own_port = link.own_port
        flood = link.flood
        assert flood is not None
        for _ in range(READ_BATCH):
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM_BYTES + 1)  # longer ones are cut, then dropped
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # an ICMP error for something we sent: nothing to read
                return
            except OSError:
                c.io_errors += 1
                return
            n = len(data)
            if n == 0 or addr[1] == own_port:  # nothing, or a multicast link hearing its own frames
                continue
            if n > MAX_DATAGRAM_BYTES:
                c.oversize += 1
                continue
            b0 = data[0]
            if b0 == _MAGIC_V2:
                sysid = data[5] if n > 5 else -1
            elif b0 == _MAGIC_V1:
                sysid = data[3] if n > 3 else -1
            else:
                sysid = -1
            if sysid in allowed:
                if len(inbox) < INBOX_MAX:
                    inbox.append((data, addr))
                else:
                    c.backlog_dropped += 1
                continue
            flood.seen += 1
            if self._stranger_left > 0:
                self._stranger_left -= 1
                strangers.append((data, addr))
            else:
                c.prefiltered += 1

    def _count_bad(self, msg: Any, mav: Any) -> None:
        reason = getattr(msg, "reason", "")
        c = self.counters
        if reason == "Invalid signature":
            if is_signed_frame(msg.data):
                c.bad_signature += 1
                c.replayed += bool(getattr(mav.signing, "replay", False))
            else:
                c.unsigned += 1
        elif "CRC" in reason:
            c.bad_crc += 1
        elif "prefix" in reason:
            c.garbage += 1
        else:
            c.malformed += 1

    # ------------------------------------------------------------------------------------------ sending

    def send(self, link: Link, msg: Any) -> None:
        """One message (a pymavlink message or a `fastpack.Packed`) to one link, and to the .tlog."""
        try:
            frame = self._framer.send(link.mav, msg)
        except (OSError, struct.error, ValueError, TypeError):
            self.counters.send_errors += 1
            return
        self.counters.sent += 1
        if self.tlog is not None:
            self._log_sent(msg, frame)

    def send_many(self, link: Link, msgs: list[Any]) -> None:
        """Several messages to one link in one datagram (`fastpack.Framer.send_many`): a tick's telemetry."""
        try:
            frames = self._framer.send_many(link.mav, msgs)
        except (OSError, struct.error, ValueError, TypeError):
            self.counters.send_errors += len(msgs)
            return
        self.counters.sent += len(msgs)
        if self.tlog is not None:
            self._log_sent_many(msgs, frames)

    def _log_sent(self, msg: Any, frame: bytes) -> None:
        # One record per message, whatever the number of links: the same message (id and payload) sent on
        # several links in one tick (send_all, the per-link streams of the same rate) is logged once, as the
        # vehicle's own log of what it said; what differs between links (an ACK to one sender) has its own.
        assert self.tlog is not None
        key = (msg.get_msgId(), bytes(msg.get_payload() or b""))
        if key not in self._logged:
            self._logged.add(key)
            self.tlog.write(frame)

    def _log_sent_many(self, msgs: list[Any], frames: list[bytes]) -> None:
        # as _log_sent, the records of one datagram with one timestamp (they left together)
        assert self.tlog is not None
        new = []
        for msg, frame in zip(msgs, frames):
            key = (msg.get_msgId(), bytes(msg.get_payload() or b""))
            if key not in self._logged:
                self._logged.add(key)
                new.append(frame)
        self.tlog.write_many(new)

    def send_all(self, msg: Any) -> None:
        for link in self.links:
            self.send(link, msg)

    def statustext(self, severity: int, text: str, link: Link | None = None) -> None:
        """STATUSTEXT, folded to ASCII (`ascii_text`), chunked (id, chunk_seq) when longer than 50 bytes; to one link
        or to all."""
        size = _STATUSTEXT_BYTES
        data = ascii_text(text)[:size * 8]
        if len(data) <= size:
            chunks, sid = [data], 0
        else:
            self._statustext_id = self._statustext_id % 65535 + 1
            sid = self._statustext_id
            chunks = [data[i:i + size] for i in range(0, len(data), size)]
        mav = self.links[0].mav if self.links else None
        if mav is None:
            return
        for seq, chunk in enumerate(chunks):
            msg = mav.statustext_encode(severity, chunk, sid, seq)
            if link is None:
                self.send_all(msg)
            else:
                self.send(link, msg)

    def ack(self, link: Link, msg: Any, command: int, result: int) -> None:
        """COMMAND_ACK of `command` to the sender of `msg`."""
        self.send(link, link.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                                    msg.get_srcComponent()))

    def warn_once(self, link: Link, key: str, text: str) -> None:
        """A warning said once per link and key."""
        if key not in link.warned:
            link.warned.add(key)
            self.statustext(SEV_WARNING, text, link)

    def warn_limited(self, link: Link, text: str, now: float) -> None:
        """A refusal said at most once a second per link (a flood of bad input must not become a flood of text)."""
        if now >= link.next_warning_s:
            link.next_warning_s = now + 1.0
            self.statustext(SEV_WARNING, text, link)


def _learn_address(link: Link, addr: Any) -> None:
    """What pymavlink's mavudp.recv does with a sender's address, for the datagrams that are parsed: a udpin link
    answers every client it has heard, a broadcast link locks on to the first."""
    conn = link.conn
    if getattr(conn, "udp_server", False):
        conn.clients.add(addr)
        conn.clients_last_alive[addr] = time.time()
    elif getattr(conn, "broadcast", False):
        conn.last_address = addr


def _reset_parser(mav: Any) -> None:
    """Empty pymavlink's parser buffer (its idle state: expecting a header)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = M.HEADER_LEN_V1 + 2
