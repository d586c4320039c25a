"""`flightstack bench ...`: benchmarks (medians, not timed tests). Machines are shared and noisy, so every figure
is a median over many repetitions, and ratios are measured side by side in one run."""

from __future__ import annotations

import math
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


def bench_plant(cfg, seconds: float | None) -> dict[str, Any]:
    from sim.world.bench_plant import bench_plant as run

    return run(seconds=seconds or 5.0, step_s=cfg.sim.step_s)


def bench_stack(cfg, seconds: float | None) -> dict[str, Any]:
    """Whole-tick costs (emulated bus I/O included) and the lockstep real-time factor of `--mission demo`,
    flown by `Sitl.run` exactly as `flightstack sitl --lockstep` flies it (seconds: simulated; None = the mission)."""
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import Sitl

    sitl = Sitl(cfg, builtin_mission("demo"), lockstep=True, mocap_port=0)
    t0 = time.perf_counter()
    summary = sitl.run(duration_s=seconds)
    wall = time.perf_counter() - t0
    loops = summary["loops"]
    a, p = loops["attitude"]["compute"], loops["position"]["compute"]
    return {
        "attitude_tick_us": {"median": a["p50_us"], "p99": a["p99_us"]},
        "position_tick_us": {"median": p["p50_us"], "p99": p["p99_us"]},
        "sitl_realtime_factor": round(summary["sim_time_s"] / wall, 2),
        "sim_time_s": summary["sim_time_s"], "wall_s": round(wall, 2), "mission_ok": summary["ok"],
        "targets": {"attitude_tick_us": 50, "position_tick_us": 30, "sitl_realtime_factor": 50},
        "note": "tick medians are histogram bin edges (1 µs bins below 100 µs)",
    }


def run(what: str, args, cfg: Config) -> dict[str, Any]:
    """`flightstack bench WHAT` with the configuration the command line loaded."""
    if what == "control":
        return bench_control(cfg)
    if what == "plant":
        return bench_plant(cfg, args.seconds)
    if what == "campaign":
        from sim.campaign.bench import bench_campaign

        return bench_campaign(cfg)
    if what == "jitter":
        from flightstack.tools.jitter import bench_jitter

        return bench_jitter(cfg, args.seconds or 20.0)
    return bench_stack(cfg, args.seconds)
