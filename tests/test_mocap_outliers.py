"""A lone mocap outlier frame (markers swapped for a frame: the attitude flips, the position does not) is not fused
and does not end the flight; a flip that lasts is still mocap's fault (estimate/stage.py, supervise/supervisor.py).

Before: one frame flipped by 10-180 deg (hover, seed 1) distrusted mocap for good (MOCAP_INCONSISTENT, a blind
descent); the 180 deg frame was fused first and tilted the vehicle to 2.7 deg; three such frames also threw the
pose-delay search off (MOCAP_LATENCY 3 s later)."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightstack.config import ConfigError, load_config
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl
from sim.world.faults import parse_fault

ROOT = Path(__file__).resolve().parents[1]


def fly(*faults: str):
    cfg = load_config([ROOT / "config" / "quad.yaml"])
    return Sitl(cfg, builtin_mission("hover"), seed=1, faults=[parse_fault(f) for f in faults]).run(timeout_s=60.0)


@pytest.mark.parametrize("fault, not_fused", [("mocap-flip@6", 1), ("mocap-flip@6:0.02", 2), ("mocap-flip@6::12", 1)])
def test_a_lone_outlier_frame_is_forgiven_and_the_hover_goes_on(fault, not_fused):
    s = fly(fault)
    assert s["failsafes"] == [] and s["ok"], s["failsafes"]
    assert s["mocap"]["outliers_forgiven"] >= 1
    assert s["mocap"]["attitude_outliers"] == not_fused  # beyond the 10 deg gate: not fused
    assert s["tracking_error"]["hold"]["max_m"] < 0.01 and s["max_tilt_deg"] < 1.0


@pytest.mark.parametrize("fault", ["mocap-flip@6:0.1", "mocap-flip@6:0.3:12"])
def test_a_flip_that_lasts_is_mocap_inconsistent_within_the_jump_hold_and_a_soft_blind_descent(fault):
    s = fly(fault)
    onset = next(f["t_s"] for f in s["faults"] if f["event"] == "mocap-flip started")
    first = s["failsafes"][0]
    assert first["failsafe"] == "MOCAP_INCONSISTENT" and "jumped" in first["why"]
    assert first["t_s"] - onset < 0.1  # before the estimator-divergence hold could blame the estimate
    assert not s["crashed"] and s["touchdowns"][0]["speed_mps"] < 1.0
    assert s["max_tilt_deg"] < 1.0  # the flipped poses not fused (a 20 deg gate fused the 12 deg flip: 2.8 deg)


def test_the_fusion_gate_may_not_be_below_the_divergence_threshold(tmp_path):
    # a gate below it would stop fusing mocap before an estimate that drifts away is caught
    over = tmp_path / "o.yaml"
    over.write_text("estimator:\n  mocap_attitude_gate_deg: 10.0\nsafety:\n  estimator_divergence_deg: 12.0\n")
    with pytest.raises(ConfigError) as e:
        load_config([ROOT / "config" / "quad.yaml", over])
    assert "estimator.mocap_attitude_gate_deg" in str(e.value) and "estimator_divergence_deg" in str(e.value)
