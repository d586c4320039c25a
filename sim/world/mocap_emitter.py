"""SITL motion capture: samples the plant's true pose on a fixed schedule and sends it over real UDP.

It plays the role of the mocap system plus a MAVLink bridge: capture instants k / rate_hz, Gaussian
position and attitude noise, seeded dropouts, a constant latency between capture and send, and the
bridge's axis convention (`ned` by default, as the MAVLink spec says). The lockstep harness asks
`next_event_s()`, advances its clock there and calls `on_time(t_s, truth_fn)`; it compares
`datagrams_sent` with the receiver's `counters.datagrams_read` before moving the clock on (sim/world/lockstep.py).
"""

from __future__ import annotations

import math
import socket
from collections import deque
from collections.abc import Callable
from typing import Self

import numpy as np

from flightstack.io.mocap_format import (
    ATT_POS_MOCAP,
    DEFAULT_SOURCE_COMPONENT,
    MOCAP_MESSAGES,
    AxisMap,
    axis_map,
    encode_att_pos_mocap,
    encode_vision_position_estimate,
    make_mav,
)
from flightstack.rotation import quat_mul

try:  # the compiled world: let the NatNet emitter (plain Python, sim/world/natnet_emitter.py) subclass this one
    from mypy_extensions import mypyc_attr
except ImportError:  # the pure-Python world without mypy installed: the decorator does nothing
    def mypyc_attr(*_args: object, **_kwargs: object):  # type: ignore[misc, no-redef]
        return lambda cls: cls

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
TruthFn = Callable[[], tuple[Vec3, Quat]]

_EPS_S = 1e-9  # an event is due when t_s >= event time - eps (harness clocks built from float sums)


def _rotvec_to_quat(rx: float, ry: float, rz: float) -> Quat:
    """Rotation vector (rad) -> unit quaternion (w, x, y, z)."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return (1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), rx * s, ry * s, rz * s)


@mypyc_attr(allow_interpreted_subclasses=True)
class MocapEmitter:
    """Emulated mocap system + MAVLink bridge sending poses to `target` over UDP.

    Parameters (units):
        target: (host, port) of the stack's MocapReceiver.
        rng: numpy Generator; the only source of noise and dropouts (same seed -> identical datagrams).
        rate_hz: capture rate (Hz); captures at start_s + k / rate_hz.
        latency_s: capture-to-send delay (s), camera exposure + processing + network.
        position_noise_m: 1-sigma white noise per axis on the position (m).
        attitude_noise_rad: 1-sigma white noise (rad) per body axis of a small rotation applied to the
            attitude.
        dropout_prob: probability that a capture is lost (0 <= p < 1).
        axes: the bridge's axis convention (`ned`, `nwu`, `zup`, `yup` or an AxisMap).
        message: 'ATT_POS_MOCAP' or 'VISION_POSITION_ESTIMATE'.
        source_system, source_component: the MAVLink ids the bridge sends with.
        source_address: local IP the sending socket binds to (the receiver's allowlist sees it).
        start_s: time (s) of capture 0; timestamps are the capture times in µs.
        signing_key: 32-byte MAVLink 2 signing secret (mavlink.signing_key_file): sign every frame; None = unsigned.
    """

    def __init__(
        self,
        target: tuple[str, int],
        rng: np.random.Generator,
        rate_hz: float = 120.0,
        latency_s: float = 0.004,
        position_noise_m: float = 0.0005,
        attitude_noise_rad: float = 0.002,
        dropout_prob: float = 0.0,
        axes: str | AxisMap = "ned",
        message: str = ATT_POS_MOCAP,
        source_system: int = 250,
        source_address: str = "127.0.0.1",
        source_component: int = DEFAULT_SOURCE_COMPONENT,
        start_s: float = 0.0,
        signing_key: bytes | None = None,
    ) -> None:
        if not rate_hz > 0.0:
            raise ValueError("rate_hz must be > 0")
        if latency_s < 0.0 or position_noise_m < 0.0 or attitude_noise_rad < 0.0:
            raise ValueError("latency and noise levels must be >= 0")
        if not 0.0 <= dropout_prob < 1.0:
            raise ValueError("dropout_prob must be in [0, 1)")
        if message not in MOCAP_MESSAGES:
            raise ValueError(f"message must be one of {MOCAP_MESSAGES}")
        if start_s < 0.0:
            raise ValueError("start_s must be >= 0 (timestamps are unsigned)")
        self._target = target
        self._rng = rng
        self._period_s = 1.0 / rate_hz
        self._rate_hz = rate_hz
        self._latency_s = latency_s
        self._pos_sigma = position_noise_m
        self._att_sigma = attitude_noise_rad
        self._dropout = dropout_prob
        self._axes = axis_map(axes)
        self._encode = encode_att_pos_mocap if message == ATT_POS_MOCAP else encode_vision_position_estimate
        self._source_address = source_address
        self._start_s = start_s
        self._mav = make_mav(source_system, source_component)
        if signing_key is not None:
            from flightstack.mavlink.signing import setup_signing

            setup_signing(self._mav, signing_key, sign_outgoing=True, allow_unsigned=False)
        self._sock: socket.socket | None = None

        self._k = 0  # index of the next capture
        self._queue: deque[tuple[float, bytes]] = deque()  # (send time s, datagram); FIFO: constant latency
        self._paused_until_s = -math.inf
        self._stamp_offset_s = 0.0  # sender timestamp = capture time + this (a restarted bridge's new epoch)

        self.offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # a glitch added to the position (faults)
        self.spin: tuple[float, float] | None = None  # (rad/s, since s): the reported heading turns (faults)
        # a rotation (w, x, y, z) applied to the reported attitude in the body frame: an outlier frame (faults)
        self.flip: tuple[float, float, float, float] | None = None
        self.captures = 0  # capture instants reached
        self.dropped = 0  # lost to dropout_prob
        self.paused = 0  # skipped by pause()
        self.datagrams_sent = 0
        self.bytes_sent = 0

    # ---------------------------------------------------------------------------------------------- socket

    def open(self) -> None:
        """Create the UDP socket, bound to (source_address, ephemeral port)."""
        if self._sock is not None:
            raise RuntimeError("MocapEmitter already open")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self._source_address, 0))
        except OSError:
            sock.close()
            raise
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------------------------------------- faults

    @property
    def axes(self) -> AxisMap:
        return self._axes

    def set_axes(self, axes: str | AxisMap) -> None:
        """Fault hook: send later captures in another axis convention (e.g. a misconfigured bridge)."""
        self._axes = axis_map(axes)

    @property
    def latency_s(self) -> float:
        """The capture-to-send delay (s) of the captures from now on."""
        return self._latency_s

    def set_latency(self, latency_s: float) -> None:
        """Fault hook: later captures wait latency_s (s) before they are sent (a network or a mocap solve that
        slows down). Poses already captured keep their send times, and the queue stays first in, first out: a
        delay that drops back holds the newer poses behind the older ones, then delivers them in a burst."""
        if not latency_s >= 0.0:
            raise ValueError("latency_s must be >= 0")
        self._latency_s = latency_s

    def pause(self, until_s: float) -> None:
        """Fault hook: lose tracking; captures before until_s (s) are not sent (poses in flight still are)."""
        self._paused_until_s = until_s

    def restart_time_base(self, at_s: float, base_s: float = 0.0) -> None:
        """Fault hook: the bridge restarted with a new epoch: the capture at at_s (s) is stamped base_s (s), later
        ones count on from there (timestamps are unsigned: base_s >= 0). Poses already captured keep their
        stamps."""
        if base_s < 0.0:
            raise ValueError("base_s must be >= 0 (timestamps are unsigned)")
        self._stamp_offset_s = base_s - at_s

    # ---------------------------------------------------------------------------------------------- schedule

    def _capture_time(self, k: int) -> float:
        return self._start_s + k / self._rate_hz  # k / rate, not a running sum: no drift

    @property
    def in_flight(self) -> int:
        """Datagrams captured but not yet sent (waiting out the latency)."""
        return len(self._queue)

    def next_event_s(self) -> float:
        """The next time (s) at which on_time has something to do: a capture or a due send."""
        t = self._capture_time(self._k)
        if self._queue and self._queue[0][0] < t:
            return self._queue[0][0]
        return t

    def on_time(self, t_s: float, truth_fn: TruthFn) -> int:
        """Run the captures and sends due at t_s (s); returns the datagrams sent.

        truth_fn() -> (position_m NWU, q_wxyz body FLU -> NWU) is called once per capture taken. If the
        caller skipped capture instants, each overdue capture samples the truth as it is now.
        """
        if self._sock is None:
            raise RuntimeError("MocapEmitter not open")
        due = t_s + _EPS_S
        while self._capture_time(self._k) <= due:
            self._capture(self._capture_time(self._k), truth_fn)
            self._k += 1
        sent = 0
        queue = self._queue
        while queue and queue[0][0] <= due:
            _, datagram = queue.popleft()
            sent += self._deliver(datagram)
        return sent

    def _deliver(self, datagram: bytes) -> int:
        """Send one datagram to the receiver; returns the datagrams sent (counted for the lockstep clock)."""
        self._sock.sendto(datagram, self._target)  # type: ignore[union-attr]
        self.datagrams_sent += 1
        self.bytes_sent += len(datagram)
        return 1

    def _capture(self, t_capture_s: float, truth_fn: TruthFn) -> None:
        self.captures += 1
        if t_capture_s < self._paused_until_s:
            self.paused += 1
            return
        if self._rng.random() < self._dropout:
            self.dropped += 1
            return
        p_m, q_m = self._measure(t_capture_s, truth_fn)
        datagram = self._encode(self._mav, max(0, round((t_capture_s + self._stamp_offset_s) * 1e6)), p_m, q_m)
        self._queue.append((t_capture_s + self._latency_s, datagram))

    def _measure(self, t_capture_s: float, truth_fn: TruthFn) -> tuple[Vec3, Quat]:
        """The pose the mocap system measures at t_capture_s (s): truth + noise + the faults' glitch and spin,
        in the sender's axis convention (position m, q (w, x, y, z))."""
        # the six draws as Python floats at once (the same values: float64 -> float is exact), not six numpy
        # scalar conversions
        n: list[float] = self._rng.standard_normal(6).tolist()
        position, q = truth_fn()
        ps, qs = self._pos_sigma, self._att_sigma
        off = self.offset_m
        p_noisy = (
            position[0] + ps * n[0] + off[0],
            position[1] + ps * n[1] + off[1],
            position[2] + ps * n[2] + off[2],
        )
        # Small rotation in the body frame: q (x) exp(dtheta / 2).
        # quat_normalize(quat_mul(q, dq)) (flightstack.rotation) written out: the same products in the same order,
        # without two calls into the interpreted module per capture
        aw, ax, ay, az = float(q[0]), float(q[1]), float(q[2]), float(q[3])
        bw, bx, by, bz = _rotvec_to_quat(qs * n[3], qs * n[4], qs * n[5])
        w = aw * bw - ax * bx - ay * by - az * bz
        x = aw * bx + ax * bw + ay * bz - az * by
        y = aw * by - ax * bz + ay * bw + az * bx
        z = aw * bz + ax * by - ay * bx + az * bw
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        q_noisy: Quat = (1.0, 0.0, 0.0, 0.0) if norm == 0.0 else (w / norm, x / norm, y / norm, z / norm)
        if self.spin is not None:  # a rigid body that turns in the mocap while the vehicle does not
            rate, t0 = self.spin
            half = 0.5 * rate * (t_capture_s - t0)
            q_noisy = quat_mul((math.cos(half), 0.0, 0.0, math.sin(half)), q_noisy)
        if self.flip is not None:  # markers swapped for a frame or more: the attitude flips, the position does not
            q_noisy = quat_mul(q_noisy, self.flip)
        # from_stack(self._axes, p_noisy, q_noisy) (flightstack.io.mocap_format) written out: C^T, the same sums
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = self._axes.matrix
        px, py, pz = p_noisy
        w, x, y, z = q_noisy
        return (
            (a00 * px + a10 * py + a20 * pz, a01 * px + a11 * py + a21 * pz, a02 * px + a12 * py + a22 * pz),
            (w, a00 * x + a10 * y + a20 * z, a01 * x + a11 * y + a21 * z, a02 * x + a12 * y + a22 * z),
        )
