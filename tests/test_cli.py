"""The command line: every subcommand is listed, and the gain tools print what the paper says."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import yaml

from flightstack.tools.cli import main
from flightstack.config import load_config

ROOT = Path(__file__).resolve().parents[1]
QUAD = str(ROOT / "config" / "quad.yaml")


def test_help_lists_every_subcommand():
    out = subprocess.run([sys.executable, "-m", "flightstack", "--help"], capture_output=True, text=True,
                         check=True).stdout
    for name in ("check-config", "gains", "bench", "sitl", "run"):
        assert name in out


def test_reach_time_prints_the_papers_bound_for_table2_attitude_gains(capsys):
    # (15) with Table 2 attitude gains and a 30 deg roll error: 1.35 s (the paper rounds to 1.3 s)
    assert main(["gains", "reach-time", "--config", QUAD, "--loop", "attitude", "--axis", "roll",
                 "--error-deg", "30"]) == 0
    assert "1.35 s" in capsys.readouterr().out
    assert main(["gains", "reach-time", "--config", QUAD, "--loop", "attitude", "--axis", "roll",
                 "--error-deg", "30", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert round(data["reach_time_s"], 2) == 1.35


def test_reach_time_grows_with_the_error(capsys):
    times = []
    for err in ("10", "30", "60"):
        main(["gains", "reach-time", "--config", QUAD, "--loop", "attitude", "--axis", "pitch", "--error-deg", err,
              "--json"])
        times.append(json.loads(capsys.readouterr().out)["reach_time_s"])
    assert times[0] < times[1] < times[2]


def test_from_pid_prints_an_overlay_that_check_config_accepts(tmp_path, capsys):
    assert main(["gains", "from-pid", "--kp1", "3", "--kp2", "9.5", "--ki", "3.7", "--kd", "0.1",
                 "--alpha", "1", "--beta", "0.9"]) == 0
    text = capsys.readouterr().out
    overlay = tmp_path / "ft.yaml"
    overlay.write_text(text)
    doc = yaml.safe_load(text)
    roll = doc["control"]["attitude"]["ftsmc"]["roll"]
    # (25): K_P1 = a, K_P2 = d, K_I = c, K_D = K_D
    assert (roll["kp1"], roll["kp2"], roll["ki"], roll["kd"], roll["beta"]) == (3.0, 9.5, 3.7, 0.1, 0.9)
    cfg = load_config([QUAD, str(overlay)])
    assert cfg.control.attitude.ftsmc.yaw.kp2 == 9.5


def test_optional_config_applies_only_when_present(tmp_path, capsys):
    over = tmp_path / "params.yaml"
    args = ["gains", "reach-time", "--config", QUAD, "--optional-config", str(over), "--loop", "attitude",
            "--axis", "roll", "--error-deg", "30", "--json"]
    assert main(args) == 0  # missing: ignored
    base = json.loads(capsys.readouterr().out)["reach_time_s"]
    over.write_text("control:\n  attitude:\n    ftsmc:\n      roll: {kp2: 20.0}\n")
    assert main(args) == 0  # present: a stronger reaching gain shortens the bound (15)
    assert json.loads(capsys.readouterr().out)["reach_time_s"] < base


def test_run_without_i2c_hardware_says_what_to_do(capsys):
    if Path("/dev/i2c-1").exists():
        import pytest

        pytest.skip("this machine has an I2C bus")
    assert main(["run", "--config", QUAD]) == 1
    assert "i2c" in capsys.readouterr().err.lower()


def test_a_reader_that_goes_away_is_no_traceback():
    """GIVEN `flightstack check-config ... | head -0` (stdout closed before the command writes) THEN exit 141 as a
    shell reports for SIGPIPE, and nothing but that on stderr (it was a BrokenPipeError traceback)."""
    proc = subprocess.Popen([sys.executable, "-m", "flightstack", "check-config", QUAD], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    proc.stdout.close()  # before the interpreter has even started: every write of the command fails
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=30) == 141 and "Traceback" not in err, err
