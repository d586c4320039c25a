"""Executors: where the flights of a campaign (and of `flightstack experiment`) run.

Both hand every item to a top-level function in some process and give the results back as they finish; neither
queues, schedules or talks to a worker itself, that is the engine's:

- `LocalExecutor(workers)`: the default, embedded, no server. One worker flies in this process; more fly in a
  `concurrent.futures.ProcessPoolExecutor`. A worker process that dies (killed, out of memory) breaks the pool:
  the pool is started again for the items whose results had not come back (at most `restarts` times), so a
  result is neither lost nor given twice.
- `DaskExecutor(address)`: Dask distributed (the optional extra ``pip install 'flightstack[cluster]'``).
  ``address`` is a running scheduler (``tcp://HOST:8786``: a user starts ``dask scheduler`` and ``dask worker
  tcp://HOST:8786 --nthreads 1`` on each machine, as Dask documents); None starts a `LocalCluster` of
  `workers` processes with one thread each. Dask reruns the task of a worker lost mid-run on another worker
  (``distributed.scheduler.allowed-failures``, 3 by default); a task that has killed that many workers comes back
  as a failure of its item (no record: the campaign resumed retries it).

`imap_unordered(fn, items)` yields ``(index, result)`` as each item finishes, or ``(index, exception)`` for an
item the executor could not run (`Failure`); fn itself should not raise (`sim.campaign.flight.fly` does not).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol


class Failure(Exception):
    """An item the executor could not run (its worker died too often, the cluster went away)."""


class Executor(Protocol):
    name: str
    workers: int

    def imap_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]: ...

    def close(self) -> None: ...


class LocalExecutor:
    """In this process (workers=1) or a local process pool (workers > 1)."""

    def __init__(self, workers: int | None = None, restarts: int = 3):
        self.workers = max(1, workers if workers is not None else (os.cpu_count() or 1))
        self.name = f"local x{self.workers}"
        self.restarts = restarts

    def imap_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        if self.workers == 1 or len(items) <= 1:
            for i, item in enumerate(items):
                yield i, fn(item)
            return
        pending = dict(enumerate(items))
        for _ in range(self.restarts + 1):
            # At most `workers` items in flight: a broken pool then loses the results of those alone (they are
            # given again to the next pool), and a Ctrl-C leaves little work to cancel.
            with ProcessPoolExecutor(max_workers=self.workers) as pool:
                todo = iter(list(pending))
                running = {}
                try:
                    while True:
                        while len(running) < 2 * self.workers:
                            i = next(todo, None)
                            if i is None:
                                break
                            running[pool.submit(fn, pending[i])] = i
                        if not running:
                            return
                        done, _ = wait(running, return_when=FIRST_COMPLETED)
                        for fut in done:
                            i = running.pop(fut)
                            result = fut.result()
                            del pending[i]
                            yield i, result
                except BrokenProcessPool:
                    continue  # a worker process died: a new pool for what has not come back
                finally:
                    for fut in running:
                        fut.cancel()
        for i in pending:
            yield i, Failure(f"the local process pool broke {self.restarts + 1} times (a worker process died)")

    def close(self) -> None:
        pass


class DaskExecutor:
    """Dask distributed: a scheduler at `address`, or a LocalCluster of `workers` single-threaded processes."""

    def __init__(self, address: str | None = None, workers: int = 2):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise Failure("the Dask executor needs the cluster extra: pip install 'flightstack[cluster]'") from None
        self.cluster = None
        if address is None:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None)
            self.client = Client(self.cluster)
        else:
            self.client = Client(address, timeout="10s")
        self.workers = len(self.client.scheduler_info()["workers"]) or workers
        self.name = f"dask {'LocalCluster' if address is None else address} x{self.workers}"

    def imap_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed

        # pure=False: two items that pickle alike are still two flights (Dask would otherwise share one result).
        futures = self.client.map(fn, list(items), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                i = index[fut.key]
                try:
                    yield i, fut.result()
                except Exception as exc:  # noqa: BLE001 -- KilledWorker, a lost scheduler: the item's failure
                    yield i, Failure(f"{type(exc).__name__}: {exc}")
                fut.release()
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(workers: int | None = None, scheduler: str | None = None, dask_local: int | None = None) -> Any:
    """The executor a command line asks for: --scheduler ADDRESS, --dask-local N, else local --workers N."""
    if scheduler is not None:
        return DaskExecutor(scheduler)
    if dask_local is not None:
        return DaskExecutor(None, dask_local)
    return LocalExecutor(workers)
