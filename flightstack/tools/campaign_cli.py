"""`flightstack campaign FILE.yaml`: a Monte Carlo campaign of lockstep SITL flights, locally in a process pool
(default; no server) or on Dask (``--scheduler tcp://HOST:8786``, ``--dask-local N``). The options are declared
here; sim/campaign/command.py runs the command (its docstring gives the exit codes).
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="Monte Carlo campaign: seeded SITL flights over swept parameters, "
                                        "locally or on a Dask cluster (sim/campaign/)")
    p.add_argument("file", metavar="FILE.yaml", help="the campaign file (e.g. config/campaigns/com-wind.yaml)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="results directory (default campaign-results/NAME); an existing one is resumed")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="local worker processes (default: the cores; 1 = in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="a running Dask scheduler, e.g. tcp://HOST:8786 (needs flightstack[cluster])")
    where.add_argument("--dask-local", type=int, default=None, metavar="N",
                       help="a Dask LocalCluster of N worker processes (needs flightstack[cluster])")
    p.add_argument("--fresh", action="store_true", help="discard the results in --out and start over")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="fly at most N of the runs left now")
    p.add_argument("--check", action="store_true", help="validate the file and print the plan; fly nothing")
    p.add_argument("--replay", metavar="RUN_ID", default=None,
                   help="fly this one run again (the worst seeds print the command) and print its summary")
    p.add_argument("--log", metavar="DIR", default=None, help="with --replay: write the flight log to DIR")
    p.add_argument("--parquet", action="store_true", help="also write results.parquet (needs pyarrow)")
    p.add_argument("--no-plots", action="store_true", help="no plot per swept axis")
    p.add_argument("--json", action="store_true", help="print the per-cell aggregation as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=cmd_campaign)


def cmd_campaign(args: argparse.Namespace) -> int:
    """The command (sim/campaign/command.py; the flight path never imports sim)."""
    from sim.campaign.command import campaign_command

    return campaign_command(args)
