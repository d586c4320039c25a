"""Tests of the nonlinear plant (sim/world/plant.py) and its disturbances (sim/world/disturbances.py).

Frames: world NWU z-up, body FLU, quaternions (w, x, y, z) body -> world (the stack's frames, as in the paper's (2)).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flightstack.rotation import euler_to_quat, quat_rotate
from sim.world.bench_plant import bench_plant
from sim.world.disturbances import DisturbanceParams, Gust
from sim.world.plant import Plant, PlantParams, pulse_for_thrust, thrust_from_pulse

G = 9.81
NO_DRAG = PlantParams(drag_per_s=(0.0, 0.0, 0.0))


def rng(seed: int = 1) -> np.random.Generator:
    return np.random.default_rng(seed)


def hover_thrust(p: PlantParams) -> float:
    return p.mass_kg * p.gravity_mps2 / p.n_motors


def hover_pulses(p: PlantParams, f: float | None = None) -> list[float]:
    f = hover_thrust(p) if f is None else f
    return [pulse_for_thrust(p, i, f) for i in range(p.n_motors)]


def state(pl: Plant) -> np.ndarray:
    return np.array([*pl.position_m, *pl.velocity_mps, *pl.q_wxyz, *pl.omega_rads, *pl.motor_thrust_n])


# ---------------------------------------------------------------------------------------------- translation


def test_free_fall_accelerates_at_g():
    # GIVEN the vehicle at 100 m, at rest, motors off, no drag
    pl = Plant(NO_DRAG, rng(), position_m=(1.0, 2.0, 100.0))
    # WHEN it falls for 1.5 s
    pl.advance_to(1.5)
    # THEN z = z0 - g t²/2 and vz = -g t (RK4 is exact for constant acceleration), x, y unchanged
    assert pl.position_m[2] == pytest.approx(100.0 - 0.5 * G * 1.5**2, abs=1e-9)
    assert pl.velocity_mps[2] == pytest.approx(-G * 1.5, abs=1e-9)
    assert pl.position_m[:2] == pytest.approx((1.0, 2.0), abs=1e-12)
    # AND an accelerometer in free fall reads zero specific force
    assert pl.specific_force_body() == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert not pl.on_ground and not pl.crashed


def test_hover_thrust_holds_still_for_2_s():
    # GIVEN the default vehicle (with drag) at 1 m, motors pre-spun at m g / n each
    p = PlantParams()
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 1.0), motor_thrust_n=hover_thrust(p))
    pulses = hover_pulses(p)
    # WHEN the PWM outputs the hover pulse at 200 Hz for 2 s
    for k in range(1, 401):
        pl.set_pulses(pulses)
        pl.advance_to(k * 0.005)
    # THEN it has not moved or rotated, and the accelerometer reads +g along body z
    assert pl.t_s == 2.0
    assert pl.position_m == pytest.approx((0.0, 0.0, 1.0), abs=1e-9)
    assert pl.velocity_mps == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert pl.omega_rads == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert pl.specific_force_body() == pytest.approx((0.0, 0.0, G), abs=1e-9)


def test_tilted_thrust_accelerates_sideways():
    # GIVEN the vehicle rolled +20 deg (FLU: right side down), so the thrust R e_z tilts toward world -y
    p = NO_DRAG
    q = euler_to_quat(math.radians(20.0), 0.0, 0.0)
    f = hover_thrust(p) / math.cos(math.radians(20.0))
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 10.0), q_wxyz=q, motor_thrust_n=f)
    # WHEN it flies 0.5 s with the thrust that holds altitude at that tilt
    pl.advance_to(0.5)
    # THEN (2): u_y = (cosφ sinθ sinψ - sinφ cosψ) U1 = -tan(20°) g, and z holds
    ay = -math.tan(math.radians(20.0)) * G
    assert pl.velocity_mps[1] == pytest.approx(ay * 0.5, rel=1e-9)
    assert pl.position_m[2] == pytest.approx(10.0, abs=1e-9)


# ---------------------------------------------------------------------------------------------- rotation


def spin_params() -> PlantParams:
    return dataclasses.replace(NO_DRAG, inertia_kgm2=(0.02, 0.035, 0.05))


def test_torque_free_tumble_conserves_angular_momentum_and_quaternion_norm():
    # GIVEN an asymmetric body spinning near its intermediate axis (unstable: it tumbles), in free fall
    p = spin_params()
    w0 = (0.05, 6.0, 0.1)
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 1000.0), omega_rads=w0)
    ixx, iyy, izz = p.inertia_kgm2

    def l_world() -> np.ndarray:
        w = pl.omega_rads
        return np.array(quat_rotate(pl.q_wxyz, (ixx * w[0], iyy * w[1], izz * w[2])))

    def energy() -> float:
        w = pl.omega_rads
        return 0.5 * (ixx * w[0] ** 2 + iyy * w[1] ** 2 + izz * w[2] ** 2)

    l0, e0 = l_world(), energy()
    # WHEN it tumbles for 3 s
    max_wx = 0.0
    for k in range(1, 61):
        pl.advance_to(k * 0.05)
        max_wx = max(max_wx, abs(pl.omega_rads[0]))
        assert sum(c * c for c in pl.q_wxyz) == pytest.approx(1.0, abs=1e-12)
    # THEN it did tumble (energy moved to the x axis) ...
    assert max_wx > 1.0
    # AND the world-frame angular momentum and the energy are conserved (Euler's equations, ω × Iω)
    assert np.linalg.norm(l_world() - l0) < 1e-7 * np.linalg.norm(l0)
    assert energy() == pytest.approx(e0, rel=1e-7)


def _tumble_with_lag(step_s: float) -> np.ndarray:
    p = dataclasses.replace(spin_params(), step_s=step_s, com_roll_z=12.28, com_pitch_z=12.56,
                            rot_drag_per_s=(0.2, 0.2, 0.2), drag_per_s=(0.3, 0.2, 0.1))
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 100.0), q_wxyz=euler_to_quat(0.3, -0.2, 0.5),
               velocity_mps=(1.0, -2.0, 0.5), omega_rads=(4.0, -7.0, 9.0),
               motor_thrust_n=(1.0, 4.0, 2.0, 3.0))
    # Motors in transient (the lag) and rotor momentum (gyroscopic term) throughout.
    pl.set_pulses((1900.0, 1200.0, 1600.0, 1300.0))
    pl.advance_to(0.2)
    pl.set_pulses((1400.0, 1800.0, 1100.0, 1700.0))
    pl.advance_to(0.4)
    return state(pl)


def test_rk4_error_shrinks_16x_when_step_halves():
    # GIVEN a fast tumbling body with CoM offset, drag, motor lag transients and gyroscopic torque
    # WHEN it is integrated with steps 2 ms, 1 ms and a 0.0625 ms reference
    ref = _tumble_with_lag(0.0000625)
    e_2 = np.max(np.abs(_tumble_with_lag(0.002) - ref))
    e_1 = np.max(np.abs(_tumble_with_lag(0.001) - ref))
    # THEN the error is 4th order: halving the step divides it by about 2⁴ = 16
    assert e_1 > 1e-11  # truncation error, not round-off
    assert 10.0 < e_2 / e_1 < 25.0


def test_com_offset_gives_table1_roll_acceleration_per_eq20():
    # GIVEN the paper's CoM coefficients (Table 1), vehicle at 1 m rolled 10 deg, equal hover thrust on all
    # motors (no motor torque), at rest
    p = dataclasses.replace(NO_DRAG, com_roll_z=12.28, com_roll_y=-0.35, com_pitch_z=12.56, com_pitch_x=-0.16)
    phi = math.radians(10.0)
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 1.0), q_wxyz=euler_to_quat(phi, 0.0, 0.0),
               motor_thrust_n=hover_thrust(p))
    # WHEN it moves for 0.1 ms
    dt = 1e-4
    pl.advance_to(dt)
    # THEN its roll acceleration is (mg h_z/Ixx) sin φ cos θ - (mg h_y/Ixx) cos φ cos θ, the G_φ of (20):
    # 12.28 sin 10° + 0.35 cos 10° ≈ 2.477 rad/s² (destabilising: a high CoM pushes the roll further)
    expected = 12.28 * math.sin(phi) - (-0.35) * math.cos(phi)
    assert pl.omega_rads[0] / dt == pytest.approx(expected, rel=1e-3)
    # AND the h_x offset tips the pitch by (3c): q̇ = (mg h_x/Iyy) cos φ at pitch 0
    assert pl.omega_rads[1] / dt == pytest.approx(-0.16 * math.cos(phi), rel=1e-3)
    # AND yaws it: τz = m (h_x g_y - h_y g_x) with g_body = (0, -g sin φ, -g cos φ) -> -(mg h_x) sin φ
    ixx, iyy, izz = p.inertia_kgm2
    assert pl.omega_rads[2] / dt == pytest.approx(-(-0.16 * iyy) * math.sin(phi) / izz, rel=1e-3)


def test_com_offset_pitch_acceleration_per_eq3c():
    # GIVEN the same vehicle pitched 10 deg
    p = dataclasses.replace(NO_DRAG, com_roll_z=12.28, com_roll_y=-0.35, com_pitch_z=12.56, com_pitch_x=-0.16)
    th = math.radians(10.0)
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 1.0), q_wxyz=euler_to_quat(0.0, th, 0.0),
               motor_thrust_n=hover_thrust(p))
    dt = 1e-4
    pl.advance_to(dt)
    # THEN by (3c): gravity in body Rᵀ(0,0,-g) = (g sinθ, 0, -g cosθ) and τy = m (h_z g_x - h_x g_z),
    # so q̇ = (mg h_z/Iyy) sin θ + (mg h_x/Iyy) cos θ
    expected = 12.56 * math.sin(th) + (-0.16) * math.cos(th)
    assert pl.omega_rads[1] / dt == pytest.approx(expected, rel=1e-3)
    # AND the h_y offset rolls it by (3c): ṗ = -(mg h_y/Ixx) cos θ at roll 0
    assert pl.omega_rads[0] / dt == pytest.approx(0.35 * math.cos(th), rel=1e-3)


def test_nominal_vehicle_has_no_gravity_torque_when_tilted():
    # GIVEN the nominal vehicle (CoM at the centre of rotation) rolled 10 deg with equal thrusts
    p = PlantParams()
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 1.0), q_wxyz=euler_to_quat(0.17, 0.0, 0.0),
               motor_thrust_n=hover_thrust(p))
    pl.advance_to(0.5)
    # THEN it does not rotate
    assert pl.omega_rads == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


def test_yaw_reaction_torque_sign():
    # GIVEN hovering with the CCW motors (spin +1: front and back of the default plus layout) 0.2 N above and
    # the CW motors 0.2 N below hover thrust: total thrust still m g, roll and pitch torques cancel
    p = PlantParams()
    f = hover_thrust(p)
    thrusts = [f + 0.2 * s for s in p.motor_spin]
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 5.0), motor_thrust_n=thrusts)
    # WHEN 0.5 s pass with those thrusts held
    pl.advance_to(0.5)
    # THEN each motor's reaction τz = -spin_i c F_i sums to -4 (0.2 c) < 0: the body yaws clockwise seen from
    # above (a CCW rotor drags the frame CW), and ω_z = τz t / Izz (ω ∥ z: no gyroscopic or ω × Iω term)
    tau_z = -sum(s * p.yaw_moment_m * t for s, t in zip(p.motor_spin, thrusts))
    assert tau_z < 0.0
    assert pl.omega_rads[2] == pytest.approx(tau_z * 0.5 / p.inertia_kgm2[2], rel=1e-9)
    assert pl.euler()[2] < 0.0
    assert pl.omega_rads[:2] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert pl.position_m == pytest.approx((0.0, 0.0, 5.0), abs=1e-9)


def test_roll_torque_sign_from_motor_geometry():
    # GIVEN the left motors (y > 0) stronger than the right ones
    p = PlantParams()
    f = hover_thrust(p)
    thrusts = [f + (0.1 if y > 0 else -0.1) for (_, y) in p.motor_xy_m]
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 5.0), motor_thrust_n=thrusts)
    pl.advance_to(0.01)
    # THEN τx = Σ y_i F_i > 0: the vehicle rolls positive (right side down) per (3a)
    tau_x = sum(y * t for (_, y), t in zip(p.motor_xy_m, thrusts))
    assert pl.omega_rads[0] == pytest.approx(tau_x * 0.01 / p.inertia_kgm2[0], rel=1e-6)
    assert pl.omega_rads[0] > 0.0


def test_gyroscopic_torque_matches_eq2():
    # GIVEN a net CCW rotor momentum (CCW motors faster) and a pitch rate q, roll rate 0
    p = PlantParams()
    thrusts = [3.5 if s > 0 else 2.5 for s in p.motor_spin]
    q0 = 1.0
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 5.0), omega_rads=(0.0, q0, 0.0), motor_thrust_n=thrusts)
    # WHEN a short time passes (short enough that the yaw rate built up by the unbalanced reaction torques
    # does not couple in through ω × Iω)
    dt = 1e-5
    pl.advance_to(dt)
    # THEN (2): ẋ10 = -I_r x11 Ω / Ixx with Ω = Σ spin_i Ω_i, Ω_i = sqrt(F_i / k_f)
    omega_net = sum(s * math.sqrt(t / p.rotor_thrust_coeff) for s, t in zip(p.motor_spin, thrusts))
    assert omega_net > 0.0
    expected = -p.rotor_inertia_kgm2 * q0 * omega_net / p.inertia_kgm2[0]
    assert pl.omega_rads[0] / dt == pytest.approx(expected, rel=1e-3)


# ---------------------------------------------------------------------------------------------- motors


def test_thrust_curve_is_ardupilot_expo():
    # GIVEN the curve e = 0.65 (ArduPilot's MOT_THST_EXPO default) over 1000..2000 µs, 5.4 N (AP_MotorsMulticopter)
    p = PlantParams(pulse_min_us=1000.0, pulse_max_us=2000.0)
    # THEN T(1500) = 5.4 ((1 - e) 0.5 + e 0.25) = 1.8225 N; ends and out-of-range clamp; inverse round-trips
    assert thrust_from_pulse(p, 0, 1500.0) == pytest.approx(5.4 * (0.35 * 0.5 + 0.65 * 0.25), rel=1e-12)
    assert thrust_from_pulse(p, 0, 1250.0) == pytest.approx(5.4 * (0.35 * 0.25 + 0.65 * 0.0625), rel=1e-12)
    assert thrust_from_pulse(p, 0, 1000.0) == 0.0
    assert thrust_from_pulse(p, 0, 900.0) == 0.0
    assert thrust_from_pulse(p, 0, 2000.0) == pytest.approx(5.4)
    assert thrust_from_pulse(p, 0, 2100.0) == pytest.approx(5.4)
    assert thrust_from_pulse(p, 0, float("nan")) == 0.0
    for f in (0.1, 1.0, 2.94, 5.0):
        assert thrust_from_pulse(p, 2, pulse_for_thrust(p, 2, f)) == pytest.approx(f, rel=1e-12)


def test_motor_lag_reaches_63_percent_after_tau():
    # GIVEN motors at rest in the air
    p = PlantParams()
    tau = p.motor_time_constant_s
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 100.0))
    # WHEN full pulse is commanded
    pl.set_pulses([2000.0] * 4)
    pl.advance_to(tau)
    # THEN after one time constant the thrust is 1 - 1/e = 63.2 % of the command
    assert pl.motor_thrust_n == pytest.approx([5.4 * (1.0 - math.exp(-1.0))] * 4, rel=1e-12)
    pl.advance_to(tau + 10 * tau)
    assert pl.motor_thrust_n == pytest.approx([5.4] * 4, rel=1e-4)


def test_disarmed_pulse_spins_down_with_the_lag():
    # GIVEN motors pre-spun at 3 N
    p = PlantParams()
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 100.0), motor_thrust_n=3.0)
    # WHEN the 1000 µs disarmed pulse (and one below the range) is output
    pl.set_pulses([1000.0, 1000.0, 900.0, 0.0])
    pl.advance_to(2 * p.motor_time_constant_s)
    # THEN thrust decays as e^{-t/τ}, not instantly
    assert pl.motor_thrust_n == pytest.approx([3.0 * math.exp(-2.0)] * 4, rel=1e-12)


def test_thrust_scale_and_run_time_efficiency():
    # GIVEN motor 0 with a 10 % thrust-curve error
    p = PlantParams(thrust_scale=(0.9, 1.0, 1.0, 1.0), pulse_min_us=1000.0, pulse_max_us=2000.0)
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 100.0))
    pl.set_pulses([1500.0] * 4)
    pl.advance_to(1.0)  # 33 τ: settled
    nominal = 5.4 * (0.35 * 0.5 + 0.65 * 0.25)
    assert pl.motor_thrust_n == pytest.approx([0.9 * nominal] + [nominal] * 3, rel=1e-9)
    # WHEN motor 3's prop is damaged to 50 % at run time
    pl.set_motor_efficiency(3, 0.5)
    # THEN its thrust halves at once
    assert pl.motor_thrust_n[3] == pytest.approx(0.5 * nominal, rel=1e-9)
    with pytest.raises(ValueError):
        pl.set_motor_efficiency(3, 1.5)


def test_damaged_motor_makes_the_vehicle_roll_and_yaw():
    # GIVEN an X quad in ArduPilot QUAD/X order (1 front-right CCW, 2 back-left CCW, 3 front-left CW,
    # 4 back-right CW) hovering, WHEN motor 1 loses 30 % thrust
    a = 0.275 / math.sqrt(2.0)
    p = PlantParams(motor_xy_m=((a, -a), (-a, a), (a, a), (-a, -a)), motor_spin=(1, 1, -1, -1))
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 5.0), motor_thrust_n=hover_thrust(p))
    pl.set_motor_efficiency(0, 0.7)
    pl.advance_to(0.2)
    # THEN the right side drops (roll +, τx = y_1 ΔF with y_1 < 0 and ΔF < 0), the nose pitches down
    # (pitch +, τy = -x_1 ΔF > 0 ... FLU: pitch + is nose down) and yaw turns + (less CCW reaction)
    roll, pitch, yaw = pl.euler()
    assert roll > 0.0 and pitch > 0.0 and yaw > 0.0


# ---------------------------------------------------------------------------------------------- disturbances


def test_wind_acts_through_drag():
    # GIVEN hover, drag K = 0.3 1/s, constant 5 m/s wind along x
    p = PlantParams(drag_per_s=(0.3, 0.3, 0.3))
    d = DisturbanceParams(wind_mps=(5.0, 0.0, 0.0))  # K set here, not the default
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 10.0), motor_thrust_n=hover_thrust(p), disturbances=d)
    # THEN at rest the wind force is m K 5 m/s = 1.8 N along +x (the σ_1 of (2))
    fx = pl.specific_force_body()[0] * p.mass_kg
    assert fx == pytest.approx(1.2 * 0.3 * 5.0, rel=1e-12)
    # WHEN 2 s pass THEN v_x = 5 (1 - e^{-K t}) (first-order approach to the wind speed)
    pl.advance_to(2.0)
    assert pl.velocity_mps[0] == pytest.approx(5.0 * (1.0 - math.exp(-0.6)), rel=1e-9)
    assert pl.position_m[2] == pytest.approx(10.0, abs=1e-9)


def test_gust_schedule():
    # GIVEN a 5 m/s gust along y from t = 1 s for 2 s (the paper's Fig. 9 gust), K = 0.3
    p = PlantParams(drag_per_s=(0.3, 0.3, 0.3))
    d = DisturbanceParams(gusts=(Gust(1.0, 2.0, (0.0, 5.0, 0.0)),))
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 10.0), motor_thrust_n=hover_thrust(p), disturbances=d)
    # WHEN advanced in uneven chunks that do not fall on the gust edges
    for t in (0.37, 0.99, 1.3, 2.6, 3.4, 4.0):
        pl.advance_to(t)
        # THEN the wind is 5 m/s exactly while the gust is on
        assert pl.wind_mps[1] == (5.0 if 1.0 <= t < 3.0 else 0.0)
    # AND the velocity follows the exact piecewise solution: rise during [1, 3], decay after
    v3 = 5.0 * (1.0 - math.exp(-0.3 * 2.0))
    assert pl.velocity_mps[1] == pytest.approx(v3 * math.exp(-0.3 * 1.0), rel=1e-9)


def test_external_force_hook():
    # GIVEN hover without drag, WHEN a 1.2 N force along -y is applied
    p = NO_DRAG
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 10.0), motor_thrust_n=hover_thrust(p))
    pl.set_external_force((0.0, -1.2, 0.0))
    pl.advance_to(1.0)
    # THEN a = F/m = -1 m/s², and the accelerometer feels it
    assert pl.velocity_mps[1] == pytest.approx(-1.0, rel=1e-12)
    assert pl.specific_force_body()[1] == pytest.approx(-1.0, rel=1e-12)
    pl.set_external_force()
    assert pl.disturbance_force_n == (0.0, 0.0, 0.0)


def test_constant_torque_disturbance():
    p = NO_DRAG
    d = DisturbanceParams(torque_nm=(0.01, 0.0, 0.0))
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 10.0), motor_thrust_n=hover_thrust(p), disturbances=d)
    pl.advance_to(0.01)
    assert pl.omega_rads[0] == pytest.approx(0.01 * 0.01 / p.inertia_kgm2[0], rel=1e-6)


def _random_force_samples(seed: int, chunk_s: float, shape: str = "ball",
                          axes: tuple[bool, bool, bool] = (True, True, True)) -> tuple[list, np.ndarray]:
    p = PlantParams()
    d = DisturbanceParams(random_force_max_n=12.0, random_force_period_s=0.1, random_force_shape=shape,
                          random_force_axes=axes)
    pl = Plant(p, rng(seed), position_m=(0.0, 0.0, 1000.0), motor_thrust_n=hover_thrust(p), disturbances=d)
    forces = []
    t = 0.0
    for k in range(100):
        t_mid = 0.1 * k + 0.05
        while t < t_mid - 1e-12:  # advance in chunks of chunk_s, then land on the mid-period instant
            t = min(t + chunk_s, t_mid)
            pl.advance_to(t)
        forces.append(pl.disturbance_force_n)
    return forces, state(pl)


def test_random_force_bounded_piecewise_constant_and_seeded():
    # GIVEN the Fig. 6c disturbance: random force up to 12 N, redrawn every 0.1 s
    f1, s1 = _random_force_samples(seed=7, chunk_s=0.005)
    mags = [math.sqrt(sum(c * c for c in f)) for f in f1]
    # THEN it stays in the 12 N ball, uses the ball (not all tiny), and changes every period
    assert max(mags) <= 12.0 + 1e-12
    assert max(mags) > 8.0
    assert len(set(f1)) == 100
    # AND the same seed with a different chunking (120 Hz-like) gives the same forces and trajectory
    f2, s2 = _random_force_samples(seed=7, chunk_s=1.0 / 120.0)
    assert f2 == f1
    np.testing.assert_allclose(s2, s1, rtol=0, atol=1e-9)
    # AND another seed gives other forces
    f3, _ = _random_force_samples(seed=8, chunk_s=0.005)
    assert f3 != f1


def test_random_force_box_and_axes():
    f, _ = _random_force_samples(seed=3, chunk_s=0.01, shape="box", axes=(True, True, False))
    assert all(abs(c) <= 12.0 for v in f for c in v[:2])
    assert all(v[2] == 0.0 for v in f)
    # a box reaches corners a ball cannot
    assert max(math.hypot(v[0], v[1]) for v in f) > 12.0


def test_same_seed_identical_trajectories():
    def run(seed: int) -> np.ndarray:
        p = PlantParams()
        d = DisturbanceParams(random_force_max_n=5.0, random_force_period_s=0.05, wind_mps=(1.0, 0.0, 0.0))
        pl = Plant(p, rng(seed), position_m=(0.0, 0.0, 50.0), motor_thrust_n=hover_thrust(p), disturbances=d)
        out = []
        for k in range(1, 201):
            pl.set_pulses(hover_pulses(p, hover_thrust(p) * (1.0 + 0.01 * math.sin(0.1 * k))))
            pl.advance_to(k * 0.005)
            out.append(state(pl))
        return np.array(out)

    a, b, c = run(11), run(11), run(12)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


# ---------------------------------------------------------------------------------------------- ground


def test_resting_vehicle_stays_put_for_10_s():
    # GIVEN the vehicle resting on the ground, yawed 30 deg, PWM at the disarmed 1000 µs
    p = PlantParams()
    pl = Plant(p, rng(), position_m=(2.0, -1.0, 0.0), q_wxyz=euler_to_quat(0.0, 0.0, math.radians(30.0)))
    pl.set_pulses([1000.0] * 4)
    assert pl.on_ground
    q0 = pl.q_wxyz
    # WHEN 10 s pass (200 Hz ticks)
    for k in range(1, 2001):
        pl.advance_to(k * 0.005)
    # THEN nothing moved, it did not fall through z = 0, and the accelerometer reads +g along body z
    assert pl.position_m == (2.0, -1.0, 0.0)
    assert pl.velocity_mps == (0.0, 0.0, 0.0) and pl.omega_rads == (0.0, 0.0, 0.0)
    assert pl.q_wxyz == q0
    assert pl.euler()[2] == pytest.approx(math.radians(30.0), abs=1e-12)
    assert pl.specific_force_body() == pytest.approx((0.0, 0.0, G), abs=1e-12)
    assert pl.touchdowns == [] and not pl.crashed


def test_thrust_below_weight_does_not_lift_off_but_above_does():
    # GIVEN the vehicle on the ground with 90 % of the hover thrust, with torque and side wind
    p = PlantParams()
    d = DisturbanceParams(wind_mps=(3.0, 0.0, 0.0))
    pl = Plant(p, rng(), disturbances=d)
    f = hover_thrust(p)
    pl.set_pulses([pulse_for_thrust(p, i, 0.9 * f * (1.1 if i == 0 else 1.0)) for i in range(4)])
    pl.advance_to(2.0)
    # THEN it stays on the ground, level, not drifting
    assert pl.on_ground and pl.position_m == (0.0, 0.0, 0.0)
    # WHEN the thrust exceeds the weight by 10 %
    pl.set_pulses(hover_pulses(p, 1.1 * f))
    pl.advance_to(3.0)
    # THEN it lifts off (after the motors spool up through m g)
    assert not pl.on_ground
    assert pl.position_m[2] > 0.01
    assert pl.touchdowns == []


def test_hard_impact_is_a_crash():
    # GIVEN a drop from 2 m with motors off, no drag
    pl = Plant(NO_DRAG, rng(), position_m=(0.0, 0.0, 2.0))
    pl.advance_to(1.0)
    # THEN it hits at sqrt(2 g h) = 6.26 m/s > 2 m/s at t = sqrt(2 h / g): a crash
    assert pl.crashed and pl.on_ground
    assert "m/s" in pl.crash_reason
    assert pl.crash_t_s == pytest.approx(math.sqrt(2 * 2.0 / G), abs=0.0011)
    (td,) = pl.touchdowns
    assert td.speed_mps == pytest.approx(math.sqrt(2 * G * 2.0), rel=0.01)
    assert pl.position_m[2] == 0.0
    # AND a crashed vehicle does not take off again
    pl.set_pulses([2000.0] * 4)
    pl.advance_to(2.0)
    assert pl.on_ground and pl.position_m[2] == 0.0


def test_gentle_landing_records_touchdown_without_crash():
    # GIVEN 0.5 m up, descending under 95 % hover thrust (a = 0.05 g down), no drag
    p = NO_DRAG
    pl = Plant(p, rng(), position_m=(0.0, 0.0, 0.5), q_wxyz=euler_to_quat(0.0, 0.0, 1.0),
               motor_thrust_n=0.95 * hover_thrust(p))
    pl.advance_to(3.0)
    # THEN it touched down at sqrt(2 a h) = 0.70 m/s, level, no crash, and rests there (thrust < weight)
    assert not pl.crashed
    assert pl.on_ground
    (td,) = pl.touchdowns
    assert td.speed_mps == pytest.approx(math.sqrt(2 * 0.05 * G * 0.5), rel=0.01)
    assert td.t_s == pytest.approx(math.sqrt(2 * 0.5 / (0.05 * G)), abs=0.0011)
    assert td.tilt_rad == pytest.approx(0.0, abs=1e-12)
    assert pl.position_m[2] == 0.0 and pl.velocity_mps == (0.0, 0.0, 0.0)
    assert pl.euler()[2] == pytest.approx(1.0, abs=1e-9)
    assert pl.specific_force_body() == pytest.approx((0.0, 0.0, G), abs=1e-12)


def test_tilted_touchdown_is_a_crash():
    # GIVEN 5 cm up, rolled 70 deg (> 60 deg), falling slowly
    q = euler_to_quat(math.radians(70.0), 0.0, 0.0)
    pl = Plant(NO_DRAG, rng(), position_m=(0.0, 0.0, 0.05), q_wxyz=q)
    pl.advance_to(0.5)
    # THEN the slow (1 m/s) touchdown is a crash because of the tilt
    assert pl.crashed
    assert "tilt" in pl.crash_reason
    assert pl.touchdowns[0].speed_mps < 2.0
    assert pl.touchdowns[0].tilt_rad == pytest.approx(math.radians(70.0), abs=1e-3)


# ---------------------------------------------------------------------------------------------- time


def test_advance_to_lands_exactly_and_schedules_agree():
    # GIVEN two identical plants in a motor transient, WHEN one is advanced on a 200 Hz grid and the other
    # on a 120 Hz grid to the same instant
    p = PlantParams()

    def make() -> Plant:
        pl = Plant(p, rng(), position_m=(0.0, 0.0, 10.0), omega_rads=(0.5, -0.3, 0.2), motor_thrust_n=2.0)
        pl.set_pulses([1700.0, 1600.0, 1650.0, 1620.0])
        return pl

    a, b = make(), make()
    for k in range(1, 201):
        a.advance_to(k / 200.0)
    for k in range(1, 121):
        b.advance_to(k / 120.0)
    # THEN both end exactly at t = 1 s with the same state (to integration accuracy)
    assert a.t_s == 1.0 and b.t_s == 1.0
    np.testing.assert_allclose(state(a), state(b), rtol=0, atol=1e-9)
    with pytest.raises(ValueError):
        a.advance_to(0.5)


def test_params_validation():
    with pytest.raises(ValueError):
        PlantParams(step_s=0.003)
    with pytest.raises(ValueError):
        PlantParams(motor_spin=(1, 1, -1))
    with pytest.raises(ValueError):
        DisturbanceParams(random_force_shape="sphere")


def test_bench_plant_reports_step_cost():
    r = bench_plant(seconds=0.2)
    assert r["plant_step_us_median"] > 0.0
    assert r["plant_realtime_factor"] > 1.0
    assert r["steps"] == 200


def test_random_force_variance_per_axis_is_the_documented_one():
    # GIVEN the two amplitude distributions of DisturbanceParams over the horizontal plane WHEN drawn many times
    # THEN the per-axis variance is r^2 / (n + 2) = r^2 / 4 for the disc ('ball', n = 2) and r^2 / 3 for the box:
    # with the redraw period, what fixes the spectrum S(f) = 2 var T sinc^2(f T) the docstring gives
    from sim.world.disturbances import DisturbanceSchedule

    for shape, expected in (("ball", 12.0**2 / 4.0), ("box", 12.0**2 / 3.0)):
        d = DisturbanceParams(random_force_max_n=12.0, random_force_period_s=0.001, random_force_shape=shape,
                              random_force_axes=(True, True, False))
        sched = DisturbanceSchedule(d, rng(11))
        xs = []
        for k in range(20000):
            sched.advance(k * 0.001)
            xs.append(sched.random_force_n[0])
        assert float(np.var(xs)) == pytest.approx(expected, rel=0.05)
