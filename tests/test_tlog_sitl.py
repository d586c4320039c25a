"""The .tlog holds each message once, whatever the number of links (issue 15: every outgoing message was logged once
per link, with the same timestamps), and a lockstep run with --log writes one."""

from __future__ import annotations

import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[1]


def _sinks(n: int) -> tuple[list[socket.socket], list[str]]:
    socks, args = [], []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        args += ["--mavlink", f"udpout:127.0.0.1:{s.getsockname()[1]}"]
    return socks, args


def _records(path: Path) -> list:
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            return out
        out.append(m)


def test_a_lockstep_run_with_two_links_logs_each_message_once(tmp_path):
    socks, links = _sinks(2)
    try:
        out = subprocess.run([sys.executable, "-m", "flightstack", "sitl", "--lockstep", "--mission", "hover",
                              "--config", str(ROOT / "config" / "quad.yaml"), "--mocap-port", "0", "--quiet",
                              "--log", str(tmp_path / "log"), *links], capture_output=True, text=True, timeout=120,
                             cwd=tmp_path)
    finally:
        for s in socks:
            s.close()
    assert out.returncode == 0, out.stderr
    tlog = tmp_path / "log" / "mavlink.tlog"
    records = [m for m in _records(tlog) if m.get_srcSystem() == 1]
    beats = [m for m in records if m.get_type() == "HEARTBEAT"]
    sim_s = float(out.stdout.split(" after ")[1].split(" s simulated")[0])
    # 1 Hz from the loops' start (2.3 s): once per second, not once per link
    assert abs(len(beats) - (sim_s - 2.3)) <= 2, (len(beats), sim_s)
    dup = Counter((m.get_type(), bytes(m.get_payload()), m._timestamp) for m in records)
    assert max(dup.values()) == 1
    assert Counter(m.get_type() for m in records)["ATTITUDE"] > 10 * (sim_s - 3)  # telemetry logged at its rate
