"""Motion-capture input straight from OptiTrack Motive: a non-blocking NatNet client (`mocap.source: natnet`).

The receiver sits behind the interface the Vehicle already uses for the MAVLink input (`open`, `close`, `fileno`,
`drain(now_s)`, `service(now_s)`, `latest`, `age_s`, `rate_hz`, `velocity_mps`, `velocity_valid`, `counters`,
`port`): it subclasses `flightstack.io.mocap.MocapReceiver` and hands each rigid-body pose to the same checks
(finite, |q| ~ 1, range, the sender time base, the velocity filter). Only the transport and the packet layout
differ; the axis conventions stay in `flightstack.io.mocap_format` (Motive streams Y-up unless its "Up Axis" is
set to Z: `mocap.axes: yup` or `zup`).

The NatNet protocol as this module relies on it (NatNet SDK 3.1/4.3 PacketClient and NatNetTypes.h; every field
little-endian and packed; struct formats here are explicit `<`):

- Every message starts `u16 message_id, u16 payload_bytes`; `payload_bytes` excludes the 4-byte header, so a
  datagram is exactly payload_bytes + 4 long (anything else is truncated or padded: dropped). Ids: 0 CONNECT,
  1 SERVERINFO, 4 REQUEST_MODELDEF, 5 MODELDEF, 7 FRAMEOFDATA, 10 KEEPALIVE, 100 UNRECOGNIZED_REQUEST.
- Transport. Motive listens for commands on UDP 1510. Unicast: the client sends CONNECT from its socket, Motive
  answers SERVERINFO and streams frames to that same (address, port), and the client sends KEEPALIVE (empty) at
  least once a second or Motive stops sending. Multicast: frames go to 239.255.42.99:1511 (joined on the
  interface); commands stay unicast. On a Wi-Fi Pi use unicast (802.11 multicast is unacknowledged, at a basic
  rate and held to the DTIM beacon).
- CONNECT payload: `sSender` (char[256] name, u8[4] app version, u8[4] NatNet version: 264 bytes) followed by
  `sConnectionOptions` (u8 subscribedDataOnly, u8[4] bitstream version; 0 = the server's current version).
- SERVERINFO payload: `sSender` of the server (NatNet version at payload bytes 260..263), then from NatNet 3.0
  `u64 HighResClockFrequency` (Hz), `u16 DataPort`, `u8 IsMulticast`, `u8[4] MulticastGroup` (279 bytes).
- The frame layout depends on the NatNet version, which only SERVERINFO gives (or `mocap.natnet.version` pins
  it). 3.0, 3.1 and 4.0 frames are identical; 4.1 adds an i32 byte count after every section count, an assets
  section and two u32 precision-timestamp words in the suffix. NatNet < 3.0 (Motive 1.x) is not supported.
- Frame of data (7): i32 frame number; marker sets (count; each a NUL-terminated name, i32 n, n x 3 f32);
  legacy unlabeled markers (count; n x 3 f32); rigid bodies (count; each 38 bytes: i32 id, f32 x y z (m),
  f32 qx qy qz qw, f32 mean marker error (m), i16 params, bit 0 = tracking valid); then skeletons, [4.1+ assets],
  labeled markers, force plates, devices, which this receiver skips: it reads the suffix from the end —
  u32 timecode, u32 subframe, f64 timestamp (s since Motive started), u64 mid-exposure, u64 data-received,
  u64 transmit (host clock ticks), [4.1+ u32 precision seconds, u32 precision fraction], i16 frame params
  (bit 1: the tracked-model list changed) and the i32 end tag 0. Suffix + tag = 46 bytes (3.x/4.0) or 54 (4.1+).
- A rigid body Motive lost is still sent, with params bit 0 clear and its last (unreliable) pose: such a frame is
  counted (`not_tracked`) and gives no pose, so the ride-through and MOCAP_GAP/MOCAP_LOST logic sees the loss.
- The frame's rigid-body id is Motive's Streaming ID. By name: MODELDEF (5, requested with 4) lists
  descriptions, `i32 count`, per description `i32 type` [4.1+: `i32 byte count`] and a body; a rigid body
  (type 1) starts with its NUL-terminated name and i32 id, then i32 parent, 3 f32 offset, [4.2+ 4 f32 offset
  quaternion], i32 n markers, n x 3 f32 positions, n x i32 labels, [4.0+ n marker names]. Marker sets (type 0)
  are a name, i32 n and n names; skeletons (2) a name, i32 id, i32 n and n rigid-body descriptions. Other types
  are skipped by their byte count (4.1+) or end the walk (older). Re-requested whenever a frame says the tracked
  model list changed.
- Time. The sender time of a pose is the camera mid-exposure instant (mid-exposure ticks / clock frequency, s;
  `timestamp` when the frequency is unknown), so the velocity filter differences the capture times. Motive's
  system latency is (transmit - mid-exposure) / frequency: `reported_latency_s` holds the newest one.

Threat model: as for the MAVLink input — datagrams from addresses not in `mocap.allowlist` (put Motive's host
there) are counted and dropped, and so (`foreign_source`) is anything from an allowlisted host that is not
Motive's command port (server address and port exactly), except multicast frames, which Motive sends from another
socket of its host; a datagram longer than `MAX_DATAGRAM_BYTES`, shorter than its header says, with a
count its length cannot hold, a wrong end tag, non-finite values or |q| not ~ 1 is counted and dropped; work per
`drain` is bounded by `max_datagrams_per_drain` and, per datagram, by its length.
"""

from __future__ import annotations

import errno
import math
import socket
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from flightstack.io.mocap import MocapCounters, MocapReceiver
from flightstack.io.mocap_format import AxisMap

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

COMMAND_PORT = 1510
DATA_PORT = 1511
MULTICAST_GROUP = "239.255.42.99"
#: Frames larger than this are dropped unparsed (`oversized`). One rigid body is 164 bytes in 4.1; a frame over
#: ~1472 bytes is IP-fragmented on Ethernet (one lost fragment loses the frame): stream rigid bodies only.
MAX_DATAGRAM_BYTES = 16384

Version = tuple[int, int]
#: Versions whose frame layout this module reads (NatNet 3.0 .. 4.x; Motive 2.x and 3.x).
MIN_VERSION: Version = (3, 0)

SENDER_BYTES = 264  # sSender: char[256] name, u8[4] app version, u8[4] NatNet version
SERVERINFO_BYTES = SENDER_BYTES + 8 + 2 + 1 + 4  # + u64 clock Hz, u16 data port, u8 multicast, u8[4] group
RIGID_BODY_BYTES = 38  # i32 id, 7 f32, f32 error, i16 params
SUFFIX_BYTES_3 = 42  # u32, u32, f64, 3 u64, i16
SUFFIX_BYTES_41 = 50  # + u32 precision seconds, u32 precision fraction
TAG_BYTES = 4

_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_I32X2 = struct.Struct("<ii")
_RIGID_BODY = struct.Struct("<i3f4ffh")
_SUFFIX_3 = struct.Struct("<IIdQQQh")
_SUFFIX_41 = struct.Struct("<IIdQQQIIh")
_CLOCK = struct.Struct("<QHB4B")
_MAX_NAME_BYTES = 256  # Motive's names are char[256]
_MAX_DESCRIPTIONS = 1000  # model definitions walked at most (bounded work on a hostile MODELDEF)


class NatNetError(ValueError):
    """A packet that cannot be read; `kind` names the counter it goes to (`truncated`, `malformed`)."""

    def __init__(self, kind: str, what: str) -> None:
        super().__init__(what)
        self.kind = kind


@dataclass(frozen=True, slots=True)
class RigidBody:
    """One rigid body of a frame, as Motive sent it (its axes): id, position (m), q (x, y, z, w), mean marker
    error (m), tracking valid (params bit 0)."""

    id: int
    position_m: tuple[float, float, float]
    q_xyzw: tuple[float, float, float, float]
    marker_error_m: float
    tracking_valid: bool


@dataclass(frozen=True, slots=True)
class Frame:
    """A NatNet frame of data: the frame number, the rigid bodies, and the suffix (timestamp s since Motive
    started; mid-exposure, data-received and transmit stamps in host clock ticks; frame params)."""

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...]
    timestamp_s: float
    mid_exposure_ticks: int
    data_received_ticks: int
    transmit_ticks: int
    params: int

    @property
    def models_changed(self) -> bool:
        """Frame params bit 1: Motive's tracked-model list changed (re-read the model definitions)."""
        return bool(self.params & 0x02)


@dataclass(frozen=True, slots=True)
class ServerInfo:
    """SERVERINFO: the server's application name, NatNet version (major, minor), the high-resolution clock
    frequency (Hz, 0 if the server did not send it), data port, multicast flag and group."""

    app_name: str
    version: Version
    clock_hz: int
    data_port: int
    multicast: bool
    multicast_group: str


def parse_version(text: str) -> Version:
    """'4.1' -> (4, 1); raises ValueError."""
    major, _, minor = text.partition(".")
    return (int(major), int(minor or 0))


def split_header(datagram: bytes | bytearray | memoryview) -> tuple[int, memoryview]:
    """(message id, payload) of one datagram; NatNetError unless the length matches the header's."""
    if len(datagram) < _HEADER.size:
        raise NatNetError("truncated", f"{len(datagram)} bytes, shorter than the 4-byte header")
    mid, size = _HEADER.unpack_from(datagram, 0)
    if size != len(datagram) - _HEADER.size:
        raise NatNetError("truncated", f"header says {size} payload bytes, datagram has {len(datagram) - 4}")
    return mid, memoryview(datagram)[_HEADER.size:]


def _name_end(buf: memoryview, off: int, end: int) -> int:
    """Offset just past the NUL ending the name at `off` (at most _MAX_NAME_BYTES); NatNetError otherwise."""
    stop = min(end, off + _MAX_NAME_BYTES)
    for i in range(off, stop):
        if buf[i] == 0:
            return i + 1
    raise NatNetError("truncated" if stop == end else "malformed", "a name without its NUL")


def _count(buf: memoryview, off: int, end: int, item_bytes: int) -> int:
    """A section count at `off`, bounded by what the bytes to `end` could hold."""
    if off + 4 > end:
        raise NatNetError("truncated", "a section count past the end")
    (n,) = _I32.unpack_from(buf, off)
    if n < 0 or n * item_bytes > end - off - 4:
        raise NatNetError("malformed", f"a count of {n} that {end - off - 4} bytes cannot hold")
    return n


def parse_frame(payload: memoryview, version: Version) -> Frame:
    """A FRAMEOFDATA payload (after the header) read with the layout of `version` (>= 3.0)."""
    v41 = version >= (4, 1)
    suffix = _SUFFIX_41 if v41 else _SUFFIX_3
    end = len(payload) - TAG_BYTES - suffix.size  # where the suffix starts
    if end < 4:
        raise NatNetError("truncated", f"{len(payload)} bytes cannot hold a frame")
    (tag,) = _I32.unpack_from(payload, len(payload) - TAG_BYTES)
    if tag != 0:
        raise NatNetError("malformed", f"end-of-data tag {tag}, not 0")
    (frame_number,) = _I32.unpack_from(payload, 0)
    off = 4
    # Marker sets, then the legacy unlabeled markers: skipped (by byte count in 4.1+, walked before).
    for section in (0, 1):
        n = _count(payload, off, end, 12 if section else 5)
        off += 4
        if v41:
            (size,) = _I32.unpack_from(payload, off) if off + 4 <= end else (-1,)
            if size < 0 or off + 4 + size > end:
                raise NatNetError("malformed", f"a section size that does not fit ({size})")
            off += 4 + size
        elif section == 0:
            for _ in range(n):
                off = _name_end(payload, off, end)
                m = _count(payload, off, end, 12)
                off += 4 + 12 * m
        else:
            off += 12 * n
    n = _count(payload, off, end, RIGID_BODY_BYTES)
    off += 4
    if v41:
        off += 4  # the section's byte count (the bodies are fixed-size; `_count` bounded them)
        if n * RIGID_BODY_BYTES > end - off:
            raise NatNetError("malformed", f"{n} rigid bodies past the end")
    bodies = []
    for _ in range(n):
        i, x, y, z, qx, qy, qz, qw, err, params = _RIGID_BODY.unpack_from(payload, off)
        off += RIGID_BODY_BYTES
        bodies.append(RigidBody(i, (x, y, z), (qx, qy, qz, qw), err, bool(params & 0x01)))
    fields = suffix.unpack_from(payload, end)
    timestamp, mid, received, transmit, params = fields[2], fields[3], fields[4], fields[5], fields[-1]
    return Frame(frame_number, tuple(bodies), timestamp, mid, received, transmit, params)


def parse_server_info(payload: memoryview) -> ServerInfo:
    """A SERVERINFO payload; the clock fields are read when present (NatNet >= 3.0 sends 279 bytes)."""
    if len(payload) < SENDER_BYTES:
        raise NatNetError("truncated", f"SERVERINFO of {len(payload)} bytes, fewer than {SENDER_BYTES}")
    name = bytes(payload[:256]).split(b"\0", 1)[0].decode("ascii", "replace")
    version = (payload[260], payload[261])
    if len(payload) >= SERVERINFO_BYTES:
        hz, port, mc, g0, g1, g2, g3 = _CLOCK.unpack_from(payload, SENDER_BYTES)
        return ServerInfo(name, version, hz, port, bool(mc), f"{g0}.{g1}.{g2}.{g3}")
    return ServerInfo(name, version, 0, DATA_PORT, False, MULTICAST_GROUP)


def parse_model_names(payload: memoryview, version: Version) -> dict[str, int]:
    """Rigid-body name -> Streaming ID from a MODELDEF payload (top-level rigid bodies and skeleton bones)."""
    end = len(payload)
    n = _count(payload, 0, end, 4)
    off = 4
    names: dict[str, int] = {}
    for _ in range(min(n, _MAX_DESCRIPTIONS)):
        if off + 4 > end:
            raise NatNetError("truncated", "a description type past the end")
        (kind,) = _I32.unpack_from(payload, off)
        off += 4
        if version >= (4, 1):
            (size,) = _I32.unpack_from(payload, off) if off + 4 <= end else (-1,)
            if size < 0 or off + 4 + size > end:
                raise NatNetError("malformed", f"a description size that does not fit ({size})")
            off += 4
            if kind == 1:
                _rigid_body_description(payload, off, off + size, version, names)
            off += size
        elif kind == 0:
            off = _name_end(payload, off, end)
            m = _count(payload, off, end, 1)
            off += 4
            for _ in range(m):
                off = _name_end(payload, off, end)
        elif kind == 1:
            off = _rigid_body_description(payload, off, end, version, names)
        elif kind == 2:
            off = _name_end(payload, off, end)
            if off + 8 > end:
                raise NatNetError("truncated", "a skeleton description past the end")
            off += 4
            m = _count(payload, off, end, 20)
            off += 4
            for _ in range(m):
                off = _rigid_body_description(payload, off, end, version, names)
        else:
            break  # older layouts of the other description types are not walked: the names so far stand
    return names


def _rigid_body_description(buf: memoryview, off: int, end: int, version: Version, names: dict[str, int]) -> int:
    start = off
    off = _name_end(buf, off, end)
    if off + 20 > end:
        raise NatNetError("truncated", "a rigid-body description past the end")
    name = bytes(buf[start:off - 1]).decode("utf-8", "replace")
    (rid,) = _I32.unpack_from(buf, off)
    names.setdefault(name, rid)
    off += 20  # id, parent, 3 f32 offset
    if version >= (4, 2):
        off += 16
    n = _count(buf, off, end, 16)
    off += 4 + 16 * n
    if version >= (4, 0):
        for _ in range(n):
            off = _name_end(buf, off, end)
    return off


def connect_payload(version: Version | None) -> bytes:
    """CONNECT: sSender (name "flightstack", NatNet version wanted) + sConnectionOptions (bitstream version wanted,
    0 = the server's current one)."""
    major, minor = version if version is not None else (0, 0)
    name = b"flightstack".ljust(256, b"\0")
    return name + bytes((0, 1, 0, 0, major, minor, 0, 0)) + bytes((0, major, minor, 0, 0))


def message(mid: int, payload: bytes = b"") -> bytes:
    """One NatNet message: header + payload."""
    return _HEADER.pack(mid, len(payload)) + payload


@dataclass(slots=True)
class NatNetCounters(MocapCounters):
    """The MAVLink input's counters plus NatNet's own (counts since open)."""

    not_tracked: int = 0  # our rigid body in the frame with tracking-valid clear (Motive lost it)
    body_absent: int = 0  # a frame without our rigid body (or before its name resolved to an id)
    no_server_info: int = 0  # a frame before SERVERINFO told the version (and none was pinned)
    unsupported_version: int = 0  # a server speaking NatNet < 3.0
    server_infos: int = 0
    model_defs: int = 0
    send_errors: int = 0  # CONNECT/KEEPALIVE/MODELDEF requests the socket refused


class NatNetReceiver(MocapReceiver):
    """Receives NatNet frames from Motive and keeps the newest valid pose of one rigid body, in the stack frame.

    Parameters (units), besides MocapReceiver's (port, bind_address, allowlist, axes, velocity_cutoff_hz,
    max_datagrams_per_drain, ...):
        server: (IPv4, command port) of Motive (UDP 1510): CONNECT, KEEPALIVE and MODELDEF go there.
        rigid_body_id: the Streaming ID to fly on; 0 = pick by `rigid_body_name` from the model definitions.
        rigid_body_name: the rigid body's name in Motive (used when rigid_body_id is 0).
        version: pin the NatNet version (major, minor); None = the one SERVERINFO reports.
        multicast: also receive frames on (multicast_group, data_port), joined on bind_address.
        retry_s: CONNECT (until SERVERINFO) and MODELDEF (until the name resolves) are repeated this often (s).
        keepalive_s: KEEPALIVE period (s) once connected (Motive drops unicast clients that stay silent).
    """

    def __init__(self, port: int, *, server: tuple[str, int], bind_address: str = "127.0.0.1",
                 allowlist: Sequence[str] | None = ("127.0.0.1",), axes: str | AxisMap = "yup",
                 velocity_cutoff_hz: float = 20.0, rigid_body_id: int = 1, rigid_body_name: str = "",
                 version: Version | None = None, multicast: bool = False, multicast_group: str = MULTICAST_GROUP,
                 data_port: int = DATA_PORT, retry_s: float = 1.0, keepalive_s: float = 1.0,
                 max_datagrams_per_drain: int = 32, **kwargs: float) -> None:
        super().__init__(port, bind_address=bind_address, allowlist=allowlist, axes=axes,
                         velocity_cutoff_hz=velocity_cutoff_hz, max_datagrams_per_drain=max_datagrams_per_drain,
                         **kwargs)
        if rigid_body_id < 0 or (rigid_body_id == 0 and not rigid_body_name):
            raise ValueError("rigid_body_id must be > 0, or 0 with a rigid_body_name")
        if not (retry_s > 0.0 and keepalive_s > 0.0):
            raise ValueError("retry_s and keepalive_s must be > 0")
        self.counters = NatNetCounters()
        self._server = server
        self._want_id = rigid_body_id
        self._want_name = rigid_body_name
        self._pinned = version
        self._multicast = multicast
        self._group = multicast_group
        self._data_port = data_port
        self._retry_s = retry_s
        self._keepalive_s = keepalive_s
        self._data_sock: socket.socket | None = None
        self.server_info: ServerInfo | None = None
        self.reported_latency_s = math.nan  # Motive's newest system latency (transmit - mid-exposure), s
        self._body_id = rigid_body_id if rigid_body_id > 0 else None
        self._next_connect_s = -math.inf
        self._next_keepalive_s = math.inf
        self._next_modeldef_s = math.inf

    # ---------------------------------------------------------------------------------------------- sockets

    def open(self) -> None:
        """Bind the command socket (unicast frames arrive on it) and, with multicast, the data socket joined to
        the group. Raises BindError naming the keys as MocapReceiver.open does."""
        super().open()
        if not self._multicast:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # several clients on one host share 1511
            # Bound to the group (Linux delivers nothing to a socket bound to the interface's own address).
            sock.bind((self._group, self._data_port))
            iface = "0.0.0.0" if self._bind_address == "0.0.0.0" else self._bind_address
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                            socket.inet_aton(self._group) + socket.inet_aton(iface))
        except OSError as exc:
            sock.close()
            self.close()
            from flightstack.config.errors import BindError

            raise BindError(exc.errno or errno.EINVAL,
                            f"mocap: cannot join NatNet multicast {self._group}:{self._data_port} on "
                            f"{self._bind_address} (mocap.natnet.multicast_group, mocap.natnet.data_port): "
                            f"{exc.strerror or exc}") from None
        self._data_sock = sock

    def close(self) -> None:
        """Close both sockets (idempotent)."""
        if self._data_sock is not None:
            self._data_sock.close()
            self._data_sock = None
        super().close()

    def fileno(self) -> int:
        """The socket frames arrive on: the multicast data socket, else the command socket."""
        if self._data_sock is not None:
            return self._data_sock.fileno()
        return super().fileno()

    @property
    def connected(self) -> bool:
        """True once SERVERINFO arrived (the version is known and Motive streams to us)."""
        return self.server_info is not None

    # ---------------------------------------------------------------------------------------------- requests

    def _send(self, mid: int, payload: bytes = b"") -> None:
        try:
            self._sock.sendto(message(mid, payload), self._server)  # type: ignore[union-attr]
        except OSError:  # no route, the host down: counted, retried on schedule
            self.counters.send_errors += 1

    def service(self, now_s: float) -> None:
        """Send what is due at now_s (s, stack clock): CONNECT until SERVERINFO, KEEPALIVE once connected,
        MODELDEF until the rigid body's name resolves. Never blocks; called every position tick and drain."""
        if self._sock is None:
            return
        if self.server_info is None:
            if now_s >= self._next_connect_s:
                self._next_connect_s = now_s + self._retry_s
                self._send(NAT_CONNECT, connect_payload(self._pinned))
            return
        if now_s >= self._next_keepalive_s:
            self._next_keepalive_s = now_s + self._keepalive_s
            self._send(NAT_KEEPALIVE)
        if self._body_id is None and now_s >= self._next_modeldef_s:
            self._next_modeldef_s = now_s + self._retry_s
            self._send(NAT_REQUEST_MODELDEF)

    # ---------------------------------------------------------------------------------------------- receive

    def drain(self, now_s: float) -> int:
        """Read the datagrams available now on the command and data sockets (at most max_datagrams_per_drain in
        all), without blocking. now_s: stack clock (s), the arrival time of accepted poses. Returns the count."""
        if self._sock is None:
            raise RuntimeError("NatNetReceiver not open")
        self.service(now_s)
        n = self._drain_socket(self._sock, now_s, self._max_drain)
        if self._data_sock is not None and n < self._max_drain:
            n += self._drain_socket(self._data_sock, now_s, self._max_drain - n)
        return n

    def _drain_socket(self, sock: socket.socket, now_s: float, budget: int) -> int:
        view = self._view
        n_read = 0
        while n_read < budget:
            try:
                nbytes, addr = sock.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP port unreachable from a CONNECT to a server not yet up: nothing to read
                self.counters.send_errors += 1
                continue
            n_read += 1
            self.handle(now_s, view[:nbytes], addr)
        return n_read

    def handle(self, now_s: float, datagram: memoryview | bytes, addr: tuple[str, int]) -> None:
        """One datagram as read by a drain at now_s (s, stack clock) from addr: counted, judged, parsed."""
        if not self._admit(now_s, datagram, addr, MAX_DATAGRAM_BYTES):
            return
        c = self.counters
        try:
            self._on_message(memoryview(datagram), now_s, addr)
        except NatNetError as exc:
            if exc.kind == "truncated":
                c.truncated += 1
            else:
                c.malformed += 1
        except struct.error:  # a field past the end the bounds checks did not catch: still counted
            c.truncated += 1

    def _on_message(self, datagram: memoryview, now_s: float, addr: tuple[str, int]) -> None:
        mid, payload = split_header(datagram)
        c = self.counters
        if addr != self._server and (mid != NAT_FRAMEOFDATA or not self._multicast):
            # Unicast, Motive sends everything from its command port; multicast frames come from its data socket
            # (any port of an allowlisted address). Another sender on an allowlisted host can neither inject a
            # pose nor change the frame layout with a SERVERINFO of its own.
            c.foreign_source += 1
        elif mid == NAT_FRAMEOFDATA:
            self._on_frame(payload, now_s)
        elif mid == NAT_SERVERINFO:
            info = parse_server_info(payload)
            c.server_infos += 1
            if info.version < MIN_VERSION:
                c.unsupported_version += 1
                return
            first = self.server_info is None
            self.server_info = info
            if first:
                self._next_keepalive_s = now_s + self._keepalive_s
                self._next_modeldef_s = now_s
                self.service(now_s)
        elif mid == NAT_MODELDEF:
            names = parse_model_names(payload, self._version() or MIN_VERSION)
            c.model_defs += 1
            if self._want_id == 0:
                self._body_id = names.get(self._want_name)
        else:
            c.ignored_msg += 1

    def _version(self) -> Version | None:
        if self._pinned is not None:
            return self._pinned
        return self.server_info.version if self.server_info is not None else None

    def _on_frame(self, payload: memoryview, now_s: float) -> None:
        c = self.counters
        version = self._version()
        if version is None:
            c.no_server_info += 1
            return
        frame = parse_frame(payload, version)
        if frame.models_changed and self._want_id == 0 and now_s >= self._next_modeldef_s:
            # The name may point at another id now: ask again (rate-limited; the current id flies until then).
            self._next_modeldef_s = now_s + self._retry_s
            self._send(NAT_REQUEST_MODELDEF)
        body = next((b for b in frame.rigid_bodies if b.id == self._body_id), None)
        if body is None:
            c.body_absent += 1
            return
        if not body.tracking_valid:
            c.not_tracked += 1
            return
        hz = self.server_info.clock_hz if self.server_info is not None else 0
        if hz > 0:
            t_us = frame.mid_exposure_ticks * 1_000_000 // hz
            self.reported_latency_s = (frame.transmit_ticks - frame.mid_exposure_ticks) / hz
        elif math.isfinite(frame.timestamp_s) and 0.0 <= frame.timestamp_s < 1e12:
            t_us = round(frame.timestamp_s * 1e6)
        else:
            c.non_finite += 1
            return
        qx, qy, qz, qw = body.q_xyzw
        self._accept(now_s, 0, t_us, body.position_m, (qw, qx, qy, qz))
