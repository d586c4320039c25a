"""`flightstack bench` measures what issue 14's table asks for: the stack run it times is a real lockstep flight,
with and without the MAVLink endpoint + flight log, and the MAVLink side's cost is timed on its own hooks."""

from __future__ import annotations

from pathlib import Path

from flightstack.tools.bench import stack_run

ROOT = Path(__file__).resolve().parents[1]
QUAD = str(ROOT / "config" / "quad.yaml")


def test_one_stack_run_with_the_endpoint_and_log_times_the_mavlink_hooks():
    # GIVEN 2 s of the demo with the endpoint streaming to a silent ground station and the flight log on
    r = stack_run([QUAD], 2.0, True)
    # THEN the flight ran (ticks were timed) and the MAVLink hooks cost something per simulated second
    assert r["sim_time_s"] >= 2.0 and r["wall_s"] > 0.0 and r["cpu_s"] > 0.0
    assert r["attitude_tick_us"] > 0.0 and r["position_tick_us"] > 0.0
    assert r["telemetry_ms_per_sim_s"] > 0.0
    assert r["build"] in ("compiled", "python")
    # AND without them there is nothing to time
    bare = stack_run([QUAD], 1.0, False)
    assert bare["telemetry_ms_per_sim_s"] is None and bare["sim_time_s"] >= 1.0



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
