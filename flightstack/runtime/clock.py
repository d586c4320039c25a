"""The real clock: CLOCK_MONOTONIC and absolute-deadline waits.

`wait_until` never sleeps for "a period": it computes the time left to an absolute deadline and waits on the
selector (so sockets are served while waiting). With `spin_us > 0` it stops sleeping that long before the deadline
and spins for the rest (sleep-then-spin: a plain sleep wakes tens to hundreds of µs late — a Python 200 Hz loop measured a median of
~100 µs on an x86 VM under SCHED_OTHER, with its 50 µs default timer slack — and the spin trades CPU for that). The simulated
clock used by SITL lives in `sim/world/lockstep.py` and has the same three methods.
"""

from __future__ import annotations

import time
from typing import Callable


class RealClock:
    def __init__(self, spin_us: float = 0.0):
        self.spin_ns = int(spin_us * 1000)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def now_s(self) -> float:
        return time.monotonic_ns() * 1e-9

    def wait_until(self, deadline_ns: int, poll: Callable[[float], None]) -> None:
        spin_ns = self.spin_ns
        while True:
            remaining = deadline_ns - time.monotonic_ns()
            if remaining <= 0:
                return
            if remaining > spin_ns:
                poll((remaining - spin_ns) * 1e-9)
            else:
                while time.monotonic_ns() < deadline_ns:
                    pass
                return

    def sleep(self, seconds: float) -> None:
        deadline = time.monotonic_ns() + int(seconds * 1e9)
        while True:
            remaining = deadline - time.monotonic_ns()
            if remaining <= 0:
                return
            time.sleep(remaining * 1e-9)
