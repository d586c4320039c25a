"""`flightstack sitl`: the command around `sim.sitl.Sitl` (its command-line checks, the mission it names, the
MAVLink links it opens, the summary on every exit path, the exit code). `run_sitl(args, cfg)` is the command (the
command line loads `cfg`); it hands the flight log's path back, and the command line plots it (--plot)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, NamedTuple

from flightstack.config import Config
from flightstack.setpoints.missions import Mission, load_mission
from sim import sitl as _sitl
from sim.sitl_report import EXIT_USAGE, exit_code, format_summary

def _mission(cfg: Config, name: str) -> Mission:
    """`gcs`: the vehicle waits for a ground station (MAVLink); otherwise a built-in mission, a YAML file or a
    QGroundControl `.plan` file."""
    if name == "gcs":
        from flightstack.setpoints.ground_station import GcsMission

        return GcsMission.from_config(cfg)
    if name.endswith(".plan"):  # a QGroundControl plan, through the fixed home (flightstack/mavlink/plan.py)
        from flightstack.mavlink.plan import plan_mission

        return plan_mission(name, cfg)
    return load_mission(name, cfg)

class SitlOutcome(NamedTuple):
    """What `flightstack sitl` hands back to the command line: the exit code, the flight log's base path (None
    without --log, or when nothing flew), the configuration flown, and the flight code's error (one line) if it
    raised."""

    code: int
    log_path: Path | None = None
    cfg: Config | None = None
    error: str | None = None


def run_sitl(args: Any, cfg: Config) -> SitlOutcome:
    """`flightstack sitl`: fly, print the summary on every exit path (end of mission, failsafe, crash, time-out,
    --duration, SIGINT, SIGTERM, an exception in the flight code); the outcome's code is exit_code(summary).
    Plotting the log (--plot) is the command's, after this returns (flightstack/tools/cli.py)."""
    from flightstack.mavlink.signing import KeyFileError
    from flightstack.setpoints.missions import MissionError
    from sim.world.faults import FaultSpecError, parse_fault

    try:
        mission = _mission(cfg, args.mission)
        faults = [parse_fault(f) for f in (args.fault or ())]
    except (MissionError, FaultSpecError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return SitlOutcome(EXIT_USAGE)
    if getattr(args, "plot", None) and not args.log:
        print("error: --plot needs --log DIR", file=sys.stderr)
        return SitlOutcome(EXIT_USAGE)
    port, problems = _command_line_problems(args, cfg)
    if problems:
        for line in problems:
            print(f"error: {line}", file=sys.stderr)
        return SitlOutcome(EXIT_USAGE)
    try:
        # sim.sitl.Sitl looked up when the command runs: a test may substitute a subclass that keeps the instance
        sitl = _sitl.Sitl(cfg, mission, seed=args.seed, lockstep=args.lockstep, mocap_port=port, quiet=args.quiet,
                    faults=faults, log_dir=args.log, fault_clock="stack", speedup=getattr(args, "speedup", 1.0))
    except (KeyFileError, ValueError) as exc:  # the key file changed since the check, or the world refused a value
        print(f"error: {exc}", file=sys.stderr)
        return SitlOutcome(EXIT_USAGE)
    import signal

    def on_signal(signum: int, frame: Any) -> None:  # SIGTERM / SIGINT: disarmed pulses, summary, exit 0
        sitl.request_stop("signal")

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    flown = _fly(sitl, args, cfg)
    if isinstance(flown, int):  # the start-up failed: said in one line, nothing flew
        return SitlOutcome(flown, cfg=cfg)
    summary, error = flown
    print(format_summary(summary))
    log_path = None
    if args.log:
        held = "" if sitl.recorder.max_rows is None else f" (the last {sitl.recorder.max_rows} ticks of each loop)"
        log_path = sitl.flight_log.base
        print(f"flight log: {log_path}.json (+ .attitude.bin, .position.bin, .events.jsonl); "
              f"truth{held}: {sitl.save_recording(args.log)}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    return SitlOutcome(exit_code(summary), log_path, cfg, error)


def _command_line_problems(args: Any, cfg: Config) -> tuple[int, list[str]]:
    """The mocap port the command flies with, and what is wrong with the command-line values that reach the world
    and the stack: refused here with the option, not deep inside."""
    from flightstack.config import link_url_problem

    port = cfg.mocap.port if getattr(args, "mocap_port", None) is None else args.mocap_port
    problems = []
    if not 0 <= port <= 65535:
        problems.append(f"--mocap-port: expected 0..65535, found {port}")
    if args.seed is not None and not 0 <= args.seed <= 2**32 - 1:
        problems.append(f"--seed: expected 0..{2**32 - 1}, found {args.seed}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 0.0):
        problems.append(f"--duration: expected a finite number of seconds >= 0, found {args.duration}")
    speedup = getattr(args, "speedup", 1.0)
    if not (math.isfinite(speedup) and 1.0 <= speedup <= 20.0):
        problems.append(f"--speedup: expected 1..20 (times the wall clock), found {speedup:g}")
    elif speedup != 1.0 and args.lockstep:
        problems.append(f"--speedup: real time only (--lockstep already runs as fast as it can), found {speedup:g}")
    for url in args.mavlink or ():
        reason = link_url_problem(url)
        if reason:
            problems.append(f"--mavlink: expected {reason}, found {url!r}")
    if cfg.mocap.source == "natnet" and cfg.sim.mocap.protocol != "natnet":
        problems.append(f"sim.mocap.protocol: expected natnet (mocap.source is natnet), found {cfg.sim.mocap.protocol}")
    if args.log and Path(args.log).exists() and not Path(args.log).is_dir():
        problems.append(f"--log: expected a directory, found a file: {args.log}")
    for opt, value in (("--json", args.json), ("--tlog", args.tlog), ("--plot", getattr(args, "plot", None))):
        if value and not Path(value).parent.is_dir():  # refused now, not after the flight
            problems.append(f"{opt}: expected a file in an existing directory, found {value} "
                            f"({Path(value).parent} does not exist)")
        elif value and Path(value).is_dir():
            problems.append(f"{opt}: expected a file, found a directory: {value}")
    return port, problems


def _one_line(exc: BaseException) -> tuple[str, str]:
    """(`Type: message at file:line` of the innermost frame, "the simulated world" if that frame is in `sim/`,
    else "the flight code")."""
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    if tb is None:
        return f"{type(exc).__name__}: {exc}", "the flight code"
    path = Path(tb.tb_frame.f_code.co_filename).resolve()
    in_world = Path(__file__).resolve().parent in path.parents
    return (f"{type(exc).__name__}: {exc} at {path.name}:{tb.tb_lineno}",
            "the simulated world" if in_world else "the flight code")


def _fly(sitl: _sitl.Sitl, args: Any, cfg: Config) -> tuple[dict[str, Any], str | None] | int:
    """The flight of `flightstack sitl`, with the MAVLink links it opens: (summary, the flight code's error or
    None), or the exit code of a start-up that failed (outputs disarmed, everything closed)."""
    from drivers.mpu9250 import ImuError
    from drivers.pca9685 import PwmError
    from flightstack.config import BindError
    from flightstack.tools.cli_common import params_choice, startup_failure

    try:
        if args.mission == "gcs" or args.mavlink or not args.lockstep or args.log or args.tlog:
            # MAVLink links: the YAML's (QGroundControl/MAVProxy on 14550, MAVSDK on 14540) or --mavlink URL ...;
            # in lockstep too when a log is asked for: the .tlog is part of it (each message once, however many links)
            tlog = args.tlog or (str(Path(args.log) / "mavlink.tlog") if args.log else None)
            # PARAM_SETs persist where the configuration's overlay was read from (--params FILE, --no-params)
            sitl.attach_mavlink(args.mavlink or list(cfg.mavlink.links), tlog_path=tlog,
                                overlay_path=params_choice(args) or None)
        summary = sitl.run(duration_s=args.duration, timeout_s=math.inf if args.mission == "gcs" else 300.0)
        return summary, None
    except (BindError, ImuError, PwmError) as exc:
        # Start-up failed (a socket the configuration names; the IMU calibration at rest refused): Sitl.run has
        # left the outputs at the disarmed pulse and closed the world. In SITL the world is configuration too.
        hint = ("" if isinstance(exc, BindError) else
                " (in SITL, sim.imu noise and biases and sim.disturbance decide how still the vehicle is at rest)")
        code = startup_failure(exc, hint)
        return code if isinstance(exc, BindError) else EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 -- a bug in the flight code or the world: one line, the summary follows
        error, where = _one_line(exc)
        print(f"error: the flight stopped on an exception in {where} ({error}); motors disarmed", file=sys.stderr)
        try:
            sitl.run_on_s = sitl.world.run_on_until_rest()
        except Exception as again:  # noqa: BLE001 -- the world's own state is what failed (a NaN in the plant)
            print(f"error: the simulated world could not run on to rest ({_one_line(again)[0]}): the summary "
                  "is of the moment it stopped", file=sys.stderr)
        summary = sitl.summary()
        summary["error"] = error
        summary["error_in"] = where
        return summary, error
    finally:
        sitl.close_mavlink()
