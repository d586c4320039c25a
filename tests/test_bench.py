"""`flightstack bench` measures what issue 14's table asks for: the stack run it times is a real lockstep flight,
with and without the MAVLink endpoint + flight log, and the MAVLink side's cost is timed on its own hooks."""

from __future__ import annotations

from pathlib import Path

from flightstack.tools.bench import _net_ms, _timer_bias_ns, stack_run

ROOT = Path(__file__).resolve().parents[1]
QUAD = str(ROOT / "config" / "quad.yaml")


def test_one_stack_run_with_the_endpoint_and_log_times_the_mavlink_hooks():
    # GIVEN 2 s of the demo with the endpoint streaming to a silent ground station and the flight log on
    r = stack_run([QUAD], 2.0, True)
    # THEN the flight ran (ticks were timed) and the MAVLink hooks cost something per simulated second
    assert r["sim_time_s"] >= 2.0 and r["wall_s"] > 0.0 and r["cpu_s"] > 0.0
    assert r["attitude_tick_us"] > 0.0 and r["position_tick_us"] > 0.0
    assert r["telemetry_ms_per_sim_s"] > 0.0
    # AND the timer's own cost per call was measured and taken off, never more than the raw figure
    assert r["telemetry_timer_bias_ns"] > 0 and r["telemetry_raw_ms_per_sim_s"] > r["telemetry_ms_per_sim_s"]
    assert r["build"] in ("compiled", "python")
    # AND without them there is nothing to time
    bare = stack_run([QUAD], 1.0, False)
    assert bare["telemetry_ms_per_sim_s"] is None and bare["sim_time_s"] >= 1.0


def test_the_timer_bias_is_taken_off_per_call_and_never_below_zero():
    # 1000 calls of 2 ms each over 2 simulated s, a timer costing 0.5 µs of each: 1.0 ms -> 0.75 ms per sim s
    assert _net_ms([0, 2_000_000, 1000], 1, [0.0, 500.0], 2.0) == 0.75
    assert _net_ms([0, 100, 1000], 1, [0.0, 500.0], 2.0) == 0.0
    wall, cpu = _timer_bias_ns(calls=200, batches=3)
    assert 0.0 < wall < 1e5 and 0.0 < cpu < 1e5  # a clock read pair costs ns to µs, not 0.1 ms


def test_the_breakdown_times_every_component_and_adds_up_to_the_wall_time():
    from flightstack.tools.bench_breakdown import WORLD, breakdown_run
    from flightstack.runtime.vehicle import Vehicle

    tick = Vehicle.__dict__["attitude_tick"]
    # GIVEN 2 s of the lockstep demo, instrumented
    r = breakdown_run([QUAD], 2.0)
    us = r["us_per_sim_s"]
    # THEN the flight code, the world and the glue each cost something, the ticks were counted at their rates
    for name in ("flight code: attitude ticks", "flight code: position ticks", WORLD, "scheduler: bookkeeping",
                 "mocap receiver", "SITL recorder", "SITL after-tick glue"):
        assert us[name] > 0, name
    # (per simulated second of the whole run: the start-up before the loops has no ticks)
    assert 0 < r["calls_per_sim_s"]["flight code: attitude ticks"] <= 200
    # AND the parts add up to the run's wall time (per simulated second: the factor is 1 s over their sum)
    assert abs(1e6 / sum(us.values()) - r["instrumented_realtime_factor"]) < 0.05 * \
        r["instrumented_realtime_factor"]
    # AND the classes are as they were (the timers are gone)
    assert Vehicle.__dict__["attitude_tick"] is tick
