"""The position the loop flies through a short mocap gap: the newest pose only while it is current (less than
POSE_CURRENT_PERIODS stream intervals old), then the velocity observer's prediction — not the last pose held for
up to mocap.timeout_s (at 1 m/s a 0.25 s old pose is 0.25 m behind)."""

from __future__ import annotations

from pathlib import Path

from flightstack.config import load_config
from flightstack.estimate.stage import POSE_CURRENT_PERIODS
from flightstack.messages import Pose
from flightstack.runtime.build import build_estimator

CFG = load_config(Path(__file__).resolve().parents[1] / "config" / "quad.yaml")
RATE_HZ = 120.0
SPEED = 1.0  # m/s along x, level, no acceleration


def _flown_to(est, t_end: float) -> Pose:
    """Poses of a vehicle moving at SPEED along x, 120 Hz, arriving as captured, each given to the estimate's
    position step at its instant; returns the last pose."""
    k, pose = 0, None
    while pose is None or pose.t_s < t_end:
        t = k / RATE_HZ
        pose = Pose(t, t, k, (SPEED * t, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
        est.position(pose, True, True, (SPEED, 0.0, 0.0), True, 1.0 / RATE_HZ)
        k += 1
    return pose


def test_the_newest_pose_is_the_position_while_current_then_the_prediction() -> None:
    est = build_estimator(CFG)
    pose = _flown_to(est, 2.0)
    t_last = pose.t_s
    current_s = POSE_CURRENT_PERIODS / RATE_HZ
    # within the stream's rhythm: the pose itself
    assert est.trusted_position(pose, t_last + 0.5 / RATE_HZ) == pose.position_m
    assert est.trusted_position(pose, t_last + 0.9 * current_s) == pose.position_m
    # a gap: the observer's state, not the pose (which would hold the position still while the vehicle moves)
    later = t_last + 1.2 * current_s
    assert est.trusted_position(pose, later) == tuple(est.observer.p)
    assert est.timeout_s > 5 * current_s  # the gap is well inside the freshness timeout: before, the pose flew


def test_a_gap_in_flight_is_flown_on_the_prediction_closer_to_the_truth() -> None:
    """Lockstep demo, seed 1, a 0.2 s mocap gap mid-circle (inside mocap.timeout_s: no failsafe): the true
    tracking error's maximum over the circle stays near the gap-free flight's; flying the held pose for the gap
    made it 0.044 m against 0.025 m (measured: 0.028 m on the prediction)."""
    from flightstack.setpoints.missions import builtin_mission
    from sim.sitl import Sitl
    from sim.world.faults import parse_fault

    def circle_max(faults):
        s = Sitl(CFG, builtin_mission("demo"), seed=1, faults=[parse_fault(f) for f in faults],
                 fault_clock="stack").run()
        assert s["ok"] and s["failsafes"] == [], s["failsafes"]
        return s["tracking_error"]["circle"]["max_m"]

    clean, gap = circle_max([]), circle_max(["mocap-loss@14:0.2"])
    assert gap < clean + 0.008, (clean, gap)
