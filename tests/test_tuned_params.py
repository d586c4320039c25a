"""No silent tuning (issue 15): every command that reads the configuration layers the same overlays and says which
tuned-parameter files it loaded and what each changed; a source checkout keeps its persisted parameters in the
user's state directory, never in the tree; --params FILE chooses the file, --no-params ignores it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from flightstack.config import load_layered, params_overlay_path
from flightstack.config.layers import SITL_PARAMS, source_tree

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"
TUNED = "control:\n  attitude:\n    ftsmc:\n      roll:\n        kp1: 6.946\n"


def _run(args: list[str], state: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, XDG_STATE_HOME=str(state))
    # Not from inside the state folder: its flightstack/ subfolder would shadow the package for `python -m`
    # (a namespace package wins over an editable install's import hook).
    cwd = state.parent / "cwd"
    cwd.mkdir(exist_ok=True)
    return subprocess.run([sys.executable, "-m", "flightstack", *args], capture_output=True, text=True, timeout=120,
                          env=env, cwd=cwd)


@pytest.fixture
def state(tmp_path: Path) -> Path:
    d = tmp_path / "state"
    (d / "flightstack").mkdir(parents=True)
    return d


def test_a_checkout_keeps_its_parameter_overlay_in_the_user_state_directory(state, monkeypatch):
    monkeypatch.setenv("XDG_STATE_HOME", str(state))
    assert source_tree() == ROOT
    path = params_overlay_path(load_layered([QUAD]))
    assert path == state / "flightstack" / SITL_PARAMS
    assert not path.resolve().is_relative_to(ROOT)  # a PARAM_SET in SITL never lands in the source tree


def test_a_config_outside_the_checkout_keeps_its_own_overlay(tmp_path, state, monkeypatch):
    monkeypatch.setenv("XDG_STATE_HOME", str(state))
    cfg_file = tmp_path / "vehicle" / "quad.yaml"
    cfg_file.parent.mkdir()
    cfg_file.write_text(QUAD.read_text())
    assert params_overlay_path(load_layered([cfg_file])) == cfg_file.parent / "params.yaml"


@pytest.mark.parametrize("cmd", [
    ["gains", "reach-time", "--loop", "attitude", "--axis", "roll", "--error-deg", "10"],
    ["check-config", str(QUAD)],
])
def test_every_command_says_which_tuned_parameters_it_loaded(state, cmd):
    (state / "flightstack" / SITL_PARAMS).write_text(TUNED)
    plain = _run(cmd + ["--no-params"], state)
    tuned = _run(cmd, state)
    assert plain.returncode == 0 and tuned.returncode == 0, (plain.stderr, tuned.stderr)
    line = f"loaded 1 tuned parameter from {state / 'flightstack' / SITL_PARAMS}: ATT_R_KP1 6.0 → 6.946"
    assert line in tuned.stdout + tuned.stderr
    assert "tuned parameter" not in plain.stdout + plain.stderr
    if cmd[0] == "gains":  # the bound moves with the gain: the overlay really was applied, and said
        assert plain.stdout != tuned.stdout


def test_params_file_chooses_the_overlay(tmp_path, state):
    mine = tmp_path / "mine.yaml"
    mine.write_text(TUNED.replace("6.946", "7.5"))
    out = _run(["check-config", str(QUAD), "--params", str(mine)], state)
    assert out.returncode == 0, out.stderr
    assert f"loaded 1 tuned parameter from {mine}: ATT_R_KP1 6.0 → 7.5" in out.stdout
    assert f"parameter overlay: {mine} (loaded)" in out.stdout


def test_a_params_file_with_a_key_mavlink_may_not_set_is_one_clear_error(tmp_path, state):
    bad = tmp_path / "bad.yaml"
    bad.write_text("output:\n  disarmed_pulse_us: 1050\n")
    out = _run(["gains", "reach-time", "--loop", "attitude", "--axis", "roll", "--error-deg", "10",
                "--params", str(bad)], state)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert str(bad) in out.stderr and "PWM_DISARM_US is read-only over MAVLink" in out.stderr
