"""`flightstack sitl --mission gcs` (real time, a subprocess) ends on SIGINT, SIGTERM and --duration with its
summary and exit code 0, no traceback, every motor at the disarmed pulse (it used to die on a missing
`phase_log` with exit 1 and no summary)."""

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


@pytest.fixture
def gcs_sink():
    """Where the vehicle's MAVLink telemetry goes: a silent ground station on an ephemeral port."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield f"udpout:127.0.0.1:{s.getsockname()[1]}"
    s.close()


def start_gcs(tmp_path: Path, link: str, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "flightstack", "sitl", "--config", str(ROOT / "config" / "quad.yaml"),
                             "--mission", "gcs", "--mocap-port", "0", "--mavlink", link, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)


def wait_for_loops(proc: subprocess.Popen, timeout_s: float = 30.0) -> str:
    """Until the stack says its loops run (an event line on stderr); bounded. Returns the stderr read so far."""
    fd = proc.stderr.fileno()
    seen = b""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s and b"loops running" not in seen:
        if select.select([fd], [], [], 0.2)[0]:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            seen += chunk
    if b"loops running" not in seen:
        proc.kill()
        raise AssertionError(f"the loops never started: {seen.decode()} {proc.communicate()}")
    return seen.decode()


def check_clean_exit(proc: subprocess.Popen, verdict: str) -> str:
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, (out, err)
    assert "Traceback" not in err and "Traceback" not in out, err
    assert f"mission gcs (seed 1): {verdict}" in out, out
    outputs = out.split("motor outputs at exit [")[1].split("]")[0]
    assert [float(v) == pytest.approx(1000.0, abs=0.7) for v in outputs.split(",")] == [True] * 4
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_a_ground_station_session_with_its_summary(tmp_path, gcs_sink, sig):
    proc = start_gcs(tmp_path, gcs_sink)
    wait_for_loops(proc)
    time.sleep(0.5)
    proc.send_signal(sig)
    out = check_clean_exit(proc, "STOPPED (signal)")
    assert "run ended at" in out and "(signal)" in out


def test_duration_ends_a_ground_station_session_with_its_summary(tmp_path, gcs_sink):
    proc = start_gcs(tmp_path, gcs_sink, "--duration", "1", "--json", str(tmp_path / "s.json"))
    out = check_clean_exit(proc, "STOPPED (--duration)")
    import json

    s = json.loads((tmp_path / "s.json").read_text())
    assert s["stop"]["reason"] == "--duration" and s["stopped_at_duration"] and not s["crashed"]
    assert s["phases"] and s["phases"][0][0] == "preflight"  # the session's phases, seen by the recorder
    assert "run ended at" in out
