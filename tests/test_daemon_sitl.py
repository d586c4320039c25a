"""The daemon's systemd protocol and signals, exercised on `flightstack sitl` in real time (as a subprocess):
READY=1 once the loops run, WATCHDOG=1 from the control loop at half WATCHDOG_USEC, pings stop while the loop
is stalled, and SIGTERM / SIGINT end the flight with the disarmed pulse on every motor (in the air: the summary
shows the fall)."""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def start(tmp_path: Path, *extra: str, env_extra: dict | None = None) -> subprocess.Popen:
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.Popen([sys.executable, "-m", "flightstack", "sitl", "--config", str(ROOT / "config" / "quad.yaml"),
                             "--mission", "hover", "--mocap-port", "0", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)


def test_ready_then_watchdog_pings_that_stop_during_a_stall(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    proc = start(tmp_path, "--duration", "6", "--fault", "loop-stall@3::1500",
                 env_extra={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"})
    got: list[tuple[float, str]] = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 40.0 and proc.poll() is None:
            r, _, _ = select.select([sock], [], [], 0.2)
            if r:
                for line in sock.recv(4096).decode().splitlines():
                    got.append((time.monotonic(), line))
    finally:
        proc.wait(timeout=30)
        sock.close()
    names = [m for _, m in got]
    assert "READY=1" in names
    pings = [t for t, m in got if m == "WATCHDOG=1"]
    assert len(pings) > 10
    gaps = [b - a for a, b in zip(pings, pings[1:])]
    # pings every 0.2 s (half of WATCHDOG_USEC) ...
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(0.2, abs=0.05)
    # ... except across the 1.5 s stall of the loop, where none arrives
    assert max(gaps) > 1.3
    assert names.index("READY=1") < names.index("WATCHDOG=1")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_in_flight_disarms_and_the_summary_shows_the_fall(tmp_path, sig):
    # A signal stops the flight code at once with the disarmed pulse on every motor, as `flightstack run` does
    # on the Pi; in the air that drops the vehicle, and the summary says so (the world runs on to the impact):
    # a crash, exit code 1. (On the ground the same signal exits 0: tests/test_sitl_cli_exit.py.)
    proc = start(tmp_path)
    t0 = time.monotonic()
    armed = False
    while time.monotonic() - t0 < 30.0 and not armed:
        line = proc.stderr.readline()
        armed = "armed" in line and "disarmed" not in line
    assert armed
    time.sleep(4.5)  # the take-off ramp (1 m at 0.5 m/s, 3 s with its acceleration ramps) is over: hovering at 1 m
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1, (out, err)
    assert "STOPPED (signal), CRASHED" in out and "disarmed in the air" in out and "Traceback" not in err
    outputs = out.split("motor outputs at exit [")[1].split("]")[0]
    # every motor at the disarmed 1000 µs (within one PCA9685 count, 0.6 µs at 407 Hz), seen on the chip
    assert [float(v) == pytest.approx(1000.0, abs=0.7) for v in outputs.split(",")] == [True] * 4
