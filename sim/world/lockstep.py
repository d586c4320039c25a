"""The simulated clock. It has the three methods of the real one (`now_ns`, `wait_until`, `sleep`); instead of
sleeping it advances the world to the next event and serves the stack's sockets there.

Lockstep over real sockets: a datagram sent on loopback is usually readable at once, but not always.
In lockstep, before the clock moves past an instant, it waits on the sockets until every datagram the world has
sent has been read by the stack's receivers (the world counts what it sent, the receivers count what they read),
with a generous real-time timeout that fails the run loudly. In real time it does not wait: a datagram is read
when the stack gets to it, as on the Pi (behind a flood, late).

Two time bases, chosen by `realtime`; the flight code cannot tell them apart (it only calls these methods):

- Lockstep (`realtime=False`): `now_ns()` is the world's time. Ticks start exactly at their deadlines and take no
  simulated time, so the loops' lateness is 0 by construction (the summary says "not measured (lockstep)"); only
  the `loop-stall` fault, which runs the world on without the flight code, makes them late and overrun.
  Deterministic for a seed.
- Real time (`realtime=True`): `now_ns()` is the wall clock (CLOCK_MONOTONIC) since the first reading, offset to
  the world's time then, and the world catches up to it: before it returns, `wait_until` advances the world to
  the wall-clock now (every event due by then handled at its own time), and between events it waits for the wall
  clock (serving the sockets). A tick's lateness is therefore how late it started against the wall-clock instant
  its deadline maps to, its overrun is a real one, and a process that stalls (SIGSTOP, a loaded machine, the
  `loop-stall` fault) finds the world moved on without it, exactly as a vehicle would: the loop-overrun failsafe
  and the pre-arm timing check see what the machine really did. The measured lateness includes the simulated
  world's own cost (it runs on the same thread), so it is an upper bound of the flight code's.
- Real time, sped up (`speedup` N > 1, `flightstack sitl --speedup N`): the simulated clock runs at N times the
  wall clock (`now_ns` = the world's time at the first reading + N x the wall time since). Everything above holds
  in simulated time; the machine must keep up with N times the loop rates (the loop-overrun failsafe says when it
  does not). Ground-station timeouts that count a client's wall-clock messages scale with it (the endpoint's
  `wall_speedup`).
"""

from __future__ import annotations

import time
from typing import Callable

from sim.world.errors import LockstepError
from sim.world.world import World


__all__ = ["LockstepError", "SimClock"]


def _no_poll(timeout_s: float) -> None:
    return None


class SimClock:
    """The stack's clock in SITL (see the module docstring). `timing` says what the loops' lateness measures:
    "wall clock" (real time) or "not measured (lockstep)"."""

    def __init__(self, world: World, realtime: bool = False, sync_timeout_s: float = 10.0, speedup: float = 1.0):
        if not (realtime or speedup == 1.0) or not 1.0 <= speedup <= 20.0:
            raise ValueError(f"speedup: 1..20 in real time expected, found {speedup:g}"
                             + ("" if realtime else " in lockstep (which runs as fast as it can)"))
        self.world = world
        self.realtime = realtime
        self.speedup = float(speedup)
        self.timing = "wall clock" if realtime else "not measured (lockstep)"
        self.sync_timeout_s = sync_timeout_s
        self._receivers: list[Callable[[], int]] = []
        self._senders: list[Callable[[], int]] = []
        self._baseline = 0
        self._poll: Callable[[float], None] = _no_poll
        self._wall0_ns: int | None = None  # real time: monotonic_ns() at the first reading ...
        self._sim0_ns = 0  # ... and the world's time then
        self.sync_waits = 0

    def now_ns(self) -> int:
        if not self.realtime:
            return self.world.t_ns
        if self._wall0_ns is None:  # the first reading: the wall clock starts at the world's time
            self._wall0_ns = time.monotonic_ns()
            self._sim0_ns = self.world.t_ns
        wall = time.monotonic_ns() - self._wall0_ns
        return self._sim0_ns + (wall if self.speedup == 1.0 else int(wall * self.speedup))

    def now_s(self) -> float:
        return self.now_ns() * 1e-9

    def attach(self, sent: Callable[[], int], read: Callable[[], int]) -> None:
        """Lockstep: keep the clock from passing an instant until read() has caught up with sent() (counted from
        now). Real time ignores it (the wall clock does not wait for the stack)."""
        self._senders.append(sent)
        self._receivers.append(read)
        self._baseline = sum(s() for s in self._senders) - sum(r() for r in self._receivers)

    def wait_until(self, deadline_ns: int, poll: Callable[[float], None]) -> None:
        self._poll = poll
        if self.realtime:
            self._wait_until_wall(deadline_ns, poll)
            return
        world = self.world
        # max(): after a stall the world may already be past this deadline (advance_to then handles the events
        # due at the current instant)
        target = max(deadline_ns, world.t_ns)
        if not self._senders:
            world.advance_to(target)
            return
        while True:
            # The world stops right after each instant at which it sent a mocap datagram: the clock waits there
            # until the receiver has read it (so it is stamped with that instant). The IMU samples and PWM latches
            # between are handled inside advance_to, each at its own time, with no wake-up of their own.
            world.advance_to(target, world.datagrams_sent())
            self._sync(poll)
            if world.t_ns >= deadline_ns:
                poll(0.0)  # serve whatever else has arrived (other senders), as the real clock's select would
                return

    def _wait_until_wall(self, deadline_ns: int, poll: Callable[[float], None]) -> None:
        world = self.world
        while True:
            now = self.now_ns()
            # The world catches up with the wall clock: every event due by now, each at its own time. After a
            # stall of this process that is the stretch the world flew without the flight code.
            world.advance_to(max(now, world.t_ns))
            if now >= deadline_ns:
                poll(0.0)  # serve what has arrived, as the real clock's select would
                return
            self._wait_wall(min(world.next_event_ns(), deadline_ns), poll)

    def _wait_wall(self, target_ns: int, poll: Callable[[float], None]) -> None:
        """Wait for the wall clock to reach target_ns, serving the sockets meanwhile. The selector's timeout has
        1 ms resolution (epoll), so the last millisecond is slept with the (finer) time.sleep."""
        while True:
            remaining = target_ns - self.now_ns()
            if remaining <= 0:
                return
            remaining = int(remaining / self.speedup)  # simulated ns -> wall ns
            if remaining > 2_000_000:
                poll((remaining - 1_500_000) * 1e-9)
            else:
                time.sleep(remaining * 1e-9)

    def _sync(self, poll: Callable[[float], None]) -> None:
        senders, receivers = self._senders, self._receivers
        if len(senders) == 1:
            sent = senders[0]() - self._baseline
            if receivers[0]() >= sent:
                return
        sent = sum(s() for s in senders) - self._baseline
        if sum(r() for r in receivers) >= sent:
            return
        self.sync_waits += 1
        t0 = time.monotonic()
        while sum(r() for r in self._receivers) < sent:
            poll(0.05)
            if time.monotonic() - t0 > self.sync_timeout_s:
                raise LockstepError(
                    f"lockstep: {sent} datagrams sent but only {sum(r() for r in self._receivers)} read after "
                    f"{self.sync_timeout_s:g} s of waiting")

    def sleep(self, seconds: float) -> None:
        self.wait_until(self.now_ns() + int(round(seconds * 1e9)), self._poll)
