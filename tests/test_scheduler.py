"""Scheduler: absolute deadlines from integer nanoseconds, earliest-deadline order, lateness and overrun accounting."""

from __future__ import annotations

from flightstack.control.stage import Mailbox
from flightstack.runtime.vehicle import DtClamp
from flightstack.runtime.scheduler import Histogram, RecentWindow, Scheduler, Task


class FakeClock:
    """Jumps to each deadline; `cost_ns` of simulated compute is added by the ticks themselves."""

    def __init__(self, start_ns: int = 123_456_789):
        self.t = start_ns

    def now_ns(self) -> int:
        return self.t

    def wait_until(self, deadline_ns: int, poll) -> None:
        if deadline_ns > self.t:
            self.t = deadline_ns

    def sleep(self, seconds: float) -> None:
        self.t += int(seconds * 1e9)


def test_deadlines_do_not_drift_at_120_hz():
    # 1e9/120 is not an integer: deadline k must still be start + k/120 s exactly, not k * round(period)
    task = Task("position", 120.0, lambda now: None)
    task.arm(1000)
    assert task.deadline(120) == 1000 + 1_000_000_000
    assert task.deadline(120 * 3600) == 1000 + 3600 * 1_000_000_000
    assert task.deadline(1) == 1000 + 8_333_333


def test_tasks_run_on_their_own_schedules_in_deadline_order():
    clock = FakeClock()
    order: list[tuple[str, int]] = []
    pos = Task("position", 120.0, lambda now: order.append(("p", now)))
    att = Task("attitude", 200.0, lambda now: order.append(("a", now)))
    sched = Scheduler(clock, [pos, att])
    sched.start()
    while clock.t < 123_456_789 + 1_000_000_000:
        sched.step()
    times = [t for _, t in order]
    assert times == sorted(times)
    assert sum(1 for k, _ in order if k == "a") in (200, 201)
    assert sum(1 for k, _ in order if k == "p") in (120, 121)
    assert order[0][0] == "p"  # at the shared first deadline the position task feeds the attitude task
    assert att.stats.overruns == 0 and att.stats.lateness.max_us == 0.0


def test_overrun_is_counted_and_missed_deadlines_skipped():
    clock = FakeClock(0)

    def slow(now: int) -> None:
        clock.t += 12_000_000  # 12 ms of "compute" in a 5 ms period

    att = Task("attitude", 200.0, slow)
    sched = Scheduler(clock, [att])
    sched.start()
    for _ in range(3):
        sched.step()
    assert att.stats.overruns == 3
    assert att.stats.skipped == 6  # two deadlines lost per tick
    assert att.next_ns > clock.t - 5_000_000


def test_histogram_quantiles_are_conservative():
    h = Histogram()
    for v in range(1000):
        h.add(v * 0.1)  # 0 .. 99.9 µs
    assert 49.0 <= h.quantile(0.5) <= 51.0
    assert 98.0 <= h.quantile(0.99) <= 100.0
    assert h.max_us == 99.9


def test_dt_clamp_counts_every_clamp():
    c = DtClamp(0.005)
    assert c.step(1.0) == 0.005  # first sample: nominal
    assert abs(c.step(1.005) - 0.005) < 1e-12 and c.clamps == 0
    assert c.step(1.5) == 0.01 and c.clamps == 1
    assert c.step(1.5001) == 0.0025 and c.clamps == 2


def test_mailbox_keeps_the_latest_value():
    m = Mailbox(0)
    for v in (1, 2, 3):
        m.put(v)
    assert m.value == 3 and m.writes == 3


def test_recent_window_forgets_a_start_up_hiccup():
    # the pre-arm timing check reads this window (the stack's is 0.5 s; the logic is the same at 2 s)
    w = RecentWindow(window_s=2.0)
    w.add_lateness(0, 50_000.0)
    w.add_overrun(0)
    for k in range(1, 400):  # 2 s of clean 200 Hz ticks
        w.add_lateness(k * 5_000_000, 10.0)
    assert w.overruns == 1 and w.quantile(0.999) >= 50_000.0
    for k in range(400, 1000):  # 3 s more: the hiccup has left both halves of the window
        w.add_lateness(k * 5_000_000, 10.0)
    assert w.overruns == 0 and w.quantile(1.0) <= 11.0
    # read at a later time without new samples (a check between ticks): what aged out is gone
    w.add_overrun(5_000_000_000)
    assert w.at(5_100_000_000).overruns == 1 and w.at(9_000_000_000).overruns == 0


def test_poll_runs_the_handler_of_each_readable_socket_only_and_waits_after_close():
    import socket

    a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for s in (a, b):
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        sched = Scheduler(FakeClock(), [])
        seen: list[str] = []
        sched.add_reader(a, lambda: seen.append(a.recv(64).decode()))
        sched.add_reader(b, lambda: seen.append(b.recv(64).decode()))
        try:
            sched.add_reader(a, lambda: None)
        except KeyError:
            pass
        else:
            raise AssertionError("a socket registered twice must be refused")
        sched.poll(0.0)
        assert seen == []  # nothing readable: no handler runs
        tx.sendto(b"to-b", b.getsockname())
        sched.poll(1.0)  # returns as soon as b is readable
        assert seen == ["to-b"]
        sched.close()
        tx.sendto(b"to-a", a.getsockname())
        sched.poll(0.01)  # closed: waits, serves nothing, does not raise
        assert seen == ["to-b"]
    finally:
        for s in (a, b, tx):
            s.close()
