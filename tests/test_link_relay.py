"""The SITL's UDP relay between the vehicle's link and the ground station: forwards both ways over real sockets,
drops while blocked, serves at most max_per_service datagrams per direction and call, and a call with nothing
waiting forwards nothing (it polls instead of failing receives)."""

from __future__ import annotations

import socket
import time

from sim.world.link_relay import UdpRelay


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def _serve_until(relay: UdpRelay, n: int) -> None:
    deadline = time.monotonic() + 2.0
    while relay.forwarded + relay.dropped < n and time.monotonic() < deadline:
        relay.service()


def test_relay_forwards_both_ways_bounded_and_drops_while_blocked() -> None:
    gcs, vehicle = _udp(), _udp()
    relay = UdpRelay(gcs.getsockname())
    try:
        relay.service()  # nothing waiting: nothing forwarded, nothing raised
        assert (relay.forwarded, relay.dropped) == (0, 0)
        vehicle.sendto(b"hb", ("127.0.0.1", relay.port))
        _serve_until(relay, 1)
        data, back = gcs.recvfrom(100)
        assert data == b"hb"
        gcs.sendto(b"cmd", back)  # the ground station answers the relay's side
        _serve_until(relay, 2)
        assert vehicle.recvfrom(100)[0] == b"cmd"
        # bounded: at most max_per_service per call and direction
        relay.max_per_service = 3
        for i in range(5):
            vehicle.sendto(bytes([i]), ("127.0.0.1", relay.port))
        time.sleep(0.05)
        relay.service()
        assert relay.forwarded == 2 + 3
        relay.service()
        assert relay.forwarded == 2 + 5
        # blocked: both directions dropped, counted
        relay.blocked = True
        vehicle.sendto(b"x", ("127.0.0.1", relay.port))
        gcs.sendto(b"y", back)
        _serve_until(relay, 9)
        assert relay.dropped == 2 and relay.forwarded == 7
    finally:
        relay.close()
        gcs.close()
        vehicle.close()
