"""Missions: built-ins, YAML files, and errors that name the file and the phase."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from flightstack.setpoints.missions import BUILTIN, Circle, MissionError, Takeoff, builtin_mission, load_mission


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


def test_a_mission_file_reports_every_problem_at_once_with_file_phase_and_key(tmp_path):
    from flightstack.setpoints.missions import MissionError, load_mission

    p = tmp_path / "m.yaml"
    p.write_text("mission:\n  - takeoff: {altitude_m: 1.0}\n  - goto: {position_m: [1, 0, 1], speed: 3}\n"
                 "  - hold: {}\n  - circle: {radius_m: abc}\n  - fly: {}\n")
    with pytest.raises(MissionError) as exc:
        load_mission(str(p))
    problems = exc.value.problems
    assert len(problems) == 4 and all(q.startswith(f"{p}: mission[") for q in problems)
    assert "mission[1] (goto): key 'speed': not an argument of goto" in problems[0]
    assert "speed_mps" in problems[0]  # what it expected
    assert "mission[2] (hold): key 'duration_s': required" in problems[1]
    assert "mission[3] (circle): key 'radius_m': expected a finite number, found 'abc'" in problems[2]
    assert "mission[4]: expected one of" in problems[3] and "'fly'" in problems[3]
    assert "__init__" not in str(exc.value)  # never Python internals


def test_a_mission_is_checked_against_the_geofence_and_the_position_loop_before_take_off(tmp_path):
    from flightstack.config import default_config_path, load_config
    from flightstack.setpoints.missions import BUILTIN, MissionError, builtin_mission, load_mission, \
        mission_limit_problems

    cfg = load_config([default_config_path()])  # fence [-4, 4] x [-4, 4] x [-1, 3] m, accel limit 6 m/s^2
    p = tmp_path / "far.yaml"
    p.write_text("mission:\n  - takeoff: {}\n  - goto: {position_m: [50, 0, 1]}\n"
                 "  - circle: {radius_m: 2, frequency_hz: 1, center_m: [0, 0, 1]}\n")
    load_mission(str(p))  # the file itself is well formed
    with pytest.raises(MissionError) as exc:
        load_mission(str(p), cfg)
    text = str(exc.value)
    assert "mission[1] (goto): the setpoint (50, 0, 1) m is outside the geofence" in text
    assert "mission[2] (circle): radius_m 2 at frequency_hz 1 needs 78.96 m/s^2" in text
    # the built-in missions' setpoints stay inside the shipped fence and limits
    assert {name: mission_limit_problems(builtin_mission(name), cfg) for name in BUILTIN} == \
        {name: [] for name in BUILTIN}


def test_every_phase_kind_is_documented():
    from flightstack.setpoints.missions import _PHASES, PHASE_DOC

    assert set(PHASE_DOC) == set(_PHASES)
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert all(f"| `{kind}` |" in readme for kind in _PHASES)


def test_a_builtin_name_stays_the_builtin_where_the_directory_holds_that_name(tmp_path, monkeypatch):
    """A project with a `demo/` folder (or a file called `hover`) next to where `flightstack sitl` runs must still
    fly the built-in mission; the file is reachable as ./NAME."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "demo").mkdir()
    (tmp_path / "hover").write_text("mission:\n  - takeoff: {altitude_m: 2.0}\n  - hold: {duration_s: 1.0}\n")
    def takeoff_altitudes(mission):
        return [p.altitude_m for p in mission.phases if isinstance(p, Takeoff)]

    assert load_mission("demo").name == "demo" and len(load_mission("demo").phases) == len(builtin_mission("demo").phases)
    assert takeoff_altitudes(load_mission("hover")) == takeoff_altitudes(builtin_mission("hover")) == [1.0]
    assert takeoff_altitudes(load_mission("./hover")) == [2.0]
    with pytest.raises(MissionError, match="not a regular file"):
        load_mission("./demo")
