"""`flightstack bench campaign`: flights per minute of one small campaign on the local executor with 1 and 2
workers and on a Dask LocalCluster with 2 workers, side by side in one run, and each executor's overhead per
flight.

Every executor flies the same runs (a short hover: take off to 1 m, hold 1 s, land; about 5 s simulated) in
`repeats` rounds, interleaved (local 1, local 2, dask 2, local 1, ...) so a load that comes and goes on a shared
machine hits all three alike; the figures are medians over the rounds. The overhead per flight is the wall time
per flight beyond the flights' own time: (wall x workers - the sum of the records' flight seconds) / flights,
i.e. what starting workers, shipping jobs and results and idling at the end cost each flight. The Dask cluster is
started once, outside the timed rounds (a user's cluster is already running); the local pool starts in each
round (it is started per campaign). The records of every executor are compared: they must be identical.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from sim.campaign.engine import job
from sim.campaign.flight import fly
from sim.campaign.spec import load_campaign
from sim.campaign.sweep import expand

BENCH_CAMPAIGN = """\
name: bench
base: {base}
mission: {mission}
sweep:
  grid:
    control.attitude.controller: [ftsmc, asmc]
seeds: {seeds}
"""
MISSION = """\
mission:
  - takeoff: {altitude_m: 1.0, speed_mps: 1.0}
  - hold: {duration_s: 1.0}
  - land: {speed_mps: 0.4}
"""


def _round(executor: Any, jobs: list[Any]) -> tuple[float, list[dict[str, Any]]]:
    t0 = time.perf_counter()
    records = [r for _, r in executor.imap_unordered(fly, jobs)]
    return time.perf_counter() - t0, records


def bench_campaign(cfg: Any, flights: int = 8, repeats: int = 3) -> dict[str, Any]:
    """The figures (module docstring). cfg: the configuration the command line loaded (its first file is the
    campaign's base)."""
    from sim.campaign.executors import DaskExecutor, Failure, LocalExecutor

    # absolute: the campaign file lives in a temporary folder, and a relative base is read relative to it
    base = str(Path(cfg.sources[0]).resolve()) if cfg.sources else str(Path(__file__).resolve().parents[2] / "config" / "quad.yaml")
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "m.yaml").write_text(MISSION)
        path = Path(d) / "bench.yaml"
        path.write_text(BENCH_CAMPAIGN.format(base=base, mission=Path(d) / "m.yaml", seeds=max(1, flights // 2)))
        camp = load_campaign(path)
    jobs = [job(camp, r) for r in expand(camp)]
    executors: dict[str, Any] = {"local_1": LocalExecutor(1), "local_2": LocalExecutor(2)}
    note = ""
    try:
        executors["dask_local_2"] = DaskExecutor(None, 2)
    except Failure as exc:
        note = f"dask_local_2 not run: {exc}"
    walls: dict[str, list[float]] = {k: [] for k in executors}
    overheads: dict[str, list[float]] = {k: [] for k in executors}
    flight_walls: dict[str, list[float]] = {k: [] for k in executors}
    reference = None
    identical = True
    try:
        for _ in range(repeats):
            for name, ex in executors.items():
                wall, records = _round(ex, jobs)
                flown = sum(r["timing"]["wall_s"] for r in records)
                flight_walls[name] += [r["timing"]["wall_s"] for r in records]
                walls[name].append(wall)
                overheads[name].append((wall * ex.workers - flown) / len(records))
                same = sorted(({k: v for k, v in r.items() if k != "timing"} for r in records),
                              key=lambda r: r["run_id"])
                reference = same if reference is None else reference
                identical = identical and same == reference
    finally:
        for ex in executors.values():
            ex.close()
    out: dict[str, Any] = {
        name: {"flights_per_min": round(60 * len(jobs) / statistics.median(w), 1),
               "overhead_per_flight_s": round(statistics.median(overheads[name]), 3),
               "flight_wall_s": round(statistics.median(flight_walls[name]), 3),
               "wall_s": round(statistics.median(w), 2)}
        for name, w in walls.items()}
    out.update(flights=len(jobs), repeats=repeats, records_identical=identical, cores=os.cpu_count(),
               load_avg_1min=round(os.getloadavg()[0], 2),
               method="medians over interleaved rounds; overhead = (wall x workers - sum of flight walls) / flights;"
                      " flight_wall_s = one flight's own wall time in its worker (it grows when the cores are"
                      " shared); the machine may be shared (see load_avg_1min)")
    if note:
        out["note"] = note
    return out
