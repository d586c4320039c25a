"""The parameter worker process (flightstack/mavlink/worker.py) and the .tlog writer, without a vehicle."""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import BrokenExecutor
from pathlib import Path

import pytest

from flightstack.config import Config, config_to_dict, load_config
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.params import save_overlay, validate_data
from flightstack.mavlink.tlog import TlogWriter
from flightstack.mavlink.worker import ProcessWorker, WorkerError

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


@pytest.fixture(scope="module")
def worker():
    w = ProcessWorker()
    w.start()
    yield w
    w.shutdown()


def test_worker_validates_and_refuses_like_the_loader(worker):
    """GIVEN the quad's data WHEN validated in the worker process THEN it returns an equal Config; with beta = 1.5
    it returns the loader's problem naming the key (the same as in-process)."""
    data = config_to_dict(load_config(QUAD))
    ok = worker.submit(validate_data, data, ()).result(timeout=30)
    assert isinstance(ok, Config) and ok == load_config(QUAD)
    data["control"]["attitude"]["ftsmc"]["roll"]["beta"] = 1.5
    bad = worker.submit(validate_data, data, ()).result(timeout=30)
    assert bad == validate_data(data) and any("control.attitude.ftsmc.roll.beta" in p for p in bad)


def test_worker_writes_the_overlay_and_reports_errors(worker, tmp_path):
    target = tmp_path / "params.yaml"
    worker.submit(save_overlay, target, {"estimator": {"kp": 1.5}}).result(timeout=30)
    assert load_config([QUAD, target]).estimator.kp == 1.5
    with pytest.raises(WorkerError, match="FileNotFoundError|No such file"):
        worker.submit(save_overlay, tmp_path / "missing" / "p.yaml", {}).result(timeout=30)


def test_a_dead_worker_fails_futures_instead_of_hanging():
    """GIVEN the worker process killed THEN the next job fails with BrokenExecutor (the endpoint then falls back)."""
    w = ProcessWorker()
    w.start()
    try:
        w._proc.kill()
        w._proc.wait()
        with pytest.raises(BrokenExecutor):
            w.submit(validate_data, {}, ()).result(timeout=30)
        with pytest.raises(BrokenExecutor):
            w.submit(validate_data, {}, ()).result(timeout=30)
    finally:
        w.shutdown()


def test_tlog_records_are_timestamped_raw_frames_that_mavlogdump_reads(tmp_path):
    """GIVEN frames written with timestamps 1.5e15 µs and 1.5e15 + 1000 µs THEN the file is exactly
    8-byte big-endian stamp + frame per record, and pymavlink's mavlogdump.py prints both messages."""
    mav = M.MAVLink(None, 1, 1)
    frames = [mav.heartbeat_encode(2, 0, 1, 0, 3).pack(mav), mav.statustext_encode(6, b"hello tlog").pack(mav)]
    path = tmp_path / "t.tlog"
    log = TlogWriter(path)
    log.open()
    for i, f in enumerate(frames):
        log.write(f, t_us=1_500_000_000_000_000 + 1000 * i)
    log.close()
    data = path.read_bytes()
    assert data[:8] == (1_500_000_000_000_000).to_bytes(8, "big") and data[8:8 + len(frames[0])] == frames[0]
    assert len(data) == 16 + sum(len(f) for f in frames)
    out = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", str(path)], capture_output=True,
                         text=True, timeout=60, check=False, env={**os.environ, "MAVLINK20": "1"})
    assert out.returncode == 0, out.stderr
    assert "HEARTBEAT" in out.stdout and "hello tlog" in out.stdout


def test_the_worker_process_starts_without_pymavlink():
    """The worker's operations (params, signing) import no pymavlink: flightstack.mavlink loads it at the first use
    of `mavlink` / `mavutil`, and the child pays none of its import; the package's environment is set regardless."""
    root = str(Path(__file__).resolve().parents[1])
    code = ("import os, sys; import flightstack.mavlink.worker as w; w._ops(); "
            "assert os.environ['MAVLINK20'] == '1', 'MAVLINK20'; "
            "print(sorted(m for m in sys.modules if m.startswith('pymavlink')))")
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": root}, cwd=root,
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    assert M.WIRE_PROTOCOL_VERSION == "2.0"  # the vehicle's side: MAVLink 2 framing, as before
