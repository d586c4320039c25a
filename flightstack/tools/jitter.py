"""`flightstack bench jitter`: wake-up lateness of a bare absolute-deadline loop vs. the stack's attitude loop,
in real time, on this machine. Run it on the Pi: no published jitter figure is a Python loop on a Pi 3 (the
reports found are C loops, PREEMPT_RT comparisons and x86 Python loops), so the Pi's own must be measured,
ideally for 10 minutes under `stress` load.

The two loops are interleaved so that both see the same machine: `seconds` is cut into windows of
WINDOW_S (1 s; shorter for a short run, at least 2 pairs), alternately the bare loop and the stack's loop (bare,
stack, bare, stack, ...), and the samples of all windows of a loop are merged. (Run one after the other, a load
that changes halfway made the ratio an ordering effect: 0.71-0.88, the stack "less late" than doing nothing.)

- Bare loop: deadlines start + k·period (period = 1/attitude_hz, 5 ms at 200 Hz), each waited for with
  `RealClock.wait_until` and the same poll the scheduler uses when no socket is registered (time.sleep), then
  nothing. Lateness = wake time - deadline.
- Stack loop: the unmodified `Vehicle.attitude_tick` (IMU burst read -> estimator -> attitude control ->
  allocation -> thrust curve -> PCA9685 block write) on the emulated bus of the world the SITL builds
  (`sim.sitl.emulated_vehicle`), scheduled by a `Scheduler` on a `RealClock` with the attitude task only. Nobody
  advances the world, so the emulated chips answer from their registers and the IMU data do not change; every
  bus transaction, every line of the tick and the scheduler's own bookkeeping still run. Wire time of a real
  I2C bus is not included (`flightstack selftest` measures that on the Pi).

Before both, `apply_realtime` tries SCHED_FIFO (and mlockall), the stack is warmed up and the GC frozen, as the
runtime does; all of it is undone at the end (`restore_realtime`), so a test process does not stay SCHED_FIFO.
Percentiles are exact (nearest rank over every sample), not histogram bins. Target: stack p99 <= 1.2 x bare p99.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from flightstack.runtime.clock import RealClock
from flightstack.runtime.realtime import deadline_loop, percentiles_us
from flightstack.runtime.realtime import (
    DEFAULT_FIFO_PRIORITY,
    RealtimeOps,
    apply_realtime,
    freeze_gc_after_warmup,
    restore_realtime,
)
from flightstack.runtime.scheduler import Scheduler, Task

TARGET_RATIO_P99 = 1.2
WINDOW_S = 1.0  # length of one window of one loop [s]; the loops alternate window by window
RATIO_FLOOR_US = 1.0  # denominators below 1 µs (sleep-then-spin) make a ratio meaningless: floor them
WARMUP_TICKS = 50


def bare_loop(clock: RealClock, rate_hz: float, seconds: float, record: list[int] | None = None) -> dict[str, Any]:
    """The bare absolute-deadline loop: wake up, do nothing (record: lateness samples [ns] appended)."""
    return deadline_loop(clock, rate_hz, seconds, record=record)


def _build_stack(cfg: Any, clock: RealClock) -> tuple[Any, Any]:
    """The stack on the emulated world the SITL builds (sim.sitl.emulated_vehicle), on the real clock, with its
    outputs and IMU open and the estimator initialised: ready for bare attitude ticks, no loops started."""
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import emulated_vehicle

    messages: list[str] = []
    world, _, stack = emulated_vehicle(cfg, builtin_mission("hover"), cfg.sim.seed, clock=clock,
                                       log=messages.append, auto_arm=False)
    # World time stays at 0 (nobody advances it), so the chip's post-H_RESET NACK window would never end.
    world.mpu.reset_nack_s = 0.0
    stack.hw.pwm.open()
    stack.hw.imu.open()  # ~0.3 s of real waits in the driver (reset, PLL)
    world.advance_to(20_000_000)  # 20 ms of world time: the chip holds a level, at-rest sample
    sample = stack.hw.imu.read(stack.now_s())
    if sample is None:
        raise RuntimeError("bench jitter: no IMU sample from the emulated bus")
    stack.estimate.initialize(sample)
    return stack, world


def stack_loop(stack: Any, clock: RealClock, rate_hz: float, seconds: float,
               record: tuple[list[int], list[int]] | None = None) -> dict[str, Any]:
    """The attitude tick on its own Task/Scheduler; exact lateness and compute time per tick. record: (lateness,
    compute) lists [ns] the samples are appended to, so that windows can be merged."""
    n_max = int(seconds * rate_hz) + 2
    lateness = [0] * n_max
    compute = [0] * n_max
    count = [0]
    tick = stack.attitude_tick
    perf = time.perf_counter_ns

    def measured(now_ns: int) -> None:
        i = count[0]
        c0 = perf()
        tick(now_ns)
        c1 = perf()
        if i < n_max:
            lateness[i] = now_ns - task.next_ns  # next_ns is still this tick's deadline (Scheduler.step)
            compute[i] = c1 - c0
            count[0] = i + 1

    task = Task("attitude", rate_hz, measured)
    sched = Scheduler(clock, [task])
    try:
        sched.start()
        end = task.start_ns + int(seconds * 1e9)
        while task.next_ns < end:
            sched.step()
    finally:
        sched.close()
    n = count[0]
    if record is not None:
        record[0].extend(lateness[:n])
        record[1].extend(compute[:n])
    st = task.stats
    return {"ticks": st.ticks, "skipped_deadlines": st.skipped, "deadlines": st.ticks + st.skipped,
            "overruns": st.overruns, "lateness_us": percentiles_us(lateness[:n]),
            "compute_us": percentiles_us(compute[:n])}


def _merge(parts: list[dict[str, Any]], keys: tuple[str, ...]) -> dict[str, int]:
    return {k: sum(p[k] for p in parts) for k in keys}


def _interleaved(stack: Any, clock: RealClock, rate: float,
                 seconds: float) -> tuple[dict[str, Any], dict[str, Any], int]:
    """(bare, stack, windows per loop): the two loops alternating in windows (module docstring), merged."""
    pairs = max(2, round(seconds / (2.0 * WINDOW_S)))
    window = seconds / (2.0 * pairs)
    bare_lat: list[int] = []
    stack_rec: tuple[list[int], list[int]] = ([], [])
    bare_parts, stack_parts = [], []
    for _ in range(pairs):
        bare_parts.append(bare_loop(clock, rate, window, record=bare_lat))
        stack_parts.append(stack_loop(stack, clock, rate, window, record=stack_rec))
    counts = ("ticks", "skipped_deadlines", "deadlines", "overruns")
    bare = dict(_merge(bare_parts, counts), lateness_us=percentiles_us(bare_lat))
    loop = dict(_merge(stack_parts, counts), lateness_us=percentiles_us(stack_rec[0]),
                compute_us=percentiles_us(stack_rec[1]))
    return bare, loop, pairs


def bench_jitter(cfg: Any, seconds: float = 20.0, spin_us: float = 0.0, *,
                 sched_fifo_priority: int | None = DEFAULT_FIFO_PRIORITY, cpu_affinity: list[int] | None = None,
                 lock_memory: bool = True, freeze_gc: bool = True,
                 ops: RealtimeOps | None = None) -> dict[str, Any]:
    """The bare loop and the stack's attitude loop, seconds/2 each, interleaved in windows, in real time (see
    the module docstring).

    cfg: a Config (loops.attitude_hz sets the rate). seconds: total real time (s). spin_us: RealClock's
    sleep-then-spin margin (µs). The real-time keywords go to `apply_realtime` (ops: injected OS calls).
    Returns a JSON-ready dict; prints nothing.
    """
    if not seconds > 0.0:
        raise ValueError("seconds must be > 0")
    rate = float(cfg.loops.attitude_hz)
    clock = RealClock(spin_us=spin_us)
    stack, world = _build_stack(cfg, clock)
    rt = apply_realtime(sched_fifo_priority, cpu_affinity, lock_memory, freeze_gc, ops=ops)
    try:
        for _ in range(WARMUP_TICKS):
            stack.attitude_tick(clock.now_ns())
        if freeze_gc:
            freeze_gc_after_warmup(rt, ops=ops)
        bare, loop, windows = _interleaved(stack, clock, rate, seconds)
        summary, policy, priority = rt.summary(), rt.policy, rt.priority  # before restore_realtime
    finally:
        restore_failures = restore_realtime(rt, ops=ops)
        stack.hw.pwm.safe()
        world.close()
    b99 = bare["lateness_us"]["p99_us"]
    s99 = loop["lateness_us"]["p99_us"]
    ratio = round(max(s99, RATIO_FLOOR_US) / max(b99, RATIO_FLOOR_US), 3)
    return {
        "rate_hz": rate, "seconds": seconds, "spin_us": spin_us,
        "policy": policy, "priority": priority, "fifo_requested": sched_fifo_priority,
        "realtime": summary, "realtime_warnings": list(rt.warnings), "restore_failures": restore_failures,
        "bare": bare, "stack": loop, "windows_per_loop": windows, "window_s": round(seconds / (2 * windows), 3),
        "ratio_p99": ratio, "target_ratio_p99": TARGET_RATIO_P99, "meets_target": ratio <= TARGET_RATIO_P99,
        "python": sys.version.split()[0],
        "method": (f"real time; the two loops alternate in {windows} windows each of {seconds / (2 * windows):.2f} s; "
                   f"{rate:g} Hz absolute deadlines waited with RealClock.wait_until "
                   f"(spin_us={spin_us:g}); exact nearest-rank percentiles of (wake - deadline); ratio = stack p99 "
                   f"/ bare p99 with both floored at {RATIO_FLOOR_US:g} us"),
        "note": "emulated bus: no I2C wire time; run on the Pi, ideally 10 min under `stress` load",
    }

