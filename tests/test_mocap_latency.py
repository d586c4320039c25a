"""The mocap pose delay measured against the gyro (flightstack/estimate/latency.py): pure tests on synthetic
motion, and SITL flights with the emulated mocap's latency at 5, 20 and 50 ms (the estimate within 2 ms)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import load_config
from flightstack.estimate.latency import PoseLatencyEstimator
from flightstack.rotation import quat_mul, quat_normalize
from flightstack.setpoints.missions import builtin_mission
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]


def _q(t: float, amp: float) -> tuple[float, float, float, float]:
    """A rocking attitude: roll amp sin(4 pi t), pitch amp/2 sin(2.6 pi t), yaw 0.3 t (rad)."""
    r, p, y = amp * math.sin(4 * math.pi * t), 0.5 * amp * math.sin(2.6 * math.pi * t), 0.3 * t
    qr = (math.cos(r / 2), math.sin(r / 2), 0.0, 0.0)
    qp = (math.cos(p / 2), 0.0, math.sin(p / 2), 0.0)
    qy = (math.cos(y / 2), 0.0, 0.0, math.sin(y / 2))
    return quat_mul(qy, quat_mul(qp, qr))


def _body_rate(t: float, amp: float, h: float = 1e-5):
    a, b = _q(t - h, amp), _q(t + h, amp)
    d = quat_mul((a[0], -a[1], -a[2], -a[3]), b)
    return tuple(v / h for v in d[1:])


def _feed(est: PoseLatencyEstimator, latency_s: float, amp: float, seconds: float = 6.0, seed: int = 0,
          bias=(0.02, -0.01, 0.005)) -> None:
    """Gyro at 200 Hz (noise 3 mrad/s, a bias), poses at 120 Hz arriving latency_s after capture (2 mrad noise),
    in time order, with `update` after every pose as the position tick does."""
    rng = np.random.default_rng(seed)
    events = [(k * 0.005, 0, k * 0.005) for k in range(int(seconds / 0.005))]
    events += [(k / 120 + latency_s, 1, k / 120) for k in range(int(seconds * 120))]
    for t, kind, t_true in sorted(events):
        if kind == 0:
            est.add_gyro(t, [w + b + 0.003 * rng.standard_normal() for w, b in zip(_body_rate(t_true, amp), bias)])
        else:
            n = 0.001 * rng.standard_normal(3)
            est.add_pose(t, quat_normalize(quat_mul(_q(t_true, amp), (1.0, n[0], n[1], n[2]))))
            est.update(t)


@pytest.mark.parametrize("latency_s", [0.0, 0.005, 0.02, 0.05, 0.12])
def test_the_delay_of_synthetic_poses_is_found(latency_s):
    est = PoseLatencyEstimator()
    _feed(est, latency_s, amp=0.15)
    assert est.estimates >= 2
    assert est.latency_s == pytest.approx(latency_s, abs=0.001)


def test_no_motion_no_estimate():
    """Still on the ground: nothing to line up, no estimate (NaN), and the pre-arm gate stays open."""
    est = PoseLatencyEstimator()
    _feed(est, 0.03, amp=0.0, bias=(0.0, 0.0, 0.0))
    # a constant yaw rate is the only motion: removed with the means (it is indistinguishable from a bias)
    assert est.estimates == 0 and math.isnan(est.latency_s) and not est.known
    assert est.excitation_rads < 0.15


def test_work_per_update_and_memory_are_bounded():
    est = PoseLatencyEstimator(window_s=2.0, lags_per_update=4)
    _feed(est, 0.02, amp=0.15, seconds=30.0)  # 3600 poses, 6000 gyro samples: the buffers stay at capacity
    assert len(est._poses) == 3600 and len(est._gyro) == est._gyro.a.shape[0] == 4096
    assert est.latency_s == pytest.approx(0.02, abs=0.001)  # the ring's order after wrapping is right
    # an evaluation of the 76 lags (0-150 ms, 2 ms grid) takes 19 updates at 4 lags each
    est2 = PoseLatencyEstimator(lags_per_update=4)
    _feed(est2, 0.02, amp=0.15, seconds=3.2)
    calls = 0
    est2._next_update_s = -math.inf
    while not est2.update(10.0):
        calls += 1
        assert calls < 100
    assert calls + 1 == 19


def _flight(latency_s: float, mission: str = "roll-sine", seed: int = 1, **overrides):
    from flightstack.config.loader import load_docs, read_yaml

    base = ROOT / "config" / "quad.yaml"
    cfg = load_docs([(base, read_yaml(base)), ("latency.yaml", {"sim": {"mocap": {"latency_s": latency_s}},
                                                                 **overrides})])
    sitl = Sitl(cfg, builtin_mission(mission), seed=seed)
    return sitl, sitl.run(timeout_s=120.0)


@pytest.mark.parametrize("latency_s", [0.005, 0.02, 0.05])
def test_sitl_latency_measured_within_2_ms(latency_s):
    """The roll-sine mission (a 10 deg, 2 Hz roll for 5 s) with the emulated mocap's latency at 5, 20, 50 ms:
    the delay measured against the gyro in flight is within 2 ms of it less the gyro's own low-pass delay (the
    estimate is the delay behind the gyro; the emulated chip filters at 1 kHz, so its gyro lags by about the
    first-order 1/(2 pi f), 1.7 ms at 92 Hz, which `use_latency` adds back). The attitude fusion is told the latency
    (estimator.mocap_latency_s), as a lab sets it from this measurement: with the shipped 4 ms against a real 50 ms
    the estimate lags the 2 Hz roll by ~1.3 deg RMS and the estimator-divergence failsafe lands the vehicle."""
    sitl, s = _flight(latency_s, estimator={"mocap_latency_s": latency_s})
    assert s["ok"], s
    ml = s["mocap_latency"]
    assert ml["estimates"] >= 3
    assert ml["ms"] == pytest.approx((latency_s - sitl.stack.estimate.gyro_delay_s) * 1e3, abs=2.0)
    assert sitl.stack.snapshot.position.mocap_latency_s == pytest.approx(latency_s - sitl.stack.estimate.gyro_delay_s,
                                                                         abs=0.002)


def test_a_50_ms_link_is_flown_on_the_measured_latency_and_does_not_trip_the_divergence_check():
    """GIVEN a real 50 ms mocap latency and the shipped estimator.mocap_latency_s (4 ms) in a 2 Hz roll sine THEN
    the measurement is trusted once three estimates agree (in the take-off hover, before the sine), the fusion flies
    on it plus the gyro's own delay (within 2 ms of 50) instead of the configured 4 ms, and ESTIMATOR_DIVERGED no
    longer lands the vehicle (it did on the configured 4 ms: 1.29 deg RMS roll error; now 0.44 deg over the
    flight, most of it before the switch)."""
    sitl, s = _flight(0.05)
    assert s["failsafes"] == [] and not s["crashed"], s["failsafes"]
    ml = s["mocap_latency"]
    assert ml["used"] == "measured" and ml["used_ms"] == pytest.approx(50.0, abs=2.0)
    assert s["estimator_rms_deg"]["roll"] < 0.65
    said = [text for _, text in sitl.stack.event.items if "mocap latency: flying on" in text]
    assert said and "measured" in said[0]
    assert len(said) <= 2  # the measurement's wander (50.9, 50.5, 50.4 ... ms, each second) is flown, not said


def test_a_measurement_that_agrees_with_the_configured_latency_leaves_it():
    """GIVEN the shipped 4 ms, emulated 4 ms, in the demo THEN the trusted measurement (2-3 ms behind the gyro,
    ~4 ms with its delay) agrees with it within 5 ms: the fusion keeps estimator.mocap_latency_s (the flight is the
    reference digest's), and says so in the summary."""
    _, s = _flight(0.004, "demo")
    assert s["failsafes"] == [] and s["mocap_latency"]["used"] == "configured"
    assert s["mocap_latency"]["used_ms"] == 4.0 and s["mocap_latency"]["estimates"] >= 3


def test_prearm_refuses_a_measured_latency_above_the_limit():
    from sim.sitl import emulated_vehicle

    cfg = load_config(ROOT / "config" / "quad.yaml")
    ev = emulated_vehicle(cfg, builtin_mission("hover"), seed=1)
    try:
        lim = cfg.safety.prearm.max_mocap_latency_s
        assert not any("mocap latency" in r for r in ev.stack.prearm_reasons())  # not measured yet: no reason
        est = PoseLatencyEstimator()
        _feed(est, 0.13, amp=0.15)  # a lab's Wi-Fi at 130 ms, measured by turning the vehicle by hand
        assert est.latency_s > lim
        ev.stack.latency = est
        reasons = [r for r in ev.stack.prearm_reasons() if "mocap latency" in r]
        assert reasons == [f"mocap latency 130 ms (measured against the gyro) above "
                           f"safety.prearm.max_mocap_latency_s ({lim * 1e3:.0f} ms): shorten the mocap link (wired, "
                           "less processing), then turn the vehicle by hand for a few seconds to re-measure"]
    finally:
        ev.world.close()


def test_compensation_brings_a_50_ms_flight_near_the_zero_latency_one():
    """The circle mission (true state): at 50 ms of mocap latency the velocity observer, corrected against its
    state at each pose's capture time (estimator.mocap_delay_compensation, the measured delay), tracks the circle
    clearly better than without, and within 0.05 m (mean) of the flight with no latency at all. Measured here:
    0.119 m (0 ms), 0.209 m (50 ms), 0.153 m (50 ms, compensated)."""
    _, zero = _flight(0.0, "circle")
    _, late = _flight(0.05, "circle")
    _, comp = _flight(0.05, "circle", estimator={"mocap_delay_compensation": True})
    for s in (zero, late, comp):
        assert s["ok"], s
    err = {k: s["tracking_error"]["circle"]["mean_m"] for k, s in (("zero", zero), ("late", late), ("comp", comp))}
    assert err["comp"] < err["late"] - 0.03, err
    assert err["comp"] <= err["zero"] + 0.05, err
    assert comp["mocap_latency"]["used"] == "measured"
    assert comp["mocap_latency"]["used_ms"] == pytest.approx(50.0, abs=2.0)


def test_the_measurement_is_trusted_only_when_consecutive_estimates_agree():
    # GIVEN a 50 ms delay with motion WHEN three estimates have been made THEN they agree and trusted_s holds their
    # median; GIVEN no motion THEN nothing is estimated and nothing trusted (the configured latency flies)
    est = PoseLatencyEstimator()
    _feed(est, 0.05, amp=0.15, seconds=6.5)
    assert est.estimates >= 3
    assert est.trusted_s == pytest.approx(0.05, abs=0.002)
    still = PoseLatencyEstimator()
    _feed(still, 0.05, amp=0.0, seconds=6.5)
    assert still.estimates == 0 and math.isnan(still.trusted_s)


def test_one_latency_for_the_fusion_and_the_observer():
    from flightstack.runtime.build import build_estimator, gyro_delay_s

    cfg = load_config(ROOT / "config" / "quad.yaml")
    est = build_estimator(cfg)
    d = gyro_delay_s(cfg)
    assert d == pytest.approx(1.0 / (2 * math.pi * 92.0))  # DLPF_CFG 2: 92 Hz
    assert not est.use_latency(math.nan, False) and est.latency_s == 0.004 and est.pose_delay_s == 0.0
    assert not est.use_latency(0.0025, False) and not est.latency_measured  # agrees with the configured 4 ms
    assert est.use_latency(0.0486, True)  # contradicts it: the measurement plus the gyro's delay, for both
    assert est.latency_measured and est.latency_s == pytest.approx(0.0486 + d) and est.pose_delay_s == est.latency_s
    assert not est.use_latency(0.0486, True)  # unchanged: nothing to say
    assert not est.use_latency(0.0486, False) and est.pose_delay_s == 0.0  # compensation off: same latency flown
    assert not est.use_latency(0.0496, False) and est.latency_s == pytest.approx(0.0496 + d)  # 1 ms wander: flown
    assert est.use_latency(0.0530, False) and est.latency_s == pytest.approx(0.0530 + d)  # 4.4 ms from what was said
    assert est.use_latency(math.nan, False) and not est.latency_measured  # back to the configured: said


def test_the_history_ring_keeps_the_newest_rows_exactly_across_the_wrap():
    """The gyro/pose history (one packed row per tick) holds the last `capacity` rows, oldest first, float for
    float, before and after the buffer wraps; a row of the wrong width is refused, not spread over two rows."""
    from flightstack.estimate.latency import _Ring

    ring = _Ring(5, 3)
    rows = [(0.1 * k, -1.0 / (k + 1), 1e300 * k) for k in range(13)]
    for k, row in enumerate(rows):
        ring.append(row)
        kept = rows[max(0, k - 4):k + 1]
        assert len(ring) == len(kept)
        assert [tuple(r) for r in ring.rows().tolist()] == kept
    with pytest.raises(struct.error):
        ring.append((1.0, 2.0))
    assert [tuple(r) for r in ring.rows().tolist()] == rows[-5:]
