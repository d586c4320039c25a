"""MAVLink durability: what the vehicle confirmed survives a SIGKILL, signed frames cannot be replayed across a
restart, and a flood from a system id that may not command does not cost the real ground station its link.

Every vehicle here is real: `flightstack sitl --mission gcs` in a child process (killed with SIGKILL, like
systemd's final kill of the whole control group), or the endpoint on a real-time SITL in a thread, with a pymavlink
ground station over loopback UDP on ephemeral ports. Every wait has a deadline.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

import flightstack.mavlink  # noqa: F401  (sets MAVLINK20 before pymavlink.mavutil is used)
from flightstack.mavlink.sitl_glue import GcsClient

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


# ------------------------------------------------------------------------- PARAM_VALUE only once on disk


def _vehicle_process(d: Path, gcs_port: int) -> subprocess.Popen:
    """`flightstack sitl --mission gcs` with its overlay in `d` (params_overlay is relative to the first config
    file), in its own session so that the whole group (the parameter worker too) can be killed at once."""
    fast = d / "fast.yaml"
    fast.write_text("imu:\n  calibration_samples: 20\n")  # the start-up gyro calibration is not under test here
    cmd = [sys.executable, "-m", "flightstack.cli", "sitl", "--mission", "gcs", "--config", str(d / "quad.yaml"),
           "--config", str(fast), "--mavlink", f"udpout:127.0.0.1:{gcs_port}", "--mocap-port", "0", "--quiet"]
    return subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT)] + sys.path)})


def _kill_during_a_set_loop(d: Path, rng: random.Random) -> tuple[float, float | None]:
    """Stream PARAM_SETs of ATT_R_KP1 = 6.001, 6.002, ... every few ms without waiting (a client's set loop),
    collect the PARAM_VALUEs, and SIGKILL the vehicle's process group right after a PARAM_VALUE arrives, at a
    random moment. Returns (the highest value the vehicle confirmed, the value in the overlay on disk after)."""
    shutil.copy(QUAD, d / "quad.yaml")
    gcs = GcsClient()
    proc = _vehicle_process(d, gcs.port)
    sent: set[float] = set()
    confirmed = None
    try:
        gcs.wait_type("HEARTBEAT", timeout_s=30.0)
        assert gcs.param_set("ATT_R_KP1", 6.0).param_value == 6.0  # the pipeline is up
        t_kill = time.monotonic() + rng.uniform(0.2, 0.5)
        next_send, k = 0.0, 0
        while True:
            now = time.monotonic()
            assert now < t_kill + 5.0, "no PARAM_VALUE after the kill moment"
            if now >= next_send:
                k += 1
                value = round(6.0 + 0.001 * k, 3)
                gcs.mav.param_set_send(1, 1, b"ATT_R_KP1", value, 9)
                sent.add(value)
                next_send = now + 0.003
            m = gcs.conn.recv_match(type="PARAM_VALUE", blocking=False)
            if m is None or m.param_id != "ATT_R_KP1":
                continue
            v = round(m.param_value, 3)
            if v in sent:
                confirmed = v if confirmed is None else max(confirmed, v)
                if now >= t_kill:
                    break  # kill right after a confirmation: the moment a save still in flight would be lost
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10.0)
        proc.stderr.close()
        gcs.close()
    assert confirmed is not None
    overlay = d / "params.yaml"
    on_disk = yaml.safe_load(overlay.read_text())["control"]["attitude"]["roll"]["kp1"] if overlay.exists() else None
    return confirmed, on_disk


def _check_kills(tmp_path: Path, runs: int, seed: int) -> None:
    rng = random.Random(seed)
    for i in range(runs):
        d = tmp_path / f"run{i}"
        d.mkdir()
        confirmed, on_disk = _kill_during_a_set_loop(d, rng)
        # on disk: the last confirmed value, or the one set after it (its save may have finished before the kill)
        assert on_disk is not None and on_disk >= confirmed, f"run {i}: confirmed {confirmed}, on disk {on_disk}"


def test_every_confirmed_parameter_is_on_disk_after_sigkill(tmp_path):
    """GIVEN a ground station streaming sets of a gain WHEN the vehicle's process group is SIGKILLed right after
    a PARAM_VALUE, at a random moment THEN the overlay on disk holds the highest confirmed value or a later one,
    in every run (before the fix the confirmation went out before the save, and such kills lost it)."""
    _check_kills(tmp_path, runs=2, seed=11)


@pytest.mark.slow
def test_every_confirmed_parameter_is_on_disk_after_sigkill_many_runs(tmp_path):
    _check_kills(tmp_path, runs=30, seed=12)
