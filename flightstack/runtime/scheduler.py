"""One-thread fixed-rate scheduler: tasks on absolute deadlines, I/O dispatched from an epoll wait (`selectors`
where there is no epoll).

Each task has a period in integer nanoseconds computed from its rate as a fraction, so deadline k is
start + k * 1e9 / rate exactly (no drift, no accumulated rounding). The scheduler always runs the task with the
earliest deadline; between deadlines it waits on the injected clock, which calls back into `poll()` so that sockets
are drained as data arrives. Per task it records the lateness of each start and the compute time of each tick
(histogram + max) and counts overruns (a tick that ends after the task's next deadline), both since the start and
over the last second (`TaskStats.recent`, what the pre-arm timing check reads: one hiccup at start-up must not
refuse arming for good).

Lateness and overruns are measured on the injected clock: the wall clock on the Pi and in real-time SITL (the
simulated clock then reports wall-derived time, sim/world/lockstep.py), simulated time in lockstep SITL (where they are 0
except under a simulated stall).
"""

from __future__ import annotations

import bisect
import math
import select
import selectors
import time
from dataclasses import dataclass
from fractions import Fraction
from typing import Callable, Protocol

_perf_ns = time.perf_counter_ns

# Histogram bin edges in microseconds: 1 µs resolution to 100 µs, then coarser up to 1 s.
_EDGES_US: list[float] = (
    [float(x) for x in range(0, 100)]
    + [float(x) for x in range(100, 1000, 10)]
    + [float(x) for x in range(1000, 10000, 100)]
    + [float(x) for x in range(10000, 100000, 1000)]
    + [float(x) for x in range(100000, 1000001, 10000)]
)


class Clock(Protocol):
    def now_ns(self) -> int: ...

    def wait_until(self, deadline_ns: int, poll: Callable[[float], None]) -> None: ...

    def sleep(self, seconds: float) -> None: ...


class Histogram:
    """Fixed-bin histogram of durations in µs (no allocation per sample)."""

    __slots__ = ("counts", "n", "max_us", "total_us")

    def __init__(self) -> None:
        self.counts = [0] * (len(_EDGES_US) + 1)
        self.n = 0
        self.max_us = 0.0
        self.total_us = 0.0

    def add(self, value_us: float) -> None:
        self.counts[bisect.bisect_right(_EDGES_US, value_us)] += 1
        self.n += 1
        self.total_us += value_us
        if value_us > self.max_us:
            self.max_us = value_us

    def quantile(self, q: float) -> float:
        """Upper edge of the bin that holds quantile q (a conservative estimate), µs."""
        return _quantile(self.counts, self.n, self.max_us, q)

    def clear(self) -> None:
        counts = self.counts
        for i in range(len(counts)):
            counts[i] = 0
        self.n = 0
        self.max_us = 0.0
        self.total_us = 0.0

    def summary(self) -> dict[str, float]:
        return {
            "n": self.n,
            "p50_us": self.quantile(0.5),
            "p99_us": self.quantile(0.99),
            "p999_us": self.quantile(0.999),
            "max_us": round(self.max_us, 1),
            "mean_us": round(self.total_us / self.n, 2) if self.n else 0.0,
        }


def _quantile(counts: list[int], n: int, max_us: float, q: float) -> float:
    if n == 0:
        return 0.0
    target = q * n
    acc = 0
    for i, c in enumerate(counts):
        acc += c
        if acc >= target and c:
            return _EDGES_US[i] if i < len(_EDGES_US) else max_us
    return max_us


class RecentWindow:
    """Lateness (µs) and overruns of roughly the last window_s to 2 * window_s seconds (task clock): two
    histograms take turns, the older one cleared when the newer one is window_s old. For checks that must see the
    present, not remember a start-up hiccup for ever (the pre-arm timing check)."""

    __slots__ = ("window_ns", "hists", "overrun_counts", "turn_ns", "cur")

    def __init__(self, window_s: float = 0.5) -> None:
        self.window_ns = int(window_s * 1e9)
        self.hists = (Histogram(), Histogram())
        self.overrun_counts = [0, 0]
        self.turn_ns: int | None = None  # when the current histogram started
        self.cur = 0

    def _turn(self, now_ns: int) -> None:
        if self.turn_ns is None:
            self.turn_ns = now_ns
            return
        elapsed = now_ns - self.turn_ns
        if elapsed < self.window_ns:
            return
        if elapsed >= 2 * self.window_ns:  # a long silence: the current half is stale too
            self.hists[self.cur].clear()
            self.overrun_counts[self.cur] = 0
        self.cur = 1 - self.cur
        self.hists[self.cur].clear()
        self.overrun_counts[self.cur] = 0
        self.turn_ns = now_ns

    def add_lateness(self, now_ns: int, value_us: float) -> None:
        turn = self.turn_ns
        if turn is None or now_ns - turn >= self.window_ns:  # what _turn checks first: most ticks do not turn
            self._turn(now_ns)
        self.hists[self.cur].add(value_us)

    def add_overrun(self, now_ns: int) -> None:
        self._turn(now_ns)
        self.overrun_counts[self.cur] += 1

    def at(self, now_ns: int) -> RecentWindow:
        """The window as of now_ns (task clock): what has aged out since the last tick is dropped. Read through
        this (the ticks only move the window when they add to it)."""
        if self.turn_ns is not None:
            self._turn(now_ns)
        return self

    @property
    def overruns(self) -> int:
        return self.overrun_counts[0] + self.overrun_counts[1]

    def quantile(self, q: float) -> float:
        """Lateness quantile q over the window (upper bin edge, µs)."""
        a, b = self.hists
        return _quantile([x + y for x, y in zip(a.counts, b.counts)], a.n + b.n, max(a.max_us, b.max_us), q)


@dataclass
class TaskStats:
    name: str
    ticks: int = 0
    overruns: int = 0
    skipped: int = 0

    def __post_init__(self) -> None:
        self.lateness = Histogram()
        self.compute = Histogram()
        self.recent = RecentWindow()  # lateness and overruns of the last 0.5-1 s

    def summary(self) -> dict[str, object]:
        return {"ticks": self.ticks, "overruns": self.overruns, "skipped_deadlines": self.skipped,
                "lateness": self.lateness.summary(), "compute": self.compute.summary()}


class Task:
    """A periodic task: `tick(now_ns)` is called once per deadline."""

    def __init__(self, name: str, rate_hz: float, tick: Callable[[int], None], phase_ns: int = 0):
        self.name = name
        self.rate = Fraction(rate_hz).limit_denominator(1000)
        # deadline k = start + k * 1e9 * den / num: the Fraction's parts as ints (its properties cost per tick)
        self._ns_num = 1_000_000_000 * self.rate.denominator
        self._rate_num = self.rate.numerator
        self.tick = tick
        self.phase_ns = phase_ns
        self.k = 0
        self.start_ns = 0
        self.next_ns = 0
        self.stats = TaskStats(name)
        self.last_lateness_us = 0.0  # of the last tick (for the flight log)
        self.last_compute_us = 0.0

    @property
    def period_ns(self) -> int:
        return int(round(1e9 / float(self.rate)))

    def deadline(self, k: int) -> int:
        return self.start_ns + (k * self._ns_num) // self._rate_num

    def arm(self, start_ns: int) -> None:
        self.start_ns = start_ns + self.phase_ns
        self.k = 0
        self.next_ns = self.deadline(0)


class Scheduler:
    """Runs tasks on their own schedules and dispatches I/O between deadlines."""

    def __init__(self, clock: Clock, tasks: list[Task]):
        self.clock = clock
        self.tasks = tasks
        self.running = False
        # fd -> handler, dispatched from one epoll wait (Linux: the Pi and SITL) without the selectors module's
        # per-call key objects and lists: the loop waits at every deadline and between (~400 times per simulated
        # second in lockstep SITL). Where there is no epoll, the selectors module does it.
        self._handlers: dict[int, Callable[[], None]] = {}
        self._epoll = select.epoll() if hasattr(select, "epoll") else None
        self.selector = selectors.DefaultSelector() if self._epoll is None else None
        self._poll_fn = self.poll  # the bound method the clock calls back, made once rather than every step

    def add_reader(self, fileobj, handler: Callable[[], None]) -> None:
        fd = fileobj if isinstance(fileobj, int) else fileobj.fileno()
        if fd in self._handlers:
            raise KeyError(f"{fileobj!r} (FD {fd}) is already registered")
        if self._epoll is not None:
            self._epoll.register(fd, select.EPOLLIN)
        else:
            self.selector.register(fd, selectors.EVENT_READ, handler)
        self._handlers[fd] = handler

    def poll(self, timeout_s: float) -> None:
        """Wait up to timeout_s for readable sockets and run their handlers."""
        if timeout_s < 0.0:
            timeout_s = 0.0
        handlers = self._handlers
        if not handlers:
            if timeout_s > 0.0:
                time.sleep(timeout_s)
            return
        epoll = self._epoll
        if epoll is None:
            for key, _ in self.selector.select(timeout_s):
                key.data()
            return
        # epoll's timeout is whole milliseconds, rounded up (as the selectors module rounds it)
        for fd, _ in epoll.poll(math.ceil(timeout_s * 1e3) * 1e-3 if timeout_s else 0.0):
            handlers[fd]()

    def start(self) -> None:
        now = self.clock.now_ns()
        for task in self.tasks:
            task.arm(now)
        self.running = True

    def step(self) -> Task:
        """Wait for the earliest deadline and run that task once (the first task listed wins a shared deadline)."""
        tasks = self.tasks
        task = tasks[0]
        for other in tasks:
            if other.next_ns < task.next_ns:
                task = other
        deadline = task.next_ns
        clock = self.clock
        clock.wait_until(deadline, self._poll_fn)
        start = clock.now_ns()
        c0 = _perf_ns()
        task.tick(start)
        compute_ns = _perf_ns() - c0
        st = task.stats
        st.ticks += 1
        task.last_lateness_us = lateness_us = (start - deadline) * 1e-3
        task.last_compute_us = compute_us = compute_ns * 1e-3
        st.lateness.add(lateness_us)
        st.recent.add_lateness(start, lateness_us)
        st.compute.add(compute_us)
        task.k = k = task.k + 1
        task.next_ns = task.start_ns + (k * task._ns_num) // task._rate_num  # Task.deadline(k)
        end = clock.now_ns()
        if end > task.next_ns:
            st.overruns += 1
            st.recent.add_overrun(end)
            # Skip the deadlines already missed rather than running a burst of late ticks.
            while task.next_ns < end:
                task.k += 1
                st.skipped += 1
                task.next_ns = task.deadline(task.k)
        return task

    def run(self, should_stop: Callable[[], bool]) -> None:
        if not self.running:
            self.start()
        while self.running and not should_stop():
            self.step()

    def stop(self) -> None:
        self.running = False

    def close(self) -> None:
        self._handlers.clear()  # a poll after close only waits (as a closed selector's did)
        if self._epoll is not None:
            self._epoll.close()
        else:
            self.selector.close()
