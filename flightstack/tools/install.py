"""`flightstack install` / `flightstack uninstall`: put the service on a Raspberry Pi (or into a staging root).

install(prefix, user, create_user, dry_run):
- the service user (`useradd --system`, member of group `i2c`), only when prefix is `/` (a staging prefix
  such as an image root has its own /etc/passwd: skipped with a note);
- the unit to <prefix>/etc/systemd/system/flightstack.service, with the absolute paths of this installation's
  `flightstack` script and Python written into ExecStart=/ExecStopPost= (a venv is not on systemd's PATH);
- <prefix>/etc/flightstack/quad.yaml from the packaged default, never overwriting a file the user edited: the
  new default then goes beside it as quad.yaml.new;
- <prefix>/var/lib/flightstack (the StateDirectory: tuned parameters).
uninstall(prefix, dry_run): stops/disables the service (prefix `/`) and removes the unit; keeps the
configuration, the state and the user.

Both return the list of actions (dry-run: what they would do) and touch nothing else.
"""

from __future__ import annotations

import grp
import os
import pwd
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

UNIT_NAME = "flightstack.service"
DEFAULT_USER = "flightstack"
I2C_GROUP = "i2c"
CONFIG_NAME = "quad.yaml"


def installed_config_text(default_text: str) -> str:
    """The packaged default as installed: ground-station parameter sets persist in the StateDirectory."""
    return default_text.replace("params_overlay: params.yaml", "params_overlay: /var/lib/flightstack/params.yaml")
STATE_DIR = Path("var/lib/flightstack")
CONFIG_DIR = Path("etc/flightstack")
UNIT_DIR = Path("etc/systemd/system")
WANTS_LINK = Path("etc/systemd/system/multi-user.target.wants") / UNIT_NAME
TEMPLATE_FLIGHTSTACK = "/usr/bin/env flightstack "
TEMPLATE_PYTHON = "/usr/bin/env python3 "

Runner = Callable[[list[str]], tuple[int, str]]


class InstallError(RuntimeError):
    pass


def _run(cmd: list[str]) -> tuple[int, str]:
    p = subprocess.run(cmd, check=False, capture_output=True, text=True)
    return p.returncode, (p.stdout + p.stderr).strip()


def default_unit_path() -> Path:
    """systemd/flightstack.service of a source checkout, else a copy packaged as flightstack/data/."""
    here = Path(__file__).resolve().parents[1]  # the flightstack package
    for candidate in (here.parent / "systemd" / UNIT_NAME, here / "data" / UNIT_NAME):
        if candidate.exists():
            return candidate
    raise InstallError(f"no {UNIT_NAME} found beside the package (systemd/ or flightstack/data/)")


def installed_executables() -> tuple[str | None, str]:
    """(the `flightstack` console script of this installation or None, this Python interpreter).
    sys.executable is not resolved: a venv's python is a symlink and only works through the venv path."""
    bindir = Path(sys.executable).parent
    script = bindir / "flightstack"
    if script.exists():
        return str(script), sys.executable
    found = shutil.which("flightstack")
    return found, sys.executable


def render_unit(template: str, user: str, flightstack_exe: str | None, python_exe: str | None) -> str:
    """The unit text for this installation: absolute executables and the chosen user."""
    out = []
    for line in template.splitlines():
        if line.startswith("ExecStart=") and flightstack_exe:
            line = line.replace(TEMPLATE_FLIGHTSTACK, flightstack_exe + " ", 1)
        elif line.startswith("ExecStopPost=") and python_exe:
            line = line.replace(TEMPLATE_PYTHON, python_exe + " ", 1)
        elif line.startswith("User="):
            line = f"User={user}"
        elif line.startswith("Group="):
            line = f"Group={user}"
        out.append(line)
    return "\n".join(out) + "\n"


def _is_root_prefix(prefix: Path) -> bool:
    return Path(prefix).resolve() == Path("/")


def _user_exists(user: str) -> bool:
    try:
        pwd.getpwnam(user)
    except KeyError:
        return False
    return True


def _group_members(group: str) -> list[str] | None:
    try:
        return list(grp.getgrnam(group).gr_mem)
    except KeyError:
        return None


def _ensure_user(user: str, dry_run: bool, run: Runner, actions: list[str]) -> None:
    would = "would run" if dry_run else "ran"

    def do(cmd: list[str]) -> None:
        actions.append(f"{would}: {' '.join(cmd)}")
        if not dry_run:
            rc, out = run(cmd)
            if rc != 0:
                raise InstallError(f"{' '.join(cmd)} failed ({rc}): {out}")

    members = _group_members(I2C_GROUP)
    if members is None:
        # Raspberry Pi OS has the group and a udev rule giving it /dev/i2c-*; elsewhere both are needed.
        do(["groupadd", "--system", I2C_GROUP])
        actions.append(f'note: group {I2C_GROUP} was missing; make /dev/i2c-* belong to it with a udev rule: '
                       f'KERNEL=="i2c-[0-9]*", GROUP="{I2C_GROUP}", MODE="0660"')
        members = []
    if not _user_exists(user):
        do(["useradd", "--system", "--user-group", "--groups", I2C_GROUP, "--home-dir", "/" + str(STATE_DIR),
            "--no-create-home", "--shell", "/usr/sbin/nologin", user])
    elif user not in members and not _primary_group_is(user, I2C_GROUP):
        do(["usermod", "--append", "--groups", I2C_GROUP, user])
    else:
        actions.append(f"user {user} exists and is in group {I2C_GROUP}")


def _primary_group_is(user: str, group: str) -> bool:
    try:
        return grp.getgrgid(pwd.getpwnam(user).pw_gid).gr_name == group
    except KeyError:
        return False


def _write_if_changed(path: Path, text: str, dry_run: bool, actions: list[str], what: str) -> None:
    if path.exists() and path.read_text(encoding="utf-8") == text:
        actions.append(f"{what} up to date: {path}")
        return
    verb = "would write" if dry_run else ("replaced" if path.exists() else "wrote")
    actions.append(f"{verb} {what}: {path}")
    if not dry_run:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)  # atomic: never a half-written unit or config


def install(prefix: Path, user: str = DEFAULT_USER, create_user: bool = True, dry_run: bool = False, *,
            run: Runner = _run, flightstack_exe: str | None = None, python_exe: str | None = None) -> list[str]:
    """Install the service under `prefix` ('/' on the Pi). Returns the actions taken (or, dry-run, planned).

    user: the service user. create_user: create it (and add it to group i2c) when prefix is '/'.
    run: runs a command, returns (exit code, output) (tests inject it). flightstack_exe / python_exe: the
    executables written into the unit (default: this installation's). Raises InstallError.
    """
    prefix = Path(prefix)
    actions: list[str] = []
    root = _is_root_prefix(prefix)
    if root and not dry_run and os.geteuid() != 0:
        raise InstallError("installing into / needs root: run it with sudo (or use --dry-run / --prefix DIR)")
    from flightstack.config import default_config_path

    unit_src = default_unit_path()
    config_src = default_config_path()
    if root:
        fs_exe, py_exe = installed_executables()
    else:  # this machine's venv does not exist on the target: `/usr/bin/env ...` unless told the target's paths
        fs_exe = py_exe = None
    fs_exe = flightstack_exe or fs_exe
    py_exe = python_exe or py_exe

    if not create_user:
        actions.append(f"user: not created (--no-create-user); the unit runs as {user}")
    elif not root:
        actions.append(f"user: skipped (prefix {prefix} is not /): create '{user}' in group {I2C_GROUP} on the "
                       "target system (useradd --system --user-group --groups i2c ...)")
    else:
        _ensure_user(user, dry_run, run, actions)

    unit_text = render_unit(unit_src.read_text(encoding="utf-8"), user, fs_exe, py_exe)
    if fs_exe is None and not root:
        actions.append("note: staged for another root: ExecStart= runs /usr/bin/env flightstack (install the "
                       "package system-wide on the target, or pass --flightstack-exe/--python-exe with its paths)")
    elif fs_exe is None:
        actions.append("note: no `flightstack` script found for this interpreter: ExecStart= keeps /usr/bin/env "
                       "flightstack, which systemd finds only in /usr/local/bin, /usr/bin or /bin")
    _write_if_changed(prefix / UNIT_DIR / UNIT_NAME, unit_text, dry_run, actions, "unit")

    config_dst = prefix / CONFIG_DIR / CONFIG_NAME
    # Under ProtectSystem=strict /etc is read-only for the daemon: parameters tuned from a ground station are
    # kept in the StateDirectory (the unit loads them with --optional-config).
    default_text = installed_config_text(config_src.read_text(encoding="utf-8"))
    if not config_dst.exists():
        _write_if_changed(config_dst, default_text, dry_run, actions, "configuration")
    elif config_dst.read_text(encoding="utf-8") == default_text:
        actions.append(f"configuration up to date: {config_dst}")
    else:
        new = config_dst.with_name(CONFIG_NAME + ".new")
        actions.append(f"kept your edited {config_dst}; the new default goes beside it (compare: diff {config_dst} "
                       f"{new})")
        _write_if_changed(new, default_text, dry_run, actions, "new default configuration")

    state = prefix / STATE_DIR
    if state.is_dir():
        actions.append(f"state directory exists: {state}")
    else:
        actions.append(f"{'would create' if dry_run else 'created'} state directory: {state}")
        if not dry_run:
            state.mkdir(parents=True, mode=0o750)
    if root and not dry_run and _user_exists(user):
        pw = pwd.getpwnam(user)
        os.chown(state, pw.pw_uid, pw.pw_gid)  # systemd's StateDirectory= would do it too, at first start
    return actions


def next_steps(prefix: Path = Path("/")) -> list[str]:
    """What the operator does after `install` (printed by the command)."""
    cfg = "/" + str(CONFIG_DIR / CONFIG_NAME)
    steps = [
        ("Enable I2C at 400 kHz: add `dtparam=i2c_arm=on,i2c_arm_baudrate=400000` to /boot/firmware/config.txt "
         "(/boot/config.txt before bookworm); on a Pi 3 also fix the core clock (core_freq=250 with "
         "core_freq_min=250, or enable_uart=1), else 400 kHz becomes 250 kHz; reboot, then check "
         "`xxd -ps /sys/class/i2c-adapter/i2c-1/of_node/clock-frequency` (00061a80 = 400000)"),
        f"Edit {cfg} for your vehicle; check it: flightstack check-config {cfg}",
        f"With the service stopped: flightstack selftest --config {cfg}",
        f"Props off: flightstack esc-calibrate --config {cfg}",
        "systemctl daemon-reload",
        "systemctl enable --now flightstack",
        "journalctl -u flightstack -f",
    ]
    if not _is_root_prefix(prefix):
        steps.insert(0, f"Files were staged under {prefix}: copy them to the target's / (or boot the image)")
    return steps


def uninstall(prefix: Path, dry_run: bool = False, *, run: Runner = _run) -> list[str]:
    """Stop and remove the unit under `prefix`; keep the configuration, the state and the user."""
    prefix = Path(prefix)
    actions: list[str] = []
    root = _is_root_prefix(prefix)
    if root and not dry_run and os.geteuid() != 0:
        raise InstallError("uninstalling from / needs root: run it with sudo (or use --dry-run / --prefix DIR)")
    if root:
        cmd = ["systemctl", "disable", "--now", UNIT_NAME]
        if dry_run:
            actions.append(f"would run: {' '.join(cmd)}")
        elif shutil.which("systemctl") is None:
            actions.append("systemctl not found: stop the service yourself")
        else:
            rc, out = run(cmd)
            actions.append(f"ran: {' '.join(cmd)}" + ("" if rc == 0 else f" (exit {rc}: {out})"))
    link = prefix / WANTS_LINK
    if link.is_symlink() or link.exists():
        actions.append(f"{'would remove' if dry_run else 'removed'} {link}")
        if not dry_run:
            link.unlink()
    unit = prefix / UNIT_DIR / UNIT_NAME
    if unit.exists():
        actions.append(f"{'would remove' if dry_run else 'removed'} unit {unit}")
        if not dry_run:
            unit.unlink()
    else:
        actions.append(f"no unit at {unit}")
    actions.append(f"kept configuration {prefix / CONFIG_DIR} and state {prefix / STATE_DIR}"
                   + (" and the service user (userdel flightstack removes it)" if root else ""))
    if root:
        actions.append("next: systemctl daemon-reload")
    return actions
