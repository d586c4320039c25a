"""The velocity observer's bandwidth trade (flightstack/estimate/velocity.py), on a vehicle at rest.

The bandwidth sets two errors of v_hat that pull in opposite directions (the README's observer sweep):
- mocap position noise: each 120 Hz pose kicks v_hat by beta = w^2 T times the noise, so the velocity noise grows
  with the bandwidth (this is what reaches the motors in the quiet hover);
- an accelerometer bias b: the error dynamics settle at e_p = -b/w^2, e_v = v - v_hat = 2 zeta w e_p, so v_hat
  reads +2 zeta b / w: the velocity offset grows as the bandwidth falls.
"""

from __future__ import annotations

import math
import random

import pytest

from flightstack.estimate.velocity import VelocityObserver

G = 9.81
IMU_DT = 1.0 / 200.0
POSE_DT = 1.0 / 120.0
LEVEL = (1.0, 0.0, 0.0, 0.0)  # identity quaternion (w, x, y, z)


def _at_rest(bandwidth_hz: float, seconds: float, accel_bias: float = 0.0, pose_noise_m: float = 0.0,
             seed: int = 1, damping: float = 0.8, bias_tau_s: float = 0.0,
             obs: VelocityObserver | None = None) -> list[float]:
    """v_hat x (m/s) after each pose, for a vehicle at rest at the origin: the IMU at 200 Hz reads gravity (plus
    a bias on x), mocap at 120 Hz reads the origin (plus white noise on x)."""
    rng = random.Random(seed)
    obs = obs or VelocityObserver(bandwidth_hz, G, damping=damping, bias_tau_s=bias_tau_s)
    obs.reset((0.0, 0.0, 0.0))
    out: list[float] = []
    t_imu = t_pose = 0.0
    while t_pose < seconds:
        t_pose += POSE_DT
        while t_imu + IMU_DT <= t_pose:
            obs.predict((accel_bias, 0.0, G), LEVEL, IMU_DT)
            t_imu += IMU_DT
        obs.correct((rng.gauss(0.0, pose_noise_m), 0.0, 0.0), POSE_DT)
        out.append(obs.velocity_mps[0])
    return out


@pytest.mark.parametrize("bandwidth_hz", [1.0, 2.0, 3.0])
def test_accelerometer_bias_offsets_velocity_by_two_zeta_b_over_w(bandwidth_hz: float) -> None:
    b = 0.2
    v = _at_rest(bandwidth_hz, 20.0, accel_bias=b)
    expected = 2.0 * 0.8 * b / (2.0 * math.pi * bandwidth_hz)
    settled = sum(v[-120:]) / 120
    assert settled == pytest.approx(expected, rel=0.1)


def test_position_noise_in_velocity_grows_with_bandwidth() -> None:
    def rms(bw: float) -> float:
        v = _at_rest(bw, 30.0, pose_noise_m=0.0005)[240:]
        return math.sqrt(sum(x * x for x in v) / len(v))

    r1, r2, r3, r8 = rms(1.0), rms(2.0), rms(3.0), rms(8.0)
    assert r1 < r2 < r3 < r8
    # 0.5 mm of pose noise: about a millimetre per second at 3 Hz, several times that at 8 Hz
    assert 0.3e-3 < r3 < 3e-3
    assert r8 > 3.0 * r3


def test_damping_comes_from_the_configuration_and_sets_the_bias_offset(tmp_path) -> None:
    """estimator.velocity_damping reaches the flight's observer (runtime/build.py): the 2 zeta b / w offset of a
    bias doubles with zeta; a damping outside 0.1-5 is refused with the file, key, expected and found."""
    import yaml

    from flightstack.config import ConfigError, load_config
    from flightstack.runtime.build import build_estimator

    quad = load_config("config/quad.yaml")
    assert build_estimator(quad).observer.damping == quad.estimator.velocity_damping
    b, w = 0.2, 2.0 * math.pi * 2.0
    for zeta in (0.7, 1.4):
        settled = sum(_at_rest(2.0, 20.0, accel_bias=b, damping=zeta)[-120:]) / 120
        assert settled == pytest.approx(2.0 * zeta * b / w, rel=0.1)
    over = tmp_path / "zeta.yaml"
    over.write_text(yaml.safe_dump({"estimator": {"velocity_damping": 0.0}}))
    with pytest.raises(ConfigError) as ei:
        load_config(["config/quad.yaml", over])
    (line,) = ei.value.problems
    assert line.startswith(str(over)) and "estimator.velocity_damping" in line
    assert "expected" in line and "found" in line
    with pytest.raises(ValueError, match="damping"):
        VelocityObserver(2.0, G, damping=0.0)


# ----------------------------------------------------------------------------- the accelerometer-bias state


@pytest.mark.parametrize("tau_s", [2.0, 5.0])
def test_a_constant_bias_is_estimated_and_leaves_no_velocity_error(tau_s: float) -> None:
    """With the bias state the 2 zeta b / w offset is gone: after ~10 tau the velocity error is below 1 % of it and
    the world-frame bias estimate is the accelerometer's bias (the vehicle is level, so world = body here)."""
    b, bw, zeta = 0.2, 2.0, 0.7
    obs = VelocityObserver(bw, G, damping=zeta, bias_tau_s=tau_s)
    v = _at_rest(bw, 10.0 * tau_s + 5.0, accel_bias=b, obs=obs)
    offset = 2.0 * zeta * b / (2.0 * math.pi * bw)  # what the second-order observer keeps (22 mm/s)
    assert abs(sum(v[-120:]) / 120) < 0.01 * offset
    assert obs.bias_mps2[0] == pytest.approx(b, rel=1e-3)
    assert abs(obs.bias_mps2[1]) < 1e-9 and abs(obs.bias_mps2[2]) < 1e-9
    # it is learnt at about tau: after one tau, between 30 % and 90 % of the way (a real pole at 1/tau among the
    # (w, zeta) pair, which the bias excites too)
    early = VelocityObserver(bw, G, damping=zeta, bias_tau_s=tau_s)
    _at_rest(bw, tau_s, accel_bias=b, obs=early)
    assert 0.3 * b < early.bias_mps2[0] < 0.9 * b
    obs.reset((0.0, 0.0, 0.0))  # a reset forgets it
    assert obs.bias_mps2 == (0.0, 0.0, 0.0)


def test_the_bias_estimate_is_bounded_so_a_glitch_cannot_wind_it_up() -> None:
    """A 3 m/s^2 'bias' (beyond what the configured bound says an accelerometer can have), or a pose jump, leaves
    b_hat at the bound, not beyond it; the velocity then keeps the second-order offset of what exceeds it."""
    obs = VelocityObserver(2.0, G, damping=0.7, bias_tau_s=2.0, bias_max_mps2=0.5)
    _at_rest(2.0, 30.0, accel_bias=3.0, obs=obs)
    assert obs.bias_mps2[0] == 0.5
    obs.reset((0.0, 0.0, 0.0))
    obs.correct((-50.0, 50.0, 0.0), POSE_DT)  # a glitch: one pose 50 m away (no gate configured)
    assert obs.bias_mps2[:2] == (0.5, -0.5)
    with pytest.raises(ValueError, match="bias_tau_s"):
        VelocityObserver(2.0, G, bias_tau_s=-1.0)
    with pytest.raises(ValueError, match="bias_max"):
        VelocityObserver(2.0, G, bias_tau_s=1.0, bias_max_mps2=0.0)


def _second_order_reference(bw: float, zeta: float, stream: list[tuple[str, tuple, float]]) -> list[tuple]:
    """The observer before the bias state (its equations restated here): p, v after each step of the stream."""
    w = 2.0 * math.pi * bw
    p, v = [0.0] * 3, [0.0] * 3
    out = []
    for kind, x, dt in stream:
        if kind == "imu":
            a = [x[0], x[1], x[2] - G]
            for i in range(3):
                p[i] += v[i] * dt + a[i] * (0.5 * dt * dt)
                v[i] += a[i] * dt
        else:
            alpha, beta = min(1.0, 2.0 * zeta * w * dt), w * w * dt
            for i in range(3):
                e = x[i] - p[i]
                p[i] += alpha * e
                v[i] += beta * e
        out.append((tuple(p), tuple(v)))
    return out


def test_bias_tau_zero_is_the_second_order_observer_bit_for_bit() -> None:
    rng = random.Random(7)
    stream = []
    for _ in range(600):
        stream.append(("imu", (rng.gauss(0, 1), rng.gauss(0, 1), G + rng.gauss(0, 1)), IMU_DT))
        if rng.random() < 0.6:
            stream.append(("pose", (rng.gauss(0, 0.1), rng.gauss(0, 0.1), rng.gauss(1, 0.1)), POSE_DT))
    obs = VelocityObserver(2.5, G, damping=0.7, bias_tau_s=0.0, bias_max_mps2=0.01)
    obs.reset((0.0, 0.0, 0.0))
    got = []
    for kind, x, dt in stream:
        if kind == "imu":
            obs.predict(x, LEVEL, dt)
        else:
            obs.correct(x, dt)
        got.append((tuple(obs.p), tuple(obs.v)))
    assert got == _second_order_reference(2.5, 0.7, stream)  # exact equality, not approx
    assert obs.bias_mps2 == (0.0, 0.0, 0.0)
    biased = VelocityObserver(2.5, G, damping=0.7, bias_tau_s=2.0)  # and the bias state does change the stream
    biased.reset((0.0, 0.0, 0.0))
    for kind, x, dt in stream:
        biased.predict(x, LEVEL, dt) if kind == "imu" else biased.correct(x, dt)
    assert biased.velocity_mps != obs.velocity_mps


def test_the_bias_keys_reach_the_flight_observer_and_bad_values_are_refused(tmp_path) -> None:
    import yaml

    from flightstack.config import ConfigError, load_config
    from flightstack.runtime.build import build_estimator

    over = tmp_path / "bias.yaml"
    over.write_text(yaml.safe_dump({"estimator": {"velocity_bias_tau_s": 4.0, "velocity_bias_max_mps2": 0.3}}))
    obs = build_estimator(load_config(["config/quad.yaml", over])).observer
    assert obs.bias_tau_s == 4.0 and obs.bias_max_mps2 == 0.3
    for key, bad in (("velocity_bias_tau_s", -1.0), ("velocity_bias_max_mps2", 0.0)):
        over.write_text(yaml.safe_dump({"estimator": {key: bad}}))
        with pytest.raises(ConfigError) as ei:
            load_config(["config/quad.yaml", over])
        (line,) = ei.value.problems
        assert line.startswith(str(over)) and f"estimator.{key}" in line and "expected" in line and "found" in line



def _stepped_force_rms_error(tau_s: float, lag_s: float, seed: int = 1, seconds: float = 6.0) -> float:
    """RMS of v_hat - v [m/s] at the 200 Hz samples after the first 2 s, for a world acceleration redrawn every
    1/120 s (the random wind's steps, uniform in +-8 m/s^2) seen through a first-order low-pass of time constant
    tau_s run at 1 kHz (the MPU-9250's internal rate; exact for an input held over each millisecond) and read every
    5 ms, the observer (1.5 Hz, zeta 0.7) corrected by noise-free poses at 120 Hz."""
    rng = random.Random(seed)
    k = 1.0 - math.exp(-1e-3 / tau_s)
    y = v = p = force = 0.0
    next_step_ms, next_pose_ms = 0.0, 1000.0 / 120.0
    obs = VelocityObserver(1.5, G, damping=0.7, accel_lag_s=lag_s)
    obs.reset((0.0, 0.0, 0.0))
    sq, n = 0.0, 0
    for ms in range(1, int(seconds * 1000) + 1):
        if ms - 1 >= next_step_ms:  # the force steps on a 1/120 s grid, between the 5 ms reads
            force = rng.uniform(-8.0, 8.0)
            next_step_ms += 1000.0 / 120.0
        y += k * (force - y)
        p += v * 1e-3 + 0.5 * force * 1e-6
        v += force * 1e-3
        if ms % 5 == 0:
            obs.predict((y, 0.0, G), LEVEL, IMU_DT)
            if ms > 2000:
                sq += (obs.v[0] - v) ** 2
                n += 1
        if ms >= next_pose_ms:
            next_pose_ms += 1000.0 / 120.0
            obs.correct((p, 0.0, 0.0), POSE_DT)
    return math.sqrt(sq / n)


def test_the_lag_rule_integrates_a_stepped_force_through_the_chips_low_pass() -> None:
    # GIVEN a force stepping every 1/120 s seen through a 21.2 Hz low-pass (A_DLPF_CFG 4, tau 7.5 ms) at 1 kHz
    tau = 1.0 / (2.0 * math.pi * 21.2)
    # THEN the lag rule (trapezoid of the samples plus tau times their change) follows the true velocity within
    # ~5 mm/s RMS, while the rectangle rule on the same samples is ~17 mm/s off (it lags by tau - T/2)
    lagged, rect = _stepped_force_rms_error(tau, tau), _stepped_force_rms_error(tau, 0.0)
    assert lagged < 6e-3
    assert rect > 14e-3
    # AND at the shipped 44.8 Hz (A_DLPF_CFG 3, tau 3.55 ms) it is still the better rule
    tau3 = 1.0 / (2.0 * math.pi * 44.8)
    assert _stepped_force_rms_error(tau3, tau3) < 0.95 * _stepped_force_rms_error(tau3, 0.0)


def test_the_lag_rule_starts_afresh_after_a_reset_or_a_coast_and_checks_its_argument() -> None:
    # GIVEN an observer with the lag rule that has integrated a steady 2 m/s^2
    obs = VelocityObserver(2.0, G, damping=0.7, accel_lag_s=0.01)
    obs.reset((0.0, 0.0, 0.0))
    for _ in range(10):
        obs.predict((2.0, 0.0, G), LEVEL, IMU_DT)
    assert obs.v[0] == pytest.approx(2.0 * 10 * IMU_DT)
    # WHEN the IMU drops out (coast) and comes back reading 0
    obs.coast(IMU_DT)
    v = obs.v[0]
    obs.predict((0.0, 0.0, G), LEVEL, IMU_DT)
    # THEN the sample before the gap is not taken as this one's predecessor (no tau * -2 m/s^2 jump, no trapezoid
    # with it): the step adds nothing
    assert obs.v[0] == v
    # AND a reset forgets it too
    obs.predict((3.0, 0.0, G), LEVEL, IMU_DT)
    obs.reset((0.0, 0.0, 0.0))
    obs.predict((0.0, 0.0, G), LEVEL, IMU_DT)
    assert obs.v[0] == 0.0
    for bad in (-1e-3, 1.0, math.nan):
        with pytest.raises(ValueError, match="accel_lag_s"):
            VelocityObserver(2.0, G, accel_lag_s=bad)


def test_the_lag_compensation_key_sets_the_observer_from_the_accelerometer_filter(tmp_path) -> None:
    import yaml

    from flightstack.config import ConfigError, load_config
    from flightstack.runtime.build import build_estimator

    over = tmp_path / "lag.yaml"
    for dlpf, on, lag in ((3, True, 1.0 / (2.0 * math.pi * 44.8)), (4, True, 1.0 / (2.0 * math.pi * 21.2)),
                          (3, False, 0.0)):
        over.write_text(yaml.safe_dump({"imu": {"accel_dlpf_cfg": dlpf},
                                        "estimator": {"velocity_accel_lag_compensation": on}}))
        assert build_estimator(load_config(["config/quad.yaml", over])).observer.accel_lag_s == pytest.approx(lag)
    over.write_text(yaml.safe_dump({"imu": {"accel_dlpf_cfg": 8}}))
    with pytest.raises(ConfigError) as ei:
        load_config(["config/quad.yaml", over])
    (line,) = ei.value.problems
    assert "imu.accel_dlpf_cfg" in line and "expected" in line
