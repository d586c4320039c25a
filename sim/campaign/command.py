"""`flightstack campaign FILE.yaml` (registered by flightstack/tools/campaign_cli.py): check the file, fly the
runs not held yet through the executor asked for, store, aggregate, print the table and the worst seeds, plot.

Exit codes: 0 every run asked for (all of them, or --limit N) has its record; 1 some runs could not be run by the
executor (no record: the same command retries them); 2 a bad campaign file or option (every problem named,
nothing flew); 130 stopped by Ctrl-C (the records so far are kept: the same command resumes).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

EXIT_LOST, EXIT_USAGE, EXIT_INTERRUPTED = 1, 2, 130
#: --workers / --dask-local at most, per core of this machine (each is a local SITL process).
WORKERS_PER_CORE = 4


def _error(text: str) -> int:
    print(f"error: {text}", file=sys.stderr)
    return EXIT_USAGE


def campaign_command(args: argparse.Namespace) -> int:
    """`flightstack campaign` (the module docstring gives the exit codes)."""
    from sim.campaign.spec import CampaignError, load_campaign
    from sim.campaign.sweep import expand

    for opt in ("workers", "dask_local", "limit"):
        value = getattr(args, opt)
        if value is not None and value < 1:
            return _error(f"--{opt.replace('_', '-')}: expected an integer >= 1, found {value}")
    max_local = WORKERS_PER_CORE * (os.cpu_count() or 1)
    for opt in ("workers", "dask_local"):
        value = getattr(args, opt)
        if value is not None and value > max_local:  # local processes: a typo must not fork thousands
            return _error(f"--{opt.replace('_', '-')}: expected 1..{max_local} ({WORKERS_PER_CORE} per core on "
                          f"this machine; more workers than that belong on a Dask cluster: --scheduler), "
                          f"found {value}")
    try:
        camp = load_campaign(args.file)
    except CampaignError as exc:
        n = len(exc.problems)
        print(f"campaign file error ({n} problem{'s' if n != 1 else ''}):", file=sys.stderr)
        for line in exc.problems:
            print(f"  {line}", file=sys.stderr)
        return EXIT_USAGE
    runs = expand(camp)
    if args.check:
        print(f"OK {camp.path}: {camp.name}: {camp.n_cells} cells x {len(camp.seeds)} seeds = {len(runs)} runs "
              f"of mission {Path(camp.mission).name}")
        for key in camp.swept_keys:
            print(f"  axis {key}")
        return 0
    if args.replay is not None:
        return _replay(camp, runs, args)
    return _run(camp, args)


def _replay(camp: Any, runs: list[Any], args: argparse.Namespace) -> int:
    from sim.campaign.engine import job
    from sim.campaign.flight import fly_with_summary
    from sim.sitl import exit_code, format_summary

    run = next((r for r in runs if r.run_id == args.replay), None)
    if run is None:
        return _error(f"--replay: expected a run id of {camp.path} (the worst seeds list them), "
                      f"found {args.replay!r}")
    record, summary = fly_with_summary(job(camp, run, args.log))
    axes = ", ".join(f"{k}={v}" for k, v in run.params) or "(no axes)"
    print(f"run {run.run_id}: seed {run.seed}, {axes}")
    if summary is None:
        print(f"error: {record['error']}", file=sys.stderr)
        return 1
    print(format_summary(summary))
    print(json.dumps(record["metrics"], indent=2))
    if args.log:
        print(f"flight log in {Path(args.log) / run.run_id}")
    return exit_code(summary)


def _run(camp: Any, args: argparse.Namespace) -> int:
    from sim.campaign.aggregate import aggregate, format_table, format_worst
    from sim.campaign.engine import ordered, run_campaign
    from sim.campaign.executors import Failure, make_executor
    from sim.campaign.store import ResultStore, StoreError, write_parquet
    from sim.campaign.sweep import fingerprint

    out = Path(args.out or Path("campaign-results") / camp.name)
    try:
        store = ResultStore(out, camp.name, fingerprint(camp), fresh=args.fresh)
    except (StoreError, OSError) as exc:
        return _error(str(exc))
    try:
        try:
            executor = make_executor(args.workers, args.scheduler, args.dask_local)
        except (Failure, OSError) as exc:  # no Dask installed, a scheduler that does not answer
            return _error(f"{exc}")
        print(f"campaign {camp.name}: {camp.n_cells} cells x {len(camp.seeds)} seeds on {executor.name}, "
              f"results in {store.path}" + (f" ({len(store.records)} held: resumed)" if store.records else ""),
              file=sys.stderr)
        if threading.current_thread() is threading.main_thread():
            # Ctrl-C / SIGINT stops the campaign (exit 130, the records kept) even when the command was started with
            # SIGINT ignored (a background job of a non-interactive shell: `flightstack campaign ... &`), where Python
            # installs no handler of its own and the campaign ran on to its end
            signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            logs = str(out / "logs") if camp.log else None  # log: true in the file: DIR/logs/RUN_ID/
            outcome = run_campaign(camp, executor, store, progress=not args.quiet, limit=args.limit, log_dir=logs)
        finally:
            executor.close()
    finally:
        store.close()
    records = ordered(camp, store)
    cells = aggregate(camp, records)
    (out / "summary.json").write_text(json.dumps(cells, indent=1))
    table = format_table(camp, cells)
    (out / "table.txt").write_text(table + "\n\n" + format_worst(cells, camp.worst_by) + "\n")
    if args.json:
        print(json.dumps(cells, indent=1))
    else:
        print(table)
        print(format_worst(cells, camp.worst_by))
    if args.parquet:
        try:
            print(f"parquet: {write_parquet(records, out / 'results.parquet')}")
        except ImportError:
            print("warning: --parquet needs pyarrow (pip install 'flightstack[cluster]'); results.jsonl has "
                  "every record", file=sys.stderr)
    if not args.no_plots and records:
        try:
            from sim.campaign.plots import plot_axes

            for path in plot_axes(camp, cells, out):
                print(f"plot: {path}")
        except ImportError:
            print("warning: plots need matplotlib (pip install 'flightstack[plot]')", file=sys.stderr)
    held = len(records)
    print(f"{held}/{outcome.total} runs recorded in {store.path} ({outcome.flown} flown now, "
          f"{outcome.skipped} held before)", file=sys.stderr)
    if outcome.interrupted:
        print("interrupted: the same command resumes (runs recorded are skipped)", file=sys.stderr)
        return EXIT_INTERRUPTED
    if outcome.lost:
        print(f"{len(outcome.lost)} runs could not be run by the executor; the same command retries them",
              file=sys.stderr)
        return EXIT_LOST
    return 0
