"""MocapReceiver over real UDP on loopback (ephemeral ports, no socket mocks, no sleeps)."""

from __future__ import annotations

import math
import os
import selectors
import socket
import time

import pytest

from flightstack.io import mocap_format as mf
from flightstack.io.mocap import MocapReceiver
from flightstack.rotation import euler_to_quat, quat_to_euler

POLL_TIMEOUT_S = 2.0  # real-time budget for loopback delivery; a failure here is loud, not a hang


@pytest.fixture
def rx():
    r = MocapReceiver(0)
    r.open()
    yield r
    r.close()


@pytest.fixture
def tx():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s
    s.close()


def send_and_drain(rx: MocapReceiver, sock: socket.socket, datagrams, now_s: float = 10.0) -> None:
    """Send the datagrams, then poll the receiver's fd until it has read all of them."""
    target = ("127.0.0.1", rx.port)
    expected = rx.counters.datagrams_read + len(datagrams)
    for d in datagrams:
        sock.sendto(d, target)
    with selectors.DefaultSelector() as sel:
        sel.register(rx.fileno(), selectors.EVENT_READ)
        deadline = time.monotonic() + POLL_TIMEOUT_S
        while rx.counters.datagrams_read < expected:
            assert time.monotonic() < deadline, "datagrams were not delivered on loopback"
            if sel.select(timeout=0.05):
                rx.drain(now_s)
    assert rx.counters.datagrams_read == expected


def apm(t_us, p=(1.0, 2.0, 3.0), q=(1.0, 0.0, 0.0, 0.0), sysid=1, mav=None):
    return mf.encode_att_pos_mocap(mav or mf.make_mav(sysid), t_us, p, q)


def test_constructor_does_not_touch_the_network_and_port_zero_reports_the_bound_port():
    """GIVEN two receivers on the same fixed port THEN constructing them is harmless (no socket yet);
    GIVEN port 0 WHEN opened THEN `port` is the ephemeral port actually bound."""
    a, b = MocapReceiver(45999), MocapReceiver(45999)
    with pytest.raises(RuntimeError):
        a.fileno()
    assert a.port == b.port == 45999
    r = MocapReceiver(0)
    r.open()
    try:
        assert r.port != 0
        assert os.get_blocking(r.fileno()) is False  # O_NONBLOCK: drain never blocks the loop
    finally:
        r.close()


def test_accepts_att_pos_mocap_in_the_stack_frame(rx, tx):
    """GIVEN a NED ATT_POS_MOCAP (the spec's frame) THEN latest is in NWU/FLU: y, z and yaw flip sign;
    t_s is the arrival time and sender_t_s the MAVLink timestamp."""
    q_ned = euler_to_quat(0.0, 0.0, 0.5)
    send_and_drain(rx, tx, [apm(2_500_000, (1.0, 2.0, 3.0), q_ned)], now_s=7.25)
    pose = rx.latest
    assert pose is not None
    assert pose.position_m == (1.0, -2.0, -3.0)
    assert quat_to_euler(pose.q_wxyz) == pytest.approx((0.0, 0.0, -0.5), abs=1e-6)
    assert pose.t_s == 7.25
    assert pose.sender_t_s == pytest.approx(2.5)
    assert rx.counters.accepted == 1


def test_accepts_vision_position_estimate(rx, tx):
    """GIVEN a VISION_POSITION_ESTIMATE (NED, Euler) THEN it is accepted and converted like ATT_POS_MOCAP."""
    frame = mf.encode_vision_position_estimate(
        mf.make_mav(1), 1000, (0.5, 0.5, -1.0), euler_to_quat(0.1, 0.2, 0.3)
    )
    send_and_drain(rx, tx, [frame])
    assert rx.latest.position_m == (0.5, -0.5, 1.0)
    assert quat_to_euler(rx.latest.q_wxyz) == pytest.approx((0.1, -0.2, -0.3), abs=1e-6)


def test_yup_receiver_converts_motive_axes(tx):
    """GIVEN a receiver configured for Motive's y-up axes THEN a pose 1 m up (Motive +y) is NWU +z."""
    r = MocapReceiver(0, axes="yup")
    r.open()
    try:
        send_and_drain(r, tx, [apm(1, (0.0, 1.0, 0.0))])
        assert r.latest.position_m == pytest.approx((0.0, 0.0, 1.0))
    finally:
        r.close()


def test_keeps_the_newest_pose(rx, tx):
    """GIVEN three poses in one burst THEN latest is the last one and seq counts accepted poses."""
    mav = mf.make_mav(1)
    send_and_drain(rx, tx, [apm(t, (float(t), 0.0, 0.0), mav=mav) for t in (100, 200, 300)])
    assert rx.latest.position_m[0] == 300.0
    assert rx.latest.seq == 3


def test_foreign_source_is_dropped(rx):
    """GIVEN a sender bound to 127.0.0.2 and an allowlist of 127.0.0.1 only THEN the pose is dropped,
    counted as foreign_source, and still counted as read (the lockstep clock counts every datagram)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.2", 0))
    try:
        send_and_drain(rx, s, [apm(1)])
    finally:
        s.close()
    assert rx.latest is None
    assert rx.counters.foreign_source == 1 and rx.counters.accepted == 0
    assert rx.counters.datagrams_read == 1


def test_random_garbage_is_dropped_and_counted(rx, tx):
    """GIVEN datagrams of random bytes THEN nothing is accepted and each is accounted for by some reject
    counter (junk, or a junk 'frame' that fails length/CRC/id checks)."""
    import numpy as np

    rng = np.random.default_rng(3)
    junk = [bytes(rng.integers(0, 256, size=int(n), dtype=np.uint8)) for n in rng.integers(1, 300, size=20)]
    send_and_drain(rx, tx, junk)
    c = rx.counters
    assert c.accepted == 0 and rx.latest is None
    assert c.datagrams_read == 20
    assert c.garbage + c.bad_crc + c.truncated + c.unknown_msg + c.malformed >= 20
    # a clean garbage datagram (no MAVLink start byte at all) is classified as garbage exactly
    before = c.garbage
    send_and_drain(rx, tx, [bytes(range(0x20, 0x80))])
    assert c.garbage == before + 1


def test_corrupted_crc_is_dropped(rx, tx):
    """GIVEN a frame with one payload byte changed in transit THEN bad_crc = 1 and no pose."""
    frame = bytearray(apm(1))
    frame[14] ^= 0x40
    send_and_drain(rx, tx, [bytes(frame)])
    assert rx.counters.bad_crc == 1 and rx.latest is None


def test_truncated_frame_is_dropped_and_the_next_is_accepted(rx, tx):
    """GIVEN a truncated datagram followed by a valid one THEN truncated = 1 and the valid one is accepted."""
    send_and_drain(rx, tx, [apm(1)[:30], apm(2)])
    assert rx.counters.truncated == 1
    assert rx.counters.accepted == 1 and rx.latest.sender_t_s == pytest.approx(2e-6)
    assert rx.counters.bad_crc == 0


@pytest.mark.parametrize(
    "p, q, counter",
    [
        ((math.nan, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), "non_finite"),
        ((0.0, 0.0, math.inf), (1.0, 0.0, 0.0, 0.0), "non_finite"),
        ((0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 0.0), "non_finite"),
        ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0, 0.0), "bad_quaternion"),
        ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), "bad_quaternion"),
    ],
)
def test_non_finite_and_non_unit_poses_are_dropped(rx, tx, p, q, counter):
    """GIVEN a pose with NaN/inf or a quaternion far from unit norm THEN it is dropped and counted."""
    send_and_drain(rx, tx, [apm(1, p, q)])
    assert getattr(rx.counters, counter) == 1
    assert rx.latest is None and rx.counters.accepted == 0


def test_slightly_non_unit_quaternion_is_accepted_and_normalised(rx, tx):
    """GIVEN |q| = 1.004 (float32 rounding in a bridge) THEN accepted and normalised to unit norm."""
    send_and_drain(rx, tx, [apm(1, q=(1.004, 0.0, 0.0, 0.0))])
    assert rx.latest.q_wxyz == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-12)


def test_non_finite_vision_angle_is_dropped(rx, tx):
    """GIVEN a VISION_POSITION_ESTIMATE with NaN yaw THEN non_finite = 1."""
    mav = mf.make_mav(1)
    frame = bytes(
        mav.vision_position_estimate_encode(5, 0.0, 0.0, 0.0, 0.0, 0.0, math.nan, [0.0] * 21, 0).pack(mav)
    )
    send_and_drain(rx, tx, [frame])
    assert rx.counters.non_finite == 1 and rx.latest is None


def test_time_going_backwards_or_repeating_is_dropped(rx, tx):
    """GIVEN sender times 2000, 1000 (backwards), 2000 (repeat), 3000 THEN the middle two are dropped and
    latest is the 3000 pose."""
    frames = [
        apm(2000, (2.0, 0.0, 0.0)),
        apm(1000, (1.0, 0.0, 0.0)),
        apm(2000, (9.0, 0.0, 0.0)),
        apm(3000, (3.0, 0.0, 0.0)),
    ]
    send_and_drain(rx, tx, frames)
    assert rx.counters.time_backwards == 2
    assert rx.counters.accepted == 2
    assert rx.latest.position_m[0] == 3.0


def test_reset_accepts_a_restarted_time_base(rx, tx):
    """GIVEN a bridge restart (timestamps start again near 0) WHEN reset() THEN the new stream is accepted."""
    send_and_drain(rx, tx, [apm(5_000_000)])
    send_and_drain(rx, tx, [apm(1000)])
    assert rx.counters.time_backwards == 1
    rx.reset()
    assert rx.latest is None
    send_and_drain(rx, tx, [apm(2000)])
    assert rx.latest is not None and rx.latest.sender_t_s == pytest.approx(0.002)


def test_source_system_filter(tx):
    """GIVEN source_system=250 THEN a pose from system 1 is dropped as wrong_system, one from 250 accepted."""
    r = MocapReceiver(0, source_system=250)
    r.open()
    try:
        send_and_drain(r, tx, [apm(1, sysid=1), apm(2, sysid=250)])
        assert r.counters.wrong_system == 1 and r.counters.accepted == 1
    finally:
        r.close()


def test_drain_reads_at_most_max_datagrams_per_call(tx):
    """GIVEN 10 queued datagrams and max_datagrams_per_drain=4 THEN no drain reads more than 4 and all 10
    are read over several calls."""
    r = MocapReceiver(0, max_datagrams_per_drain=4)
    r.open()
    try:
        mav = mf.make_mav(1)
        for t in range(1, 11):
            tx.sendto(apm(t, mav=mav), ("127.0.0.1", r.port))
        counts = []
        with selectors.DefaultSelector() as sel:
            sel.register(r.fileno(), selectors.EVENT_READ)
            deadline = time.monotonic() + POLL_TIMEOUT_S
            while r.counters.datagrams_read < 10:
                assert time.monotonic() < deadline
                if sel.select(timeout=0.05):
                    counts.append(r.drain(0.0))
        assert max(counts) <= 4
        assert sum(counts) == 10 and r.counters.accepted == 10
        assert r.drain(0.0) == 0  # nothing left: returns at once, does not block
    finally:
        r.close()


def _track(rx, tx, v, n, dt_s, t0_us=1_000_000, p0=(0.0, 0.0, 0.0), now_s=0.0):
    """Send a constant-velocity NWU track as NED poses, one datagram per pose; all drained at one
    arrival time so only the sender timestamps carry the timing."""
    mav = mf.make_mav(1)
    for k in range(n):
        t = k * dt_s
        p_nwu = (p0[0] + v[0] * t, p0[1] + v[1] * t, p0[2] + v[2] * t)
        p_ned, q_ned = mf.from_stack("ned", p_nwu, (1.0, 0.0, 0.0, 0.0))
        send_and_drain(rx, tx, [mf.encode_att_pos_mocap(mav, t0_us + round(t * 1e6), p_ned, q_ned)], now_s)


def test_velocity_of_a_constant_velocity_track_converges_using_sender_time(rx, tx):
    """GIVEN a track at v = (0.5, -0.3, 0.2) m/s NWU sampled every 1/120 s by the sender, all arriving at
    the same stack time THEN the velocity estimate converges to v (it uses sender timestamps), is filtered
    (not the raw difference after one sample), and becomes valid after ~5 time constants."""
    v = (0.5, -0.3, 0.2)
    _track(rx, tx, v, 2, 1 / 120)
    # after one difference a 20 Hz first-order filter has moved only part of the way (alpha ~ 0.51)
    assert 0.2 * v[0] < rx.velocity_mps[0] < 0.9 * v[0]
    assert not rx.velocity_valid
    _track(rx, tx, v, 30, 1 / 120, t0_us=1_000_000 + round(2 / 120 * 1e6), p0=tuple(2 / 120 * c for c in v))
    assert rx.velocity_mps == pytest.approx(v, abs=1e-3)
    assert rx.velocity_valid


def test_velocity_resets_after_a_gap(rx, tx):
    """GIVEN a 1 m/s track, then a 1 s sender gap (> 0.5 s) after which the body sits 5 m away THEN the
    filter restarts: no 5 m/s spike from differencing across the gap, and velocity_resets = 1."""
    _track(rx, tx, (1.0, 0.0, 0.0), 20, 0.01)
    assert rx.velocity_mps[0] == pytest.approx(1.0, abs=0.01)
    _track(rx, tx, (0.0, 0.0, 0.0), 1, 0.01, t0_us=1_000_000 + 190_000 + 1_000_000, p0=(5.0, 0.0, 0.0))
    assert rx.counters.velocity_resets == 1
    assert rx.velocity_mps == (0.0, 0.0, 0.0)
    assert not rx.velocity_valid


def test_age_and_rate(rx, tx):
    """GIVEN no pose THEN age is inf and rate 0; GIVEN poses every 10 ms (sender time) THEN rate ~100 Hz
    and age is measured from the arrival time of the latest; GIVEN every other pose lost THEN ~50 Hz."""
    assert rx.age_s(1.0) == math.inf and rx.rate_hz == 0.0
    mav = mf.make_mav(1)
    t_us = 0
    for _ in range(50):
        t_us += 10_000
        send_and_drain(rx, tx, [apm(t_us, mav=mav)], now_s=3.0)
    assert rx.rate_hz == pytest.approx(100.0, rel=1e-3)
    assert rx.age_s(3.25) == pytest.approx(0.25)
    for _ in range(100):
        t_us += 20_000
        send_and_drain(rx, tx, [apm(t_us, mav=mav)], now_s=4.0)
    assert rx.rate_hz == pytest.approx(50.0, rel=0.01)


def test_one_drain_call_under_a_flood_costs_well_under_an_attitude_period(tx):
    """GIVEN a socket full of NaN poses (a flood) THEN one drain call with the default cap reads a bounded batch and
    takes well under the 5 ms attitude period (best of 5, so a preempted call does not count): the clock checks
    its deadlines between calls, and the loops keep time. (A cap of 256 took ~8 ms here.)"""
    r = MocapReceiver(0)
    r.open()
    try:
        flood = apm(1, p=(math.nan, 0.0, 0.0))
        costs = []
        for _ in range(5):
            for _ in range(200):
                tx.sendto(flood, ("127.0.0.1", r.port))
            with selectors.DefaultSelector() as sel:
                sel.register(r.fileno(), selectors.EVENT_READ)
                assert sel.select(timeout=POLL_TIMEOUT_S)
            t0 = time.perf_counter()
            n = r.drain(0.0)
            costs.append(time.perf_counter() - t0)
            assert 0 < n <= 32
            while r.drain(0.0):  # empty it for the next round
                pass
        assert min(costs) < 2.5e-3, costs
    finally:
        r.close()


def test_one_drain_reads_every_queued_datagram_and_stops_when_the_queue_is_empty(tx):
    """GIVEN 6 datagrams queued on the socket (on loopback, Linux puts a datagram in the receive queue before
    sendto returns) THEN one drain reads all 6 (after each read the drain asks poll(0) whether another is queued,
    instead of ending on a failing read: it must not stop early), and the next drain reads none, without
    blocking."""
    r = MocapReceiver(0)
    r.open()
    try:
        mav = mf.make_mav(1)
        for t in range(1, 7):
            tx.sendto(apm(t, mav=mav), ("127.0.0.1", r.port))
        with selectors.DefaultSelector() as sel:
            sel.register(r.fileno(), selectors.EVENT_READ)
            assert sel.select(timeout=POLL_TIMEOUT_S)
        assert r.drain(1.0) == 6
        assert r.counters.accepted == 6 and r.latest is not None and r.latest.seq == 6
        assert r.drain(1.0) == 0
    finally:
        r.close()


def test_a_pose_is_immutable_and_keeps_its_fields(rx, tx):
    """GIVEN an accepted pose THEN its fields are the documented ones, and assigning one raises AttributeError
    (the estimator keeps a reference to the latest pose: nothing may change it under it)."""
    send_and_drain(rx, tx, [apm(5_000_000, p=(1.0, 2.0, 3.0))], now_s=2.5)
    pose = rx.latest
    assert (pose.t_s, pose.sender_t_s, pose.seq, pose.position_m) == (2.5, 5.0, 1, (1.0, -2.0, -3.0))
    with pytest.raises(AttributeError):
        pose.t_s = 0.0  # type: ignore[misc]
