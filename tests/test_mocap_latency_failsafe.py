"""MOCAP_LATENCY: the mocap pose delay growing past safety.mocap_latency_max_s in flight, and the second faults.

Pure tests of the stamped delay (flightstack/estimate/latency.py StampLatency) and of the monitor's rules
(flightstack/supervise/failsafe.py check_latency), then lockstep SITL flights with the emulated mocap's delay
stepped mid-flight (`mocap-delay@T::MS`, sim/world/faults.py): the vehicle descends without mocap and lands (true
state), alone and with a second fault, and the outputs end at the disarmed pulse.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.estimate.latency import PoseLatencyEstimator, StampLatency
from flightstack.runtime.build import safety_params
from flightstack.setpoints.missions import builtin_mission
from flightstack.supervise.failsafe import MOCAP_LATENCY_HOLD_S, Action, Failsafe, FailsafeMonitor, Source
from sim.sitl_report import format_summary
from sim.world.faults import FaultSpecError, parse_fault

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"
DISARMED_US = 1000.5  # the disarmed pulse (1000 µs) and the PCA9685's tick


# ----------------------------------------------------------------------------------------- the stamped delay


def _stream(st: StampLatency, t0: float, t1: float, delay_s: float, offset_s: float = 1234.5,
            jitter=lambda k: 0.0) -> float:
    """Poses captured at 120 Hz in [t0, t1) on the sender's clock (offset from the stack's), arriving delay_s
    later plus jitter(k); returns the last arrival."""
    arrival = t0
    for k in range(int(round((t1 - t0) * 120))):
        capture = t0 + k / 120
        arrival = capture + delay_s + jitter(k)
        st.add(arrival, capture + offset_s)
    return arrival


def test_the_stamped_delay_follows_a_step_within_0_2_s_whatever_the_clock_offset():
    st = StampLatency(anchor_s=0.004)
    _stream(st, 0.0, 2.0, 0.004)
    assert st.stamped and st.latency_s == pytest.approx(0.004, abs=1e-9)
    # the delay steps to 150 ms: once 0.2 s of late poses have arrived the floor has moved
    _stream(st, 2.0, 2.2, 0.150)
    assert st.latency_s == pytest.approx(0.150, abs=1e-6)


def test_jitter_bursts_are_not_a_delay_and_a_measurement_re_anchors_it():
    st = StampLatency(anchor_s=0.004)
    # every 30th pose 80 ms late (a Wi-Fi burst): the floor stays at the delay
    _stream(st, 0.0, 3.0, 0.004, jitter=lambda k: 0.08 if k % 30 < 3 else 0.0)
    assert st.latency_s == pytest.approx(0.004, abs=1e-6)
    st.anchor(0.030)  # the gyro measured 30 ms: the configured 4 ms was wrong
    _stream(st, 3.0, 3.5, 0.004)
    assert st.latency_s == pytest.approx(0.030, abs=1e-6)


def test_a_new_time_base_or_a_source_without_stamps_carries_the_delay_on():
    st = StampLatency(anchor_s=0.004)
    _stream(st, 0.0, 1.0, 0.004)
    _stream(st, 1.0, 2.0, 0.004, offset_s=-0.9)  # the bridge restarted: its stamps jumped back 1234 s
    assert st.stamped and st.latency_s == pytest.approx(0.004, abs=1e-6)
    for k in range(50):  # a source that stamps every pose 0: not stamped, the failsafe uses the gyro's figure
        st.add(3.0 + k / 120, 0.0)
    assert not st.stamped
    est = PoseLatencyEstimator(assumed_s=0.004)
    est.add_pose(1.0, (1.0, 0.0, 0.0, 0.0), 5.0)
    est.add_pose(1.01, (1.0, 0.0, 0.0, 0.0), 5.01)
    assert est.flight_s == pytest.approx(0.004)
    est.add_pose(1.02, (1.0, 0.0, 0.0, 0.0))  # no stamp (NaN)
    assert math.isnan(est.flight_s)  # nothing measured against the gyro yet either


def test_the_gyro_measurement_above_the_fusions_history_still_counts_for_the_failsafe():
    """A 120 ms delay is beyond the 100 ms the fusion can carry a pose over (trusted_s stays NaN) but it is
    measured: measured_s holds it, and the stamped delay is anchored to it."""
    from test_mocap_latency import _feed

    est = PoseLatencyEstimator()
    _feed(est, 0.12, amp=0.15)
    assert math.isnan(est.trusted_s)
    assert est.measured_s == pytest.approx(0.12, abs=0.002)
    assert est.flight_s == pytest.approx(0.12, abs=0.002)  # _feed gives no stamps: the gyro's figure


def test_the_fault_spec_takes_milliseconds():
    f = parse_fault("mocap-delay@5:1.5:150")
    assert (f.kind, f.t_s, f.duration_s, f.arg) == ("mocap-delay", 5.0, 1.5, "150")
    with pytest.raises(FaultSpecError, match="milliseconds"):
        parse_fault("mocap-delay@5::-3")


# ----------------------------------------------------------------------------------------- the monitor's rules


def _monitor() -> tuple[FailsafeMonitor, list[str]]:
    said: list[str] = []
    return FailsafeMonitor(safety_params(load_config([QUAD])), on_event=said.append), said


def _late(m: FailsafeMonitor, t0: float, t1: float, latency_s: float, stamped: bool = True) -> None:
    t = t0
    while t < t1:
        m.check_latency(t, latency_s, stamped)
        t += 1 / 120


def test_a_late_pose_stream_descends_without_mocap_after_the_hold_and_says_the_figure():
    m, said = _monitor()
    limit = m.p.mocap_latency_max_s
    _late(m, 0.0, 5.0, limit)  # at the limit: nothing
    _late(m, 5.0, 5.0 + 0.9 * MOCAP_LATENCY_HOLD_S, 0.15)  # not yet for the hold time
    assert m.state == Failsafe.NONE
    _late(m, 5.0 + 0.9 * MOCAP_LATENCY_HOLD_S, 5.5, 0.15)
    assert (m.state, m.action) == (Failsafe.MOCAP_LATENCY, Action.BLIND_DESCENT)
    assert not m.trusts(Source.MOCAP) and m.trusts(Source.ESTIMATE)
    assert "mocap latency 150 ms (by the poses' sender stamps) above safety.mocap_latency_max_s (50 ms)" in said[-1]
    # NaN (not known) never fires
    m2, _ = _monitor()
    _late(m2, 0.0, 5.0, math.nan)
    assert m2.state == Failsafe.NONE


def test_a_delay_that_drops_back_does_not_undo_the_descent():
    m, said = _monitor()
    _late(m, 0.0, 1.0, 0.2)
    _late(m, 1.0, 3.0, 0.004)
    assert (m.state, m.action) == (Failsafe.MOCAP_LATENCY, Action.BLIND_DESCENT)
    assert sum("back to 4 ms: the failsafe descent goes on" in s for s in said) == 1
    m.reset()  # disarmed on the ground: cleared
    assert m.state == Failsafe.NONE and m.trusts(Source.MOCAP)


def test_an_estimate_pulled_off_by_late_poses_blames_mocap_not_the_estimator():
    """The divergence check fires before the latency's hold ran out: with the delay already over the limit the
    estimator is not blamed (blaming it would leave the late mocap attitude as the only one to land on)."""
    m, _ = _monitor()
    m.check_latency(1.0, 0.3, True)
    m.check_attitude(1.0, 0.1, math.radians(20.0))
    m.check_attitude(1.0 + m.p.estimator_divergence_time_s, 0.1, math.radians(20.0))
    assert (m.state, m.action) == (Failsafe.MOCAP_LATENCY, Action.BLIND_DESCENT)
    assert m.trusts(Source.ESTIMATE) and not m.trusts(Source.MOCAP)


def test_the_latency_failsafe_preempts_a_position_landing_and_yields_to_a_disarm():
    m, _ = _monitor()
    m.check_geofence(0.0, (0.0, 0.0, 9.0))
    assert m.action == Action.LAND
    _late(m, 0.0, 1.0, 0.2)
    assert (m.state, m.action) == (Failsafe.MOCAP_LATENCY, Action.BLIND_DESCENT)  # the stronger action wins
    m.kill(1.0)
    assert m.action == Action.DISARM
    # the estimate already distrusted (flying on the mocap attitude): taking mocap away too would leave no attitude
    # (NO_ATTITUDE, motors off in the air), so the landing goes on on the late mocap
    m2, said = _monitor()
    m2.check_attitude(0.0, 0.1, math.radians(20.0))
    m2.check_attitude(0.2, 0.1, math.radians(20.0))
    assert m2.state == Failsafe.ESTIMATOR_DIVERGED
    _late(m2, 1.0, 2.0, 0.2)
    assert (m2.state, m2.action) == (Failsafe.MOCAP_LATENCY, Action.LAND) and m2.trusts(Source.MOCAP)
    assert "landing on the late mocap (the estimate is not trusted either)" in said[-1]


# ----------------------------------------------------------------------------------------- flights


def fly(*faults: str, mission: str = "hover", seed: int = 1, overlay: dict | None = None, tmp_path=None):
    from test_failsafes_sitl import fly as fly_faults

    return fly_faults(faults, mission, seed, overlay, tmp_path)


def fired(s: dict) -> list[tuple[str, str, float]]:
    return [(f["failsafe"], f["action"], f["t_s"]) for f in s["failsafes"]]


def onset(s: dict, kind: str) -> float:
    return next(f["t_s"] for f in s["faults"] if f["event"] == f"{kind} started")


def landed_softly(s: dict, speed_mps: float = 1.0) -> None:
    """Down on the true state: no crash, a touchdown under speed_mps, disarmed, the disarmed pulse at exit."""
    assert not s["crashed"], (s["crash_reason"], fired(s))
    assert s["touchdowns"] and s["touchdowns"][0]["speed_mps"] < speed_mps, s["touchdowns"]
    assert not s["armed_at_end"] and not s["disarmed_in_air"]
    assert max(s["outputs_at_exit_us"]) <= DISARMED_US


def test_a_mocap_delay_stepping_to_150_ms_in_a_hover_descends_and_lands():
    """The headline: 4 -> 150 ms mid-hover. Before this failsafe ESTIMATOR_DIVERGED landed it on the late poses
    and it crashed (2.87 m/s, 70 deg); now the stamped delay fires MOCAP_LATENCY within 0.7 s, the blind descent
    lands at ~0.45 m/s."""
    sitl, s = fly("mocap-delay@5::150")
    kinds = fired(s)
    assert kinds[0][:2] == ("MOCAP_LATENCY", "BLIND_DESCENT") and kinds[0][2] - onset(s, "mocap-delay") < 0.7
    assert [k[0] for k in kinds] == ["MOCAP_LATENCY"]
    landed_softly(s, 0.6)
    assert s["max_tilt_deg"] < 5.0
    said = " ".join(sitl.messages)
    assert "FAILSAFE mocap latency: blind descent" in said and "by the poses' sender stamps" in said
    # the summary says the figure: the failsafe's reason, the delay the world ended on and what the check saw
    assert "sender stamps" in s["failsafes"][0]["why"] and "above safety.mocap_latency_max_s" in s["failsafes"][0]["why"]
    ml = s["mocap_latency"]
    assert ml["emitted_ms"] == 150.0 and ml["configured_emitted_ms"] == 4.0
    assert 140.0 < ml["flight_ms"] < 160.0 and ml["flight_by"] == "sender stamps"
    text = format_summary(s)
    assert "mocap_latency -> blind_descent (mocap latency 14" in text and "150.0 ms at the end" in text


def test_the_descent_goes_on_when_the_delay_drops_back():
    sitl, s = fly("mocap-delay@5:1.0:150")
    assert [k[0] for k in fired(s)] == ["MOCAP_LATENCY"]
    landed_softly(s, 0.6)
    assert s["touchdowns"][0]["t_s"] < 12.0  # the hover (to 16.3 s) was not resumed
    assert any("the failsafe descent goes on" in m for m in sitl.messages)


def test_latency_then_mocap_lost_lands():
    _, s = fly("mocap-delay@5::150", "mocap-loss@5.5")
    assert fired(s)[0][0] == "MOCAP_LATENCY"
    landed_softly(s, 0.6)


def test_mocap_lost_then_latency_lands():
    _, s = fly("mocap-loss@5", "mocap-delay@5.5::150")
    kinds = [k[0] for k in fired(s)]
    assert kinds[:2] == ["MOCAP_GAP", "MOCAP_LOST"] and "MOCAP_LATENCY" not in kinds, kinds
    landed_softly(s, 0.6)


def test_latency_preempts_a_geofence_landing_and_lands(tmp_path):
    """A fence at 0.8 m under a 1 m take-off: GEOFENCE lands on the position loop (from 5.4 s, down at 7.5 s); the
    delay steps to 150 ms at 5.9 s, during that landing: the blind descent takes over (the stronger action) and
    the vehicle comes down."""
    _, s = fly("mocap-delay@3.6::150", overlay={"safety": {"geofence_max_m": [4.0, 4.0, 0.8]}}, tmp_path=tmp_path)
    kinds = [k[0] for k in fired(s)]
    assert kinds[0] == "GEOFENCE" and "MOCAP_LATENCY" in kinds, kinds
    assert s["failsafes"][-1]["action"] == "BLIND_DESCENT"
    landed_softly(s, 0.8)


def test_latency_during_the_missions_landing_still_comes_down():
    _, s = fly("mocap-delay@14.5::300")  # the hover mission lands from 16.3 s (14 s after the loops start)
    assert fired(s)[-1][:2] == ("MOCAP_LATENCY", "BLIND_DESCENT")
    landed_softly(s, 1.0)


def test_latency_while_landing_on_the_mocap_attitude_lands_on_it():
    """A gyro drifting 1 rad/s: ESTIMATOR_DIVERGED lands on the mocap attitude; then the delay steps to 80 ms. Taking
    mocap away as well would disarm in the air (measured: NO_ATTITUDE, a 4.1 m/s impact from 0.9 m); landing on the
    late mocap touches down at 0.95 m/s (at 150 ms it still crashes, 2.36 m/s, against 4.05 m/s disarmed)."""
    _, s = fly("gyro-bias@4::1.0", "mocap-delay@4.5::80")
    assert [k[:2] for k in fired(s)][:2] == [("ESTIMATOR_DIVERGED", "LAND"), ("MOCAP_LATENCY", "LAND")]
    landed_softly(s, 1.2)
    # a later failsafe (with the accelerometer s_dot: NO_ATTITUDE, the vehicle rocking on the ground after the
    # touchdown at 0.95 m/s) may only disarm a vehicle that is already down
    assert all(t > s["touchdowns"][0]["t_s"] for _, _, t in fired(s)[2:]), (fired(s), s["touchdowns"])


def test_latency_and_the_ground_station_lost_lands(tmp_path):
    from test_failsafes_sitl import fly_with_gcs

    _, s = fly_with_gcs(["gcs-loss@4", "mocap-delay@7.5::150"], tmp_path)
    kinds = [k[0] for k in fired(s)]
    # the link is lost 3 s after 4 s (heartbeat timeout), holds, then the delay arrives: blind descent wins
    assert kinds[:2] == ["LINK_LOST", "MOCAP_LATENCY"], kinds
    assert s["failsafes"][-1]["action"] == "BLIND_DESCENT"
    landed_softly(s, 0.6)


@pytest.mark.slow
@pytest.mark.parametrize("ms", [60, 100, 150, 300])
def test_a_delay_step_in_the_demos_circle_lands(ms):
    """Mid-circle (moving at speed): lands at every step; 300 ms is the hardest (a 0.3 s silence first)."""
    _, s = fly(f"mocap-delay@11::{ms}", mission="demo")
    assert fired(s)[-1][:2] == ("MOCAP_LATENCY", "BLIND_DESCENT")
    landed_softly(s, 2.0)


def test_on_natnet_the_stamped_delay_is_the_cameras_mid_exposure():
    """Motive's frames carry the mid-exposure time: the same failsafe, on NatNet 4.1."""
    from sim.sitl import Sitl
    from test_natnet import _natnet_cfg

    sitl = Sitl(_natnet_cfg("4.1", rigid_body_id=0, rigid_body_name="quad"), builtin_mission("hover"), seed=1,
                faults=[parse_fault("mocap-delay@5::150")])
    s = sitl.run(timeout_s=90.0)
    kinds = fired(s)
    assert kinds[0][:2] == ("MOCAP_LATENCY", "BLIND_DESCENT") and kinds[0][2] - onset(s, "mocap-delay") < 0.7
    assert any("by the poses' sender stamps" in m for m in sitl.messages)
    landed_softly(s, 0.6)
