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


def cmd_gains_reach_time(args: argparse.Namespace, cfg: Config) -> int:
    from flightstack.control.gains import initial_sliding_variable, reach_time_bound

    section = getattr(cfg.control, args.loop)
    axes = ("roll", "pitch", "yaw") if args.loop == "attitude" else ("x", "y", "z")
    if args.axis not in axes:
        print(f"error: --axis for the {args.loop} loop is one of {', '.join(axes)}", file=sys.stderr)
        return EXIT_CONFIG
    gains = getattr(section.ftsmc, args.axis)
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
    t = reach_time_bound(gains, s0, args.delta)
    if args.json:
        print(json.dumps({"loop": args.loop, "axis": args.axis, "initial_error": eps0, "s0": s0,
                          "delta": args.delta, "reach_time_s": t if math.isfinite(t) else None}))
    else:
        shown = f"{t:.2f} s" if math.isfinite(t) else "unbounded (beta >= 1: no finite-time guarantee)"
        print(f"reach-time bound (15) for {args.loop}.{args.axis}, initial error {unit}: {shown}")
        print(f"  s0 = {s0:.4g}, delta = {args.delta:g}, beta = {gains.beta:g}, K_D = {gains.kd:g}, "
              f"K_P2 (d) = {gains.kp2:g}")
    return 0


def cmd_gains_from_pid(args: argparse.Namespace) -> int:
    import yaml

    from flightstack.control.gains import PidGains, ftsmc_from_pid, linear_coefficients_ftsmc

    pid = PidGains(kp1=args.kp1, kp2=args.kp2, ki=args.ki, kd=args.kd)
    g = ftsmc_from_pid(pid, alpha=args.alpha, beta=args.beta, band=args.band)
    axes = ("roll", "pitch", "yaw") if args.loop == "attitude" else ("x", "y", "z")
    gains = {"kp1": g.kp1, "alpha": g.alpha, "kp2": g.kp2, "ki": g.ki, "kd": g.kd, "beta": g.beta, "band": g.band}
    doc = {"control": {args.loop: {"ftsmc": {axis: dict(gains) for axis in axes}}}}
    coeffs = linear_coefficients_ftsmc(g)
    print("# finite-time gains renamed from the PID gains by (25); use as an overlay: --config this.yaml")
    print("# with alpha = beta = 1 these give U = %.4g eps + %.4g eps' + %.4g eps'' + %.4g int(eps)" % tuple(coeffs))
    print(yaml.safe_dump(doc, sort_keys=False).rstrip())
    return 0


# ------------------------------------------------------------------------------------------------------- bench


def cmd_bench(args: argparse.Namespace, cfg: Config) -> int:
    from flightstack.tools import bench

    result = bench.run(args.what, args, cfg)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    return 0


# -------------------------------------------------------------------------------------------------- sitl / run


def cmd_sitl(args: argparse.Namespace, cfg: Config) -> int:
    """Fly in SITL (sim/sitl.py), then, with --plot, draw the flight log it wrote (the simulator never imports
    the plotter). A flight that ended on an error in the flight code is not plotted."""
    from pathlib import Path

    from sim.sitl import run_sitl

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flightstack",
        description="Finite-time sliding-mode flight stack (MPU-9250 + PCA9685 on a Raspberry Pi, or SITL).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (_add_check_config, _add_gains, _add_bench, _add_sitl, _add_run, _add_keygen, _add_params):
        add(sub)
    from flightstack.tools import deploy_cli, experiment_cli
    from flightstack.tools import plot as plot_cmd

    plot_cmd.register(sub)
    deploy_cli.register(sub)
    experiment_cli.register(sub)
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
    g.add_argument("--delta", type=float, default=0.0, help="bound delta on |int s + sigma/c| (default 0)")
    g.add_argument("--json", action="store_true")
    g.set_defaults(func=cmd_gains_reach_time)
    g = gsub.add_parser("from-pid", help="print finite-time gains (YAML overlay) renamed from PID gains by (25)")
    for name in ("kp1", "kp2", "ki", "kd"):
        g.add_argument(f"--{name}", type=float, required=True)
    g.add_argument("--alpha", type=float, default=1.0)
    g.add_argument("--beta", type=float, default=1.0)
    g.add_argument("--band", type=float, default=0.0)
    g.add_argument("--loop", choices=("attitude", "position"), default="attitude")
    g.set_defaults(func=cmd_gains_from_pid)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: control, plant, or the whole stack (default)")
    p.add_argument("what", nargs="?", default="stack", choices=("stack", "control", "plant", "jitter"))
    add_config_options(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--seconds", type=float, default=None, help="simulated seconds / run length")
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
                   help="inject a fault at T s after the loops start (repeatable); kinds: mocap-loss, mocap-axes, "
                        "mocap-restart, i2c-nack, imu-stuck, gyro-bias, motor-efficiency, wind-gust, loop-stall, "
                        "torque, gcs-loss (sim/world/faults.py)")
    p.add_argument("--plot", metavar="FILE.png", default=None, help="plot the flight at the end (needs --log)")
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
    p.add_argument("--log", metavar="DIR", default=None)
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
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # the reader of stdout went away (`... | head`): no traceback, nothing more to say
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the interpreter's final flush fails too
        return 141  # 128 + SIGPIPE, what a shell reports for a process killed by a broken pipe


if __name__ == "__main__":
    sys.exit(main())
