"""Mocap declared bad while it still streams corrects nothing (flightstack/runtime/vehicle.py, the position tick).

Before, the poses of a mocap the monitor no longer trusted (MOCAP_INCONSISTENT: a wrong axis convention, a jump)
still corrected the velocity observer and fed the tilt correction's linear acceleration, so the blind descent —
which flies on the observer coasting on the accelerometer — flew on the bad mocap: hover, seed 1, `mocap-axes@6`
touched down at 0.94 m/s and 3.6 deg, and `mocap-axes@6` followed by a bridge restart (`mocap-restart@6.5`, a new
time base that restarts the observer on the bad pose) crashed at 4.97 m/s."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl
from sim.world.faults import parse_fault

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("faults", [("mocap-axes@6",), ("mocap-axes@6", "mocap-restart@6.5"), ("mocap-jump@6",)],
                         ids=lambda f: "+".join(f))
def test_the_blind_descent_after_mocap_is_declared_bad_flies_on_the_imu_alone(faults):
    cfg = load_config([ROOT / "config" / "quad.yaml"])
    s = Sitl(cfg, builtin_mission("hover"), seed=1, faults=[parse_fault(f) for f in faults]).run(timeout_s=60.0)
    assert s["failsafes"][0]["failsafe"] == "MOCAP_INCONSISTENT"
    assert not s["crashed"] and not s["armed_at_end"]
    td = s["touchdowns"][0]
    # a plain mocap loss (no poses at all) lands at 0.45 m/s and 0.2 deg: the same descent
    assert td["speed_mps"] < 0.6 and td["tilt_deg"] < 1.5, td
