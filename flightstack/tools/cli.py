"""The `flightstack` command line. Each subcommand imports what it needs lazily: nothing on the flight path
imports `sim`, and `flightstack run` on the Pi never loads the simulator.

The command line loads the configuration once (`flightstack.config.load_layered`, see
`flightstack.tools.cli_common`) and hands it to the subcommand: ``func(args, cfg)``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Sequence

from flightstack.config import Config
# startup_failure and EXIT_CONFIG are importable from here too (the command line's names).
from flightstack.tools.cli_common import (EXIT_CONFIG, add_config_options, add_params_options, run_command,  # noqa: F401
                                          startup_failure)


# ------------------------------------------------------------------------------------------------ check-config


def cmd_check_config(args: argparse.Namespace) -> int:
    """Load exactly what the runtime would (`load_layered`) and say which files that was."""
    import os

    from flightstack.config import load_layered, params_overlay_path, summary
    from flightstack.tools.cli_common import params_choice

    notes: list[str] = []
    choice = params_choice(args)
    cfg = load_layered(list(args.files), optional=args.optional_config or (), params_overlay=choice, notes=notes)
    loaded = [os.path.realpath(s) for s in cfg.sources]
    print(f"OK {' + '.join(cfg.sources)}")
    for p in args.optional_config or ():
        print(f"optional overlay {p}: {'loaded' if os.path.realpath(p) in loaded else 'absent, not applied'}")
    overlay = params_overlay_path(cfg) if choice is True else choice
    if not overlay:
        print("parameter overlay: not loaded (--no-params)")
    elif os.path.realpath(overlay) in loaded:
        print(f"parameter overlay: {overlay} (loaded)")
    else:
        print(f"parameter overlay: none yet at {overlay}")
    for line in notes:
        print(line)
    print(summary(cfg))
    return 0


# ------------------------------------------------------------------------------------------------------- gains


def _parse_delta(text: str) -> float | None:
    """--delta: a number >= 0 [rad], or 'auto' (None): derived from the configured CoM torque."""
    if text.strip().lower() == "auto":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0 or 'auto', found {text!r}") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0 or 'auto', found {text}")
    return value


def _parse_runs(text: str) -> int:
    """--runs: a whole number of runs, 1..1000 (0 or a negative count once ran the default 5 without a word)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of runs 1..1000, found {text!r}") from None
    if not 1 <= value <= 1000:
        raise argparse.ArgumentTypeError(f"expected a whole number of runs 1..1000, found {value}")
    return value


def com_axis(cfg: Config, loop: str, axis: str) -> tuple[float, float]:
    """The CoM coefficients (m g h_z / I, m g h_y / I) [rad/s^2] of `vehicle.com_torque_rads2` for one attitude axis
    (pitch: h_z and h_x); (0, 0) for yaw and the position loop (the CoM torque is an attitude disturbance)."""
    c = cfg.vehicle.com_torque_rads2
    if loop != "attitude" or axis == "yaw":
        return 0.0, 0.0
    return (c[0], c[1]) if axis == "roll" else (c[2], c[3])


def cmd_gains_reach_time(args: argparse.Namespace, cfg: Config) -> int:
    from flightstack.control.gains import com_reach_bound, initial_sliding_variable, reach_time_bound

    section = getattr(cfg.control, args.loop)
    axes = ("roll", "pitch", "yaw") if args.loop == "attitude" else ("x", "y", "z")
    if args.axis not in axes:
        print(f"error: --axis for the {args.loop} loop is one of {', '.join(axes)}", file=sys.stderr)
        return EXIT_CONFIG
    gains = getattr(section.ftsmc, args.axis)
    for name in ("error_deg", "error_m"):
        value = getattr(args, name)
        limit = 180.0 if name == "error_deg" else 1000.0  # an angle error wraps at 180 deg; the room is not 1 km
        if value is not None and not abs(value) <= limit:
            print(f"error: --{name.replace('_', '-')}: expected a finite number within +/-{limit:g}, found {value}",
                  file=sys.stderr)
            return EXIT_CONFIG
    if args.loop == "attitude":
        if args.error_deg is None:
            print("error: --error-deg is required for the attitude loop", file=sys.stderr)
            return EXIT_CONFIG
        eps0, unit = math.radians(args.error_deg), f"{args.error_deg:g} deg"
    else:
        if args.error_m is None:
            print("error: --error-m is required for the position loop", file=sys.stderr)
            return EXIT_CONFIG
        eps0, unit = args.error_m, f"{args.error_m:g} m"
    s0 = initial_sliding_variable(gains, eps0, 0.0)
    bound = None
    if args.delta is None:  # auto: the CoM torque over the tilts of this transient (|phi| <= the initial error)
        z, y = com_axis(cfg, args.loop, args.axis)
        bound = com_reach_bound(gains, s0, z, y, abs(eps0) if args.loop == "attitude" else 0.0)
        t, delta = bound.time_s, bound.delta
    else:
        t, delta = reach_time_bound(gains, s0, args.delta), args.delta
    if args.json:
        doc = {"loop": args.loop, "axis": args.axis, "initial_error": eps0, "s0": s0, "delta": delta,
               "reach_time_s": t if math.isfinite(t) else None}
        if bound is not None:
            doc.update(delta_source="com", floor_rads=bound.floor_rads, torque_max_rads2=bound.torque_max_rads2,
                       holds=bound.holds, reason=bound.reason or None)
        print(json.dumps(doc))
        return 0
    if bound is not None and not bound.holds:
        shown = f"cannot hold: {bound.reason}"
    else:
        shown = (f"{t:.2f} s" if math.isfinite(t) else "unbounded (beta >= 1: no finite-time guarantee)"
                 if gains.beta >= 1.0 else "unbounded")
    print(f"reach-time bound (15) for {args.loop}.{args.axis}, initial error {unit}: {shown}")
    source = "" if bound is None else " rad (|m g h_y / I| / K_I of (19), vehicle.com_torque_rads2)"
    print(f"  s0 = {s0:.4g}, delta = {delta:.4g}{source}, beta = {gains.beta:g}, K_D = {gains.kd:g}, "
          f"K_P2 (d) = {gains.kp2:g}")
    if bound is not None and bound.torque_max_rads2 > 0.0:
        print(f"  (21): the reaching law dominates the CoM torque ({bound.torque_max_rads2:.3g} rad/s^2 at most "
              f"over |tilt| <= {unit}) while |s| > {bound.floor_rads:.3g} rad/s; below that the bound assumes "
              f"the tilt has come down (22)")
    return 0


def cmd_gains_from_pid(args: argparse.Namespace) -> int:
    import yaml

    from flightstack.control.gains import PidGains, ftsmc_from_pid, linear_coefficients_ftsmc

    for name in ("alpha", "beta"):  # the exponents of (4), (5): the loader's range
        value = getattr(args, name)
        if not (math.isfinite(value) and 0.0 < value <= 1.0):
            print(f"error: gains from-pid: --{name}: expected 0 < {name} <= 1, found {value:g}", file=sys.stderr)
            return EXIT_CONFIG
    try:
        pid = PidGains(kp1=args.kp1, kp2=args.kp2, ki=args.ki, kd=args.kd)
        g = ftsmc_from_pid(pid, alpha=args.alpha, beta=args.beta, band=args.band)
    except ValueError as exc:  # the gains' own rules (4a), (5): named, one line
        print(f"error: gains from-pid: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    axes = ("roll", "pitch", "yaw") if args.loop == "attitude" else ("x", "y", "z")
    gains = {"kp1": g.kp1, "alpha": g.alpha, "kp2": g.kp2, "ki": g.ki, "kd": g.kd, "beta": g.beta, "band": g.band}
    doc = {"control": {args.loop: {"ftsmc": {axis: dict(gains) for axis in axes}}}}
    coeffs = linear_coefficients_ftsmc(g)
    print("# finite-time gains renamed from the PID gains by (25); use as an overlay: --config this.yaml")
    print("# with alpha = beta = 1 these give U = %.4g eps + %.4g eps' + %.4g eps'' + %.4g int(eps)" % tuple(coeffs))
    if g.beta >= 1.0:
        print("# note: beta = 1 is the linear reaching law: no finite-time guarantee (the reach-time bound (15) is "
              "unbounded); --beta below 1 (e.g. 0.9) for one")
    print(yaml.safe_dump(doc, sort_keys=False).rstrip())
    return 0


# ------------------------------------------------------------------------------------------------------- bench


def cmd_bench(args: argparse.Namespace, cfg: Config) -> int:
    from flightstack.tools import bench

    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0.0):
        print(f"error: --seconds: expected a run length > 0 s, found {args.seconds:g}", file=sys.stderr)
        return EXIT_CONFIG
    from flightstack.tools.report_table import as_json, checks, format_table, notes

    result = bench.run(args.what, args, cfg)
    if "error" in result:  # nothing measured (e.g. a memory run shorter than its warm-up)
        print(f"error: bench {args.what}: {result['error']}", file=sys.stderr)
        return EXIT_CONFIG
    if args.json:
        print(json.dumps(as_json(args.what, result), indent=2))
    else:
        print(format_table(checks(args.what, result), notes(args.what, result)))
    return 0


# -------------------------------------------------------------------------------------------------- sitl / run


def cmd_sitl(args: argparse.Namespace, cfg: Config) -> int:
    """Fly in SITL (sim/sitl.py), then, with --plot, draw the flight log it wrote (the simulator never imports
    the plotter). A flight that ended on an error in the flight code is not plotted."""
    from pathlib import Path

    from sim.sitl_command import run_sitl

    if getattr(args, "plot", None):  # refused before the flight, not after it
        from flightstack.tools.plot import PlotError, output_format

        try:
            output_format(args.plot)
        except PlotError as exc:
            print(f"error: --plot {exc}", file=sys.stderr)
            return EXIT_CONFIG
    outcome = run_sitl(args, cfg)
    if getattr(args, "plot", None) and outcome.log_path is not None and outcome.error is None:
        from flightstack.io.flightlog import load_log
        from flightstack.tools.plot import plot_log, reach_times

        log = load_log(outcome.log_path)
        att_c, pos_c = reach_times(outcome.cfg, log)
        print(f"plot: {plot_log(log, Path(args.plot), reach_time_s=att_c, reach_time_position_s=pos_c)}")
    return outcome.code


def cmd_run(args: argparse.Namespace, cfg: Config) -> int:
    from flightstack.tools.run import run_on_hardware

    return run_on_hardware(args, cfg)


# ---------------------------------------------------------------------------------------------------- parser


#: `sitl --fault` kinds, for --help (sim/world/faults.py KINDS; the parser may not import sim: a test compares)
FAULT_KINDS = ("mocap-loss", "mocap-axes", "mocap-jump", "mocap-spin", "mocap-flip", "mocap-restart", "mocap-delay",
               "i2c-nack", "pwm-nack", "imu-stuck", "imu-glitch", "gyro-bias", "motor-efficiency", "wind-gust",
               "loop-stall", "torque", "gcs-loss")

#: The exit codes of every subcommand (also in the README, "Exit codes").
EXIT_CODES_TEXT = """exit codes:
  0    success (sitl: the mission flown and landed, or stopped by a signal / --duration)
  1    failure (sitl: crashed or mission not completed; a device or socket that does not answer; a check failed)
  2    bad input: command line, configuration, mission or fault spec, log file (one line; nothing flew)
  3    sitl: a failsafe ended the flight and the vehicle landed under control;
       selftest: passed with warnings; experiment --check: a reproduction target was missed
  130  interrupted (Ctrl-C)
  141  the reader of the output went away (a broken pipe)"""


def build_parser() -> argparse.ArgumentParser:
    from flightstack import __version__

    parser = argparse.ArgumentParser(
        prog="flightstack",
        description="Finite-time sliding-mode flight stack (MPU-9250 + PCA9685 on a Raspberry Pi, or SITL).",
        epilog=EXIT_CODES_TEXT, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"flightstack {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (_add_check_config, _add_gains, _add_bench, _add_sitl, _add_run, _add_keygen, _add_params):
        add(sub)
    from flightstack.tools import campaign_cli, deploy_cli, experiment_cli, log_cli, replay_cli
    from flightstack.tools import plot as plot_cmd

    plot_cmd.register(sub)
    log_cli.register(sub)
    deploy_cli.register(sub)
    experiment_cli.register(sub)
    campaign_cli.register(sub)
    replay_cli.register(sub)
    return parser


def cmd_params(args: argparse.Namespace, cfg: Config) -> int:
    """`flightstack params`: the parameter metadata (flightstack/config/param_metadata.py), as QGroundControl's
    parameter-metadata JSON or the README's table."""
    from flightstack.config.param_metadata import markdown, param_metadata, qgc_json

    metas = param_metadata(cfg)
    if args.json:
        print(json.dumps(qgc_json(metas), indent=1))
    else:
        print(markdown(metas), end="")
    return 0


def _add_params(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("params", help="the MAVLink parameter table with its metadata (units, ranges, defaults)")
    add_config_options(p)
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="QGroundControl's parameter-metadata JSON (version 1)")
    fmt.add_argument("--markdown", action="store_true", help="the README's table (the default)")
    p.set_defaults(func=cmd_params)


def _add_check_config(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check-config", help="validate YAML files (base + overlays) and summarise them; reads what "
                                            "`run`/`sitl` read: also the parameter overlay (mavlink.params_overlay)")
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument("--optional-config", action="append", metavar="FILE",
                   help="an overlay applied after the files only if it exists (as for `run`)")
    add_params_options(p)
    p.set_defaults(func=cmd_check_config)


def _add_gains(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gains", help="gain tools: reach-time bound (15), PID -> finite-time renaming (25)")
    gsub = p.add_subparsers(dest="gains_command", metavar="TOOL", required=True)
    g = gsub.add_parser("reach-time", help="the bound (14)/(15) on the time for s to reach 0")
    add_config_options(g)
    g.add_argument("--loop", choices=("attitude", "position"), required=True)
    g.add_argument("--axis", required=True, help="roll|pitch|yaw or x|y|z")
    g.add_argument("--error-deg", type=float, help="initial attitude error (deg)")
    g.add_argument("--error-m", type=float, help="initial position error (m)")
    g.add_argument("--delta", type=_parse_delta, default=0.0, metavar="DELTA|auto",
                   help="bound delta [rad] on |int s + sigma/c| of (13)/(19) (default 0, as section IV-B); 'auto': "
                        "from vehicle.com_torque_rads2 (attitude roll/pitch), with the reaching condition (21)")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_gains_reach_time)
    g = gsub.add_parser("from-pid", help="print finite-time gains (YAML overlay) renamed from PID gains by (25)")
    for name in ("kp1", "kp2", "ki", "kd"):
        g.add_argument(f"--{name}", type=float, required=True)
    g.add_argument("--alpha", type=float, default=1.0, help="exponent of the error term, 0 < alpha <= 1 (alpha < 1 "
                                                            "needs --band > 0)")
    g.add_argument("--beta", type=float, default=1.0,
                   help="exponent of the reaching law, 0 < beta <= 1 (beta < 1 for the finite-time guarantee)")
    g.add_argument("--band", type=float, default=0.0, help="boundary band B of (4a) [rad or m]")
    g.add_argument("--loop", choices=("attitude", "position"), default="attitude")
    g.set_defaults(func=cmd_gains_from_pid)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: control, plant, jitter or the whole stack (default); a table of each "
                                     "figure with its target and pass/miss (--json: JSON with the checks)")
    p.add_argument("what", nargs="?", default="stack",
                   choices=("stack", "control", "plant", "jitter", "memory", "campaign"))
    add_config_options(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--seconds", type=float, default=None, help="simulated seconds / run length")
    p.add_argument("--runs", type=_parse_runs, default=5, help="runs per build for stack and plant (medians; default 5)")
    p.set_defaults(func=cmd_bench)


def _add_sitl(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sitl", help="fly the unmodified stack against the simulated world")
    add_config_options(p)
    p.add_argument("--lockstep", action="store_true", help="simulated clock: as fast as possible, deterministic")
    p.add_argument("--duration", type=float, default=None,
                   help="stop S simulated seconds after the loops start (a flying vehicle is landed first)")
    p.add_argument("--speedup", type=float, default=1.0, metavar="N",
                   help="real time at N x the wall clock (1..20; ground-station timeouts and the heartbeat stay "
                        "right for the client)")
    p.add_argument("--mission", default="demo",
                   help="demo | hover | step | circle | roll-step | roll-sine | gcs (fly from a ground station) | "
                        "a mission YAML file | a QGroundControl .plan file")
    p.add_argument("--mavlink", "--gcs", action="append", metavar="URL", dest="mavlink",
                   help="MAVLink link as a pymavlink connection string (repeatable; replaces mavlink.links). "
                        "Real-time runs and --mission gcs open the YAML's links by default")
    p.add_argument("--tlog", metavar="FILE", default=None, help="write every MAVLink message to this .tlog")
    p.add_argument("--seed", type=int, default=None, help="random seed of the world (default: sim.seed)")
    p.add_argument("--log", metavar="DIR", default=None, help="write the flight log to DIR")
    p.add_argument("--mocap-port", type=int, default=None,
                   help="UDP port of the stack's mocap receiver (default: mocap.port; 0 = any free port)")
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.add_argument("--json", metavar="FILE", default=None, help="write the run summary as JSON")
    p.add_argument("--fault", action="append", metavar="KIND@T[:DURATION[:ARG]]",
                   help="inject a fault at T s on the summary's clock (the stack's time since start, as in the "
                        "flight log; the loops start after the ~2.3 s gyro calibration), repeatable; kinds: "
                        f"{', '.join(FAULT_KINDS)} (sim/world/faults.py). A fault the run cannot reach is "
                        "reported before the flight")
    p.add_argument("--plot", metavar="FILE", default=None,
                   help="plot the flight at the end (needs --log; .png, or vector .pdf / .svg)")
    p.set_defaults(func=cmd_sitl)


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="fly on the Raspberry Pi: smbus2 and the real clock")
    add_config_options(p)
    p.add_argument("--mission", default="gcs", help="gcs (a ground station flies it; default), a mission name or file")
    p.add_argument("--mavlink", "--gcs", action="append", metavar="URL", dest="mavlink",
                   help="MAVLink link (repeatable; default mavlink.links)")
    p.add_argument("--tlog", metavar="FILE", default=None, help="write every MAVLink message to this .tlog")
    p.add_argument("--auto-arm", action="store_true",
                   help="let the mission arm the vehicle at take-off (off by default: the stack stays disarmed)")
    p.add_argument("--log", metavar="DIR", default=None,
                   help="flight logs directory (default: $LOGS_DIRECTORY under systemd, else /var/log/flightstack "
                        "if writable, else ~/.local/state/flightstack/logs); one log per arming")
    p.add_argument("--no-log", action="store_true", help="write no flight log (logging is on by default)")
    p.add_argument("--log-max-mb", type=float, default=3072.0, metavar="MB",
                   help="rotate: delete the oldest logs while the logs directory holds more (default 3072)")
    p.set_defaults(func=cmd_run)


def cmd_keygen(args: argparse.Namespace) -> int:
    from flightstack.mavlink.signing import keygen_command

    return keygen_command(args.file)


def _add_keygen(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("keygen", help="write a new MAVLink 2 signing key file (0600) and print how to use it")
    p.add_argument("file", metavar="FILE", help="the key file to create (refused if it exists)")
    p.set_defaults(func=cmd_keygen)


def main(argv: Sequence[str] | None = None) -> int:
    from flightstack.config import BindError, ConfigError
    from flightstack.io.flightlog import LogError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return run_command(args)
    except ConfigError as exc:
        print(f"configuration error ({len(exc.problems)} problem{'s' if len(exc.problems) != 1 else ''}):",
              file=sys.stderr)
        for line in exc.problems:
            print(f"  {line}", file=sys.stderr)
        return EXIT_CONFIG
    except BindError as exc:  # a socket the configuration names, at start-up (outputs are already disarmed)
        return startup_failure(exc)
    except LogError as exc:  # a flight log that is missing or not one (log, plot)
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader of stdout went away (`... | head`): no traceback, nothing more to say
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the interpreter's final flush fails too
        return 141  # 128 + SIGPIPE, what a shell reports for a process killed by a broken pipe


if __name__ == "__main__":
    sys.exit(main())
