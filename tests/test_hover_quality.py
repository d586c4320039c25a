"""A clean hover and continuous setpoints with the paper's controller, on the true state of the SITL world.

The finite-time position loop's reaching law |s|^0.7 has an infinite slope at s = 0; behind the inner loop's lag it
kept a windless hover shaking at 1.2 Hz (true roll std 0.61 deg, pitch 1.09 deg). The reach band of
FtsmcGains.reach_band caps that slope (the sweep is in config/quad.yaml). Phases that started or stopped at full
speed stepped the velocity setpoint (a 32.8 deg step of the roll setpoint in one tick, U1 down to 3.8 m/s^2 at the
end of the take-off); the missions' raised-cosine ramps (flightstack/setpoints/missions.py) remove the steps.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import load_config
from flightstack.control.ftsmc import FtsmcAxis
from flightstack.control.gains import FtsmcGains
from flightstack.setpoints.missions import trapezoid, trapezoid_duration, builtin_mission
from sim.sitl import Recorder, Sitl

ROOT = Path(__file__).resolve().parents[1]


def fly(mission: str, seed: int = 1, cfg=None) -> dict[str, np.ndarray]:
    cfg = cfg if cfg is not None else load_config([ROOT / "config" / "quad.yaml"])
    sitl = Sitl(cfg, builtin_mission(mission), seed=seed, lockstep=True, mocap_port=0)
    sitl.recorder = Recorder(max_rows=None)
    summary = sitl.run(timeout_s=120.0)
    assert not summary["failsafes"], summary["failsafes"]
    return sitl.recorder.arrays()


def hold_std_deg(a: dict[str, np.ndarray]) -> tuple[float, float]:
    """True roll and pitch std [deg] over 6 s of the hold, from 3 s after the vehicle first reached 0.95 m."""
    t, z = a["att_t"], a["att_z"]
    t0 = t[np.flatnonzero(z > 0.95)[0]] + 3.0
    w = (t >= t0) & (t < t0 + 6.0)
    return float(np.degrees(a["att_roll"][w]).std()), float(np.degrees(a["att_pitch"][w]).std())


def test_windless_hover_with_the_high_com_is_steady_and_quiet() -> None:
    """GIVEN the shipped configuration (finite-time in both loops, high CoM, no wind) WHEN the hover mission holds
    1 m THEN over 6 s of the hold the true roll and pitch std are <= 0.2 deg (0.61 / 1.09 deg before the reach
    band), and U1 never dips below 0.8 g while airborne (3.8 m/s^2 at the take-off -> hold switch before)."""
    a = fly("hover")
    roll_std, pitch_std = hold_std_deg(a)
    assert roll_std <= 0.2 and pitch_std <= 0.2, (roll_std, pitch_std)
    air = (a["att_armed"] > 0.5) & (a["att_z"] > 0.1)
    assert a["att_u1"][air].min() >= 0.8 * 9.81


def with_position(cfg, attitude_derivative_filter_order: int | None = None, **position):
    """cfg with control.position's fields replaced (and the attitude filter order, if given)."""
    import dataclasses

    ctl = cfg.control
    att = ctl.attitude if attitude_derivative_filter_order is None else dataclasses.replace(
        ctl.attitude, derivative_filter_order=attitude_derivative_filter_order)
    return dataclasses.replace(cfg, control=dataclasses.replace(
        ctl, attitude=att, position=dataclasses.replace(ctl.position, **position)))


def pulse_std_us(a: dict[str, np.ndarray]) -> float:
    """Mean over the motors of the pulse std [us], over the window of hold_std_deg."""
    t, z = a["att_t"], a["att_z"]
    t0 = t[np.flatnonzero(z > 0.95)[0]] + 3.0
    w = (t >= t0) & (t < t0 + 6.0)
    return float(a["att_pulses_us"][w].std(axis=0).mean())


def test_second_order_derivative_filter_quiets_the_motors() -> None:
    """GIVEN the windless high-CoM hover of the shipped configuration (finite-time in both loops) WHEN the s_dot
    low-pass of both loops is of order 2 (shipped) rather than 1, at the same cutoffs THEN the mean motor pulse
    std over the hold is at most 10 us and below 0.75 x order 1's (seed 1: 9.3 against 14.8 us, both with the
    position s_dot differenced), and the hover stays within 0.2 deg."""
    cfg = with_position(load_config([ROOT / "config" / "quad.yaml"]), sdot_source="difference")
    assert cfg.control.attitude.derivative_filter_order == cfg.control.position.derivative_filter_order == 2
    first = with_position(cfg, derivative_filter_order=1, attitude_derivative_filter_order=1)
    shipped, order1 = fly("hover", cfg=cfg), fly("hover", cfg=first)
    assert pulse_std_us(shipped) <= 10.0
    assert pulse_std_us(shipped) < 0.75 * pulse_std_us(order1)
    assert max(hold_std_deg(shipped)) <= 0.2


def test_demo_attitude_setpoints_are_continuous_and_clear_of_the_tilt_limit() -> None:
    """GIVEN the demo (take-off, hold, goto, circle, goto, land) WHEN flown THEN the roll/pitch setpoint never moves
    by more than 3 deg in one attitude tick while airborne (32.8 deg before the ramps) and the tilt setpoint stays
    5 deg or more below the 30 deg limit."""
    a = fly("demo")
    air = (a["att_armed"] > 0.5) & (a["att_z"] > 0.05)
    sp = np.degrees(np.column_stack([a["att_sp_roll"], a["att_sp_pitch"]]))
    steps = np.abs(np.diff(sp, axis=0)).max(axis=1)[air[1:] & air[:-1]]
    assert steps.max() <= 3.0, steps.max()
    assert np.hypot(sp[air, 0], sp[air, 1]).max() <= 25.0


@pytest.mark.parametrize("distance", [0.05, 0.5, 2.0])
def test_ramp_is_smooth_and_lands_on_the_target(distance: float) -> None:
    """GIVEN a rest-to-rest move THEN it ends at the distance at rest after trapezoid_duration, its speed never
    exceeds the limit, and position, velocity and acceleration are continuous (their own derivatives agree)."""
    speed, accel = 0.4, 0.5
    T = trapezoid_duration(distance, speed, accel)
    ts = np.linspace(0.0, T + 0.2, 20001)
    r = np.array([trapezoid(distance, speed, accel, t) for t in ts])
    assert r[-1] == pytest.approx((distance, 0.0, 0.0), abs=1e-9)
    assert r[:, 1].max() <= speed + 1e-9
    dt = ts[1] - ts[0]
    np.testing.assert_allclose(np.diff(r[:, 0]) / dt, 0.5 * (r[1:, 1] + r[:-1, 1]), atol=1e-4)
    np.testing.assert_allclose(np.diff(r[:, 1]) / dt, 0.5 * (r[1:, 2] + r[:-1, 2]), atol=1e-3)
    assert np.abs(np.diff(r[:, 2])).max() < 0.01  # no step of acceleration


def test_ramp_over_no_distance_stays_put() -> None:
    """GIVEN a move of length 0 (a goto or a return to where the vehicle already is) THEN it stays at rest and
    takes no time (a triangle of zero height once divided by zero inside the attitude tick's setpoint)."""
    assert trapezoid(0.0, 0.4, 0.5, 1.0) == (0.0, 0.0, 0.0)
    assert trapezoid_duration(0.0, 0.4, 0.5) == 0.0


def test_reach_band_caps_the_slope_of_the_reaching_law_and_keeps_it_outside() -> None:
    """GIVEN the position finite-time gains with and without a reach band WHEN s is tiny THEN the banded law's
    output per unit s is finite (d (3 - e)/2 B_s^(e-1)) where the pure power's grows without bound; and outside the
    band the two laws agree."""
    g0 = FtsmcGains(kp1=0.8, alpha=0.8, kp2=4.0, ki=0.0, kd=0.0, beta=0.7, band=0.05)
    gb = FtsmcGains(kp1=0.8, alpha=0.8, kp2=4.0, ki=0.0, kd=0.0, beta=0.7, band=0.05, reach_band=0.1)

    def reach(g: FtsmcGains, s: float) -> float:
        ax = FtsmcAxis(g, math.inf, 100.0)
        # eps = 0 and eps_dot = s give s = eps_dot; subtract the a p'(0) eps_dot term to leave the reaching term
        pd0 = 0.5 * g.band ** (g.alpha - 3.0) * (3.0 - g.alpha) * g.band ** 2
        return ax.update_error(0.0, s, 0.0, 0.0, 0.005) - g.kp1 * pd0 * s

    s = 1e-8
    slope_cap = 4.0 * (3.0 - 0.7) / 2.0 * 0.1 ** (0.7 - 1.0)
    assert reach(gb, s) / s == pytest.approx(slope_cap, rel=1e-3)
    assert reach(g0, s) / s > 20.0 * slope_cap  # 4 s^-0.3 = 1000 at 1e-8
    assert reach(gb, 0.3) == pytest.approx(reach(g0, 0.3), rel=1e-9)


def test_the_configuration_check_refuses_a_cascade_that_does_not_hover(tmp_path: Path) -> None:
    """GIVEN the P-PID attitude loop under the finite-time position loop (a windless hover oscillated at 0.6 Hz with
    a true roll std of 14.5 deg) WHEN the configuration is loaded THEN it is refused, naming both keys and why."""
    from flightstack.config import ConfigError

    overlay = tmp_path / "pid-attitude.yaml"
    overlay.write_text("control:\n  attitude: {controller: pid}\n")
    with pytest.raises(ConfigError) as err:
        load_config([ROOT / "config" / "quad.yaml", overlay])
    text = str(err.value)
    assert "control.attitude.controller" in text and "control.position.controller" in text and "hover" in text


@pytest.mark.slow
@pytest.mark.parametrize("com", [True, False], ids=["high-com", "h0"])
@pytest.mark.parametrize("att,pos", [(a, p) for a in ("ftsmc", "pid", "asmc") for p in ("ftsmc", "pid", "asmc")
                                     if (a, p) not in {("pid", "ftsmc"), ("pid", "asmc")}])
def test_every_pairing_the_check_accepts_hovers(att: str, pos: str, com: bool) -> None:
    """GIVEN each (attitude, position) controller pairing the configuration check accepts, on both vehicles the
    experiments fly (the high CoM of Table 1 and h = 0) WHEN the hover mission holds 1 m without wind THEN the true
    roll and pitch std over 6 s of the hold are <= 0.2 deg."""
    import dataclasses

    paths = [ROOT / "config" / "quad.yaml"] + ([] if com else [ROOT / "config" / "nominal.yaml"])
    cfg = load_config(paths)
    c = cfg.control
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(
        c, attitude=dataclasses.replace(c.attitude, controller=att),
        position=dataclasses.replace(c.position, controller=pos)))
    roll_std, pitch_std = hold_std_deg(fly("hover", cfg=cfg))
    assert roll_std <= 0.2 and pitch_std <= 0.2, (att, pos, com, roll_std, pitch_std)


@pytest.mark.parametrize("distance", [0.3, 1.0, 4.0])
def test_ramp_jerk_and_snap_are_the_derivatives_of_its_acceleration(distance: float) -> None:
    """GIVEN a rest-to-rest ramp (triangle or trapezoid) THEN trapezoid_jerk_snap is the first and second time
    derivative of trapezoid's acceleration (central differences, away from the snap's steps at the ramp ends)."""
    from flightstack.setpoints.missions import trapezoid_jerk_snap

    speed, accel, h = 0.5, 0.5, 1e-4
    total = trapezoid_duration(distance, speed, accel)
    acc = lambda t: trapezoid(distance, speed, accel, t)[2]  # noqa: E731
    for t in np.linspace(0.013, total - 0.013, 157):
        j, s = trapezoid_jerk_snap(distance, speed, accel, float(t))
        if min(abs(t - e) for e in (0.0, 0.5 * total, speed / accel, total - speed / accel, total)) > 1e-3:
            assert j == pytest.approx((acc(t + h) - acc(t - h)) / (2 * h), abs=1e-4)
            assert s == pytest.approx((acc(t + h) - 2 * acc(t) + acc(t - h)) / h**2, abs=1e-2)
    assert trapezoid_jerk_snap(distance, speed, accel, -1.0) == trapezoid_jerk_snap(distance, speed, accel, total + 1) \
        == (0.0, 0.0)


def test_accelerometer_s_dot_quiets_the_hover_and_keeps_the_gust_rejection() -> None:
    """GIVEN the windless high-CoM hover (finite-time in both loops) WHEN the position loop's s_dot comes from the
    accelerometer (shipped) instead of differencing the velocity estimate THEN the mean motor pulse std is at most
    7.5 us and below 0.8 x the differenced one's (seed 1: 6.3 against 9.3 us), the hover stays within 0.2 deg,
    AND in the 5 m/s gust (Fig. 9) the mean position error is within 10 % of the differenced one's: the
    accelerometer feels the disturbance, so the rejection a model-based s_dot lost (gust x1.8) is kept."""
    from sim.experiments.cases import Case
    from sim.experiments.runner import run_case

    cfg = load_config([ROOT / "config" / "quad.yaml"])
    assert cfg.control.position.sdot_source == "accel"
    diff = with_position(cfg, sdot_source="difference")
    shipped, differenced = fly("hover", cfg=cfg), fly("hover", cfg=diff)
    assert pulse_std_us(shipped) <= 7.5
    assert pulse_std_us(shipped) < 0.8 * pulse_std_us(differenced)
    assert max(hold_std_deg(shipped)) <= 0.2
    gust = Case("hold", "ftsmc", com=True, wind="gust")
    e_acc = run_case(cfg, gust, 1).metrics["mean_error_m"]
    e_diff = run_case(diff, gust, 1).metrics["mean_error_m"]
    assert e_acc <= 1.1 * e_diff, (e_acc, e_diff)


def _hover_offset_mm(cfg, hold_s: float = 22.0) -> np.ndarray:
    """Mean true position - setpoint (x, y, z mm) over the last 5 s of a hold_s hover at 1 m, seed 1."""
    from flightstack.setpoints.missions import Hold, Mission, Takeoff

    sitl = Sitl(cfg, Mission("hold", [Takeoff(1.0, 0.5), Hold(hold_s)]), seed=1, lockstep=True, mocap_port=0)
    sitl.recorder = Recorder(max_rows=None)
    summary = sitl.run(timeout_s=hold_s + 10.0)
    assert not summary["failsafes"], summary["failsafes"]
    a = sitl.recorder.arrays()
    w = a["att_t"] >= a["att_t"][-1] - 5.0
    return 1e3 * np.array([a["att_x"][w].mean(), a["att_y"][w].mean(), a["att_z"][w].mean() - 1.0])


def test_an_accelerometer_bias_costs_the_accelerometer_s_dot_no_hover_offset(monkeypatch) -> None:
    """GIVEN an accelerometer bias of 0.2 m/s^2 per axis (near the world's limit of 0.25) WHEN the vehicle hovers
    THEN the shipped accelerometer s_dot holds the same offset as differencing (within 1.5 mm), and the offset
    itself is small (the velocity observer's bias state learns the bias: no 2 zeta b / w velocity shift). Without
    the observer's bias state the offset is the observer's (~15 mm) and the trim is what keeps s_dot from adding
    to it: below ACCEL_SDOT_TRIM_HZ s_dot is the difference's; without the trim the bias enters s_dot as -b and
    adds ~6 mm. With the bias state the measured acceleration is bias-corrected, so even untrimmed it adds
    nothing."""
    import dataclasses

    import flightstack.control.position as position

    cfg = load_config([ROOT / "config" / "quad.yaml"])
    assert cfg.estimator.velocity_bias_tau_s > 0.0
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(
        cfg.sim, imu=dataclasses.replace(cfg.sim.imu, accel_bias_mps2=(0.2, -0.2, 0.2))))
    no_bias_state = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, velocity_bias_tau_s=0.0))
    shipped = _hover_offset_mm(cfg)
    differenced = _hover_offset_mm(with_position(cfg, sdot_source="difference"))
    assert np.abs(shipped - differenced).max() < 1.5, (shipped, differenced)
    assert np.abs(shipped).max() < 3.0, shipped
    old = _hover_offset_mm(no_bias_state)
    assert np.abs(old).max() > 8.0, old  # the 2 zeta b / w offset the bias state removes
    monkeypatch.setattr(position, "ACCEL_SDOT_TRIM_HZ", 0.0)
    untrimmed = _hover_offset_mm(no_bias_state)
    assert np.abs(untrimmed - old).max() > 4.0, (untrimmed, old)
    assert np.abs(_hover_offset_mm(cfg) - shipped).max() < 1.5
