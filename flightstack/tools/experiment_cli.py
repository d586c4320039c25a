"""`flightstack experiment` (the paper's section IV rerun in SITL) and `flightstack tune` (finite-time gains
searched by simulation). `register(subparsers)` adds both subcommands to the `flightstack` parser.

Both need the simulated world, so `sim` is imported inside the command functions only: building the parser
(and `flightstack run` on the Pi) never loads the simulator.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from flightstack.config import Config
from flightstack.tools.cli_common import add_config_options

EXIT_TARGETS = 3  # `experiment --check`: a reproduction target was missed
#: --seeds at most: `all` flies ~36 flights per seed (1000 seeds: ~1 h on 2 cores); more is a typo.
MAX_SEEDS = 1000
#: --jobs at most, per core: each job is a SITL process; thousands of them (a typo) would take the machine down.
JOBS_PER_CORE = 4


def register(subparsers: Any) -> None:
    """Add the `experiment` and `tune` subcommands to the subparsers of the `flightstack` parser."""
    p = subparsers.add_parser(
        "experiment",
        help="rerun the paper's experiments (section IV) in SITL and compare with its figures",
        description="Fly the paper's scenarios in lockstep SITL (in parallel over the cores) and print "
        "each metric beside the paper's figure. Scenarios: see --list.",
    )
    p.add_argument("names", nargs="*", metavar="NAME", help="scenario name(s), or 'all'")
    add_config_options(p)
    p.add_argument("--list", action="store_true", help="list the scenarios and exit")
    p.add_argument(
        "--json",
        metavar="FILE",
        default=None,
        help="write the rows {scenario, metric, controller, value, paper_value, seeds, mean, std, ...}",
    )
    p.add_argument(
        "--plots", metavar="DIR", default=None, help="write one PNG per scenario (needs matplotlib)"
    )
    p.add_argument(
        "--seeds", type=int, default=1, metavar="N", help="fly every case with N seeds (mean and std)"
    )
    p.add_argument(
        "--seed", type=int, default=None, help="first seed (default: sim.seed of the configuration)"
    )
    p.add_argument(
        "--jobs", type=int, default=None, metavar="N", help="parallel SITL processes (default: cores)"
    )
    p.add_argument(
        "--check",
        action="store_true",
        help=f"exit {EXIT_TARGETS} if a reproduction target is missed (see the 'targets' section)",
    )
    p.set_defaults(func=cmd_experiment)

    p = subparsers.add_parser(
        "tune",
        help="search the finite-time gains of one loop (roll+pitch or x+y) by SITL simulation, write a YAML overlay",
        description="Start from the Table 2 PID gains renamed by (25) and run a seeded compass search on "
        "|settling - target| + overshoot, high-CoM and wind penalties (sim/tune.py).",
    )
    add_config_options(p)
    _tune_arguments(p)
    p.set_defaults(func=cmd_tune)


def _tune_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--loop", choices=("attitude", "position"), required=True)
    p.add_argument(
        "--target-settling",
        type=float,
        default=None,
        metavar="S",
        help="target 2 %% settling time [s] (default: Table 3: 0.8 attitude, 3.6 position)",
    )
    p.add_argument(
        "--max-overshoot",
        type=float,
        default=None,
        metavar="PCT",
        help="overshoot above this is penalised [%%] (default: 2 attitude, 1 position)",
    )
    p.add_argument(
        "--out", metavar="FILE", default=None, help="write the YAML overlay here (default: print it)"
    )
    p.add_argument(
        "--budget",
        type=int,
        default=30,
        metavar="N",
        help="objective evaluations, 2 SITL flights each (default 30)",
    )
    p.add_argument("--seed", type=int, default=1, help="seed of the search and of the simulated world")
    p.add_argument("--allow-beta-one", action="store_true",
                   help="let the search propose beta = 1 (a linear reaching law: no finite-time guarantee); by "
                        "default beta <= 0.95")


def cmd_experiment(args: argparse.Namespace, base: Config) -> int:
    from sim import experiments as ex

    if args.list or not args.names:
        for sc in ex.SCENARIOS.values():
            print(f"{sc.name:<13} {sc.title}")
        if not args.list:
            print("\nusage: flightstack experiment NAME [NAME ...] | all", file=sys.stderr)
            return 2
        return 0
    try:
        ex.resolve(args.names)
    except KeyError as exc:
        print(f"error: {exc.args[0]}", file=sys.stderr)
        return 2
    if not 1 <= args.seeds <= MAX_SEEDS:
        print(f"error: --seeds: expected 1..{MAX_SEEDS}, found {args.seeds}", file=sys.stderr)
        return 2
    if args.seed is not None and not 0 <= args.seed <= 2**32 - args.seeds:
        print(f"error: --seed: expected 0..{2**32 - args.seeds} (the seeds are 32-bit), found {args.seed}",
              file=sys.stderr)
        return 2
    if args.plots and Path(args.plots).exists() and not Path(args.plots).is_dir():
        print(f"error: --plots {args.plots}: expected a directory, found a file", file=sys.stderr)
        return 2
    max_jobs = JOBS_PER_CORE * (os.cpu_count() or 1)
    if args.jobs is not None and not 1 <= args.jobs <= max_jobs:
        print(f"error: --jobs: expected 1..{max_jobs} ({JOBS_PER_CORE} per core), found {args.jobs}", file=sys.stderr)
        return 2
    p = base.sim.plant
    if not any((p.com_roll_z, p.com_roll_y, p.com_pitch_z, p.com_pitch_x)):
        print(
            "warning: the configuration has no centre-of-mass offset (sim.plant.com_*): the high-CoM "
            "cases fly the nominal vehicle",
            file=sys.stderr,
        )
    seed0 = base.sim.seed if args.seed is None else args.seed
    seeds = list(range(seed0, seed0 + args.seeds))
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    rows, results, scenarios = ex.run_experiments(args.names, base, seeds, jobs=jobs, progress=True)
    print(ex.format_table(rows))
    problems = [r for r in results.values() if r.note]
    for r in sorted(problems, key=lambda r: (r.case.describe(), r.seed)):
        print(f"note: {r.case.describe()} seed {r.seed}: {r.note}")
    checks = ex.check_targets(rows)
    print("\ntargets:")
    print(ex.format_targets(checks))
    if args.json:
        print(f"JSON: {ex.write_json(rows, args.json)}")
    if args.plots:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            print("warning: matplotlib is not installed: no plots (pip install matplotlib)", file=sys.stderr)
        else:
            for path in ex.write_plots(scenarios, results, seeds, args.plots):
                print(f"plot: {path}")
    if any(r.crashed or r.note.startswith("error") for r in problems):
        return 1
    if args.check and any(ok is False for _, ok, _ in checks):
        return EXIT_TARGETS
    return 0


def cmd_tune(args: argparse.Namespace, cfg: Config) -> int:
    from sim.tune import run_tune

    if args.budget < 1:
        print("error: --budget must be >= 1", file=sys.stderr)
        return 2
    for name, value in (("--target-settling", args.target_settling), ("--max-overshoot", args.max_overshoot)):
        if value is not None and not (math.isfinite(value) and value > 0.0):
            print(f"error: {name}: expected a number > 0, found {value:g}", file=sys.stderr)
            return 2
    if args.out and Path(args.out).is_dir():
        print(f"error: --out {args.out}: expected a file, found a directory", file=sys.stderr)
        return 2
    return run_tune(args, cfg)
