"""Deployment subcommands of `flightstack`: install, uninstall, esc-calibrate, selftest.

`register(sub)` adds them to the parser's subparsers (flightstack/tools/cli.py `build_parser()` calls it). Each handler
takes the argparse Namespace (and, for esc-calibrate and selftest, the `Config` the command line loaded) and
returns the exit code. Hardware is opened only inside the handlers, lazily.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from flightstack.config import Config
from flightstack.tools.cli_common import EXIT_CONFIG, add_config_options

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_WARN = 3  # selftest: WARN (2 is the CLI's configuration error)


def _err(text: str) -> None:
    print(text, file=sys.stderr)


# ------------------------------------------------------------------------------------------- install / uninstall


def cmd_install(args: argparse.Namespace) -> int:
    from flightstack.tools.install import InstallError, install, next_steps

    if Path(args.prefix).exists() and not Path(args.prefix).is_dir():
        _err(f"install: --prefix {args.prefix}: expected a directory (the install root), found a file")
        return EXIT_CONFIG
    try:
        actions = install(Path(args.prefix), user=args.user, create_user=not args.no_create_user,
                          dry_run=args.dry_run, flightstack_exe=getattr(args, "flightstack_exe", None),
                          python_exe=getattr(args, "python_exe", None))
    except InstallError as exc:
        _err(f"install: {exc}")
        return EXIT_FAIL
    for a in actions:
        print(a)
    print("\nnext steps:")
    for i, step in enumerate(next_steps(Path(args.prefix)), 1):
        print(f"  {i}. {step}")
    return EXIT_OK


def cmd_uninstall(args: argparse.Namespace) -> int:
    from flightstack.tools.install import InstallError, uninstall

    try:
        actions = uninstall(Path(args.prefix), dry_run=args.dry_run)
    except InstallError as exc:
        _err(f"uninstall: {exc}")
        return EXIT_FAIL
    for a in actions:
        print(a)
    return EXIT_OK


# ---------------------------------------------------------------------------------------------- esc-calibrate


class _NoBus:
    """The bus of a dry run: any use is a bug."""

    def __getattr__(self, name: str) -> Any:
        raise RuntimeError(f"dry-run touched the I2C bus ({name})")


def cmd_esc_calibrate(args: argparse.Namespace, cfg: Config, *, bus: Any = None, confirm: Any = None,
                      sleep_s: Any = None) -> int:
    """bus/confirm/sleep_s: injected by tests; by default smbus2, the terminal and time.sleep."""
    import time

    from drivers.bus import BusUnavailableError, open_smbus
    from drivers.pca9685 import Pca9685, PwmError
    from flightstack.tools.esc_calibrate import calibrate, console_confirm

    lo = args.min_us if args.min_us is not None else cfg.output.pulse_min_us
    hi = args.max_us if args.max_us is not None else cfg.output.pulse_max_us
    own_bus = False
    if args.dry_run:
        bus = _NoBus()
        if confirm is None:  # nothing is commanded in a dry run: every step is shown as if confirmed, no terminal
            def confirm(prompt: str) -> bool:
                print(f"{prompt}(dry run: assumed confirmed)")
                return True
    elif bus is None:
        try:
            bus = open_smbus(cfg.pwm.bus)
        except BusUnavailableError as exc:
            _err(f"esc-calibrate: {exc}")
            return EXIT_FAIL
        own_bus = True
    pwm = Pca9685(bus, cfg.pwm.address, sleep_s=sleep_s or time.sleep,
                  channels=[m.channel for m in cfg.vehicle.motors], pwm_rate_hz=cfg.output.pwm_rate_hz,
                  oscillator_hz=cfg.pwm.oscillator_hz, disarmed_pulse_us=cfg.output.disarmed_pulse_us)
    try:
        result = calibrate(pwm, lo, hi, confirm or console_confirm(), sleep_s or time.sleep, print,
                           dry_run=args.dry_run, props_off_confirmed=args.yes_props_off)
    except ValueError as exc:  # the pulse range (--min-us/--max-us or the YAML): bad input, nothing commanded
        _err(f"esc-calibrate: {exc}")
        return EXIT_CONFIG
    except (PwmError, RuntimeError, OSError) as exc:
        _err(f"esc-calibrate: {exc}")
        return EXIT_FAIL
    finally:
        if own_bus:
            bus.close()
    if result.refused:
        _err(f"esc-calibrate: {result.reason}; nothing was calibrated")
    return EXIT_OK if result.ok else EXIT_FAIL


# --------------------------------------------------------------------------------------------------- selftest


def cmd_selftest(args: argparse.Namespace, cfg: Config, *, bus: Any = None, clock: Any = None) -> int:
    """bus/clock: injected by tests; by default smbus2 on cfg.imu.bus and the real clock (SCHED_FIFO tried)."""
    from drivers.bus import BusUnavailableError, open_smbus
    from flightstack.runtime.clock import RealClock
    from flightstack.runtime.realtime import apply_realtime, restore_realtime
    from flightstack.tools.selftest import FAIL, PASS, selftest

    if not (math.isfinite(args.seconds) and 0.0 < args.seconds <= 3600.0):
        _err(f"selftest: --seconds: expected a loop test length in (0, 3600] s, found {args.seconds:g}")
        return EXIT_CONFIG
    own_bus = False
    if bus is None:
        try:
            bus = open_smbus(cfg.imu.bus)
        except BusUnavailableError as exc:
            _err(f"selftest: FAIL: {exc}")
            if args.json:  # a script reading stdout gets the verdict too
                print(json.dumps({"verdict": FAIL, "error": str(exc)}, indent=2))
            return EXIT_FAIL
        own_bus = True
    rt = apply_realtime(args.fifo_priority, None, False, False) if args.fifo_priority else None
    try:
        report = selftest(bus, cfg, clock or RealClock(), args.seconds,
                          say=None if args.json else (lambda text: _err(f"selftest: {text}")))
    finally:
        if rt is not None:
            restore_realtime(rt)
        if own_bus:
            bus.close()
    if args.json:
        out = report.to_dict()
        out["realtime"] = rt.summary() if rt is not None else "not attempted"
        print(json.dumps(out, indent=2))
    else:
        print(report.format())
        if rt is not None:
            print(f"  {rt.summary()}")
            for w in rt.warnings:
                print(f"  note: {w}")
    return {PASS: EXIT_OK, FAIL: EXIT_FAIL}.get(report.verdict, EXIT_WARN)


# ---------------------------------------------------------------------------------------------------- parser


def register(sub: Any) -> None:
    """Add install, uninstall, esc-calibrate and selftest to `sub` (argparse subparsers of `flightstack`)."""
    from flightstack.tools.install import DEFAULT_USER
    from flightstack.runtime.realtime import DEFAULT_FIFO_PRIORITY

    p = sub.add_parser("install", help="install the systemd service, the configuration and the service user")
    p.add_argument("--prefix", default="/", help="install root (default /; another directory stages the files)")
    p.add_argument("--user", default=DEFAULT_USER, help=f"service user (default {DEFAULT_USER})")
    p.add_argument("--no-create-user", action="store_true", help="do not create the user / add it to group i2c")
    p.add_argument("--dry-run", action="store_true", help="print what would be done, change nothing")
    p.add_argument("--flightstack-exe", metavar="PATH", default=None,
                   help="the target's `flightstack` for ExecStart= (default: this installation's when --prefix is /, "
                        "else /usr/bin/env flightstack)")
    p.add_argument("--python-exe", metavar="PATH", default=None, help="the target's Python for ExecStopPost=")
    p.set_defaults(func=cmd_install)

    p = sub.add_parser("uninstall", help="stop and remove the systemd service (keeps configuration and state)")
    p.add_argument("--prefix", default="/")
    p.add_argument("--dry-run", action="store_true")
    p.set_defaults(func=cmd_uninstall)

    p = sub.add_parser("esc-calibrate", help="teach the ESCs the pulse range through the PCA9685 (PROPS OFF)")
    add_config_options(p)
    p.add_argument("--dry-run", action="store_true", help="print each step and pulse width; touch no hardware")
    p.add_argument("--yes-props-off", action="store_true",
                   help='assert that every propeller is removed (skips typing "props off")')
    p.add_argument("--min-us", type=float, default=None, help="minimum pulse to teach (default output.pulse_min_us)")
    p.add_argument("--max-us", type=float, default=None, help="maximum pulse to teach (default output.pulse_max_us)")
    p.set_defaults(func=cmd_esc_calibrate)

    p = sub.add_parser("selftest", help="check the I2C devices, transfer times and loop timing (service stopped)")
    add_config_options(p)
    p.add_argument("--seconds", type=float, default=10.0, help="length of the 200 Hz loop test (s)")
    p.add_argument("--fifo-priority", type=int, default=DEFAULT_FIFO_PRIORITY,
                   help=f"try SCHED_FIFO at this priority during the test, as the service does (0 = don't; "
                        f"default {DEFAULT_FIFO_PRIORITY})")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_selftest)
