"""Closed-loop SITL flights (lockstep, a few seconds of wall time each): the unmodified runtime on the emulated
bus, real UDP mocap, the nonlinear plant."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission, load_mission
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


def config(tmp_path: Path | None = None, **overlay):
    paths = [QUAD]
    if overlay:
        assert tmp_path is not None
        p = tmp_path / "overlay.yaml"
        p.write_text(yaml.safe_dump(overlay))
        paths.append(p)
    return load_config(paths)


def fly(cfg, mission: str, seed: int = 1) -> tuple[Sitl, dict]:
    sitl = Sitl(cfg, builtin_mission(mission) if "/" not in mission else load_mission(mission), seed=seed)
    summary = sitl.run(timeout_s=120.0)
    return sitl, summary


def test_takeoff_hover_land_disarm():
    # GIVEN the paper's quad (high centre of mass) on the ground WHEN it flies the hover mission
    sitl, s = fly(config(), "hover")
    # THEN it lands, disarms, and the outputs end at the disarmed pulse
    assert s["ok"], s
    assert not s["crashed"] and s["landed"] and not s["armed_at_end"]
    assert s["tracking_error"]["hold"]["mean_m"] < 0.05
    assert s["estimator_rms_deg"]["roll"] < 0.5 and s["estimator_rms_deg"]["pitch"] < 0.5
    assert all(td["speed_mps"] < 1.0 for td in s["touchdowns"])
    disarmed = sitl.cfg.output.disarmed_pulse_us
    outputs = sitl.world.pca.pulses_us(sitl.world.now_s() + 0.01)
    for ch in sitl.world.channels:
        assert outputs[ch] == pytest.approx(disarmed, abs=2.0)
    # the attitude loop ran at 200 Hz and the position loop at 120 Hz on their own schedules
    loops = s["loops"]
    ratio = loops["attitude"]["ticks"] / loops["position"]["ticks"]
    assert ratio == pytest.approx(200 / 120, rel=0.01)
    assert s["mocap"]["accepted"] > 0.95 * loops["position"]["ticks"]


def test_recover_from_minus_30_deg_roll_with_high_centre_of_mass(tmp_path):
    # GIVEN the Table 1 centre-of-mass offsets (default world) WHEN the vehicle is held at -30 deg roll and then
    # commanded level (Fig. 7's initial condition) THEN roll returns within 2 deg inside 1.5 s and stays there.
    # (The vehicle drifts several metres sideways meanwhile: a wide geofence for this experiment.)
    cfg = config(tmp_path, safety={"geofence_min_m": [-30.0, -30.0, -1.0], "geofence_max_m": [30.0, 30.0, 5.0]})
    assert cfg.sim.plant.com_roll_z == pytest.approx(12.28)
    sitl, s = fly(cfg, "roll-step")
    assert s["ok"], s
    phase = next(p for p in sitl.stack.setpoint_source.phases if p.name == "attitude")
    t_step = phase.step_time_s
    arr = sitl.recorder.arrays()
    t, roll = arr["att_t"], np.degrees(arr["att_roll"])
    before = (t > t_step - 0.15) & (t < t_step)
    # held near -30 deg (the CoM torque, 12.28 sin(phi) rad/s², pulls it a few degrees further)
    assert -40.0 < roll[before].mean() < -27.0
    after = (t >= t_step + 1.5) & (t < t_step + 2.0)
    assert np.max(np.abs(roll[after])) < 2.0


def test_hold_position_in_wind(tmp_path):
    # GIVEN a steady 3 m/s wind from the south acting through drag WHEN hovering THEN the integral terms hold
    # the position: mean error under 0.06 m.
    cfg = config(tmp_path, sim={"disturbance": {"wind_mps": [3.0, 0.0, 0.0]}})
    _, s = fly(cfg, "hover")
    assert s["ok"], s
    assert s["tracking_error"]["hold"]["mean_m"] < 0.06


def test_fly_the_papers_circle():
    # GIVEN the demo mission (take off, 0.5 m circle at 0.33 Hz twice, return, land) THEN the mean tracking error
    # on the circle stays near the paper's experiment (0.11 m): below 0.2 m, and the flight ends landed.
    _, s = fly(config(), "demo")
    assert s["ok"], s
    assert s["tracking_error"]["circle"]["mean_m"] < 0.2
    names = [name for name, _ in s["phases"]]
    assert names[:3] == ["preflight", "takeoff", "hold"] and "circle" in names and names[-1] == "done"


def test_same_seed_same_log_different_seed_different_noise():
    cfg = config()
    a, _ = fly(cfg, "hover", seed=7)
    b, _ = fly(cfg, "hover", seed=7)
    c, _ = fly(cfg, "hover", seed=8)
    la, lb, lc = a.recorder.arrays(), b.recorder.arrays(), c.recorder.arrays()
    assert la.keys() == lb.keys()
    for k in la:
        assert np.array_equal(la[k], lb[k]), k
    assert not np.array_equal(la["att_est_roll"][:500], lc["att_est_roll"][:500])


def test_an_exception_in_a_tick_leaves_the_motors_disarmed():
    # GIVEN a flight in progress WHEN a tick raises THEN the exception propagates and every motor output is back
    # at the disarmed pulse (the shutdown path runs on every exit).
    sitl = Sitl(config(), builtin_mission("hover"))
    stack = sitl.stack
    real_tick = stack.loop_tasks[1].tick

    def failing_tick(now_ns: int) -> None:
        real_tick(now_ns)
        if stack.armed and sitl.world.plant.position_m[2] > 0.5:
            raise RuntimeError("injected failure")

    stack.loop_tasks[1].tick = failing_tick
    with pytest.raises(RuntimeError, match="injected failure"):
        sitl.run(timeout_s=60.0)
    assert sitl.world.plant.position_m[2] > 0.3  # it failed in the air
    outputs = sitl.world.pca.pulses_us(sitl.world.now_s() + 0.01)
    for ch in sitl.world.channels:
        assert outputs[ch] == pytest.approx(sitl.cfg.output.disarmed_pulse_us, abs=2.0)


def test_hexa_flies_with_the_same_stack(tmp_path):
    cfg = load_config([QUAD, ROOT / "config" / "hexa_x.yaml"])
    _, s = fly(cfg, "hover")
    assert s["ok"], s
    assert s["tracking_error"]["hold"]["mean_m"] < 0.06


def test_mission_file_waypoints(tmp_path):
    p = tmp_path / "square.yaml"
    p.write_text(yaml.safe_dump({"mission": [
        {"takeoff": {"altitude_m": 0.8, "speed_mps": 0.5}},
        {"goto": {"position_m": [0.5, 0.0, 0.8], "speed_mps": 0.5}},
        {"goto": {"position_m": [0.5, 0.5, 0.8], "speed_mps": 0.5}},
        {"hold": {"duration_s": 1.0}},
        {"land": {"speed_mps": 0.4}},
    ]}))
    sitl = Sitl(config(), load_mission(str(p)))
    s = sitl.run(timeout_s=120.0)
    assert s["ok"], s
    x, y, _ = sitl.world.plant.position_m
    assert math.hypot(x - 0.5, y - 0.5) < 0.15
