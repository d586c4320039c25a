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
             seed: int = 1, damping: float = 0.8) -> list[float]:
    """v_hat x (m/s) after each pose, for a vehicle at rest at the origin: the IMU at 200 Hz reads gravity (plus
    a bias on x), mocap at 120 Hz reads the origin (plus white noise on x)."""
    rng = random.Random(seed)
    obs = VelocityObserver(bandwidth_hz, G, damping=damping)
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
