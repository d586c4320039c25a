"""`flightstack bench ...`: benchmarks (medians, not timed tests). Machines are shared and noisy, so every figure
is a median over many repetitions, and ratios are measured side by side in one run.

Where the lockstep demo's wall time goes (`bench stack`'s breakdown, flightstack/tools/bench_breakdown.py), ms per
simulated second, one instrumented run per build on the development machine (2 cores, load ~1.5; the
instrumented runs' factors 18.0x compiled / 13.5x pure against 22.0x / 16.2x uninstrumented in the same bench):

    component                                          compiled world   pure-Python world
    flight code: attitude ticks (IMU read -> PWM)            17.9              18.4
    flight code: position ticks                              12.4              12.1
    world + lockstep clock (wait_until, polls apart)         11.7              31.2 = plant 14.1, mocap emitter
                                                                                  4.5, PCA9685 latches 2.8,
                                                                                  MPU-9250 2.1, sync 1.1, rest 6.6
    mocap receiver (recv, parse, checks, pose)                4.0               3.7
    scheduler bookkeeping (deadlines, histograms)             2.8               2.6
    SITL recorder                                             2.3               1.9
    scheduler socket wait (epoll)                             2.0               1.7
    SITL after-tick glue                                      0.9               0.9
    the rest (run loop, start-up, run-on)                     1.6               1.6

At 80x the whole budget is 12.5 ms per simulated second. Uninstrumented, the compiled demo takes 45 ms per
simulated second (22.0x), 26 ms of it the flight code's ticks (58 %) and 19 ms the world and its glue: even with
every tick at its target the factor would be 39.7x (`sitl_realtime_factor_ticks_at_target`, same bench), the world
and glue alone 1.5x over the whole 80x budget.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from typing import Any, Callable

from flightstack.config import Config


def _median_us(fn: Callable[[], Any], n: int = 20000, batches: int = 7) -> float:
    """Median over `batches` of the mean cost of one call within a batch of n // batches calls (µs)."""
    per = max(1, n // batches)
    results = []
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for _ in range(per):
            fn()
        results.append((time.perf_counter_ns() - t0) / per / 1000.0)
    return round(statistics.median(results), 3)


def bench_control(cfg) -> dict[str, Any]:
    from flightstack.messages import AttitudeSetpoint, PositionSetpoint
    from flightstack.runtime.build import (build_allocator, build_attitude_controller, build_position_controller,
                                     build_thrust_curve)

    att = build_attitude_controller(cfg)
    pos = build_position_controller(cfg)
    alloc = build_allocator(cfg)
    curve = build_thrust_curve(cfg)
    sp_att = AttitudeSetpoint(0.0, 0.05, -0.03, 0.1, 9.9)
    sp_pos = PositionSetpoint((0.5, -0.2, 1.0), (0.1, 0.0, 0.0), (0.0, 0.1, 0.0), 0.2)
    state = {"i": 0}

    def att_update():
        i = state["i"] = state["i"] + 1
        e = 0.01 * math.sin(i * 0.01)
        att.update((0.1 + e, -0.05, 0.2), (0.3, -0.1, e), sp_att, 0.005)

    def pos_update():
        i = state["i"] = state["i"] + 1
        e = 0.01 * math.sin(i * 0.01)
        pos.update((0.4 + e, -0.1, 0.9), (0.05, 0.0, -0.02), sp_pos, 1 / 120, i / 120)

    def alloc_curve():
        i = state["i"] = state["i"] + 1
        r = alloc.allocate(9.9, 1.0 + 0.1 * math.sin(i * 0.01), -0.5, 0.2)
        curve.pulses_from_thrusts(r.thrust_n)

    return {"attitude_update_us": _median_us(att_update), "position_update_us": _median_us(pos_update),
            "allocation_thrust_curve_us": _median_us(alloc_curve), "target_us": 15.0,
            "method": "median over 7 batches of the mean per-call cost (perf_counter_ns), 20000 calls"}


def bench_plant(cfg, seconds: float | None, runs: int = 5) -> dict[str, Any]:
    """The plant's RK4 step alone, the compiled world's beside the pure-Python one's: `runs` interleaved runs of
    each, each in its own process; medians."""
    import json
    import subprocess
    import sys

    code = ("import json, sys; from sim.world.bench_plant import bench_plant; import sim.world; "
            "r = bench_plant(seconds=float(sys.argv[1]), step_s=float(sys.argv[2])); r['build'] = sim.world.build(); "
            "print(json.dumps(r))")
    rows: dict[str, list[dict[str, Any]]] = {"compiled": [], "python": []}
    load0 = os.getloadavg()[0]
    for _ in range(runs):
        for build in rows:
            env = {k: v for k, v in os.environ.items() if k != "FLIGHTSTACK_PURE_SIM"}
            if build == "python":
                env["FLIGHTSTACK_PURE_SIM"] = "1"
            out = subprocess.run([sys.executable, "-c", code, str(seconds or 5.0), str(cfg.sim.step_s)], env=env,
                                 capture_output=True, text=True, check=True)
            rows[build].append(json.loads(out.stdout.splitlines()[-1]))
    return summarise_plant(rows, cfg.sim.step_s, seconds or 5.0, runs, load0)


def summarise_plant(rows: dict[str, list[dict[str, Any]]], step_s: float, seconds: float, runs: int,
                    load0: float) -> dict[str, Any]:
    """The plant benchmark's result from its runs per build (each a `sim.world.bench_plant.bench_plant` result
    with its "build"): medians per build; load0 the 1-minute load average before the runs."""
    result: dict[str, Any] = {}
    for build, rs in rows.items():
        result[build] = {"loaded_build": sorted({r["build"] for r in rs}),
                         "plant_step_us_median": round(statistics.median(r["plant_step_us_median"] for r in rs), 3),
                         "plant_realtime_factor": round(statistics.median(r["plant_realtime_factor"] for r in rs), 1)}
    result.update(step_s=step_s, seconds=seconds, target_step_us=1.0,
                  met=result["compiled"]["plant_step_us_median"] <= 1.0, load_avg_1min=_load(load0),
                  method=f"medians of {runs} interleaved runs per build, each its own process")
    return result


#: Targets of the whole-stack benchmark (issue 14): a miss is printed as a miss, never hidden.
STACK_TARGETS = {"sitl_realtime_factor": 80.0, "sitl_realtime_factor_mavlink_log": 60.0, "attitude_tick_us": 25.0,
                 "position_tick_us": 12.0, "telemetry_ms_per_sim_s": 3.0, "import_ms": 150.0}
#: Runs per build (each in its own process: the build is chosen when the world is imported); medians of these.
STACK_RUNS = 5


def stack_run(sources: list[str], seconds: float | None, mavlink_log: bool) -> dict[str, Any]:
    """One lockstep `--mission demo` flown by `Sitl.run` exactly as `flightstack sitl --lockstep` flies it, in
    this process (whatever SITL world it imports). mavlink_log: with the MAVLink endpoint (one udpout link to a
    silent ground station, the default stream rates) and the flight log attached. Returns the wall time, the
    simulated time, the tick medians (µs) and the MAVLink side's cost (endpoint + link relays, ms per simulated s)."""
    import socket
    import tempfile

    from flightstack.config import load_layered
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import Sitl
    import sim.world

    cfg = load_layered(sources)
    with tempfile.TemporaryDirectory() as tmp:
        sitl = Sitl(cfg, builtin_mission("demo"), lockstep=True, mocap_port=0, log_dir=tmp if mavlink_log else None)
        sink = None
        # ns spent in the endpoint's after-tick hook and in the world's link relays: wall, this thread's CPU, calls
        spent = {"endpoint": [0, 0, 0], "relays": [0, 0, 0]}
        timer_ns = [0.0, 0.0]  # what the timing itself adds to one timed call (wall, CPU; `_timer_bias_ns`)
        if mavlink_log:
            sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sink.bind(("127.0.0.1", 0))
            endpoint = sitl.attach_mavlink([f"udpout:127.0.0.1:{sink.getsockname()[1]}"], overlay_path=None)
            hooks = [(hook, spent["endpoint" if hook == endpoint.on_tick else "relays"]) for hook in sitl.hooks]
            wall_ns, cpu_ns = time.perf_counter_ns, time.thread_time_ns

            def timed(task: Any) -> None:  # each MAVLink hook timed, in the order attach_mavlink set them
                for hook, acc in hooks:
                    t0, c0 = wall_ns(), cpu_ns()
                    hook(task)
                    acc[0] += wall_ns() - t0
                    acc[1] += cpu_ns() - c0
                    acc[2] += 1

            timer_ns[:] = _timer_bias_ns()
            sitl.hooks[:] = [timed]
        try:
            t0, c0 = time.perf_counter(), time.process_time()
            summary = sitl.run(duration_s=seconds)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        finally:
            if mavlink_log:
                sitl.close_mavlink()
                sink.close()
    loops = summary["loops"]
    sim_s = summary["sim_time_s"]
    return {"build": sim.world.build(), "wall_s": wall, "cpu_s": cpu, "sim_time_s": sim_s,
            "mission_ok": summary["ok"],
            "attitude_tick_us": loops["attitude"]["compute"]["p50_us"],
            "position_tick_us": loops["position"]["compute"]["p50_us"],
            "attitude_ticks": loops["attitude"]["ticks"], "position_ticks": loops["position"]["ticks"],
            "attitude_tick_mean_us": loops["attitude"]["compute"]["mean_us"],
            "position_tick_mean_us": loops["position"]["compute"]["mean_us"],
            # the vehicle's side: the endpoint's after-tick hook (what a Pi runs), CPU time of this thread (a
            # shared machine's other processes do not count) and wall time
            # minus what the clock reads themselves cost per call (a CPU-time read is a system call, ~0.5-2 µs:
            # the hook runs after every tick, ~290 calls per simulated second, two of three a no-op)
            "telemetry_ms_per_sim_s": _net_ms(spent["endpoint"], 1, timer_ns, sim_s) if mavlink_log else None,
            "telemetry_wall_ms_per_sim_s": _net_ms(spent["endpoint"], 0, timer_ns, sim_s) if mavlink_log else None,
            "telemetry_raw_ms_per_sim_s": spent["endpoint"][1] / 1e6 / sim_s if mavlink_log else None,
            "telemetry_timer_bias_ns": round(timer_ns[1]) if mavlink_log else None,
            # the world's side: the SITL's UDP relays between the link and the ground station (no Pi has them)
            "link_relays_ms_per_sim_s": spent["relays"][1] / 1e6 / sim_s if mavlink_log else None}


def _timer_bias_ns(calls: int = 2000, batches: int = 5) -> tuple[float, float]:
    """What timing a call as `stack_run` times the MAVLink hooks adds to the figure of one call (ns; wall, CPU):
    the same clock reads around a call that does nothing, the median over `batches` batches. Measured warm, it is
    at most what the reads cost inside the flight, so subtracting it never makes the hook look cheaper than it is."""
    wall_ns, cpu_ns = time.perf_counter_ns, time.thread_time_ns

    def nothing(task: Any) -> None:
        return None

    per_batch = []
    for _ in range(batches):
        acc = [0, 0]
        for _ in range(calls):
            t0, c0 = wall_ns(), cpu_ns()
            nothing(None)
            acc[0] += wall_ns() - t0
            acc[1] += cpu_ns() - c0
        per_batch.append((acc[0] / calls, acc[1] / calls))
    return (statistics.median(b[0] for b in per_batch), statistics.median(b[1] for b in per_batch))


def _net_ms(acc: list[int], i: int, bias_ns: list[float], sim_s: float) -> float:
    """A timed hook's cost (ms per simulated s): its total acc[i] (ns) minus the timing's own cost per call."""
    return max(0.0, acc[i] - acc[2] * bias_ns[i]) / 1e6 / sim_s


def _stack_run_in_subprocess(sources: list[str], seconds: float | None, mavlink_log: bool,
                             pure: bool) -> dict[str, Any]:
    return _in_subprocess("flightstack.tools.bench", "stack_run", [sources, seconds, mavlink_log], pure)


def _in_subprocess(module: str, func: str, args: list[Any], pure: bool) -> dict[str, Any]:
    """module.func(*args) in a fresh interpreter (the build is chosen when the world is imported: pure = the
    pure-Python world); its JSON result."""
    import json
    import subprocess
    import sys

    env = dict(os.environ)
    env.pop("FLIGHTSTACK_PURE_SIM", None)
    if pure:
        env["FLIGHTSTACK_PURE_SIM"] = "1"
    code = (f"import json, sys; from {module} import {func}; "
            f"print(json.dumps({func}(*json.loads(sys.argv[1]))))")
    out = subprocess.run([sys.executable, "-c", code, json.dumps(args)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1])


def import_ms(pure: bool, runs: int = STACK_RUNS) -> float:
    """Median (ms) of the time a fresh interpreter takes to import `flightstack run`'s modules (the runtime's
    run entry, which imports the drivers, the stages, the mocap receiver and the flight log), minus a bare
    interpreter's start (measured interleaved)."""
    import subprocess
    import sys

    env = dict(os.environ)
    if pure:
        env["FLIGHTSTACK_PURE_SIM"] = "1"
    # Measured as a user's start-up is: from the bytecode cache (pip writes it at install; an editable checkout
    # writes it at the first import). With PYTHONDONTWRITEBYTECODE set, every start would recompile the sources
    # (~30 ms more here), which is not what a vehicle's start costs. One warm-up import writes the cache.
    env.pop("PYTHONDONTWRITEBYTECODE", None)

    def timed(code: str) -> float:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], env=env, check=True)
        return time.perf_counter() - t0

    code = "import flightstack.tools.run, flightstack.tools.cli"
    timed(code)  # the warm-up: writes the bytecode cache
    diffs = []
    for _ in range(runs):
        bare = timed("pass")
        full = timed(code)
        diffs.append((full - bare) * 1000.0)
    return round(statistics.median(diffs), 1)


def bench_stack(cfg, seconds: float | None, runs: int = STACK_RUNS) -> dict[str, Any]:
    """Whole-tick costs (emulated bus I/O included) and the lockstep real-time factor of `--mission demo`, without
    and with the MAVLink endpoint + flight log, for the compiled SITL world and the pure-Python world side by side:
    `runs` runs of each (build, variant), interleaved (so load on a shared machine hits both alike), each in its
    own process; medians. seconds: simulated (None = the whole mission)."""
    sources = [str(s) for s in cfg.sources]
    builds = {"compiled": False, "python": True}
    raw: dict[str, dict[str, list[dict[str, Any]]]] = {b: {"bare": [], "mavlink_log": []} for b in builds}
    load0 = os.getloadavg()[0]
    for _ in range(runs):
        for build, pure in builds.items():
            for variant in ("bare", "mavlink_log"):
                raw[build][variant].append(_stack_run_in_subprocess(sources, seconds, variant == "mavlink_log", pure))
    imports = {"compiled": import_ms(pure=False, runs=runs), "python": import_ms(pure=True, runs=runs)}
    out = summarise_stack(raw, imports, runs, load0)
    # one instrumented run per build: where the wall time goes (flightstack/tools/bench_breakdown.py)
    out["breakdown"] = {build: _in_subprocess("flightstack.tools.bench_breakdown", "breakdown_run",
                                              [sources, seconds], pure) for build, pure in builds.items()}
    return out


def _ticks_s(r: dict[str, Any], at_target: bool = False) -> float:
    """The flight code's tick time of a stack run (s): ticks x mean compute, or ticks x the target medians."""
    if at_target:
        return (r["attitude_ticks"] * STACK_TARGETS["attitude_tick_us"]
                + r["position_ticks"] * STACK_TARGETS["position_tick_us"]) * 1e-6
    return (r["attitude_ticks"] * r["attitude_tick_mean_us"] + r["position_ticks"] * r["position_tick_mean_us"]) * 1e-6


def summarise_stack(raw: dict[str, dict[str, list[dict[str, Any]]]], imports: dict[str, float], runs: int,
                    load0: float) -> dict[str, Any]:
    """The stack benchmark's result from its runs: raw[build][variant] lists `stack_run` results (variant "bare"
    or "mavlink_log"), imports[build] the import time (ms); medians per build; load0 the 1-minute load average
    before the runs."""

    def med(rows: list[dict[str, Any]], key: str) -> float:
        return round(statistics.median(r[key] for r in rows), 3)

    out: dict[str, Any] = {}
    for build, variants in raw.items():
        bare, full = variants["bare"], variants["mavlink_log"]
        loaded = {r["build"] for r in bare + full}
        out[build] = {
            "loaded_build": sorted(loaded),  # 'python' under "compiled" means no compiled world is built here
            "sitl_realtime_factor": round(statistics.median(r["sim_time_s"] / r["wall_s"] for r in bare), 2),
            "sitl_realtime_factor_mavlink_log": round(statistics.median(r["sim_time_s"] / r["wall_s"] for r in full), 2),
            # simulated s per CPU s of the process (the whole stack and world run in it): what the factor would
            # be on an idle core, and much steadier than the wall-clock one on a shared machine
            "sitl_cpu_realtime_factor": round(statistics.median(r["sim_time_s"] / r["cpu_s"] for r in bare), 2),
            "sitl_cpu_realtime_factor_mavlink_log": round(
                statistics.median(r["sim_time_s"] / r["cpu_s"] for r in full), 2),
            "attitude_tick_us": med(bare, "attitude_tick_us"), "position_tick_us": med(bare, "position_tick_us"),
            # the flight code's ticks' share of the bare run's wall time (the rest: the simulated world, the
            # lockstep clock, the scheduler's select glue, the mocap socket, the SITL recorder)
            "ticks_share_of_wall": round(statistics.median(_ticks_s(r) / r["wall_s"] for r in bare), 3),
            # the bare factor if every tick cost its target (the rest as measured): what the world allows
            "sitl_realtime_factor_ticks_at_target": round(statistics.median(
                r["sim_time_s"] / (r["wall_s"] - _ticks_s(r) + _ticks_s(r, at_target=True)) for r in bare), 2),
            "telemetry_ms_per_sim_s": med(full, "telemetry_ms_per_sim_s"),
            "telemetry_wall_ms_per_sim_s": med(full, "telemetry_wall_ms_per_sim_s"),
            "telemetry_raw_ms_per_sim_s": med(full, "telemetry_raw_ms_per_sim_s"),
            "link_relays_ms_per_sim_s": med(full, "link_relays_ms_per_sim_s"),
            "mission_ok": all(r["mission_ok"] for r in bare + full),
        }
        out[build]["import_ms"] = imports[build]
    fast = out["compiled"]
    out["speedup_compiled_over_python"] = round(
        fast["sitl_realtime_factor"] / out["python"]["sitl_realtime_factor"], 2)
    out["cpu_speedup_compiled_over_python"] = round(
        fast["sitl_cpu_realtime_factor"] / out["python"]["sitl_cpu_realtime_factor"], 2)
    out["sim_time_s"] = raw["compiled"]["bare"][0]["sim_time_s"]
    out["targets"] = STACK_TARGETS
    out["load_avg_1min"] = _load(load0)
    out["met"] = {k: (fast[k] >= v if k.startswith("sitl") else fast[k] <= v) for k, v in STACK_TARGETS.items()}
    out["method"] = (f"medians of {runs} interleaved runs per build and variant, each its own process; "
                     "tick medians are histogram bin edges (1 µs bins below 100 µs); telemetry = the MAVLink "
                     "endpoint's after-tick hook, CPU time of the loop's thread minus the timer's own cost per call "
                     "(calibrated warm in the same process; raw beside it, wall time too; the SITL's "
                     "link relays apart: world side); import = fresh interpreter (bytecode cached, as after an "
                     "install) minus a bare one; ticks at "
                     "target = the bare wall time with every tick's mean compute replaced by its target median")
    return out


def _load(before: float) -> str:
    """The 1-minute load average before and after a benchmark, as printed beside its figures."""

    return f"{before:.2f} before, {os.getloadavg()[0]:.2f} after"


def _rss_mb() -> float:
    """This process's resident set (MB) after a full collection (Linux /proc)."""
    import gc

    gc.collect()
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def bench_memory(cfg, seconds: float | None, warm_s: float = 120.0, every_s: float = 60.0) -> dict[str, Any]:
    """RSS growth of a `--mission gcs` session in lockstep: the MAVLink endpoint streaming telemetry at the
    default rates to a silent ground station, the flight log on, idle on the ground for `seconds` simulated
    (default 900), the RSS read every `every_s` of simulated time after `warm_s` of warm-up."""
    import socket
    import tempfile

    from flightstack.setpoints.ground_station import GcsMission
    from sim.sitl import Sitl

    seconds = seconds or 900.0
    samples: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        sitl = Sitl(cfg, GcsMission.from_config(cfg), lockstep=True, mocap_port=0, log_dir=tmp)
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        sitl.attach_mavlink([f"udpout:127.0.0.1:{sink.getsockname()[1]}"], overlay_path=None)
        position_task = sitl.stack.loop_tasks[1]

        def probe(task: Any) -> None:
            t = sitl.world.t_ns * 1e-9
            if task is position_task and t >= warm_s and (not samples or t - samples[-1][0] >= every_s):
                samples.append((t, _rss_mb()))

        sitl.hooks.append(probe)
        try:
            sitl.run(duration_s=seconds)
        finally:
            sitl.close_mavlink()
            sink.close()
    if len(samples) < 2:
        return {"error": f"--seconds: expected a run longer than the {warm_s:g} s warm-up + {every_s:g} s, "
                         f"found {seconds:g} s"}
    growth = max(r for _, r in samples) - samples[0][1]
    span_h = (samples[-1][0] - samples[0][0]) / 3600.0
    return {"rss_after_warmup_mb": round(samples[0][1], 1), "rss_growth_mb": round(growth, 2),
            "over_sim_s": round(samples[-1][0] - samples[0][0], 1),
            "growth_mb_per_hour": round(growth / span_h, 2), "target_mb_per_hour": 5.0,
            "met": growth / span_h < 5.0,
            "method": "lockstep --mission gcs with the endpoint and the flight log; RSS (/proc/self/statm) after "
                      f"gc.collect every {every_s:g} s simulated after {warm_s:g} s of warm-up; growth = the "
                      "largest minus the first"}


def run(what: str, args, cfg: Config) -> dict[str, Any]:
    """`flightstack bench WHAT` with the configuration the command line loaded."""
    if what == "control":
        return bench_control(cfg)
    runs = max(1, int(getattr(args, "runs", None) or STACK_RUNS))
    if what == "plant":
        return bench_plant(cfg, args.seconds, runs)
    if what == "memory":
        return bench_memory(cfg, args.seconds)
    if what == "campaign":
        from sim.campaign.bench import bench_campaign

        return bench_campaign(cfg)
    if what == "jitter":
        from flightstack.tools.jitter import bench_jitter

        return bench_jitter(cfg, args.seconds or 20.0)
    return bench_stack(cfg, args.seconds, runs)
