"""Motion-capture input: a non-blocking UDP receiver of MAVLink mocap poses (flightstack.io.mocap_format).

The runtime shell registers `fileno()` in its `selectors` loop and calls `drain(now_s)` when the socket is
readable (or once per tick). `drain` reads every datagram available without blocking, validates each pose,
converts it to the stack frame (NWU, body FLU) and keeps the newest as `latest`. Velocity comes from the
sender's timestamps, not from arrival times (Wi-Fi adds jitter to arrivals; the sender stamps the capture).

Time base. Sender timestamps are the bridge's clock (camera time, its own epoch); the stack's clock (the
`now_s` given to `drain`, "arrival time") is the only one the receiver trusts. A pose is accepted *on the current
time base* when its sender time is after the last accepted one and has not run ahead of the arrival clock by
more than `max_time_jump_s` since it: (t - t_last) - (a - a_last) <= max_time_jump_s. Anything else is dropped
and counted (`time_backwards`, `time_jump`) and kept as a candidate for a new time base: candidates whose
offsets (sender time - arrival time) agree within `resync_tolerance_s`, arriving without a pause longer than
`resync_after_s`, form a track (a few tracks at most, so interleaved junk cannot break up a genuine one). When
no pose has been accepted for `resync_after_s` and a track holds `resync_poses` poses, the receiver switches to
that track's time base (`time_base_resyncs`): the velocity filter and rate restart, the track's newest pose
becomes `latest`. A bridge restart (timestamps from 0 again), a clock step on the mocap host, backwards or
forwards by any amount, therefore costs an outage of at most

    resync_after_s + 1 / rate   (0.1 s + 8 ms at the defaults and 120 Hz; the ride-through is 0.5 s)

after the last pose of the old time base, plus however long the bridge itself was silent. The position loop
sees a pose gap no longer than that.

What an allowlisted sender with a lying clock can and cannot do (a sender on the allowlist is trusted with the
pose itself; bind the port to the lab network, set `source_system`, sign the frames):
- it can replace the pose while it keeps sending: its poses are accepted when they are on the current time base,
  and a pose up to `max_time_jump_s` ahead of the arrival clock moves the time base on, so while it sends, the
  genuine stream may be dropped as going backwards;
- it cannot lock the genuine stream out: once it stops, the genuine poses (a consistent track) take over again
  within the bound above, however far it walked the timestamps (a walk of 0.9 s steps included);
- it cannot make a far-future or far-past pose count while the current stream flows (dropped as a time jump or
  as going backwards), and it cannot take over with a track of its own while the current stream flows: a switch
  needs `resync_after_s` with no accepted pose.
"""

from __future__ import annotations

import errno
import math
import select
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Self

from flightstack.messages import Pose
from flightstack.io.mocap_format import AxisMap, MocapParser, ParseCounters, axis_map

Vec3 = tuple[float, float, float]

_RCVBUF_BYTES = 4 * 1024 * 1024
_MAX_DATAGRAM_BYTES = 2048  # a MAVLink 2 frame is at most 280 bytes; a bridge may batch a few
_RECV_BUFFER_BYTES = 65536  # > the largest UDP payload (65507 B), so the kernel never truncates a datagram
_RATE_AVERAGE_WEIGHT = 0.05  # EMA weight of each new sender interval in rate_hz (~20-sample memory)
_SETTLE_TIME_CONSTANTS = 5.0  # velocity_valid after 5 filter time constants (error < e^-5 of a step)
_MAX_TRACKS = 4  # candidate time-base tracks kept at once (bounded memory and work per rejected pose)


@dataclass(slots=True)
class MocapCounters(ParseCounters):
    """What the receiver read and why it dropped what it dropped (counts since open)."""

    datagrams_read: int = 0  # every datagram, valid or not (the lockstep clock compares it to the sent count)
    accepted: int = 0
    foreign_source: int = 0  # datagram from an IP not in the allowlist
    wrong_system: int = 0  # MAVLink srcSystem differs from source_system
    non_finite: int = 0  # NaN/inf in position or attitude
    bad_quaternion: int = 0  # |q| too far from 1
    time_backwards: int = 0  # sender timestamp <= the last accepted one
    velocity_resets: int = 0  # sender gaps > velocity_reset_gap_s (velocity filter restarted)
    oversized: int = 0  # datagram longer than a few MAVLink frames: dropped unparsed
    out_of_range: int = 0  # position beyond max_range_m (no lab is that large)
    time_jump: int = 0  # sender time ran ahead of the arrival clock by more than max_time_jump_s
    time_base_resyncs: int = 0  # switched to a new sender time base (bridge restart, clock step)


class MocapReceiver:
    """Receives mocap poses on UDP and keeps the newest valid one, in the stack frame.

    Parameters (units):
        port: UDP port to bind; 0 = ephemeral (then `port` reports the bound one after `open()`).
        bind_address: local IP to bind ('127.0.0.1' for SITL, '0.0.0.0' to hear a lab bridge).
        allowlist: sender IPs accepted; None accepts any sender.
        axes: the sender's axis convention (`ned`, `nwu`, `zup`, `yup`, or an AxisMap).
        velocity_cutoff_hz: cutoff (Hz) of the first-order low-pass on the finite-difference velocity.
        source_system: accept only this MAVLink srcSystem (None: any). Set it when several senders share the
            port: their timestamps would otherwise interleave and be dropped as going backwards.
        max_datagrams_per_drain: datagrams read per `drain` call at most; the rest wait for the next call. 32
            is about 1 ms of parsing (~30 µs a datagram here), so a flood cannot hold the loops past a
            deadline: the clock checks the time between calls (256 took ~8 ms, more than an attitude period).
        max_quat_norm_error: reject a quaternion with | |q| - 1 | above this (dimensionless).
        velocity_reset_gap_s: a sender-time gap above this (s) restarts the velocity filter and rate average.
        max_range_m: reject a position farther than this from the origin (m).
        max_time_jump_s: the most (s) the sender time may run ahead of the arrival clock between two accepted
            poses; more is a time jump (see "Time base" above).
        resync_after_s: with no pose accepted for this long (s, arrival clock), a consistent track of rejected
            poses becomes the new time base.
        resync_poses: poses a track needs before it can become the time base.
        resync_tolerance_s: offsets (sender time - arrival time, s) of one track agree within this.
        signing_key: the 32-byte MAVLink 2 signing secret (mavlink.signing_key_file); given, unsigned poses are
            dropped (`counters.unsigned`) and so are wrongly signed or replayed ones (`counters.bad_signature`).
    """

    def __init__(
        self,
        port: int,
        bind_address: str = "127.0.0.1",
        allowlist: Sequence[str] | None = ("127.0.0.1",),
        axes: str | AxisMap = "ned",
        velocity_cutoff_hz: float = 20.0,
        source_system: int | None = None,
        max_datagrams_per_drain: int = 32,
        max_quat_norm_error: float = 0.01,
        velocity_reset_gap_s: float = 0.5,
        max_range_m: float = 1000.0,
        max_time_jump_s: float = 1.0,
        signing_key: bytes | None = None,
        resync_after_s: float = 0.1,
        resync_poses: int = 3,
        resync_tolerance_s: float = 0.05,
    ) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} out of range")
        if not velocity_cutoff_hz > 0.0:
            raise ValueError("velocity_cutoff_hz must be > 0")
        if max_datagrams_per_drain < 1:
            raise ValueError("max_datagrams_per_drain must be >= 1")
        if not (resync_after_s > 0.0 and resync_tolerance_s > 0.0 and max_time_jump_s > 0.0):
            raise ValueError("resync_after_s, resync_tolerance_s and max_time_jump_s must be > 0")
        if resync_poses < 1:
            raise ValueError("resync_poses must be >= 1")
        self._requested_port = port
        self._bind_address = bind_address
        self._allow: frozenset[str] | None = None if allowlist is None else frozenset(allowlist)
        self._axes = axis_map(axes)
        # its matrix as nine floats, for `to_stack` written out in `_accept` (the same products, the same order)
        self._c9 = tuple(v for row in self._axes.matrix for v in row)
        self._max_drain = max_datagrams_per_drain
        self._checks = _PoseChecks(source_system, max_quat_norm_error, max_range_m)
        self._time = _TimeBase(max_time_jump_s, resync_after_s, resync_poses, resync_tolerance_s)
        self._vel = _VelocityFilter(velocity_cutoff_hz, velocity_reset_gap_s)

        self.counters = MocapCounters()
        self._parser = MocapParser(self.counters, signing_key=signing_key)
        self._buf = bytearray(_RECV_BUFFER_BYTES)
        self._view = memoryview(self._buf)
        self._sock: socket.socket | None = None
        # Asks whether another datagram is queued after one was read (poll with timeout 0, ~1 µs): a read of an
        # empty socket raises BlockingIOError, whose exception costs ~3 µs here, and a drain would otherwise end
        # with one every time. None (no poll(2) on this platform, or closed): drain reads until the error.
        self._poll: select.poll | None = None

        self.latest: Pose | None = None
        # Sees every datagram read, (now_s, datagram, addr), before it is judged: the inputs recording
        # (flightstack/io/inputs.py). None: nothing extra per datagram.
        self.tap: Callable[[float, memoryview | bytes, tuple[str, int]], None] | None = None
        self._reset_state()

    # ---------------------------------------------------------------------------------------------- socket

    def open(self) -> None:
        """Create the non-blocking UDP socket and bind it to (bind_address, port).

        Raises `flightstack.config.BindError` (an OSError with the errno) naming mocap.bind_address / mocap.port
        if the address is not on this host, the port is in use or not allowed."""
        if self._sock is not None:
            raise RuntimeError("MocapReceiver already open")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            # A large receive buffer: a burst of junk (or a hostile flood) should not push genuine poses out of
            # the kernel's queue before the next drain. Best effort: the kernel caps it at net.core.rmem_max.
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF_BYTES)
            sock.bind((self._bind_address, self._requested_port))
        except (OSError, ValueError) as exc:
            sock.close()
            from flightstack.config.errors import BindError

            code = getattr(exc, "errno", None) or errno.EINVAL
            reason = getattr(exc, "strerror", None) or str(exc)
            raise BindError(code, f"mocap: cannot receive on UDP {self._bind_address}:{self._requested_port} "
                                  f"(mocap.bind_address, mocap.port): {reason}") from None
        self._sock = sock
        if hasattr(select, "poll"):
            self._poll = select.poll()
            self._poll.register(sock.fileno(), select.POLLIN)

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._poll = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def fileno(self) -> int:
        """The socket's file descriptor, for a `selectors` loop (open() first)."""
        if self._sock is None:
            raise RuntimeError("MocapReceiver not open")
        return self._sock.fileno()

    @property
    def port(self) -> int:
        """The bound UDP port (the requested one before open())."""
        if self._sock is None:
            return self._requested_port
        return self._sock.getsockname()[1]

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------------------------------------- state

    def _reset_state(self) -> None:
        """A new time base: no sender time yet, no candidate tracks, the velocity filter and rate restarted."""
        self._time.reset()
        self._vel.reset()

    def reset(self) -> None:
        """Forget the pose, velocity, rate, the last sender timestamp and the candidate time bases (the next
        pose is accepted as the first of a new time base). Counters stay. A restarted bridge does not need this:
        the receiver re-synchronises by itself (see "Time base")."""
        self.latest = None
        self._reset_state()

    @property
    def velocity_mps(self) -> Vec3:
        """Low-passed velocity (m/s, world NWU) from consecutive accepted poses over sender time."""
        v = self._vel
        return (v.vx, v.vy, v.vz)

    @property
    def velocity_valid(self) -> bool:
        """True once the velocity filter has run for 5 time constants of sender time since its last reset."""
        return self._vel.valid(self._time.last_t_us)

    @property
    def rate_hz(self) -> float:
        """Pose rate (Hz): exponential average of sender intervals (dropouts lower it); 0 if unknown."""
        mean_dt = self._vel.mean_dt_s
        return 1.0 / mean_dt if mean_dt > 0.0 else 0.0

    def age_s(self, now_s: float) -> float:
        """Seconds since the latest accepted pose arrived (stack clock); inf if none."""
        latest = self.latest
        return math.inf if latest is None else now_s - latest.t_s

    # ---------------------------------------------------------------------------------------------- receive

    def service(self, now_s: float) -> None:
        """Periodic sends of a receiver that must talk to its source (NatNet's CONNECT and KEEPALIVE); the
        MAVLink input only listens. Called every position tick."""

    def drain(self, now_s: float) -> int:
        """Read the datagrams available now (at most max_datagrams_per_drain), without blocking.

        now_s: stack clock (s), stamped on accepted poses as their arrival time. Returns the datagrams read.
        """
        sock = self._sock
        if sock is None:
            raise RuntimeError("MocapReceiver not open")
        view, buf = self._view, self._buf
        handle = self.handle
        poll = self._poll
        n_read = 0
        while n_read < self._max_drain:
            try:
                nbytes, addr = sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                break
            n_read += 1
            handle(now_s, view[:nbytes], addr)
            if poll is not None and not poll.poll(0):
                break  # nothing more queued now (see _poll)
        return n_read

    def handle(self, now_s: float, datagram: memoryview | bytes, addr: tuple[str, int]) -> None:
        """One datagram as read from the socket by a drain at now_s (s, stack clock), from addr (IP, port): what
        `drain` does with each; `flightstack replay` feeds recorded ones here. `tap`, when set, sees each first."""
        # no bridge sends more than a few frames per datagram: a longer one is not worth parsing
        if self._admit(now_s, datagram, addr, _MAX_DATAGRAM_BYTES):
            for _name, sysid, t_us, pos, q in self._parser.parse(datagram):
                self._accept(now_s, sysid, t_us, pos, q)

    def _admit(self, now_s: float, datagram: memoryview | bytes, addr: tuple[str, int], max_bytes: int) -> bool:
        """Count the datagram, show it to the tap, and say whether it is worth parsing: from an allowlisted
        address and at most max_bytes long (else counted as foreign_source / oversized)."""
        c = self.counters
        c.datagrams_read += 1
        if self.tap is not None:
            self.tap(now_s, datagram, addr)
        if self._allow is not None and addr[0] not in self._allow:
            c.foreign_source += 1
            return False
        if len(datagram) > max_bytes:
            c.oversized += 1
            return False
        return True

    def _accept(
        self, now_s: float, sysid: int, t_us: int, pos: Vec3, q: tuple[float, float, float, float]
    ) -> None:
        c = self.counters
        n2 = self._checks.quat_norm2(c, sysid, pos, q)  # None: rejected (and counted)
        if n2 is None:
            return
        tb = self._time
        verdict = tb.judge(now_s, t_us)
        if verdict == _BACKWARDS:
            c.time_backwards += 1
            return
        if verdict == _JUMP:
            c.time_jump += 1
            return
        if verdict == _RESYNC:
            c.time_base_resyncs += 1
            self._vel.reset()  # velocity and rate belong to the old time base

        inv_n = 1.0 / math.sqrt(n2)
        qw, qx, qy, qz = q
        # to_stack(self._axes, pos, q / |q|) written out (a call and a tuple fewer per pose; the same floats)
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = self._c9
        px, py, pz = pos
        x, y, z = qx * inv_n, qy * inv_n, qz * inv_n
        p_s = (a00 * px + a01 * py + a02 * pz, a10 * px + a11 * py + a12 * pz, a20 * px + a21 * py + a22 * pz)
        q_s = (qw * inv_n, a00 * x + a01 * y + a02 * z, a10 * x + a11 * y + a12 * z, a20 * x + a21 * y + a22 * z)
        if self._vel.update(tb.last_t_us, t_us, p_s):  # None again after a re-synchronisation
            c.velocity_resets += 1
        tb.accepted(now_s, t_us)
        c.accepted += 1
        self.latest = Pose(now_s, t_us * 1e-6, c.accepted, p_s, q_s)  # (t_s, sender_t_s, seq, position_m, q_wxyz)


class _PoseChecks:
    """What a pose must be to be worth its time stamp: from the right MAVLink system, finite, a unit quaternion
    within tolerance, within range of the origin."""

    __slots__ = ("source_system", "n2_lo", "n2_hi", "max_range2")

    def __init__(self, source_system: int | None, max_quat_norm_error: float, max_range_m: float) -> None:
        self.source_system = source_system
        # Compare |q|^2 against (1 +- e)^2 to avoid a sqrt per pose.
        self.n2_lo = (1.0 - max_quat_norm_error) ** 2
        self.n2_hi = (1.0 + max_quat_norm_error) ** 2
        self.max_range2 = max_range_m * max_range_m

    def quat_norm2(self, c: MocapCounters, sysid: int, pos: Vec3, q: tuple[float, float, float, float]
                   ) -> float | None:
        """|q|^2 of a pose that passes every check; None (and the reason counted in c) for one that does not."""
        if self.source_system is not None and sysid != self.source_system:
            c.wrong_system += 1
            return None
        px, py, pz = pos
        qw, qx, qy, qz = q
        isf = math.isfinite
        if not (isf(px) and isf(py) and isf(pz) and isf(qw) and isf(qx) and isf(qy) and isf(qz)):
            c.non_finite += 1
            return None
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        if not self.n2_lo <= n2 <= self.n2_hi:
            c.bad_quaternion += 1
            return None
        if px * px + py * py + pz * pz > self.max_range2:
            c.out_of_range += 1
            return None
        return n2


# _TimeBase.judge's verdicts
_ON_BASE, _RESYNC, _BACKWARDS, _JUMP = 0, 1, 2, 3


class _TimeBase:
    """The sender's time base (see "Time base" in the module docstring): the last accepted sender time and its
    arrival, and the candidate tracks of poses off it (times in s of the stack clock, sender times in µs)."""

    __slots__ = ("last_t_us", "last_arrival_s", "tracks", "max_jump_s", "resync_after_s", "resync_poses",
                 "resync_tol_s")

    def __init__(self, max_jump_s: float, resync_after_s: float, resync_poses: int, resync_tol_s: float) -> None:
        self.max_jump_s = max_jump_s
        self.resync_after_s = resync_after_s
        self.resync_poses = resync_poses
        self.resync_tol_s = resync_tol_s
        self.reset()

    def reset(self) -> None:
        self.last_t_us: int | None = None  # sender time of the last accepted pose
        self.last_arrival_s = -math.inf  # arrival (stack clock) of the last accepted pose
        # Candidate time bases: [offset s (sender - arrival), last sender time us, last arrival s, poses].
        self.tracks: list[list] = []

    def judge(self, now_s: float, t_us: int) -> int:
        """Whether a pose stamped t_us arriving at now_s is on the time base (_ON_BASE), completes a new one
        (_RESYNC: done, the time base is reset and the pose is its first), or is dropped as going backwards
        (_BACKWARDS) or running ahead of the arrival clock (_JUMP)."""
        last = self.last_t_us
        if last is None:
            return _ON_BASE
        if t_us <= last:
            return _RESYNC if self._candidate(now_s, t_us) else _BACKWARDS
        if (t_us - last) * 1e-6 - (now_s - self.last_arrival_s) > self.max_jump_s:
            # Ahead of the arrival clock: a far-future stamp would make every genuine pose after it look
            # "backwards". Dropped, unless it completes a new time base.
            return _RESYNC if self._candidate(now_s, t_us) else _JUMP
        return _ON_BASE

    def accepted(self, now_s: float, t_us: int) -> None:
        """A pose stamped t_us, arrived at now_s, was accepted: it is the time base's newest."""
        self.last_t_us = t_us
        self.last_arrival_s = now_s
        if self.tracks:
            self.tracks.clear()

    def _candidate(self, now_s: float, t_us: int) -> bool:
        """A pose off the current time base: add it to the track it agrees with (or start one). True if it
        completes a re-synchronisation, which has then been done (the caller accepts the pose as the first of
        the new time base)."""
        off = t_us * 1e-6 - now_s
        tracks = self.tracks
        track = None
        for tr in tracks:
            if abs(off - tr[0]) <= self.resync_tol_s and t_us > tr[1] and now_s - tr[2] <= self.resync_after_s:
                track = tr
                break
        if track is None:
            if len(tracks) >= _MAX_TRACKS:
                tracks.remove(min(tracks, key=_track_arrival))  # the least recently fed track goes
            track = [off, t_us, now_s, 0]
            tracks.append(track)
        track[0], track[1], track[2] = off, t_us, now_s  # the offset follows the track (clock drift)
        track[3] += 1
        if track[3] < self.resync_poses or now_s - self.last_arrival_s < self.resync_after_s:
            return False
        self.reset()  # the last sender time belongs to the old time base
        return True


class _VelocityFilter:
    """Velocity (m/s, world NWU) from consecutive accepted poses over sender time: a first-order low-pass of the
    finite difference (cutoff in Hz), and the exponential average of the sender intervals (s) the rate is."""

    __slots__ = ("tau_s", "gap_s", "prev_p", "vx", "vy", "vz", "start_t_us", "diffs", "mean_dt_s")

    def __init__(self, cutoff_hz: float, reset_gap_s: float) -> None:
        self.tau_s = 1.0 / (2.0 * math.pi * cutoff_hz)
        self.gap_s = reset_gap_s
        self.reset()

    def reset(self) -> None:
        self.prev_p: Vec3 = (0.0, 0.0, 0.0)
        self.vx = self.vy = self.vz = 0.0
        self.start_t_us = 0  # first pose of the current continuous segment
        self.diffs = 0
        self.mean_dt_s = 0.0  # EMA of sender intervals, 0 = unknown

    def valid(self, last_t_us: int | None) -> bool:
        """Run for 5 time constants of sender time since the last reset (last_t_us: the newest sender time)."""
        if last_t_us is None or self.diffs == 0:
            return False
        return (last_t_us - self.start_t_us) * 1e-6 >= _SETTLE_TIME_CONSTANTS * self.tau_s

    def update(self, last_t_us: int | None, t_us: int, p_s: Vec3) -> bool:
        """The pose p_s (stack frame, m) stamped t_us after one stamped last_t_us (None: the first of a time
        base). True if the gap since the last one was too long and the filter restarted."""
        gap = False
        if last_t_us is None:
            self.start_t_us = t_us
        else:
            dt = (t_us - last_t_us) * 1e-6
            if dt > self.gap_s:
                # A gap: the last position is too old to difference against; restart velocity and rate.
                gap = True
                self.vx = self.vy = self.vz = 0.0
                self.start_t_us = t_us
                self.diffs = 0
                self.mean_dt_s = 0.0
            else:
                # First-order low-pass of the finite difference, exact discretisation for step dt:
                # alpha = dt / (dt + tau) <= 1, so a tiny dt cannot amplify noise.
                ppx, ppy, ppz = self.prev_p
                inv_dt = 1.0 / dt
                a = dt / (dt + self.tau_s)
                self.vx += a * ((p_s[0] - ppx) * inv_dt - self.vx)
                self.vy += a * ((p_s[1] - ppy) * inv_dt - self.vy)
                self.vz += a * ((p_s[2] - ppz) * inv_dt - self.vz)
                self.diffs += 1
                if self.mean_dt_s == 0.0:
                    self.mean_dt_s = dt
                else:
                    self.mean_dt_s += _RATE_AVERAGE_WEIGHT * (dt - self.mean_dt_s)
        self.prev_p = p_s
        return gap


def _track_arrival(track: list) -> float:
    return track[2]
