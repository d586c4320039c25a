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

