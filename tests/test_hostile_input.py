"""Hostile input at the mocap port during a lockstep flight: the flight completes, the counters show what was
dropped, the loops keep time. Bounded count and time, loopback only."""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from flightstack.io.mocap_format import encode_att_pos_mocap, make_mav
from sim.world.faults import FaultInjector
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]


class Hostile(FaultInjector):
    """After every tick of the stack, send a few bad datagrams to its mocap port (at most `budget`)."""

    def __init__(self, port: int, seed: int, per_tick: int = 3, budget: int = 12000):
        super().__init__([])
        self.port, self.per_tick, self.budget = port, per_tick, budget
        self.rng = np.random.default_rng(seed)
        self.local = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.foreign.bind(("127.0.0.2", 0))
        self.mav = make_mav(250)
        self.sent = 0
        self.pending = [None]  # keep step() called

    def datagram(self, t_s: float) -> tuple[socket.socket, bytes]:
        kind = int(self.rng.integers(0, 7))
        good = encode_att_pos_mocap(self.mav, int(t_s * 1e6), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0, 0.0))
        if kind == 0:
            return self.local, self.rng.bytes(int(self.rng.integers(1, 300)))  # garbage
        if kind == 1:
            return self.local, good[: int(self.rng.integers(1, len(good) - 1))]  # truncated
        if kind == 2:
            return self.local, good[:20] + bytes([good[20] ^ 0xFF]) + good[21:]  # bad CRC
        if kind == 3:
            bad = float(self.rng.choice([math.nan, math.inf, -math.inf]))
            return self.local, encode_att_pos_mocap(self.mav, int(t_s * 1e6), (bad, 0.0, 0.0), (1, 0, 0, 0))
        if kind == 4:  # valid CRC, absurd values: far away, or (once poses flow) a timestamp far in the future
            if self.rng.random() < 0.5 or self.sent < 2000:
                return self.local, encode_att_pos_mocap(self.mav, int(t_s * 1e6), (1e30, 0, 0), (1, 0, 0, 0))
            return self.local, encode_att_pos_mocap(self.mav, int((t_s + 3600) * 1e6), (0, 0, -1), (1, 0, 0, 0))
        if kind == 5:
            return self.local, self.rng.bytes(60000)  # oversized
        return self.foreign, good  # a well-formed pose from a source not in the allowlist

    def step(self, world, t0_s: float) -> None:
        for _ in range(self.per_tick):
            if self.sent >= self.budget:
                return
            sock, data = self.datagram(world.t_ns * 1e-9)
            sock.sendto(data, ("127.0.0.1", self.port))
            self.sent += 1

    def close(self) -> None:
        self.local.close()
        self.foreign.close()


def test_hostile_mocap_traffic_leaves_the_flight_intact():
    cfg = load_config(ROOT / "config" / "quad.yaml")
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))  # a free port for the stack's mocap receiver
    port = probe.getsockname()[1]
    probe.close()
    sitl = Sitl(cfg, builtin_mission("hover"), seed=3, mocap_port=port)
    hostile = Hostile(port, seed=5)
    sitl.faults = hostile
    try:
        s = sitl.run(timeout_s=90.0)
    finally:
        hostile.close()
    assert hostile.sent > 5000
    assert s["ok"], s
    assert s["tracking_error"]["hold"]["mean_m"] < 0.05
    c = s["mocap"]
    # every hostile datagram was counted somewhere (the parser counts bad bytes, so garbage counts are larger)
    assert c["datagrams_read"] >= hostile.sent + sitl.world.emitter.datagrams_sent - 10
    assert c["oversized"] > 0 and c["garbage"] > 0 and c["truncated"] > 0
    assert c["foreign_source"] > 0 and c["non_finite"] > 0 and c["bad_crc"] > 0 and c["time_jump"] > 0
    assert c["out_of_range"] > 0
    # the genuine stream kept flowing: nearly every emitted pose accepted
    assert c["accepted"] >= 0.95 * sitl.world.emitter.datagrams_sent
    loops = s["loops"]
    assert loops["attitude"]["overruns"] == 0 and loops["position"]["overruns"] == 0
    assert loops["attitude"]["ticks"] / loops["position"]["ticks"] == pytest.approx(200 / 120, rel=0.01)
