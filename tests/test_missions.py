"""Missions: built-ins, YAML files, and errors that name the file and the phase."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import yaml

from flightstack.setpoints.missions import BUILTIN, Circle, MissionError, builtin_mission, load_mission


@dataclass
class View:
    position_m: tuple = (0.0, 0.0, 0.0)
    velocity_mps: tuple = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    ready: bool = True
    armed: bool = False


def test_every_builtin_builds_and_starts_disarmed_on_the_ground():
    for name in BUILTIN:
        m = builtin_mission(name)
        sp = m.update(0.0, View())
        assert m.phase == "preflight" and not m.want_armed
        assert sp.position_m == (0.0, 0.0, 0.0)


def test_takeoff_arms_and_hold_does_not_inherit_the_climb_rate():
    m = builtin_mission("hover")
    v = View()
    m.update(0.0, v)
    m.update(1.0, v)  # ready for 1 s -> take-off
    assert m.phase == "takeoff" and m.want_armed
    sp = None
    t = 1.0
    while m.phase == "takeoff":
        t += 1 / 120
        v.position_m = (0.0, 0.0, min(1.0, 0.5 * (t - 1.0)))
        sp = m.update(t, v)
    assert m.phase == "hold"
    sp = m.update(t + 0.01, v)
    assert sp.velocity_mps == (0.0, 0.0, 0.0) and sp.position_m[2] == pytest.approx(1.0, abs=0.01)


def test_circle_setpoint_has_consistent_feed_forward():
    c = Circle(0.5, 0.33, 2.0, center_m=(0.0, 0.0, 1.0))
    from flightstack.messages import PositionSetpoint

    c.start(0.0, View(), PositionSetpoint((0.5, 0.0, 1.0)))
    dt = 1e-4
    a, b = c.setpoint(1.0, View()), c.setpoint(1.0 + dt, View())
    for i in range(2):
        assert (b.position_m[i] - a.position_m[i]) / dt == pytest.approx(a.velocity_mps[i], abs=1e-3)
        assert (b.velocity_mps[i] - a.velocity_mps[i]) / dt == pytest.approx(a.accel_mps2[i], abs=1e-2)
    assert math.hypot(*a.position_m[:2]) == pytest.approx(0.5)


def test_mission_file_errors_name_the_file_and_phase(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({"mission": [{"takeoff": {"altitude_m": 1.0}}, {"fly": {}}]}))
    with pytest.raises(MissionError, match=r"bad.yaml: mission\[1\]"):
        load_mission(str(p))
    p.write_text(yaml.safe_dump({"mission": [{"hold": {"duration_s": 1}}]}))
    with pytest.raises(MissionError, match="takeoff"):
        load_mission(str(p))
    with pytest.raises(MissionError, match="unknown mission"):
        load_mission("nonsense")
