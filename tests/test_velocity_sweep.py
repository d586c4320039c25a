"""The velocity-observer bandwidth sweep (sim/experiments/velocity_sweep.py): its criterion, its Kalman cross-check,
and the observer's true-state velocity error it is made of, on one short lockstep flight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.config import load_config
from sim.experiments.velocity_sweep import (
    Flight,
    choose,
    config_kalman,
    flight_setup,
    fly,
    format_table,
    kalman_bandwidth,
    velocity_error_rms,
)


def _result(manoeuvre: str, bw: float, seed: int, err: float, zeta: float = 0.8, tau: float | None = None) -> dict:
    flight = {"manoeuvre": manoeuvre, "bandwidth_hz": bw, "seed": seed, "damping": zeta}
    if tau is not None:  # an earlier file has no bias_tau_s: the point's tau reads 0 (no bias state)
        flight["bias_tau_s"] = tau
    return {"flight": flight, "metrics": {"vel_err_rms_mps": err}, "note": ""}


def test_choice_is_the_smallest_worst_ratio_not_the_smallest_mean() -> None:
    # 1 Hz: best on the hover and the demo, 4x the best under the bias; 3 Hz: 1.8x on the hover, best under the
    # bias; 2 Hz: at most 1.6x. The smallest error favours 1 Hz on two manoeuvres of three; the worst ratio picks 2 Hz.
    table = {("hover", 1.0): 1.0, ("hover", 2.0): 1.2, ("hover", 3.0): 1.8,
             ("demo", 1.0): 1.0, ("demo", 2.0): 1.1, ("demo", 3.0): 1.3,
             ("accel-bias", 1.0): 4.0, ("accel-bias", 2.0): 1.6, ("accel-bias", 3.0): 1.0}
    results = [_result(m, bw, s, e * 1e-3 * (1.0 + 0.01 * (s - 2))) for (m, bw), e in table.items() for s in (1, 2, 3)]
    c = choose(results)
    assert c["chosen"] == (2.0, 0.8, 0.0)
    assert c["worst"][(1.0, 0.8, 0.0)] == pytest.approx(4.0)
    assert c["worst"][(2.0, 0.8, 0.0)] == pytest.approx(1.6)
    assert c["worst"][(3.0, 0.8, 0.0)] == pytest.approx(1.8)
    assert c["ratio"]["hover"][(2.0, 0.8, 0.0)] == pytest.approx(1.2)
    text = format_table(results, c)
    assert "**1.60**" in text and "v error RMS, accel-bias" in text


def test_a_tie_goes_to_the_shorter_accelerometer_memory_and_a_missing_point_is_refused() -> None:
    results = [_result("hover", 1.0, 1, 1.000e-3), _result("hover", 2.0, 1, 1.005e-3)]
    assert choose(results)["chosen"] == (2.0, 0.8, 0.0)  # zeta / w smaller at 2 Hz
    tied = [_result("hover", 2.0, 1, 1.000e-3, zeta=1.4), _result("hover", 2.0, 1, 1.005e-3, zeta=0.7)]
    assert choose(tied)["chosen"] == (2.0, 0.7, 0.0)
    assert choose([_result("hover", 2.0, 1, 1.0e-3, zeta=1.4), _result("hover", 2.0, 1, 1.2e-3, zeta=0.7)])[
        "chosen"] == (2.0, 1.4, 0.0)
    with pytest.raises(ValueError, match="demo"):
        choose(results + [_result("demo", 1.0, 1, 1e-3)])


def test_the_bias_time_constant_is_a_coordinate_of_the_point() -> None:
    """A bias-state point is its own column (an earlier file's flights, without bias_tau_s, are tau 0); a tie at
    the same zeta / w goes to no bias state, then to the slowest one."""
    results = [_result("hover", 2.0, 1, 1.2e-3, zeta=0.7), _result("hover", 2.0, 1, 1.0e-3, zeta=0.7, tau=2.0),
               _result("accel-bias", 2.0, 1, 30e-3, zeta=0.7), _result("accel-bias", 2.0, 1, 5e-3, zeta=0.7, tau=2.0)]
    c = choose(results)
    assert c["chosen"] == (2.0, 0.7, 2.0)
    assert c["worst"][(2.0, 0.7, 0.0)] == pytest.approx(6.0)
    assert "τ_b 2 s" in format_table(results, c)
    tied = [_result("hover", 2.0, 1, 1.000e-3, zeta=0.7, tau=2.0), _result("hover", 2.0, 1, 1.005e-3, zeta=0.7),
            _result("hover", 2.0, 1, 1.002e-3, zeta=0.7, tau=5.0)]
    assert choose(tied)["chosen"] == (2.0, 0.7, 0.0)
    assert choose(tied[:1] + tied[2:])["chosen"] == (2.0, 0.7, 5.0)


def test_kalman_bandwidth_follows_the_noise_ratio() -> None:
    base = kalman_bandwidth(0.0005, 120.0, 0.05, 200.0)
    # continuous: w = (q / r)^(1/4) with q = 0.05^2 / 200, r = 0.0005^2 / 120
    w = ((0.05 ** 2 / 200.0) / (0.0005 ** 2 / 120.0)) ** 0.25
    assert base["continuous_hz"] == pytest.approx(w / (2 * math.pi))
    assert base["continuous_damping"] == pytest.approx(1 / math.sqrt(2))
    # the discrete filter at 120 Hz is close to the continuous one at this low bandwidth
    assert base["discrete_hz"] == pytest.approx(base["continuous_hz"], rel=0.05)
    assert base["discrete_damping"] == pytest.approx(0.707, abs=0.05)
    # 4x the position noise is 16x r: the bandwidth halves; 4x the accelerometer noise doubles it
    assert kalman_bandwidth(0.002, 120.0, 0.05, 200.0)["discrete_hz"] == pytest.approx(base["discrete_hz"] / 2, rel=0.05)
    assert kalman_bandwidth(0.0005, 120.0, 0.2, 200.0)["discrete_hz"] == pytest.approx(base["discrete_hz"] * 2, rel=0.05)
    shipped = config_kalman(load_config("config/quad.yaml"))
    assert shipped["discrete_hz"] == pytest.approx(base["discrete_hz"])


def test_velocity_error_counts_airborne_ticks_only() -> None:
    z = np.array([0.0, 0.0, 1.0, 1.0])
    arr = {"pos_z": z, "pos_vx": np.zeros(4), "pos_vy": np.zeros(4), "pos_vz": np.zeros(4),
           "pos_est_vx": np.array([5.0, 5.0, 0.003, 0.0]), "pos_est_vy": np.array([0.0, 0.0, 0.004, 0.0]),
           "pos_est_vz": np.zeros(4)}
    assert velocity_error_rms(arr) == pytest.approx(math.sqrt(0.005 ** 2 / 2))
    with pytest.raises(ValueError):
        velocity_error_rms({**arr, "pos_z": np.zeros(4)})


def test_the_bias_flight_biases_the_accelerometer_and_the_bandwidth_reaches_the_observer() -> None:
    base = load_config("config/quad.yaml")
    cfg, _, faults = flight_setup(base, Flight("accel-bias", 1.5, 1))
    assert cfg.sim.imu.accel_bias_mps2 == (0.2, 0.2, 0.2)
    assert cfg.estimator.velocity_bandwidth_hz == 1.5
    assert cfg.estimator.velocity_damping == base.estimator.velocity_damping
    assert faults == []
    assert flight_setup(base, Flight("hover", 2.0, 1, damping=1.4))[0].estimator.velocity_damping == 1.4
    assert cfg.estimator.velocity_bias_tau_s == base.estimator.velocity_bias_tau_s
    assert flight_setup(base, Flight("hover", 2.0, 1, bias_tau_s=5.0))[0].estimator.velocity_bias_tau_s == 5.0
    cfg, mission, faults = flight_setup(base, Flight("mocap-loss", 2.0, 1))
    assert mission.name == "demo" and [f.kind for f in faults] == ["mocap-loss"]


def test_one_hover_flight_measures_the_observer_on_the_true_state() -> None:
    """The windless high-CoM hover at 3 Hz: the observer's velocity error is a few mm/s (the mocap noise kicks it),
    not zero (it is the estimate, not the truth), and the side figures come from the same flight."""
    r = fly((load_config("config/quad.yaml"), Flight("hover", 3.0, 1, damping=0.8)))
    assert r["note"] == ""
    m = r["metrics"]
    assert 0.5e-3 < m["vel_err_rms_mps"] < 10e-3
    assert m["failsafes"] == 0 and not m["crashed"]
    assert 0.0 < m["pulse_std_us"] < 20.0


@pytest.mark.parametrize("args", [["--bandwidths", "x"], ["--dampings", "0,1"], ["--bias-taus", "-1"],
                                  ["--bias-taus", "2,x"], ["--manoeuvres", "foo"],
                                  ["--config", "/nonexistent.yaml"], ["--results", "README.md"]])
def test_bad_input_is_one_line_and_exit_2(args: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    from sim.experiments.velocity_sweep import main

    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
