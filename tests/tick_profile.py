"""Where the µs of one attitude tick and one position tick go: a per-stage breakdown of the lockstep demo.

cProfile is too coarse at this scale (its own per-call cost is of the order of the calls measured), so each stage
call of the ticks is wrapped, for one profiling flight, in a `perf_counter_ns` pair that adds its duration to the
running tick's tally; after every tick the tallies are stored. The table gives, per stage, the median over the
ticks of that loop of the time spent in it per tick (µs; a stage not called in a tick counts 0 there) and the share
of ticks it ran in. Nested entries (indented) are inside their parent's figure. The wrappers cost ~0.1-0.2 µs per
call each (measured and printed, not subtracted), so the profiled tick is longer than the bare one: the first line
gives the bare tick median of an unprofiled flight of the same seed (`TaskStats.compute`, 1 µs bins).

    PYTHONPATH=. python tests/tick_profile.py [--seconds S] [--pure]

Measured (issue 14 part A; this 2-core shared machine, load ~5, compiled world, two interleaved flights each of the
round's base and of the optimised flight code; profiled medians, µs, wrappers included; bare = unprofiled
`TaskStats.compute` median):

    attitude tick          base    now   |  position tick           base    now
    bare tick median        130  93-97   |  bare tick median       86-92  64-78
    imu.read (driver+bus)    13     13   |  dt clamp (first call)      2      2
      emulated MPU-9250       5      5   |  latency.add_pose         3.3    2.5
    sense.update            2.7    1.8   |  estimate.position         12    8.3
    latency.add_gyro        5.0    3.6   |  supervisor.pose          4.5    4.0
    estimate.imu             14     14   |  supervisor.position      3.3    2.3
    estimate.heading        5.1    5.2   |  trusted position         1.5    0.6
    supervisor.sensors      2.9    2.2   |  source.update (setpoints) 8.5    9.5
    supervisor.flight        10    8.6   |  control.position          13     14
    estimate.attitude       3.4    3.2   |  snapshot (+traces 2.3)   8.7    7.0
    control.attitude        8.6    9.0   |
    actuate.update           16     11   |
      allocator.allocate     11    6.4   |
      thrust curve          3.1    2.3   |
    pwm.write (driver+bus)   17     16   |
      emulated PCA9685       10     10   |
    supervise actuation      13    9.3   |
    snapshot (+traces 2.0) 8.6    7.2   |

Where the rest goes: each stage is a few Python calls, and in flight it costs ~2.5x its isolated cost (the world
runs between ticks and evicts the caches; the first call of a tick pays most). The emulated chips' bus calls (~15
µs, sim/), the controllers and their traces (~11 µs attitude, ~17 µs position, flightstack/control/) and the
setpoint source (~9 µs, flightstack/setpoints/) are outside the flight code this profile's round changed.

A tool, not a test: nothing here runs in the suite. The world is whatever build `sim.world` loads (the compiled one
when built; FLIGHTSTACK_PURE_SIM=1 or --pure for the .py files).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]

#: (label, depth, dotted path from the Vehicle to the object, method). Order = the ticks' order.
ATTITUDE: list[tuple[str, int, str, str]] = [
    ("imu.read (driver)", 0, "hw.imu", "read"),
    ("bus read (emulated MPU-9250)", 1, "hw.imu._bus", "read_i2c_block_data"),
    ("sense.update", 0, "sense", "update"),
    ("latency.add_gyro", 0, "latency", "add_gyro"),
    ("dt clamp", 0, "loops.attitude_dt", "step"),
    ("estimate.imu", 0, "estimate", "imu"),
    ("estimate.heading", 0, "estimate", "heading"),
    ("supervisor.sensors", 0, "supervisor", "sensors"),
    ("supervisor.flight", 0, "supervisor", "flight"),
    ("control.sliding_s", 0, "control", "sliding_s"),
    ("estimate.attitude", 0, "estimate", "attitude"),
    ("control.attitude", 0, "control", "attitude"),
    ("actuate.update", 0, "actuate", "update"),
    ("allocator.allocate", 1, "actuate.allocator", "allocate"),
    ("curve.pulses_from_thrusts", 1, "actuate.curve", "pulses_from_thrusts"),
    ("pwm.write_pulses (driver)", 0, "hw.pwm", "write_pulses"),
    ("bus write (emulated PCA9685)", 1, "hw.pwm._bus", "write_i2c_block_data"),
    ("supervise actuation", 0, "", "_supervise_actuation"),
    ("recheck imu", 0, "", "_recheck_imu"),
    ("snapshot", 0, "", "_attitude_snapshot"),
    ("control.attitude_traces", 1, "control", "attitude_traces"),
]
POSITION: list[tuple[str, int, str, str]] = [
    ("dt clamp", 0, "loops.position_dt", "step"),
    ("mocap.service", 0, "mocap", "service"),
    ("latency.add_pose", 0, "latency", "add_pose"),
    ("latency.update", 0, "latency", "update"),
    ("estimate.position", 0, "estimate", "position"),
    ("supervisor.pose", 0, "supervisor", "pose"),
    ("supervisor.position", 0, "supervisor", "position"),
    ("estimate.trusted_position", 0, "estimate", "trusted_position"),
    ("setpoints.on_action", 0, "setpoints", "on_action"),
    ("source.update", 0, "setpoints.active", "update"),
    ("arming", 0, "", "_arming"),
    ("control.position", 0, "control", "position"),
    ("control.idle", 0, "control", "idle"),
    ("snapshot", 0, "", "_position_snapshot"),
    ("control.position_traces", 1, "control", "position_traces"),
]


def _resolve(root: Any, path: str) -> Any:
    obj = root
    for part in filter(None, path.split(".")):
        obj = getattr(obj, part)
    return obj


class _Proxy:
    """Stands in for an object whose class cannot be patched (a compiled emulated bus): times one method."""

    def __init__(self, target: Any, method: str, timed: Callable[..., Any]):
        self._target = target
        setattr(self, method, timed)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._target, name)


class Profiler:
    """Wraps the stage calls of one Vehicle; `tally` collects the running tick's ns per label."""

    def __init__(self) -> None:
        self.tally: dict[str, int] = {}
        self.rows: dict[str, list[dict[str, int]]] = {"attitude": [], "position": []}
        self.undo: list[Callable[[], None]] = []

    def _timed(self, label: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        tally, clock = self.tally, time.perf_counter_ns

        def timed(*args: Any, **kw: Any) -> Any:
            t0 = clock()
            try:
                return fn(*args, **kw)
            finally:
                tally[label] = tally.get(label, 0) + clock() - t0

        return timed

    def wrap(self, vehicle: Any, loop: str, entries: list[tuple[str, int, str, str]]) -> None:
        for label, _, path, method in entries:
            key = f"{loop}:{label}"
            parent_path, _, last = path.rpartition(".")
            if path and path.endswith("_bus"):  # an attribute of a driver: put a proxy there
                owner = _resolve(vehicle, parent_path)
                bus = getattr(owner, last)
                target = bus._target if isinstance(bus, _Proxy) else bus
                timed = self._timed(key, getattr(target, method))
                if isinstance(bus, _Proxy):
                    setattr(bus, method, timed)
                else:
                    setattr(owner, last, _Proxy(bus, method, timed))
                    self.undo.append(lambda o=owner, n=last, b=bus: setattr(o, n, b))
                continue
            if path == "setpoints.active":  # the source may change; patch its class
                obj = _resolve(vehicle, path)
                cls = type(obj)
            else:
                obj = _resolve(vehicle, path)
                cls = type(obj)
            original = cls.__dict__.get(method)
            if original is None:  # inherited: patch the class that defines it
                for base in cls.__mro__:
                    if method in base.__dict__:
                        cls, original = base, base.__dict__[method]
                        break
            setattr(cls, method, self._timed(key, original))
            self.undo.append(lambda c=cls, m=method, o=original: setattr(c, m, o))

    def tick_wrapper(self, loop: str, tick: Callable[[int], None]) -> Callable[[int], None]:
        tally, rows = self.tally, self.rows[loop]
        clock = time.perf_counter_ns

        def profiled(now_ns: int) -> None:
            tally.clear()
            t0 = clock()
            tick(now_ns)
            tally[f"{loop}:tick"] = clock() - t0
            rows.append(dict(tally))

        return profiled

    def restore(self) -> None:
        for undo in reversed(self.undo):
            undo()


def _sitl(seconds: float) -> Any:
    from flightstack.config import load_layered
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import Sitl

    cfg = load_layered([str(ROOT / "config" / "quad.yaml")])
    return Sitl(cfg, builtin_mission("demo"), lockstep=True, mocap_port=0), seconds


def bare_medians(seconds: float) -> dict[str, float]:
    """The unprofiled ticks' medians (µs, `TaskStats.compute`) of one flight."""
    sitl, s = _sitl(seconds)
    summary = sitl.run(duration_s=s)
    return {k: summary["loops"][k]["compute"]["p50_us"] for k in ("attitude", "position")}


def wrapper_cost_us() -> float:
    """What one timing wrapper adds to a call (µs): a wrapped no-op less the bare no-op."""
    prof = Profiler()

    def noop() -> None:
        return None

    timed = prof._timed("x", noop)
    n = 200_000
    t0 = time.perf_counter_ns()
    for _ in range(n):
        noop()
    t1 = time.perf_counter_ns()
    for _ in range(n):
        timed()
    t2 = time.perf_counter_ns()
    return ((t2 - t1) - (t1 - t0)) / n / 1000.0


def profile(seconds: float) -> dict[str, Any]:
    sitl, s = _sitl(seconds)
    v = sitl.stack
    prof = Profiler()
    prof.wrap(v, "attitude", ATTITUDE)
    prof.wrap(v, "position", POSITION)
    v.loops.attitude_task.tick = prof.tick_wrapper("attitude", v.loops.attitude_task.tick)
    v.loops.position_task.tick = prof.tick_wrapper("position", v.loops.position_task.tick)
    try:
        sitl.run(duration_s=s)
    finally:
        prof.restore()
    out: dict[str, Any] = {}
    for loop, entries in (("attitude", ATTITUDE), ("position", POSITION)):
        rows = prof.rows[loop]
        table = []
        for label, depth, _, _ in [("tick (profiled)", 0, "", "")] + entries:
            key = f"{loop}:tick" if label == "tick (profiled)" else f"{loop}:{label}"
            values = [r.get(key, 0) / 1000.0 for r in rows]
            share = sum(1 for r in rows if key in r) / len(rows)
            table.append((label, depth, round(statistics.median(values), 2), round(share, 2)))
        out[loop] = table
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=None, help="simulated seconds (default: the whole demo)")
    ap.add_argument("--pure", action="store_true", help="the pure-Python world (FLIGHTSTACK_PURE_SIM=1)")
    args = ap.parse_args(argv)
    if args.pure:
        os.environ["FLIGHTSTACK_PURE_SIM"] = "1"
    sys.path.insert(0, str(ROOT))
    import sim.world

    bare = bare_medians(args.seconds)
    table = profile(args.seconds)
    print(f"world: {sim.world.build()}; bare tick medians: attitude {bare['attitude']:g} µs, "
          f"position {bare['position']:g} µs; timing wrapper ~{wrapper_cost_us():.2f} µs per wrapped call")
    for loop, rows in table.items():
        print(f"\n{loop} tick                               median µs   share of ticks")
        for label, depth, us, share in rows:
            print(f"  {'  ' * depth}{label:<36}{us:8.2f}   {share:5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
