"""SITL motion capture speaking NatNet: the emulated mocap system plays OptiTrack Motive's streaming server.

`sim.mocap.protocol: natnet` selects it (the stack then needs `mocap.source: natnet`). It samples the plant like
`MocapEmitter` (the same capture schedule, noise, dropouts, latency and fault hooks) and sends what Motive sends,
in the layouts `flightstack.io.natnet` documents:

- it listens for commands on its UDP command port (Motive: 1510; SITL: an ephemeral port the stack is pointed
  at). CONNECT (any payload: clients send an empty one, "Ping", or sSender + connection options) registers the
  source as a unicast client and is answered with a 279-byte SERVERINFO (the configured NatNet version, the clock
  frequency, the data port, the multicast flag and group); KEEPALIVE (empty or 1 byte) keeps a client, and one
  silent for `client_timeout_s` is dropped; REQUEST_MODELDEF is answered with one rigid-body description;
  REQUEST "FrameRate" / "UnitsToMillimeters" / "UpAxis" with an f32 / f32 1000.0 / i32 (0 x, 1 y, 2 z); any
  other request with UNRECOGNIZED_REQUEST;
- frames carry one rigid body. Timestamps on the simulated clock: mid-exposure = capture time x clock frequency
  (ticks), data-received = mid-exposure + half the latency, transmit = mid-exposure + the latency, the frame is
  sent at transmit time; `timestamp` = frame number / rate (s). Unicast frames go from the command socket to every
  client; multicast ones to (group, data port) (loopback: IP_MULTICAST_IF/LOOP on the source address);
- a paused stream (`pause`, the `mocap-loss` fault) is tracking lost: the rigid body is still sent, with
  tracking-valid clear and the last pose (or zeros with `lost_pose_zeros`), as Motive does; `dropout_prob` loses
  the frame on the network.

Poses go out in the configured axes (`sim.mocap.axes`: `yup` is Motive's default Up Axis; a packed quaternion is
(qx, qy, qz, qw)). Every datagram sent (frames and replies) counts in `datagrams_sent` for the lockstep clock.
"""

from __future__ import annotations

import socket
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

from flightstack.io.natnet import (DATA_PORT, MULTICAST_GROUP, NAT_CONNECT, NAT_KEEPALIVE, NAT_MODELDEF,
                                   NAT_REQUEST_MODELDEF, NAT_SERVERINFO, NAT_UNRECOGNIZED_REQUEST, Version,
                                   message)
from sim.world.mocap_emitter import MocapEmitter, Quat, TruthFn, Vec3

NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_DISCONNECT = 9
_MAX_REQUESTS_PER_CALL = 64  # requests served per on_time at most (a flood cannot stall the world)
_RECV_BYTES = 65536
_UP_AXIS = {"yup": 1, "zup": 2, "nwu": 2}  # Motive's UpAxis answer for the emitter's convention (0 = x)

#: A rigid body in a frame: (id, position (m), q (x, y, z, w), mean marker error (m), tracking valid).
Body = tuple[int, Sequence[float], Sequence[float], float, bool]


def _section(out: bytearray, count: int, body: bytes, v41: bool) -> None:
    out += struct.pack("<i", count)
    if v41:
        out += struct.pack("<i", len(body))
    out += body


def encode_frame(version: Version, frame_number: int, bodies: Sequence[Body], timestamp_s: float,
                 mid_exposure: int, data_received: int, transmit: int, params: int = 0) -> bytes:
    """A FRAMEOFDATA datagram (header included) with the given rigid bodies and no markers, skeletons, assets,
    force plates or devices; stamps in host clock ticks. 4.1+ adds byte counts and precision timestamps (the
    seconds and fraction of `timestamp_s`)."""
    v41 = tuple(version) >= (4, 1)
    out = bytearray(struct.pack("<i", frame_number))
    _section(out, 0, b"", v41)  # marker sets
    _section(out, 0, b"", v41)  # legacy unlabeled markers
    rb = b"".join(struct.pack("<i3f4ffh", i, *p, *q, err, 1 if valid else 0) for i, p, q, err, valid in bodies)
    _section(out, len(bodies), rb, v41)
    _section(out, 0, b"", v41)  # skeletons
    if v41:
        _section(out, 0, b"", v41)  # assets
    for _ in range(3):  # labeled markers, force plates, devices
        _section(out, 0, b"", v41)
    if v41:
        seconds = int(timestamp_s)
        frac = int((timestamp_s - seconds) * 2**32) & 0xFFFFFFFF
        out += struct.pack("<IIdQQQIIh", 0, 0, timestamp_s, mid_exposure, data_received, transmit, seconds, frac,
                           params)
    else:
        out += struct.pack("<IIdQQQh", 0, 0, timestamp_s, mid_exposure, data_received, transmit, params)
    out += struct.pack("<i", 0)  # end-of-data tag
    return message(7, bytes(out))


def encode_server_info(version: Version, clock_hz: int, data_port: int = DATA_PORT, multicast: bool = False,
                       group: str = MULTICAST_GROUP, app_name: str = "Motive") -> bytes:
    """A SERVERINFO datagram: sSender (name, app version 3.1.0.0, NatNet version) + clock frequency (Hz), data
    port, multicast flag and group (279-byte payload)."""
    payload = (app_name.encode("ascii").ljust(256, b"\0") + bytes((3, 1, 0, 0, version[0], version[1], 0, 0))
               + struct.pack("<QHB", clock_hz, data_port, 1 if multicast else 0) + socket.inet_aton(group))
    return message(NAT_SERVERINFO, payload)


def encode_model_defs(version: Version, bodies: Sequence[tuple[str, int]]) -> bytes:
    """A MODELDEF datagram: one rigid-body description per (name, Streaming ID), no parent, no markers."""
    out = bytearray(struct.pack("<i", len(bodies)))
    for name, rid in bodies:
        body = name.encode("utf-8") + b"\0" + struct.pack("<ii3f", rid, -1, 0.0, 0.0, 0.0)
        if tuple(version) >= (4, 2):
            body += struct.pack("<4f", 0.0, 0.0, 0.0, 1.0)
        body += struct.pack("<i", 0)  # no markers (positions, labels and [4.0+] names are empty)
        out += struct.pack("<i", 1)
        if tuple(version) >= (4, 1):
            out += struct.pack("<i", len(body))
        out += body
    return message(NAT_MODELDEF, bytes(out))


class NatNetEmitter(MocapEmitter):
    """Emulated Motive streaming over NatNet (see the module docstring).

    Parameters (units), besides MocapEmitter's rng, rate_hz, latency_s, noise, dropout_prob, axes,
    source_address, start_s:
        command_port: UDP port the server listens on (0 = ephemeral; `port` tells the bound one).
        version: NatNet version (major, minor) of the stream (3.0+; 4.1+ has the 4.1 layout).
        clock_hz: the host's high-resolution clock frequency (Hz) the stamps count in.
        rigid_body_id, rigid_body_name: the streamed rigid body (Streaming ID, name in the model definitions).
        multicast: send frames to (multicast_group, data_port) instead of each unicast client.
        client_timeout_s: a unicast client silent (no CONNECT, KEEPALIVE or request) this long is dropped (s).
        lost_pose_zeros: while tracking is lost, send an all-zero pose instead of the last one.
    """

    def __init__(self, rng: np.random.Generator, command_port: int = 0, version: Version = (4, 1),
                 clock_hz: int = 10_000_000, rigid_body_id: int = 1, rigid_body_name: str = "quad",
                 multicast: bool = False, multicast_group: str = MULTICAST_GROUP, data_port: int = DATA_PORT,
                 client_timeout_s: float = 5.0, lost_pose_zeros: bool = False, **kwargs: Any) -> None:
        kwargs.setdefault("axes", "yup")
        super().__init__(("0.0.0.0", 0), rng, **kwargs)
        if tuple(version) < (3, 0):
            raise ValueError("NatNet version must be >= 3.0")
        if clock_hz < 1:
            raise ValueError("clock_hz must be >= 1")
        self._command_port = command_port
        self.version: Version = (int(version[0]), int(version[1]))
        self._clock_hz = int(clock_hz)
        self._body_id = rigid_body_id
        self._body_name = rigid_body_name
        self._multicast = multicast
        self._group = multicast_group
        self._data_port = data_port
        self._client_timeout_s = client_timeout_s
        self._lost_zeros = lost_pose_zeros
        self._last_pose: tuple[Vec3, Quat] | None = None
        self.clients: dict[tuple[str, int], float] = {}  # unicast client -> last heard (s, sim time)
        self.requests = 0  # command datagrams read
        self.unsent = 0  # frames due while no client was connected (unicast)

    # ---------------------------------------------------------------------------------------------- socket

    def open(self) -> None:
        """Bind the command socket to (source_address, command_port); with multicast, send on the loopback
        interface too."""
        if self._sock is not None:
            raise RuntimeError("NatNetEmitter already open")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind((self._source_address, self._command_port))
            if self._multicast:
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self._source_address))
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        except OSError:
            sock.close()
            raise
        self._sock = sock

    @property
    def port(self) -> int:
        """The bound command port (the requested one before open())."""
        return self._sock.getsockname()[1] if self._sock is not None else self._command_port

    def schedule_from(self, start_s: float) -> None:
        """Capture 0 at start_s (s): the world switches the cameras on once the stack has started."""
        if start_s < 0.0:
            raise ValueError("start_s must be >= 0")
        self._start_s = start_s
        self._k = 0

    # ---------------------------------------------------------------------------------------------- commands

    def on_time(self, t_s: float, truth_fn: TruthFn) -> int:
        """Serve the commands that arrived, then the captures and sends due at t_s (s); returns datagrams sent."""
        if self._sock is None:
            raise RuntimeError("NatNetEmitter not open")
        sent = self._serve(t_s)
        cutoff = t_s - self._client_timeout_s
        for addr in [a for a, heard in self.clients.items() if heard < cutoff]:
            del self.clients[addr]
        return sent + super().on_time(t_s, truth_fn)

    def _serve(self, t_s: float) -> int:
        sent = 0
        for _ in range(_MAX_REQUESTS_PER_CALL):
            try:
                data, addr = self._sock.recvfrom(_RECV_BYTES)  # type: ignore[union-attr]
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # ICMP unreachable from an earlier send to a client that left
                continue
            self.requests += 1
            if len(data) < 4:
                continue
            mid = struct.unpack_from("<H", data, 0)[0]
            reply = self._reply(mid, data[4:], addr, t_s)
            if reply is not None:
                self._sock.sendto(reply, addr)  # type: ignore[union-attr]
                self.datagrams_sent += 1
                self.bytes_sent += len(reply)
                sent += 1
        return sent

    def _reply(self, mid: int, payload: bytes, addr: tuple[str, int], t_s: float) -> bytes | None:
        if mid == NAT_CONNECT:
            self.clients[addr] = t_s
            return encode_server_info(self.version, self._clock_hz, self._data_port, self._multicast, self._group)
        if mid == NAT_KEEPALIVE:
            if addr in self.clients:
                self.clients[addr] = t_s
            return None
        if mid == NAT_DISCONNECT:
            self.clients.pop(addr, None)
            return None
        if addr in self.clients:
            self.clients[addr] = t_s
        if mid == NAT_REQUEST_MODELDEF:
            return encode_model_defs(self.version, [(self._body_name, self._body_id)])
        if mid == NAT_REQUEST:
            text = payload.split(b"\0", 1)[0].decode("ascii", "replace")
            if text == "FrameRate":
                return message(NAT_RESPONSE, struct.pack("<f", self._rate_hz))
            if text == "UnitsToMillimeters":
                return message(NAT_RESPONSE, struct.pack("<f", 1000.0))
            if text == "UpAxis":
                return message(NAT_RESPONSE, struct.pack("<i", _UP_AXIS.get(self._axes.name, 1)))
        if mid == 6:  # REQUEST_FRAMEOFDATA: frames are streamed anyway
            return None
        return message(NAT_UNRECOGNIZED_REQUEST)

    # ---------------------------------------------------------------------------------------------- frames

    def _capture(self, t_capture_s: float, truth_fn: TruthFn) -> None:
        self.captures += 1
        if t_capture_s < self._paused_until_s:  # tracking lost: Motive still sends the body, bit 0 clear
            self.paused += 1
            zero: tuple[Vec3, Quat] = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
            pose, valid = (zero if self._lost_zeros or self._last_pose is None else self._last_pose), False
        else:
            if self._rng.random() < self._dropout:
                self.dropped += 1
                return
            pose, valid = self._measure(t_capture_s, truth_fn), True
            self._last_pose = pose
        (x, y, z), (w, qx, qy, qz) = pose
        t_stamp = max(0.0, t_capture_s + self._stamp_offset_s)
        frame = round(t_stamp * self._rate_hz)
        hz = self._clock_hz
        mid = round(t_stamp * hz)
        datagram = encode_frame(self.version, frame, [(self._body_id, (x, y, z), (qx, qy, qz, w), 0.0002, valid)],
                                frame / self._rate_hz, mid, mid + round(0.5 * self._latency_s * hz),
                                mid + round(self._latency_s * hz))
        self._queue.append((t_capture_s + self._latency_s, datagram))

    def _deliver(self, datagram: bytes) -> int:
        sock = self._sock
        if self._multicast:
            sock.sendto(datagram, (self._group, self._data_port))  # type: ignore[union-attr]
            self.datagrams_sent += 1
            self.bytes_sent += len(datagram)
            return 1
        if not self.clients:
            self.unsent += 1
            return 0
        for addr in self.clients:
            sock.sendto(datagram, addr)  # type: ignore[union-attr]
        n = len(self.clients)
        self.datagrams_sent += n
        self.bytes_sent += n * len(datagram)
        return n
