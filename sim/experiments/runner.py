"""Running the cases: one case in lockstep SITL (`run_case`), many through the campaigns' local executor
(`run_cases`, sim/campaign/executors.py), the scenarios' cases with a progress bar and their rows
(`run_experiments`).

Every Sitl binds its mocap receiver to port 0, so concurrent runs in several processes do not collide, and a
lockstep flight is deterministic for its seed: the pool changes the wall time, never a result.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterable, Sequence
from typing import Any

from flightstack.config import Config
from sim.experiments.cases import (
    NOISE_GYRO_RADS,
    Case,
    CaseResult,
    Results,
    build_mission,
    case_config,
    duration_guess,
    fixture_config,
)
from sim.experiments.measures import Flown, measure
from sim.experiments.recording import ExperimentRecorder, takeover
from sim.experiments.scenarios import Scenario, resolve, scenario_rows
from sim.sitl import Sitl


class Progress:
    """A plain-text progress bar on a stream (stderr): redrawn in place on a terminal, one line per run
    otherwise (CI logs)."""

    def __init__(self, total: int, stream: Any = None, width: int = 30):
        self.total, self.done, self.width = total, 0, width
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()

    def update(self, text: str) -> None:
        self.done += 1
        n = int(self.width * self.done / max(1, self.total))
        line = (
            f"[{'#' * n}{'.' * (self.width - n)}] {self.done}/{self.total} "
            f"{time.perf_counter() - self.t0:5.1f} s  {text}"
        )
        if self.tty:
            self.stream.write("\r\033[K" + line)
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def run_case(base: Config, case: Case, seed: int, timeout_s: float = 120.0) -> CaseResult:
    """Fly one case in lockstep SITL (at most timeout_s of simulated time) and measure it."""
    wall0 = time.perf_counter()
    cfg = case_config(base, case)
    mission = build_mission(case, cfg)
    fly_cfg, swap = cfg, None
    if case.mission == "roll-step":
        # Every controller starts the level command from the same state: the -30 deg hold is flown by the
        # HOLD_PID fixture (its angle integral holds -30 deg against the centre-of-mass torque) and the case's
        # controller takes over, reset, at the level command: the paper's initial-condition response
        # (Figs. 5a / 7a: -30 deg at rest, controller memory empty).
        fly_cfg, swap = fixture_config(cfg), takeover(cfg, mission)
    rec = ExperimentRecorder(NOISE_GYRO_RADS if case.noise else None, swap)
    try:
        sitl = Sitl(fly_cfg, mission, seed=seed, lockstep=True, mocap_port=0)
        sitl.recorder = rec
        summary = sitl.run(timeout_s=timeout_s)
    except Exception as exc:  # noqa: BLE001 -- reported in the result (a stack's exception need not pickle)
        note = f"error: {type(exc).__name__}: {exc}"
        return CaseResult(case, seed, {}, note=note, wall_s=time.perf_counter() - wall0)
    res = _verdict(case, seed, summary, mission.finished)
    try:
        if swap is not None and not math.isfinite(rec.swap_t_s):
            raise ValueError("the level command was never given")
        measure(res, Flown(cfg, mission, rec.arrays(), rec.swap_t_s))
    except (LookupError, ValueError) as exc:  # the flight ended before the manoeuvre (a crash)
        res.note = (res.note + "; " if res.note else "") + f"not measured: {exc}"
    res.wall_s = time.perf_counter() - wall0
    return res


def _verdict(case: Case, seed: int, summary: dict[str, Any], finished: bool) -> CaseResult:
    """The result before measuring: crashed or not, and a note if the mission did not finish.

    A case's mission ends in the air by design (nothing is measured on the way down), so the SITL's run-on
    shows the drop after it; only a crash while the case was flying counts."""
    crashed = bool(summary["crashed"]) and summary["stop"]["reason"] == "crash"
    res = CaseResult(case, seed, {}, crashed=crashed)
    if crashed:
        res.note = f"crashed: {summary['crash_reason']}"
    elif not finished:
        res.note = "mission did not finish"
    return res


def run_cases(
    base: Config, cases: Sequence[Case], seeds: Sequence[int], jobs: int = 1, progress: Progress | None = None
) -> Results:
    """Fly every (case, seed); jobs > 1 runs them in that many processes. Returns {(case, seed): result}."""
    tasks = [(c, s) for c in cases for s in seeds]
    out: Results = {}

    def note(r: CaseResult) -> None:
        out[(r.case, r.seed)] = r
        if progress is not None:
            progress.update(f"{r.case.describe()} seed {r.seed}" + (f"  [{r.note}]" if r.note else ""))

    # Longest flights first: the pool then ends with short ones and the cores stay busy. The campaigns' local
    # executor (sim/campaign/executors.py) runs them: in this process for one job, else a process pool.
    from sim.campaign.executors import Failure, LocalExecutor

    order = tasks if jobs <= 1 else sorted(tasks, key=lambda cs: -duration_guess(cs[0]))
    for i, r in LocalExecutor(jobs).imap_unordered(_run_task, [(base, c, s) for c, s in order]):
        if isinstance(r, Failure):
            r = CaseResult(order[i][0], order[i][1], {}, note=f"error: {r}")
        note(r)
    return out


def _run_task(task: tuple[Config, Case, int]) -> CaseResult:
    """run_case of one (base, case, seed): the executor's one-argument form."""
    return run_case(*task)


def run_experiments(
    names: Iterable[str], base: Config, seeds: Sequence[int], jobs: int = 1, progress: bool | Progress = False
) -> tuple[list[dict[str, Any]], Results, list[Scenario]]:
    """Run the named scenarios ('all' for every one): (rows, per-run results, scenarios). A case several
    scenarios use flies once per seed."""
    scenarios = resolve(names)
    cases = list(dict.fromkeys(c for sc in scenarios for c in sc.cases))
    bar = progress if isinstance(progress, Progress) else None
    if progress and bar is None:
        bar = Progress(len(cases) * len(seeds))
    results = run_cases(base, cases, seeds, jobs, bar)
    rows = [r for sc in scenarios for r in scenario_rows(sc, results, seeds)]
    return rows, results, scenarios
