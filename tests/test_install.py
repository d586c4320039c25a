"""`flightstack install` / `uninstall` into temporary prefixes, and the CLI registration of the deploy commands."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest

from flightstack.config import default_config_path
from flightstack.tools.deploy_cli import cmd_install, cmd_uninstall, register
from flightstack.tools.install import UNIT_NAME, install, next_steps, uninstall, installed_config_text

FS_EXE = "/opt/flightstack/venv/bin/flightstack"
PY_EXE = "/opt/flightstack/venv/bin/python"


def no_commands(cmd: list[str]) -> tuple[int, str]:
    raise AssertionError(f"a staging install must not run commands: {cmd}")


def paths(prefix: Path) -> tuple[Path, Path, Path]:
    return (prefix / "etc/systemd/system" / UNIT_NAME, prefix / "etc/flightstack/quad.yaml",
            prefix / "var/lib/flightstack")


def do_install(prefix: Path, **kw) -> list[str]:
    return install(prefix, "flightstack", True, False, run=no_commands, flightstack_exe=FS_EXE, python_exe=PY_EXE,
                   **kw)


def test_fresh_install_writes_unit_config_and_state(tmp_path):
    actions = do_install(tmp_path)
    unit, config, state = paths(tmp_path)
    assert config.read_text() == installed_config_text(default_config_path().read_text())
    assert state.is_dir()
    text = unit.read_text()
    # the installation's absolute executables replace /usr/bin/env (a venv is not on systemd's PATH)
    assert f"ExecStart={FS_EXE} run --config /etc/flightstack/quad.yaml" in text
    assert f"ExecStopPost={PY_EXE} -m flightstack.tools.safe_stop" in text
    assert "/usr/bin/env" not in text and "User=flightstack" in text
    # a staging prefix has its own /etc/passwd: no useradd here, and it says so
    assert any(a.startswith("user: skipped") for a in actions)


def test_second_install_keeps_the_users_edit_and_writes_new_beside_it(tmp_path):
    do_install(tmp_path)
    _, config, _ = paths(tmp_path)
    edited = config.read_text().replace("mass_kg: 1.2", "mass_kg: 1.35")
    config.write_text(edited)
    actions = do_install(tmp_path)
    assert config.read_text() == edited  # never overwritten
    new = config.with_name("quad.yaml.new")
    assert new.read_text() == installed_config_text(default_config_path().read_text())
    assert any("kept your edited" in a and "quad.yaml.new" in a for a in actions)
    # a third run: nothing left to do for the configuration
    again = do_install(tmp_path)
    assert any(a.startswith("new default configuration up to date") for a in again)
    assert any(a.startswith("unit up to date") for a in again)


def test_unedited_config_is_left_alone(tmp_path):
    do_install(tmp_path)
    actions = do_install(tmp_path)
    assert any(a.startswith("configuration up to date") for a in actions)
    assert not (tmp_path / "etc/flightstack/quad.yaml.new").exists()


def test_other_user_goes_into_the_unit(tmp_path):
    install(tmp_path, "pilot", False, False, run=no_commands, flightstack_exe=FS_EXE, python_exe=PY_EXE)
    text = paths(tmp_path)[0].read_text()
    assert "User=pilot\n" in text and "Group=pilot\n" in text


def test_dry_run_creates_nothing(tmp_path):
    actions = install(tmp_path, "flightstack", True, True, run=no_commands)
    assert list(tmp_path.iterdir()) == []
    assert any(a.startswith("would write unit") for a in actions)
    assert any(a.startswith("would create state directory") for a in actions)


def test_dry_run_into_root_plans_the_user_and_touches_nothing():
    unit = Path("/etc/systemd/system") / UNIT_NAME
    existed = unit.exists()
    actions = install(Path("/"), "flightstack-test-nobody", True, True, run=no_commands)
    assert any("useradd --system" in a and "--groups i2c" in a and a.startswith("would run") for a in actions)
    assert unit.exists() == existed


def test_uninstall_removes_the_unit_keeps_config_and_state(tmp_path):
    do_install(tmp_path)
    unit, config, state = paths(tmp_path)
    wants = tmp_path / "etc/systemd/system/multi-user.target.wants" / UNIT_NAME
    wants.parent.mkdir(parents=True)
    wants.symlink_to(unit)  # what `systemctl enable` leaves
    actions = uninstall(tmp_path, run=no_commands)
    assert not unit.exists() and not wants.is_symlink()
    assert config.exists() and state.is_dir()
    assert any("kept configuration" in a for a in actions)


def test_next_steps_name_the_i2c_clock_and_systemctl():
    text = "\n".join(next_steps(Path("/")))
    for needle in ("i2c_arm_baudrate=400000", "systemctl daemon-reload", "systemctl enable --now flightstack",
                   "journalctl -u flightstack -f"):
        assert needle in text


def test_cli_handlers(tmp_path, capsys):
    args = argparse.Namespace(prefix=str(tmp_path), user="flightstack", no_create_user=False, dry_run=False)
    assert cmd_install(args) == 0
    out = capsys.readouterr().out
    assert "next steps:" in out and "systemctl enable --now flightstack" in out
    assert paths(tmp_path)[0].exists()
    assert cmd_uninstall(argparse.Namespace(prefix=str(tmp_path), dry_run=False)) == 0
    assert not paths(tmp_path)[0].exists()


def test_register_adds_the_deploy_subcommands():
    parser = argparse.ArgumentParser(prog="flightstack")
    sub = parser.add_subparsers(dest="command")
    register(sub)
    a = parser.parse_args(["install", "--prefix", "/tmp/x", "--dry-run"])
    assert a.func is cmd_install and a.prefix == "/tmp/x" and a.dry_run and a.user == "flightstack"
    a = parser.parse_args(["selftest", "--config", "q.yaml", "--seconds", "0.3"])
    assert a.seconds == 0.3 and a.config == ["q.yaml"] and a.fifo_priority == 80
    a = parser.parse_args(["esc-calibrate", "--dry-run", "--yes-props-off"])
    assert a.dry_run and a.yes_props_off and a.config is None
    assert parser.parse_args(["uninstall"]).prefix == "/"


def test_register_fits_the_real_parser():
    from flightstack.tools.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if "install" in sub.choices:
        pytest.skip("deploy_cli.register is already wired into build_parser()")
    register(sub)  # no name clash with the existing subcommands
    assert parser.parse_args(["selftest"]).func.__name__ == "cmd_selftest"


def test_staged_root_gets_an_execstart_valid_on_the_target_with_logging_on(tmp_path):
    # Staging an image on a laptop: this machine's venv path would not exist on the Pi. Without the target's
    # paths the unit keeps /usr/bin/env (a system-wide install on the target), and logs into the LogsDirectory.
    actions = install(tmp_path, "flightstack", False, False, run=no_commands)
    text = paths(tmp_path)[0].read_text()
    exec_start = next(line for line in text.splitlines() if line.startswith("ExecStart="))
    assert exec_start.startswith("ExecStart=/usr/bin/env flightstack run ")
    assert sys.executable not in text and str(Path(sys.executable).parent) not in text
    assert exec_start.endswith("--log /var/log/flightstack")
    assert any("staged for another root" in a for a in actions)
    # the target's own paths, when given, are written as they are
    install(tmp_path, "flightstack", False, False, run=no_commands, flightstack_exe="/opt/fs/bin/flightstack",
            python_exe="/opt/fs/bin/python3")
    text = paths(tmp_path)[0].read_text()
    assert "ExecStart=/opt/fs/bin/flightstack run " in text and "ExecStopPost=/opt/fs/bin/python3 -m" in text
