"""Hostile MAVLink at the vehicle's link during a lockstep flight: random, truncated and oversized datagrams, bad
CRCs, unknown ids, and well-formed frames with absurd fields (NaN, inf, huge values, a wrong target system, a
system id that may not command). The flight completes, nothing is changed by them, the counters show the drops,
the loops keep time. Bounded count, loopback only."""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from flightstack.config import load_config
from flightstack.mavlink.endpoint import attach_endpoint
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]


class HostileGcs:
    """Listens where the vehicle sends (its udpout link) and answers with junk after every tick."""

    def __init__(self, seed: int, per_tick: int = 2, budget: int = 8000):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.vehicle = None
        self.rng = np.random.default_rng(seed)
        self.per_tick, self.budget, self.sent = per_tick, budget, 0
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.stranger = M.MAVLink(None, srcSystem=66, srcComponent=1)

    def frame(self) -> bytes:
        r, mav = self.rng, self.mav
        kind = int(r.integers(0, 9))
        nan, inf = math.nan, math.inf
        if kind == 0:
            return r.bytes(int(r.integers(1, 400)))
        if kind == 1:
            return r.bytes(5000)  # oversized
        good = mav.param_set_encode(1, 1, b"ATT_R_KP1", float(r.choice([nan, inf, -inf, 1e30, -5.0])),
                                    M.MAV_PARAM_TYPE_REAL32).pack(mav)
        if kind == 2:
            return good  # valid CRC, absurd value: refused by the loader's rules
        if kind == 3:
            return good[: int(r.integers(1, len(good) - 1))]
        if kind == 4:
            return good[:12] + bytes([good[12] ^ 0x5A]) + good[13:]  # bad CRC
        if kind == 5:
            return mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, nan, nan, nan, inf, -inf, 1e38,
                                           nan).pack(mav)
        if kind == 6:
            return mav.command_long_encode(99, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                           0).pack(mav)  # another vehicle
        if kind == 7:
            st = self.stranger
            return st.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0,
                                          0).pack(st)  # a system id that may not command (force-disarm!)
        buf = bytearray(good)
        buf[7:10] = (12345).to_bytes(3, "little")  # an id nobody knows (CRC then fails or id unknown)
        return bytes(buf)

    def hook(self, task) -> None:
        while True:
            try:
                _, addr = self.sock.recvfrom(4096)
                self.vehicle = addr
            except BlockingIOError:
                break
        if self.vehicle is None:
            return
        for _ in range(self.per_tick):
            if self.sent >= self.budget:
                return
            self.sock.sendto(self.frame(), self.vehicle)
            self.sent += 1


def test_hostile_mavlink_during_a_lockstep_flight(tmp_path):
    cfg = load_config(ROOT / "config" / "quad.yaml")
    sitl = Sitl(cfg, builtin_mission("hover"), seed=2)
    gcs = HostileGcs(seed=9)
    endpoint = attach_endpoint(sitl.stack, cfg, links=[f"udpout:127.0.0.1:{gcs.port}"],
                               overlay_path=tmp_path / "params.yaml")
    sitl.hooks.append(endpoint.on_tick)
    sitl.hooks.append(gcs.hook)
    try:
        s = sitl.run(timeout_s=90.0)
    finally:
        endpoint.close()
        gcs.sock.close()
    assert gcs.sent > 4000
    assert s["ok"], s  # flew the whole mission, not disarmed in the air by the stranger's force-disarm
    assert sitl.stack.control.attitude_ctrl.axes[0].gains.kp1 == 6.0  # no absurd PARAM_SET got through
    assert not (tmp_path / "params.yaml").exists()
    c = endpoint.counters
    assert c.bad_crc > 0 and c.garbage > 0 and c.truncated > 0 and c.oversize > 0
    assert c.denied_sender > 0 and c.not_for_us > 0
    loops = s["loops"]
    assert loops["attitude"]["overruns"] == 0 and loops["position"]["overruns"] == 0
    assert loops["attitude"]["ticks"] / loops["position"]["ticks"] == pytest.approx(200 / 120, rel=0.01)
