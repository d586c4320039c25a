"""Where the wall time of a lockstep `--mission demo` goes, by component (µs per simulated second): part of
`flightstack bench stack` (its `breakdown` per build).

One instrumented run per build, in its own process: the entry point of each component is wrapped with a timer that
keeps its exclusive time (its own, minus that of the wrapped components it calls), so the parts add up to the run's
wall time. The components:

- the flight code's ticks (`Vehicle.attitude_tick`, `Vehicle.position_tick`: IMU read to PWM write, emulated bus
  calls included);
- the scheduler's bookkeeping (`Scheduler.step` without the wait and the tick: deadlines, histograms);
- the socket wait (`Scheduler.poll`: epoll and its dispatch) and the mocap receiver (`MocapReceiver.drain`: recv,
  parse, checks, the pose);
- the world and the lockstep clock (`SimClock.wait_until` without the polls it makes: the plant, the emulated
  chips' sampling and latching, the mocap emitter and its `sendto`, the clock's sync); in the pure-Python world its
  parts are timed as well (`world:` rows), the compiled world's methods cannot be wrapped;
- the SITL's per-tick glue (`Sitl`'s after-tick handler without the recorder and the hooks) and the recorder;
- the rest: the vehicle's run loop and stop checks, the start-up (gyro calibration), the run-on.

The wrappers cost ~0.3 µs per call (a few thousand calls per simulated second), charged to the components they
time; the instrumented run's real-time factor is reported beside them.
"""

from __future__ import annotations

import time
from typing import Any, Callable

#: (module, class, method, component): the Python-side entry points timed in every build
_PYTHON_SIDE = (
    ("flightstack.runtime.vehicle", "Vehicle", "attitude_tick", "flight code: attitude ticks"),
    ("flightstack.runtime.vehicle", "Vehicle", "position_tick", "flight code: position ticks"),
    ("flightstack.runtime.scheduler", "Scheduler", "step", "scheduler: bookkeeping"),
    ("flightstack.runtime.scheduler", "Scheduler", "poll", "scheduler: socket wait (epoll)"),
    ("flightstack.io.mocap", "MocapReceiver", "drain", "mocap receiver"),
    ("sim.recorder", "Recorder", "on_tick", "SITL recorder"),
)
#: the pure-Python world's parts (a compiled world's native methods cannot be replaced)
_WORLD_PARTS = (
    ("sim.world.plant", "Plant", "advance_to", "world: plant"),
    ("sim.world.plant", "Plant", "set_pulses", "world: plant"),
    ("sim.world.mpu9250_sim", "Mpu9250Sim", "sample", "world: MPU-9250 sampling"),
    ("sim.world.mocap_emitter", "MocapEmitter", "on_time", "world: mocap emitter (capture, encode, sendto)"),
    ("sim.world.world", "World", "_schedule_pwm", "world: PCA9685 latches"),
    ("sim.world.world", "World", "_apply_pwm", "world: PCA9685 latches"),
    ("sim.world.lockstep", "SimClock", "_sync", "world: lockstep sync"),
)
WORLD = "world + lockstep clock (the rest of wait_until)"


class _Timers:
    """Exclusive wall time (ns) and calls per component: a stack of the child time of the calls in progress."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = {}
        self.calls: dict[str, int] = {}
        self._child = [0]

    def wrap(self, fn: Callable[..., Any], name: str) -> Callable[..., Any]:
        ns, calls, child, clock = self.ns, self.calls, self._child, time.perf_counter_ns
        ns.setdefault(name, 0)
        calls.setdefault(name, 0)

        def timed(*args: Any, **kw: Any) -> Any:
            child.append(0)
            t0 = clock()
            try:
                return fn(*args, **kw)
            finally:
                dt = clock() - t0
                ns[name] += dt - child.pop()
                calls[name] += 1
                child[-1] += dt

        return timed


class _TimedClock:
    """The scheduler's view of the SimClock with wait_until timed (the world's advance, the sync, the polls)."""

    def __init__(self, clock: Any, timers: _Timers) -> None:
        self._clock = clock
        self.wait_until = timers.wrap(clock.wait_until, WORLD)
        self.now_ns = clock.now_ns
        self.sleep = clock.sleep


def breakdown_run(sources: list[str], seconds: float | None) -> dict[str, Any]:
    """One instrumented lockstep demo in this process (whatever world it imports): µs per simulated second per
    component, calls per simulated second, the run's factor."""
    import importlib

    import sim.world
    from flightstack.config import load_layered
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import Sitl

    timers = _Timers()
    parts = _PYTHON_SIDE + (_WORLD_PARTS if sim.world.build() == "python" else ())
    patched = []
    for module, cls_name, method, name in parts:
        cls = getattr(importlib.import_module(module), cls_name)
        patched.append((cls, method, cls.__dict__[method]))
        setattr(cls, method, timers.wrap(getattr(cls, method), name))
    glue = "SITL after-tick glue"
    make_handler = Sitl._tick_handler
    Sitl._tick_handler = lambda self, *a: timers.wrap(make_handler(self, *a), glue)  # type: ignore[method-assign]
    try:
        sitl = Sitl(load_layered(sources), builtin_mission("demo"), lockstep=True, mocap_port=0)
        sitl.stack.loops.scheduler.clock = _TimedClock(sitl.clock, timers)
        t0 = time.perf_counter_ns()
        summary = sitl.run(duration_s=seconds)
        wall_ns = time.perf_counter_ns() - t0
    finally:
        Sitl._tick_handler = make_handler  # type: ignore[method-assign]
        for cls, method, fn in patched:
            setattr(cls, method, fn)
    sim_s = summary["sim_time_s"]
    rest = wall_ns - sum(timers.ns.values())
    us = {k: round(v / 1e3 / sim_s) for k, v in sorted(timers.ns.items(), key=lambda kv: -kv[1])}
    us["the rest (run loop, start-up, run-on)"] = round(rest / 1e3 / sim_s)
    return {"build": sim.world.build(), "us_per_sim_s": us,
            "calls_per_sim_s": {k: round(n / sim_s, 1) for k, n in timers.calls.items()},
            "instrumented_realtime_factor": round(sim_s / (wall_ns * 1e-9), 2), "sim_time_s": sim_s}
