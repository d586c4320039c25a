"""The mocap receiver's time base over real UDP: a timestamp walk by an allowlisted sender cannot lock the genuine
stream out, and a bridge restart with a new time base (1 h earlier or later) is re-synchronised within the stated
bound (resync_after_s + one pose period). Arrival times are given explicitly (the stack clock passed to drain)."""

from __future__ import annotations

import selectors
import socket
import time

import pytest

from flightstack.io import mocap_format as mf
from flightstack.io.mocap import MocapReceiver

RATE_HZ = 120.0
LATENCY_S = 0.004
RESYNC_S = 0.1  # MocapReceiver's default resync_after_s
BOUND_S = RESYNC_S + 1.0 / RATE_HZ + 1e-6  # the outage the docstring states (at 120 Hz)
GENUINE_X = 1.0
FORGED_X = 9.0


@pytest.fixture
def rx():
    r = MocapReceiver(0)
    r.open()
    yield r
    r.close()


@pytest.fixture
def tx():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # the same allowlisted address as the genuine bridge
    yield s
    s.close()


def send_and_drain(rx: MocapReceiver, sock: socket.socket, datagrams: list[bytes], now_s: float) -> None:
    """Send the datagrams, then poll the receiver's fd until it has read all of them (2 s budget, loopback)."""
    expected = rx.counters.datagrams_read + len(datagrams)
    for d in datagrams:
        sock.sendto(d, ("127.0.0.1", rx.port))
    with selectors.DefaultSelector() as sel:
        sel.register(rx.fileno(), selectors.EVENT_READ)
        deadline = time.monotonic() + 2.0
        while rx.counters.datagrams_read < expected:
            assert time.monotonic() < deadline, "datagrams were not delivered on loopback"
            if sel.select(timeout=0.05):
                rx.drain(now_s)


class Stream:
    """A bridge at RATE_HZ: pose k is captured at k / rate on the arrival clock and stamped base_s + k / rate."""

    def __init__(self, base_s: float, x: float = GENUINE_X, sysid: int = 250):
        self.base_s, self.x = base_s, x
        self.mav = mf.make_mav(sysid)

    def datagram(self, k: int, t_sender_s: float | None = None) -> bytes:
        t = self.base_s + k / RATE_HZ if t_sender_s is None else t_sender_s
        p_ned, q_ned = mf.from_stack("ned", (self.x, 0.5 * k / RATE_HZ, 1.0), (1.0, 0.0, 0.0, 0.0))
        return mf.encode_att_pos_mocap(self.mav, round(t * 1e6), p_ned, q_ned)


def arrival(k: int) -> float:
    return k / RATE_HZ + LATENCY_S


def genuine_accepts(rx: MocapReceiver, stream: Stream, tx: socket.socket, ks: range,
                    times: list[float]) -> None:
    """Send the genuine poses ks; record the arrival time of each one that became `latest`."""
    for k in ks:
        before = rx.counters.accepted
        send_and_drain(rx, tx, [stream.datagram(k)], now_s=arrival(k))
        if rx.counters.accepted > before and rx.latest.position_m[0] == GENUINE_X:
            times.append(arrival(k))


def max_gap(times: list[float]) -> float:
    return max(b - a for a, b in zip(times, times[1:]))


@pytest.mark.parametrize("burst", [True, False], ids=["burst", "one-per-pose"])
def test_a_timestamp_walk_cannot_lock_the_genuine_stream_out(rx, tx, burst):
    # GIVEN the genuine bridge streaming at 120 Hz WHEN an allowlisted sender sends 20 poses, each 0.9 s ahead of
    # the last (under the 1 s jump guard), all at once or one beside each genuine pose
    genuine = Stream(base_s=1000.0)
    forged = Stream(base_s=0.0, x=FORGED_X)
    times: list[float] = []
    genuine_accepts(rx, genuine, tx, range(0, 60), times)
    t_forged = genuine.base_s + 59 / RATE_HZ
    last_forged_arrival = 0.0
    for i in range(20):
        t_forged += 0.9
        k = 60 + (0 if burst else i)
        send_and_drain(rx, tx, [forged.datagram(0, t_sender_s=t_forged)], now_s=arrival(k))
        last_forged_arrival = arrival(k)
        if not burst:
            genuine_accepts(rx, genuine, tx, range(k, k + 1), times)
    # THEN the genuine stream is accepted again within the bound after the attack's last pose ...
    n_before = len(times)
    k0 = 61 if burst else 80
    genuine_accepts(rx, genuine, tx, range(k0, k0 + 240), times)
    first_back = times[n_before]
    assert first_back - last_forged_arrival <= BOUND_S
    assert rx.counters.time_base_resyncs == 1
    # ... and from then on every genuine pose is accepted (no "time going backwards" lock-out)
    assert len(times) - n_before >= 240 - round(BOUND_S * RATE_HZ)
    assert rx.latest.position_m[0] == GENUINE_X and rx.latest.sender_t_s == pytest.approx(
        genuine.base_s + (k0 + 239) / RATE_HZ)


@pytest.mark.parametrize("jump_s", [-3600.0, 3600.0], ids=["1h-earlier", "1h-later"])
def test_a_bridge_restart_with_a_new_time_base_is_resynchronised_within_the_bound(rx, tx, jump_s):
    # GIVEN a genuine stream on a time base of 2 h WHEN the bridge restarts on a time base 1 h earlier / later and
    # keeps streaming at 120 Hz
    old = Stream(base_s=7200.0)
    new = Stream(base_s=7200.0 + jump_s)
    times: list[float] = []
    genuine_accepts(rx, old, tx, range(0, 120), times)
    genuine_accepts(rx, new, tx, range(120, 360), times)
    # THEN the longest gap between accepted poses (the outage the position loop sees) is within the bound
    assert max_gap(times) <= BOUND_S
    assert rx.counters.time_base_resyncs == 1
    assert rx.latest.sender_t_s == pytest.approx(new.base_s + 359 / RATE_HZ)
    # the velocity filter restarted on the new time base: no spike from differencing across the two bases
    assert max(abs(v) for v in rx.velocity_mps) < 1.0
    assert rx.velocity_valid


def test_a_consistent_foreign_time_base_cannot_take_over_while_the_genuine_stream_flows(rx, tx):
    # GIVEN the genuine stream WHEN an allowlisted sender streams poses of its own on a time base 10 s ahead,
    # interleaved with the genuine ones for 2 s THEN none is accepted and no re-synchronisation happens
    genuine = Stream(base_s=500.0)
    forged = Stream(base_s=510.0, x=FORGED_X)
    times: list[float] = []
    genuine_accepts(rx, genuine, tx, range(0, 30), times)
    for k in range(30, 270):
        send_and_drain(rx, tx, [forged.datagram(k)], now_s=arrival(k))
        assert rx.latest.position_m[0] == GENUINE_X
        genuine_accepts(rx, genuine, tx, range(k, k + 1), times)
    assert rx.counters.time_base_resyncs == 0 and rx.counters.time_jump == 240
    assert len(times) == 270


def test_a_far_future_pose_while_the_stream_flows_is_dropped_as_a_time_jump(rx, tx):
    # a single pose 1 h ahead changes nothing: dropped, counted, the next genuine pose is accepted
    genuine = Stream(base_s=100.0)
    times: list[float] = []
    genuine_accepts(rx, genuine, tx, range(0, 10), times)
    send_and_drain(rx, tx, [genuine.datagram(0, t_sender_s=3700.0)], now_s=arrival(10))
    genuine_accepts(rx, genuine, tx, range(10, 20), times)
    assert rx.counters.time_jump == 1 and len(times) == 20 and rx.counters.time_base_resyncs == 0


def test_a_stream_that_resumes_after_a_long_pause_on_its_own_time_base_is_accepted_at_once(rx, tx):
    # tracking lost for 3 s, then the same bridge resumes: its sender time advanced as much as the arrival clock
    genuine = Stream(base_s=100.0)
    times: list[float] = []
    genuine_accepts(rx, genuine, tx, range(0, 10), times)
    genuine_accepts(rx, genuine, tx, range(370, 380), times)
    assert len(times) == 20 and rx.counters.time_base_resyncs == 0 and rx.counters.time_jump == 0


@pytest.mark.parametrize("base_s", [0.0, 7200.0], ids=["restart-from-0", "restart-2h-ahead"])
def test_a_lockstep_flight_rides_through_a_mocap_bridge_restart_mid_hover(base_s):
    # GIVEN the hover mission WHEN the emulated bridge restarts mid-hover (6 s after the loops start, at 1 m) and
    # stamps its poses on a new time base (from 0: ~8 s backwards; or from 2 h: forwards)
    from pathlib import Path

    from flightstack.config import load_config
    from flightstack.setpoints.missions import builtin_mission
    from sim.world.faults import parse_fault
    from sim.sitl import Sitl

    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "quad.yaml")
    sitl = Sitl(cfg, builtin_mission("hover"), seed=1, faults=[parse_fault(f"mocap-restart@6::{base_s:g}")])
    stack = sitl.stack
    ages: list[float] = []

    def pose_age(task) -> None:
        if task is stack.loop_tasks[1] and stack.armed:
            ages.append(stack.now_s() - stack.mocap.latest.t_s)

    sitl.hooks.append(pose_age)
    s = sitl.run(timeout_s=90.0)
    # THEN the mission completes with no failsafe at all (no MOCAP_LOST, not even a MOCAP_GAP), the receiver
    # switched time base once, and the oldest pose the position loop flew on is within the stated bound
    assert s["ok"] and s["failsafes"] == [], s
    assert s["mocap"]["time_base_resyncs"] == 1
    assert max(ages) <= BOUND_S + cfg.sim.mocap.latency_s + 1.0 / cfg.loops.position_hz
    assert s["tracking_error"]["hold"]["max_m"] < 0.1
