"""Every exit path of `flightstack sitl` prints its summary and exits with the documented code (README, "The SITL
summary and exit codes"), for the scripted missions and a QGroundControl plan, in lockstep (deterministic): the end
of the mission (0), a failsafe landing (3), --duration (0, a flying vehicle landed first). The signal paths and the
`gcs` mission's paths are tests/test_sitl_cli_exit.py (gcs: SIGINT, SIGTERM, --duration) and
tests/test_daemon_sitl.py (a signal in flight); the pilot's landing of a scripted mission is
tests/test_pilot_authority_sitl.py (0)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "tests" / "data" / "qgc_square.plan"


def _sitl(tmp_path: Path, mission: str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flightstack", "sitl", "--lockstep", "--config",
                           str(ROOT / "config" / "quad.yaml"), "--mission", mission, "--mocap-port", "0", "--quiet",
                           *extra], capture_output=True, text=True, timeout=180, cwd=tmp_path)


@pytest.mark.parametrize("mission", ["hover", pytest.param(str(PLAN), marks=pytest.mark.slow)], ids=["hover", "plan"])
@pytest.mark.parametrize("path, extra, code, verdict, reason", [
    ("end", (), 0, "OK", "mission finished"),
    ("failsafe", ("--fault", "mocap-loss@5"), 3, "LANDED BY FAILSAFE", "failsafe"),
    ("duration", ("--duration", "4"), 0, "STOPPED (--duration)", "--duration"),
])
def test_each_exit_path_prints_its_summary_and_code(tmp_path, mission, path, extra, code, verdict, reason):
    out = _sitl(tmp_path, mission, *extra)
    assert out.returncode == code, (out.stdout, out.stderr)
    assert "Traceback" not in out.stderr
    first = out.stdout.splitlines()[0]
    assert f"): {verdict} after" in first, out.stdout
    assert f"({reason}" in out.stdout
    outputs = out.stdout.split("motor outputs at exit [")[1].split("]")[0]
    assert all(abs(float(v) - 1000.0) < 1.0 for v in outputs.split(","))  # disarmed pulses on every exit
