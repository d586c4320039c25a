"""Where the µs of one attitude tick and one position tick go: a per-stage breakdown of the lockstep demo.

cProfile is too coarse at this scale (its own per-call cost is of the order of the calls measured), so each stage
call of the ticks is wrapped, for one profiling flight, in a `perf_counter_ns` pair that adds its duration to the
running tick's tally; after every tick the tallies are stored. The table gives, per stage, the median over the
ticks of that loop of the time spent in it per tick (µs; a stage not called in a tick counts 0 there) and the share
of ticks it ran in. Nested entries (indented) are inside their parent's figure. The wrappers cost ~0.1-0.2 µs per
call each (measured and printed, not subtracted), so the profiled tick is longer than the bare one: the first line
gives the bare tick median of an unprofiled flight of the same seed (`TaskStats.compute`, 1 µs bins).

    PYTHONPATH=. python tests/tick_profile.py [--seconds S] [--pure]

Measured (issue 14 part A, second round; this 2-core shared machine at load 6-7 from other jobs, compiled world, two
interleaved flights each of the round's base (6353b4d) and of e6ea015 (the round's tree before its last commit, the
rotation clamps); profiled medians, µs, wrappers included):

    attitude tick          base       now      |  position tick           base       now
    tick (profiled)       108-118   105-105    |  tick (profiled)        109-123    99-106
    imu.read (driver+bus) 11.2-12.0 10.4-10.7  |  latency.add_pose      2.1-2.3    2.0
    latency.add_gyro      3.2-3.4   2.9-3.0    |  estimate.position     6.9-7.7    7.1-7.2
    estimate.imu          12.2-12.8 12.1       |  supervisor.position   1.9-2.3    1.8-1.9
    supervisor.flight     7.8-8.3   7.8-7.9    |  setpoints.on_action   1.3-1.5    0.6
    actuate.update        9.8-10.6  9.7        |  source.update (setpoints) 10.7-11.9 11.0
    pwm.write (driver+bus) 13.6-15.1 12.9-13.0 |  control.position      15.7-17.5  16.0-16.5
    supervise actuation   7.3-7.6   6.2-6.3    |  snapshot (+traces 2.1) 6.0-6.6   5.9-6.0
    snapshot (+traces 2.0) 6.2-6.6  6.1-6.2    |

At this load a stage's figure moves by 5-10 % between two runs of the same code, more than most of this round's
changes, so they were also counted where load cannot reach: callgrind's instruction count (and its simulated caches:
32 KB L1, a 512 KB L2 as the last level) of the attitude ticks alone, 3 simulated s of the demo (1110 ticks), the
compiled world: base 305 k instructions, 3129 L1-i / 3788 L1-d / 1393 L2 misses per tick; now 289 k, 2967 / 3539 /
1284 (-5.1 % instructions, -7 % L1-d misses). The position ticks (667): base 176 k instructions, e6ea015 169 k
(-3.9 %). The count runs each tick inside a C entry point callgrind can key on:

    task.tick = functools.partial(task.tick)      # then, with the flight as the program:
    valgrind --tool=callgrind --cache-sim=yes --LL=524288,8,64 --toggle-collect=partial_vectorcall python FLIGHT.py

The compiled world does not slow the tick down. The same count for both worlds on one tree: compiled 300 k
instructions, 3101 / 3656 / 1347 misses per tick; pure-Python 361 k, 3076 / 4037 / 1098. The compiled emulated chips
save 17 % of the tick's instructions (the bus calls are native); its native code between the ticks costs the
interpreted tick ~250 more L2 misses (330 against 157 on the instruction side: the world's machine code evicts the
interpreter's), worth a few µs. Net the compiled tick is the faster one: 84 against 89 µs (loaded, interleaved),
83 against 89 µs in the last round's quiet bench, whose README row listed "compiled (attitude / position); pure
(attitude / position)" as "83 / 52 µs; 89 / 50 µs" — read across as "83 µs compiled against 52 µs pure", it
suggested a 30 µs penalty that no run shows.

Where the rest goes: ~290 k instructions per attitude tick (~160 Python and C calls, counted with sys.setprofile;
a dozen tuples) and ~6500 L1 misses (at ~12 cycles per L2 hit, an estimate, about half the tick's time). The
emulated chips' bus calls (~12 µs, sim/), the controllers and their traces (~10 µs attitude, ~18 µs position,
flightstack/control/), the setpoint source (~11 µs: the shaped phases' trapezoid and its jerk/snap each re-derive
the ramp, GoTo builds five tuples from generators per tick, flightstack/setpoints/missions.py) and the estimator's
arithmetic (~12 µs) are the largest parts; each remaining stage is a few calls whose cost is mostly the first touch
of its code and data after the world ran.

The position tick's setpoint source, pose-delay estimator and setpoint messages, cut in plain Python (same floats):
five interleaved pairs of --pure flights, the tree before (4fd5aa4) and after, load 1.6-2.3, profiled medians, µs:
tick (profiled) 67.3 -> 61.1, source.update 9.2 -> 6.2 (the shaped phases' ramp derived once per start),
latency.add_pose 2.6 -> 2.3, control.position 15.8 -> 14.7 (the setpoint dataclasses' written __init__); the bare
position tick 52 -> 50. Not in the median: a lag of the delay search 203 -> 96 µs (~40 % of the demo's position
ticks run one), the mocap receiver 14.5 -> 9.6 µs per datagram (drain over loopback UDP, interleaved, load ~5).

Issue 14, the attitude tick's flight code in plain Python (third round): the common tick's allocation and thrust
curve in one pass (actuate/stage.py), the armed tick's supervisor checks in one call each (FailsafeMonitor.check_flight,
Supervisor.actuation), the estimate's rotation helpers written out, the trust properties called only when their bits
say they matter, one finiteness test per gyro sample and per PWM write. Three interleaved --pure flights each of the
round's base (f8b2d67) and its last commit, this 2-core machine at load 9-11 from other jobs; medians of the runs'
profiled medians, µs (the wrappers included; the allocation and the curve now run inside actuate.update and are
called on their own only when saturated):

    attitude tick                base    now   |  attitude tick                base    now
    bare tick (unprofiled)       89.0   85.0   |  supervisor.flight            6.23   5.00
    tick (profiled)             107.8  101.7   |  estimate.attitude            2.81   2.32
    imu.read (driver + bus)     11.52  11.62   |  control.attitude (control/)  8.06   7.99
    sense.update                 1.56   1.54   |  actuate.update               9.52   6.50
    latency.add_gyro             3.02   2.39   |  pwm.write (driver + bus)    19.90  20.59
    estimate.imu                11.63  11.38   |    of which the emulated PCA 15.98  16.24
    estimate.heading             4.66   4.63   |  supervise actuation          6.31   6.43
    supervisor.sensors           1.68   1.07   |  snapshot (+traces 1.9)       5.95   5.84

Counted where load cannot reach, the pure-Python world (the shared venv's build), 3 simulated s of the demo, 1109
attitude ticks: callgrind 341 k -> 325 k instructions per tick (-4.6 %; L1-i misses 2994 -> 2864, L1-d 4031 ->
3786, last level 994 -> 901); the compiled world (private venvs of both trees, `pip install -e .`): 293 k -> 277 k
(-5.6 %; L1-i 3021 -> 2890, L1-d 3631 -> 3407, last level 1240 -> 1039); sys.setprofile: 202 -> 176 Python and C calls per tick; sys.settrace opcodes: 5262 ->
4934 bytecodes of flight code per tick (6859 -> 6530 with the emulated chips' 1600).

Issue 14, the ticks' flight code in plain Python (fifth round): the finite-time axis with its s_dot filter step and
its conditional integration written out (control/ftsmc.py: two calls fewer per axis and tick), the quad's allocation
and thrust curve without lists or per-motor loops (actuate/stage.py `QuadActuator`), the authority check written
into `Supervisor.actuation`, DtClamp's bounds formed at construction, the loop stats hoisted, the mailbox store
written out. Counted by callgrind as above (3 simulated s of the demo, 1109 attitude / 666 position ticks; the same
compiled world build, main's, in both trees; a count moves by ~0.1 k per tick between runs of one tree, the pose
arrivals over loopback UDP moving a few delay-search lags), instructions per tick:

    cut                                   attitude (compiled)   position (compiled)
    base (4d3859e)                        257.3 k               162.7 k
    update_error written out              255.8 k               161.4 k
    QuadActuator                          250.2 k               (attitude only)
    DtClamp, loop stats, mailbox          249.3 k               161.4 k
    Supervisor.actuation                  249.0 k               (attitude only)
    pure-Python world, base -> now        292.7 k -> 284.0 k    163.2 k -> 162.0 k

-3.2 % compiled attitude (-3.0 % pure), -0.8 % position; sys.settrace: 59.8 -> 53.5 Python calls and 5761 -> 5565
bytecodes per attitude tick (pure world, the emulated chips included), 58.1 -> 52.4 calls and 3068 -> 3040 bytecodes
of flight code per position tick. On the wall clock the change is below this shared machine's noise at the load of
the round (7-9 from other jobs): six alternating lockstep demos per tree gave tick medians of 79.0 / 54 µs (base)
and 78.5 / 55 µs (now), a run-to-run spread of ~3 µs.

Where the rest goes (sys.settrace opcodes per attitude tick, the pure-Python world, after the fifth round, of ~5570):
the emulated PCA9685's write and pulse decode and the emulated bus ~1030 (sim/, not the Pi's); the attitude
controller ~930 (control/: three finite-time axes ~250 each); the estimate stage's rotations and glue ~910
(estimate/stage.py, rotation.py: operation orders the flights depend on) and the Mahony step with its mocap
correction ~620; the tick and snapshot glue ~520; the allocation and thrust curve ~440 (`QuadActuator`); the
supervisor ~380 (the authority monitor's two-stage filters ~140, run on about half the ticks); the drivers ~365; the
velocity observer ~190 (estimate/velocity.py); the gyro-delay history ~115; the IMU health ~60. At ~10 ns a bytecode
here the flight code alone is ~45 µs of the tick: 25 µs is out of reach for this code in CPython 3.11 without
removing work the Pi path does, and the figure is a MISS (the emulated chips' bus calls are the world's, counted in
the figure all the same).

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
    ("allocator.allocate (saturated only)", 1, "actuate.allocator", "allocate"),
    ("curve.pulses_from_thrusts (sat. only)", 1, "actuate.curve", "pulses_from_thrusts"),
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
