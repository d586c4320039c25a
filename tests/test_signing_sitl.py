"""With a signing key configured, the SITL mocap bridge signs its poses and the stack flies on them, while an
unsigned pose from the same (allowlisted) address is refused and counted."""

from __future__ import annotations

import socket
from pathlib import Path

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from flightstack.mavlink.signing import generate_key
from flightstack.io.mocap_format import encode_att_pos_mocap, make_mav
from sim.world.faults import FaultInjector
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]


class Forger(FaultInjector):
    """Sends an unsigned, well-formed pose 2 m off after every 10th tick."""

    def __init__(self, port: int):
        super().__init__([])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.mav = make_mav(250)
        self.port, self.n, self.sent = port, 0, 0
        self.pending = [None]

    def step(self, world, t0_s: float) -> None:
        self.n += 1
        if self.n % 10 == 0:
            frame = encode_att_pos_mocap(self.mav, int(world.t_ns * 1e-3) + 1, (2.0, 0.0, -1.0), (1.0, 0, 0, 0))
            self.sock.sendto(frame, ("127.0.0.1", self.port))
            self.sent += 1


def test_signed_mocap_flies_and_forged_unsigned_poses_are_refused(tmp_path):
    key = tmp_path / "key.hex"
    generate_key(key)
    over = tmp_path / "signing.yaml"
    over.write_text(f"mavlink: {{signing_key_file: {key}}}\n")
    cfg = load_config([ROOT / "config" / "quad.yaml", over])
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    sitl = Sitl(cfg, builtin_mission("hover"), mocap_port=port)
    forger = Forger(port)
    sitl.faults = forger
    s = sitl.run(timeout_s=60.0)
    forger.sock.close()
    assert s["ok"], s
    assert forger.sent > 100
    # every forged pose the stack read was refused as unsigned; the forger's step runs after the world's, so its
    # last pose can be sent after the stack's last read (it then reaches nobody): all of them, or all but that one
    assert forger.sent - 1 <= s["mocap"]["unsigned"] <= forger.sent
    assert s["mocap"]["accepted"] == sitl.world.emitter.datagrams_sent  # and none of them was accepted
    assert s["tracking_error"]["hold"]["mean_m"] < 0.05
