"""What happened on the ground before arming is judged by the pre-arm check, not dumped on the first armed tick:
the loops' overruns of a busy hour on the ground are not a LOOP_OVERRUN at arming (found in a one-hour real-time
ground-station session on a loaded machine: "32964 overruns in 1 s" at the first armed tick), and a mocap delay
that grew on the still vehicle (seen only by the poses' sender stamps: the gyro measures nothing without motion)
refuses the arming instead of firing MOCAP_LATENCY right after it."""

from __future__ import annotations

import re
from pathlib import Path

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl
from sim.world.faults import parse_fault

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


def test_overruns_on_the_ground_are_not_a_loop_overrun_at_arming():
    """GIVEN 10 000 overruns counted by the attitude loop before arming (far above
    safety.overrun_max_per_window) WHEN the hover mission arms and flies THEN no failsafe fires and it lands;
    the in-flight check counts overruns from the arming on."""
    cfg = load_config(QUAD)
    sitl = Sitl(cfg, builtin_mission("hover"), seed=1)
    sitl.stack.loop_tasks[0].stats.overruns += 10_000  # a busy machine while the vehicle sat disarmed
    s = sitl.run(duration_s=6.0)
    assert s["failsafes"] == [], s["failsafes"]
    assert not s["crashed"] and s["landed"]
    assert sitl.stack.supervisor.monitor.state.name == "NONE"


def test_a_mocap_delay_grown_on_the_ground_refuses_the_arming_by_the_stamps():
    """GIVEN the emulated mocap's delay stepped from 4 to 150 ms at 2.6 s, before the hover mission arms (3.3 s), on
    a still vehicle (no gyro measurement can be made) WHEN the mission asks to arm THEN arming is refused with the
    stamps' figure, and nothing flew."""
    cfg = load_config(QUAD)
    sitl = Sitl(cfg, builtin_mission("hover"), seed=1, faults=[parse_fault("mocap-delay@2.6::150")],
               fault_clock="stack")  # T on the stack clock, as `flightstack sitl --fault` gives it
    s = sitl.run(duration_s=5.0)
    refusals = [text for _, text in sitl.stack.event.items if text.startswith("arming refused")]
    assert refusals and "(by the poses' sender stamps) above safety.prearm.max_mocap_latency_s" in refusals[0]
    # the step is 146 ms over the configured 4 ms; the stamps follow it within the pose spacing (8.3 ms)
    assert re.search(r"mocap latency 1(4[2-9]|5[0-4]) ms", refusals[0]), refusals[0]
    assert s["failsafes"] == [] and not s["crashed"]
    assert not sitl.stack.armed and sitl.world.plant.on_ground
