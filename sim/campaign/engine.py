"""Running a campaign: the runs not in the store yet, handed to an executor, each record stored as it comes back,
with progress on stderr (runs done / total, rate, ETA, failures so far).

Ctrl-C (KeyboardInterrupt) stops the campaign with every record that came back on disk; the same command
resumes it and skips them. Results come back in any order: the store keys them by run, and `ordered` gives the
records in the campaign's order whatever executor flew them.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

from sim.campaign.executors import Executor, Failure
from sim.campaign.flight import Job, fly
from sim.campaign.spec import Campaign
from sim.campaign.store import ResultStore
from sim.campaign.sweep import Run, expand


class Progress:
    """runs done/total, flights per minute, ETA and failures so far, on a stream (stderr): redrawn in place on
    a terminal, one line per run otherwise (CI logs)."""

    def __init__(self, total: int, already: int = 0, stream: TextIO | None = None):
        self.total, self.done, self.failed, self.flown = total, already, 0, 0
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()

    def update(self, record: dict[str, Any] | None, text: str = "") -> None:
        self.done += 1
        self.flown += 1
        if record is None or record.get("error") or not record["metrics"].get("ok", False):
            self.failed += 1
        elapsed = time.perf_counter() - self.t0
        rate = self.flown / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        line = (f"{self.done}/{self.total} runs  {60 * rate:.1f} flights/min  ETA {_duration(eta)}  "
                f"failures {self.failed}" + (f"  {text}" if text else ""))
        if self.tty:
            self.stream.write("\r\033[K" + line + ("\n" if self.done >= self.total else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _duration(s: float) -> str:
    if s == float("inf"):
        return "?"
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def job(c: Campaign, run: Run, log_dir: str | None = None) -> Job:
    return Job(c.base_doc, c.base_sources, c.mission, c.mission_doc, c.duration_s, c.timeout_s, c.fixed, c.faults,
               run, log_dir)


@dataclass
class Outcome:
    """What run_campaign did: runs in the campaign, held before, flown now, lost (the executor could not run
    them: not stored, the next run of the command retries them), and whether Ctrl-C stopped it."""

    total: int
    skipped: int
    flown: int = 0
    lost: list[str] = field(default_factory=list)
    interrupted: bool = False


def run_campaign(c: Campaign, executor: Executor, store: ResultStore, progress: Progress | bool = True,
                 limit: int | None = None, log_dir: str | None = None) -> Outcome:
    """Fly every run of the campaign not in the store (at most `limit` of them), storing each as it ends."""
    runs = expand(c)
    todo = [r for r in runs if r.run_id not in store]
    out = Outcome(len(runs), len(runs) - len(todo))
    if limit is not None:
        todo = todo[:limit]
    bar = progress if isinstance(progress, Progress) else (
        Progress(len(runs), out.skipped) if progress else None)
    if not todo:
        return out
    try:
        for i, result in executor.imap_unordered(fly, [job(c, r, log_dir) for r in todo]):
            if isinstance(result, Failure):
                out.lost.append(todo[i].run_id)
                if bar is not None:
                    bar.update(None, f"seed {todo[i].seed}: {result}")
                continue
            store.add(result)
            out.flown += 1
            if bar is not None:
                bar.update(result, f"[{result['error']}]" if result.get("error") else "")
    except KeyboardInterrupt:
        out.interrupted = True
    return out


def ordered(c: Campaign, store: ResultStore) -> list[dict[str, Any]]:
    """The stored records of the campaign's runs, in the campaign's order (cells, then seeds)."""
    return [store.records[r.run_id] for r in expand(c) if r.run_id in store.records]
