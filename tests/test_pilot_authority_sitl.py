"""Pilot authority (issue 15): a connected, allowed ground station takes over a scripted mission at any moment,
each rule flown in lockstep SITL against a real pymavlink client (sim/world/scripted_gcs.py) over loopback UDP.
Assertions are on the simulated truth (plant position, touchdowns) and on what the vehicle answered on the wire.

The rules (README, "Pilot authority"):
1. LAND, RTL, HOLD (and any mode) preempt the scripted mission at once; a landed take-over ends the flight (exit 0).
2. MISSION after a take-over resumes the scripted mission where it was interrupted, and it completes.
3. A failsafe's own landing is never taken over: the pilot's LAND is DENIED while it flies.
4. Only the allowed ground stations (mavlink.gcs_system_ids) can take over; a stranger's LAND changes nothing.
5. ARM from the ground station while the mission flies is refused with how to take over; the kill switch works.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.mavlink import mavlink as M
from flightstack.setpoints.missions import load_mission
from sim.sitl import exit_code, format_summary
from sim.sitl import Sitl
from sim.world.faults import parse_fault
from sim.world.scripted_gcs import ScriptedGcs

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"
ACCEPTED, DENIED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED


class DemoFlight:
    """`--mission demo` in lockstep with a scripted ground station (system id 255) beating at 2 Hz. `log`: one
    row per position tick: (t, true x, y, z, setpoint x, y, z, source phase)."""

    def __init__(self, faults: tuple[str, ...] = ()):
        self.cfg = load_config(QUAD)
        self.sitl = Sitl(self.cfg, load_mission("demo"), seed=1, faults=[parse_fault(f) for f in faults])
        self.gcs, self.endpoint = ScriptedGcs.connected(self.sitl, self.cfg)
        self.log: list[tuple] = []
        self.sitl.hooks.append(self._record)

    def _record(self, task) -> None:
        st = self.sitl.stack
        if task is not st.loop_tasks[1]:
            return
        p = self.sitl.world.plant.position_m
        sp = st.snapshot.position.setpoint.position_m
        self.log.append((st.now_s(), *p, *sp, st.setpoint_source.phase))

    def run(self, timeout_s: float = 90.0) -> dict:
        try:
            return self.sitl.run(timeout_s=timeout_s)
        finally:
            self.endpoint.close()
            self.gcs.close()

    def rows(self, t0: float, t1: float = math.inf) -> list[tuple]:
        return [r for r in self.log if t0 <= r[0] <= t1]

    @property
    def plant(self):
        return self.sitl.world.plant


def _soft(s: dict) -> None:
    assert not s["crashed"], s["crash_reason"]
    assert s["landed"] and not s["armed_at_end"]
    for td in s["touchdowns"]:
        assert td["speed_mps"] < 0.8 and td["tilt_deg"] < 10.0, td


def test_land_mid_mission_preempts_at_once_and_ends_the_flight_cleanly():
    f = DemoFlight()
    f.gcs.at(10.0, lambda g, t: g.command(M.MAV_CMD_NAV_LAND))  # in the demo's first goto (9.3-11.4 s), 1 m up
    s = f.run()
    assert [r for t, c, r in f.gcs.acks if c == M.MAV_CMD_NAV_LAND] == [ACCEPTED]
    before = f.rows(9.9, 10.0)[-1]
    assert before[7] == "goto" and before[3] > 0.9
    # within two position ticks the setpoint leaves the goto and goes down (shaped: 0.5 m/s² up to the land speed)
    after = f.rows(10.0, 11.0)
    assert after[2][7] == "land" and after[-1][6] < before[6] - 0.1
    assert f.gcs.text_containing("ground station took over from mission 'demo'")
    _soft(s)
    assert s["touchdowns"][0]["t_s"] < 14.0  # landed from 1 m at 0.4 m/s, not after the 30 s mission
    assert s["stop"]["reason"] == "landed by the ground station" and s["pilot_landed"] and s["ok"]
    assert exit_code(s) == 0 and "LANDED BY GROUND STATION" in format_summary(s)
    assert "circle" not in [name for name, _ in s["phases"]]


def test_hold_then_mission_resumes_the_interrupted_phase_and_the_mission_completes():
    f = DemoFlight()
    f.gcs.at(9.0, lambda g, t: g.set_mode("hold"))  # mid-goto, moving at 0.4 m/s
    f.gcs.at(12.0, lambda g, t: g.set_mode("mission"))
    s = f.run()
    modes = [r for t, c, r in f.gcs.acks if c == M.MAV_CMD_DO_SET_MODE]
    assert modes == [ACCEPTED, ACCEPTED]
    held = f.rows(10.0, 12.0)
    assert all(r[7] == "hold" for r in held)
    assert len({r[4:7] for r in held}) == 1  # one hold setpoint: braked to rest, not flown on along the goto
    assert held[0][4] < 0.4  # stopped short of the goto's target (0.5, 0, 1)
    assert max(math.dist(r[1:4], r[4:7]) for r in held) < 0.1  # and the vehicle (true position) holds there
    assert f.gcs.text_containing("mission 'demo' resumed")
    names = [name for name, t in s["phases"] if t > 12.0]
    assert names[:2] == ["goto", "hold"] and "circle" in names and names[-1] == "done"
    assert s["stop"]["reason"] == "mission finished" and s["ok"] and exit_code(s) == 0
    _soft(s)


def test_rtl_mid_circle_returns_home_and_lands():
    f = DemoFlight()
    f.gcs.at(16.0, lambda g, t: g.set_mode("rtl"))
    s = f.run()
    assert [r for t, c, r in f.gcs.acks if c == M.MAV_CMD_DO_SET_MODE] == [ACCEPTED]
    assert f.rows(15.9, 16.0)[-1][7] == "circle"
    _soft(s)
    td = s["touchdowns"][0]
    assert td["t_s"] > 16.0
    assert math.hypot(*f.plant.position_m[:2]) < 0.15  # home is the local origin
    assert s["pilot_landed"] and exit_code(s) == 0


def test_a_failsafe_landing_is_not_taken_over_by_the_pilot():
    f = DemoFlight(faults=("mocap-loss@6",))  # mocap gone for good: the failsafe descends blind
    f.gcs.at(9.0, lambda g, t: g.command(M.MAV_CMD_NAV_LAND))  # fault times count from the loops start (2.3 s)
    f.gcs.at(9.1, lambda g, t: g.set_mode("hold"))
    s = f.run()
    assert [r for t, c, r in f.gcs.acks if c in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_DO_SET_MODE)] == [DENIED, DENIED]
    assert f.gcs.text_containing("landing by itself")
    assert f.sitl.stack.setpoints.takeovers == 0
    assert s["failsafes"] and not s["crashed"] and exit_code(s) == 3


def test_a_stranger_cannot_take_over_and_arm_is_refused_with_the_way_to_take_over():
    f = DemoFlight()
    stranger = f.gcs.identity(66, 1)
    f.gcs.at(9.0, lambda g, t: g.command(M.MAV_CMD_NAV_LAND, mav=stranger))
    f.gcs.at(1.0, lambda g, t: g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1))  # before the mission arms itself
    s = f.run()
    assert f.sitl.stack.setpoints.takeovers == 0
    assert [r for t, c, r in f.gcs.acks if c == M.MAV_CMD_COMPONENT_ARM_DISARM] == [DENIED]
    assert f.gcs.text_containing("take it over")
    assert s["stop"]["reason"] == "mission finished" and s["ok"]


def test_the_kill_switch_stops_the_motors_during_a_scripted_mission():
    f = DemoFlight()
    f.gcs.at(4.0, lambda g, t: g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196))  # low in the take-off
    s = f.run()
    assert [r for t, c, r in f.gcs.acks if c == M.MAV_CMD_COMPONENT_ARM_DISARM] == [ACCEPTED]
    assert not f.sitl.stack.armed and s["outputs_at_exit_us"] == pytest.approx([1000.0] * 4, abs=0.7)
    assert s["disarmed_in_air"] and not s["ok"]


def test_mavproxy_mode_land_by_arducopter_number_lands_the_demo_mission():
    """MAVProxy's `mode LAND` (pymavlink set_mode_apm): DO_SET_MODE(CUSTOM_MODE_ENABLED, ArduCopter's number for
    LAND as pymavlink maps it for a quadrotor, 0)."""
    from pymavlink import mavutil

    land = mavutil.mode_mapping_byname(M.MAV_TYPE_QUADROTOR)["LAND"]
    loiter = mavutil.mode_mapping_byname(M.MAV_TYPE_QUADROTOR)["LOITER"]
    f = DemoFlight()
    f.gcs.at(9.0, lambda g, t: g.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, loiter, 0))
    f.gcs.at(10.0, lambda g, t: g.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, land, 0))
    s = f.run()
    assert [r for t, c, r in f.gcs.acks if c == M.MAV_CMD_DO_SET_MODE] == [ACCEPTED, ACCEPTED]
    assert f.rows(9.5, 10.0)[-1][7] == "hold" and f.rows(10.1)[0][7] == "land"
    _soft(s)
    assert s["pilot_landed"]
