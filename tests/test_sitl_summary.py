"""The SITL summary tells the truth about how a flight ended: after any disarm the world runs on (plant only, motors
at the disarmed pulse the emulated PCA9685 outputs) until the vehicle rests on the ground, so a disarm in the air
shows as its fall and impact (a crash by the plant's rule when it is one); and no time-out disarms a flying
vehicle: it is landed first (FlightStack.request_landing), then the run ends."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import EXIT_FAILED, EXIT_OK, Sitl, exit_code, format_summary

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


def hover() -> Sitl:
    return Sitl(load_config(QUAD), builtin_mission("hover"), seed=1)


def test_a_stop_in_the_air_is_followed_to_the_ground_and_reported_as_the_crash_it_is():
    # GIVEN a hover at 1 m WHEN the stack is stopped (what SIGTERM does: disarmed pulses at once) in the air
    sitl = hover()
    stack, plant = sitl.stack, sitl.world.plant

    def stop_at_1m(task) -> None:
        if stack.armed and stack.setpoint_source.phase == "hold" and plant.position_m[2] > 0.9:
            sitl.request_stop()  # what the SIGTERM handler of `flightstack sitl` calls

    sitl.hooks.append(stop_at_1m)
    s = sitl.run(timeout_s=60.0)
    # THEN the world ran on until the vehicle hit the ground, and the summary says so: where the motors stopped,
    # the impact speed and tilt, and the crash by the plant's rule (> 2 m/s) -- not "landed: False, crashed: False"
    (d,) = s["disarmed_in_air"]
    assert d["how"] == "by the stop" and d["height_m"] > 0.9
    assert d["impact_speed_mps"] > 3.5 and d["crash"]  # free fall from ~1 m: ~4.4 m/s
    assert s["crashed"] and "touchdown at" in s["crash_reason"]
    assert not s["landed"] and s["armed_at_end"] and s["stop"]["reason"] == "signal"
    assert s["run_on_s"] > 0.3 and plant.on_ground
    assert s["touchdowns"][-1]["speed_mps"] == pytest.approx(d["impact_speed_mps"])
    assert all(v == pytest.approx(1000.0, abs=0.7) for v in s["outputs_at_exit_us"])
    text = format_summary(s)
    assert "STOPPED (signal), CRASHED" in text and "disarmed in the air" in text and "(crash)" in text
    assert exit_code(s) == EXIT_FAILED


@pytest.mark.parametrize("how", ["time-out", "--duration"])
def test_time_running_out_in_the_air_lands_the_vehicle_instead_of_disarming_it(how):
    # GIVEN a hover WHEN the run's time (timeout_s or duration_s) ends 5 s after the loops start, with the vehicle
    # climbing through ~1 m THEN it is landed through the stack's landing source and the run ends on the ground:
    # no disarm in the air, a gentle touchdown, no failsafe.
    sitl = hover()
    s = sitl.run(timeout_s=5.0) if how == "time-out" else sitl.run(duration_s=5.0)
    assert s["disarmed_in_air"] == [] and not s["crashed"] and s["landed"]
    assert s["touchdowns"] and s["touchdowns"][-1]["speed_mps"] < 1.0
    assert s["stop"]["reason"] == how and s["failsafes"] == []
    assert s["landing_at_end_t_s"] == pytest.approx(2.3 + 5.0, abs=0.05)
    assert s["sim_time_s"] > s["landing_at_end_t_s"] + 1.0  # it flew on while it landed
    assert any("landing:" in text for _, text in sitl.stack.event.items)
    assert not s["ok"] and s["timed_out"] == (how == "time-out")
    assert exit_code(s) == (EXIT_FAILED if how == "time-out" else EXIT_OK)
    assert "landed first" in format_summary(s)


def test_a_normal_flight_needs_no_run_on():
    # the mission lands and disarms on the ground: nothing falls, the world does not need to run on
    sitl = hover()
    s = sitl.run(timeout_s=60.0)
    assert s["ok"] and s["run_on_s"] == 0.0 and s["disarmed_in_air"] == []
    assert [d["how"] for d in s["disarms"]] == ["in flight"] and not s["disarms"][0]["airborne"]
    assert s["stop"]["reason"] == "mission finished"
