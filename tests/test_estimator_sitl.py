"""The estimator in lockstep SITL, on the true state: through the -30 deg high-CoM recovery, over the demo, and
without false alarms (flightstack/estimate/stage.py: the mocap attitude fused while fresh)."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.setpoints.missions import builtin_mission
from sim.experiments import Case, run_case
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]


def base():
    return load_config([ROOT / "config" / "quad.yaml"])


def test_tilt_error_through_the_high_com_roll_recovery_stays_below_0_3_deg() -> None:
    """GIVEN the shipped configuration, the high centre of mass WHEN the finite-time controller levels the vehicle
    from -30 deg (the Fig. 7a manoeuvre) THEN the estimated tilt is within 0.3 deg of the true tilt at every sample
    of the recovery, and the true roll settles within +20 % of the paper's nominal 0.8 s (it settled in 3.3 s on
    the accelerometer-only estimate, whose error after the manoeuvre was ~0.5-1 deg)."""
    res = run_case(base(), Case("roll-step", "ftsmc", com=True), seed=1)
    assert not res.note, res.note
    assert res.metrics["est_tilt_error_max_deg"] <= 0.3, res.metrics
    assert res.metrics["settling_s"] <= 1.2 * 0.93, res.metrics  # Fig. 7a: 0.93 s with the high CoM


def test_demo_tilt_error_rms_below_0_1_deg() -> None:
    """GIVEN the demo (take-off, hold, goto, circle, land) WHEN flown in lockstep THEN the airborne tilt error
    RMS (estimate - truth) is <= 0.1 deg on roll and on pitch, and no failsafe fires."""
    s = Sitl(base(), builtin_mission("demo"), seed=1, lockstep=True, mocap_port=0).run(timeout_s=120.0)
    rms = s["estimator_rms_deg"]
    assert rms["roll"] <= 0.1 and rms["pitch"] <= 0.1, rms
    assert not s["failsafes"], s["failsafes"]


@pytest.mark.slow
def test_no_failsafe_false_alarm_over_30_demo_seeds() -> None:
    """GIVEN the demo over seeds 1..30 THEN no failsafe fires and every flight ends well, with a tilt RMS <= 0.1
    deg on each."""
    cfg = base()
    bad = []
    for seed in range(1, 31):
        s = Sitl(cfg, builtin_mission("demo"), seed=seed, lockstep=True, mocap_port=0).run(timeout_s=120.0)
        rms = s["estimator_rms_deg"]
        if s["failsafes"] or not s["ok"] or max(rms.values()) > 0.1:
            bad.append((seed, s["failsafes"], rms))
    assert not bad, bad
