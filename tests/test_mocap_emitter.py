"""SITL mocap emitter: schedule, latency, seeded noise and dropouts, against the real receiver over UDP."""

from __future__ import annotations

import math
import selectors
import socket
import time

import numpy as np
import pytest

from flightstack.io import mocap_format as mf
from flightstack.io.mocap import MocapReceiver
from flightstack.rotation import euler_to_quat, quat_conj, quat_mul, quat_to_euler
from sim.world.mocap_emitter import MocapEmitter

POLL_TIMEOUT_S = 2.0


class Truth:
    """A body moving at constant velocity with a fixed attitude; counts how often it is sampled."""

    def __init__(self, v=(0.3, -0.2, 0.1), q=None):
        self.t = 0.0
        self.v = v
        self.q = q if q is not None else euler_to_quat(0.1, -0.2, 0.7)
        self.calls = 0

    def position(self, t):
        return (1.0 + self.v[0] * t, -0.5 + self.v[1] * t, 1.2 + self.v[2] * t)

    def __call__(self):
        self.calls += 1
        return self.position(self.t), self.q


def wait_read(rx: MocapReceiver, expected: int, now_s: float, sel: selectors.BaseSelector) -> None:
    deadline = time.monotonic() + POLL_TIMEOUT_S
    while rx.counters.datagrams_read < expected:
        assert time.monotonic() < deadline, "datagrams were not delivered on loopback"
        if sel.select(timeout=0.05):
            rx.drain(now_s)


def run_lockstep(em: MocapEmitter, rx: MocapReceiver, truth: Truth, t_end_s: float, on_pose=None) -> None:
    """Lockstep as the SITL clock will do it: jump to the emitter's next event, let it act, then wait on
    the receiver's socket until it has read everything sent so far."""
    with selectors.DefaultSelector() as sel:
        sel.register(rx.fileno(), selectors.EVENT_READ)
        while (t := em.next_event_s()) <= t_end_s:
            truth.t = t
            before = rx.counters.accepted
            em.on_time(t, truth)
            wait_read(rx, em.datagrams_sent, t, sel)
            if on_pose is not None and rx.counters.accepted > before:
                on_pose(t, rx.latest)


@pytest.fixture
def rx():
    r = MocapReceiver(0)
    r.open()
    yield r
    r.close()


@pytest.fixture
def sink():
    """A raw UDP socket that collects the emitter's datagrams byte for byte."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    yield s
    s.close()


def collect(sink: socket.socket, n: int) -> list[bytes]:
    out: list[bytes] = []
    with selectors.DefaultSelector() as sel:
        sel.register(sink, selectors.EVENT_READ)
        deadline = time.monotonic() + POLL_TIMEOUT_S
        while len(out) < n:
            assert time.monotonic() < deadline
            if sel.select(timeout=0.05):
                while True:
                    try:
                        out.append(sink.recv(2048))
                    except BlockingIOError:
                        break
    return out


def emit_all(em: MocapEmitter, truth: Truth, sink: socket.socket, t_end_s: float) -> list[bytes]:
    got: list[bytes] = []
    while (t := em.next_event_s()) <= t_end_s:
        truth.t = t
        if em.on_time(t, truth):
            got += collect(sink, em.datagrams_sent - len(got))
    return got


def test_schedule_is_captures_at_k_over_rate_and_sends_after_latency(sink):
    """GIVEN 120 Hz and 4 ms latency THEN events are k/120 (capture) and k/120 + 0.004 (send), nothing is
    sent at the capture instant, and each datagram carries its capture time in µs."""
    em = MocapEmitter(
        ("127.0.0.1", sink.getsockname()[1]),
        np.random.default_rng(0),
        position_noise_m=0.0,
        attitude_noise_rad=0.0,
    )
    em.open()
    try:
        truth = Truth()
        events = []
        for _ in range(10):
            t = em.next_event_s()
            events.append(t)
            truth.t = t
            em.on_time(t, truth)
        expected = sorted([k / 120 for k in range(5)] + [k / 120 + 0.004 for k in range(5)])
        assert events == pytest.approx(expected, abs=1e-12)
        assert em.datagrams_sent == 5 and em.captures == 5
        parser = mf.MocapParser()
        stamps = [p[2] for d in collect(sink, 5) for p in parser.parse(d)]
        assert stamps == [round(k / 120 * 1e6) for k in range(5)]
    finally:
        em.close()


def test_latency_is_applied_and_longer_latency_keeps_several_in_flight(rx):
    """GIVEN latency 20 ms at 120 Hz (longer than the 8.3 ms period) THEN every pose arrives exactly 20 ms
    after its capture (stack time - sender time) and the poses stay in order."""
    em = MocapEmitter(("127.0.0.1", rx.port), np.random.default_rng(0), latency_s=0.02)
    em.open()
    lags = []
    try:
        run_lockstep(em, rx, Truth(), 0.5, on_pose=lambda t, pose: lags.append(pose.t_s - pose.sender_t_s))
    finally:
        em.close()
    assert len(lags) == rx.counters.accepted > 50
    assert lags == pytest.approx([0.02] * len(lags), abs=2e-6)  # µs timestamp rounding
    assert rx.counters.time_backwards == 0


def test_noise_free_ned_pose_arrives_as_the_truth(rx):
    """GIVEN no noise and the default NED bridge THEN the receiver (axes ned) recovers the true NWU pose
    (float32 on the wire) and velocity."""
    truth = Truth()
    em = MocapEmitter(
        ("127.0.0.1", rx.port), np.random.default_rng(0), position_noise_m=0.0, attitude_noise_rad=0.0
    )
    em.open()
    try:
        run_lockstep(em, rx, truth, 0.5)
    finally:
        em.close()
    pose = rx.latest
    assert pose.position_m == pytest.approx(truth.position(pose.sender_t_s), abs=1e-5)
    assert pose.q_wxyz == pytest.approx(truth.q, abs=1e-6)
    assert rx.velocity_mps == pytest.approx(truth.v, abs=0.01)


def test_vision_position_estimate_message_option(rx):
    """GIVEN message='VISION_POSITION_ESTIMATE' THEN the receiver accepts it and recovers the attitude."""
    truth = Truth()
    em = MocapEmitter(
        ("127.0.0.1", rx.port),
        np.random.default_rng(0),
        message="VISION_POSITION_ESTIMATE",
        position_noise_m=0.0,
        attitude_noise_rad=0.0,
    )
    em.open()
    try:
        run_lockstep(em, rx, truth, 0.1)
    finally:
        em.close()
    assert rx.counters.accepted == em.datagrams_sent > 0
    assert quat_to_euler(rx.latest.q_wxyz) == pytest.approx((0.1, -0.2, 0.7), abs=1e-5)


def _emit_bytes(seed: int, t_end_s: float = 0.2) -> list[bytes]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    em = MocapEmitter(("127.0.0.1", s.getsockname()[1]), np.random.default_rng(seed), dropout_prob=0.2)
    em.open()
    try:
        return emit_all(em, Truth(), s, t_end_s)
    finally:
        em.close()
        s.close()


def test_same_seed_gives_identical_bytes_and_another_seed_does_not():
    """GIVEN two runs with seed 5 THEN the datagrams are byte-identical; GIVEN seed 6 THEN they differ."""
    a, b, c = _emit_bytes(5), _emit_bytes(5), _emit_bytes(6)
    assert len(a) > 10
    assert a == b
    assert a != c


def test_noise_levels_match_the_parameters(rx):
    """GIVEN sigma_p = 1 mm and sigma_att = 5 mrad THEN over ~1200 poses the position error per axis and
    the attitude error per body axis have those standard deviations (within 10 %) and ~zero mean."""
    truth = Truth(v=(0.0, 0.0, 0.0))
    em = MocapEmitter(
        ("127.0.0.1", rx.port), np.random.default_rng(11), position_noise_m=1e-3, attitude_noise_rad=5e-3
    )
    em.open()
    pos_err, att_err = [], []

    def record(t, pose):
        p_true = truth.position(0.0)
        pos_err.append([a - b for a, b in zip(pose.position_m, p_true, strict=True)])
        dq = quat_mul(quat_conj(truth.q), pose.q_wxyz)  # body-frame error rotation
        att_err.append([2.0 * v * math.copysign(1.0, dq[0]) for v in dq[1:]])

    try:
        run_lockstep(em, rx, truth, 10.0, on_pose=record)
    finally:
        em.close()
    pos_err, att_err = np.array(pos_err), np.array(att_err)
    assert len(pos_err) > 1100
    assert pos_err.std(axis=0) == pytest.approx([1e-3] * 3, rel=0.1)
    assert np.abs(pos_err.mean(axis=0)).max() < 1e-4
    assert att_err.std(axis=0) == pytest.approx([5e-3] * 3, rel=0.1)


def test_dropout_fraction_and_sent_equals_read(rx):
    """GIVEN dropout_prob 0.3 over 25 s at 120 Hz (3000 captures) THEN the dropped fraction is 0.3 within
    4 sigma (binomial sigma = 0.0084), the receiver reads exactly what was sent and accepts all of it, and
    the truth is sampled only for captures that were taken."""
    truth = Truth()
    em = MocapEmitter(("127.0.0.1", rx.port), np.random.default_rng(21), dropout_prob=0.3)
    em.open()
    try:
        run_lockstep(em, rx, truth, 25.0)
        assert em.in_flight == 1  # the capture at 25.0 s leaves at 25.004 s
        run_lockstep(em, rx, truth, 25.005)
        assert em.in_flight == 0
    finally:
        em.close()
    assert em.captures == 3001  # k = 0..3000 inclusive
    assert em.dropped / em.captures == pytest.approx(0.3, abs=4 * math.sqrt(0.3 * 0.7 / em.captures))
    assert em.datagrams_sent == em.captures - em.dropped == truth.calls
    assert rx.counters.datagrams_read == em.datagrams_sent
    assert rx.counters.accepted == em.datagrams_sent
    # the receiver sees the lost frames as a lower rate
    assert rx.rate_hz == pytest.approx(120.0 * 0.7, rel=0.25)


def test_pause_loses_tracking_until_the_given_time(rx):
    """GIVEN pause(until 0.5 s) at t = 0.2 s THEN no capture between 0.2 and 0.5 s is sent, the receiver's
    pose ages, and sending resumes afterwards."""
    truth = Truth()
    em = MocapEmitter(("127.0.0.1", rx.port), np.random.default_rng(0))
    em.open()
    try:
        run_lockstep(em, rx, truth, 0.2)
        last_before = rx.latest.sender_t_s
        em.pause(0.5)
        run_lockstep(em, rx, truth, 0.49)
        # only the pose already in flight at the pause (captured at 0.2 s) arrived
        assert rx.latest.sender_t_s == pytest.approx(24 / 120, abs=1e-6)
        assert last_before == pytest.approx(23 / 120, abs=1e-6)
        assert rx.age_s(0.49) > 0.25
        assert em.paused == math.floor(0.49 * 120) - math.floor(0.2 * 120)
        run_lockstep(em, rx, truth, 0.6)
        assert rx.latest.sender_t_s >= 0.5
    finally:
        em.close()


def test_set_axes_fault_makes_a_ned_receiver_see_the_wrong_pose(rx):
    """GIVEN a bridge switched to y-up at run time while the receiver expects NED THEN the received pose no
    longer matches the truth (height appears sideways); a y-up receiver would decode it correctly."""
    truth = Truth(v=(0.0, 0.0, 0.0))
    yup_rx = MocapReceiver(0, axes="yup")
    yup_rx.open()
    em = MocapEmitter(
        ("127.0.0.1", rx.port), np.random.default_rng(0), position_noise_m=0.0, attitude_noise_rad=0.0
    )
    em.open()
    try:
        run_lockstep(em, rx, truth, 0.1)
        assert rx.latest.position_m == pytest.approx(truth.position(0.0), abs=1e-5)
        em.set_axes("yup")
        assert em.axes.name == "yup"
        run_lockstep(em, rx, truth, 0.2)
        assert rx.latest.position_m != pytest.approx(truth.position(0.0), abs=0.1)
        # the same datagram decoded with the right convention is the truth again
        p_m, q_m = mf.from_stack("yup", truth.position(0.0), truth.q)
        assert mf.to_stack("yup", p_m, q_m)[0] == pytest.approx(truth.position(0.0))
        frame = mf.encode_att_pos_mocap(mf.make_mav(250), 10**7, p_m, q_m)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            s.sendto(frame, ("127.0.0.1", yup_rx.port))
            with selectors.DefaultSelector() as sel:
                sel.register(yup_rx.fileno(), selectors.EVENT_READ)
                wait_read(yup_rx, 1, 0.0, sel)
        assert yup_rx.latest.position_m == pytest.approx(truth.position(0.0), abs=1e-5)
    finally:
        em.close()
        yup_rx.close()


def test_source_address_is_what_the_allowlist_sees(rx):
    """GIVEN an emitter bound to 127.0.0.2 and a receiver allowing only 127.0.0.1 THEN every datagram is
    read but dropped as foreign."""
    em = MocapEmitter(("127.0.0.1", rx.port), np.random.default_rng(0), source_address="127.0.0.2")
    em.open()
    try:
        run_lockstep(em, rx, Truth(), 0.05)
    finally:
        em.close()
    assert rx.counters.foreign_source == em.datagrams_sent > 0
    assert rx.counters.accepted == 0
