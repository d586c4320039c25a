"""Closed loops: each axis controller on a double integrator, the attitude controller (18) on three of them,
and the position controller (6), (16), (17) against the translational dynamics (2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightstack.control.asmc import DEFAULT_ATTITUDE_ASMC_GAINS, DEFAULT_POSITION_ASMC_GAINS, AsmcAxis
from flightstack.control.attitude import AttitudeController, AxisController, AxisGains
from flightstack.control.ftsmc import FtsmcAxis
from flightstack.control.gains import FtsmcGains, PidGains, initial_sliding_variable, reach_time_bound
from flightstack.control.pid import PidAxis
from flightstack.control.position import PositionController
from flightstack.messages import AttitudeSetpoint, PositionSetpoint
from flightstack.rotation import euler_to_quat, quat_rotate

G = 9.81
# Table 2
ATT_FTSMC = FtsmcGains(kp1=6.0, alpha=1.0, kp2=10.0, ki=0.5, kd=0.2, beta=0.9, band=0.0)
ATT_PID = PidGains(kp1=3.0, kp2=9.5, ki=3.7, kd=0.0)
POS_FTSMC = FtsmcGains(kp1=0.8, alpha=0.8, kp2=4.0, ki=0.1, kd=0.4, beta=0.7, band=0.05)
POS_PID = PidGains(kp1=0.8, kp2=4.0, ki=0.1, kd=0.4)
ATT_GAINS = {"ftsmc": ATT_FTSMC, "pid": ATT_PID, "asmc": DEFAULT_ATTITUDE_ASMC_GAINS}
POS_GAINS = {"ftsmc": POS_FTSMC, "pid": POS_PID, "asmc": DEFAULT_POSITION_ASMC_GAINS}
ATT_DT, POS_DT = 1.0 / 200.0, 1.0 / 120.0  # section IV: attitude loop 200 Hz, position loop 120 Hz
# rad/s^2: the 1.2 N m torque limit / Ixx, with Ixx = L / 5.07 and L = 0.275 m (Table 1: 550 mm diameter)
ATT_LIMIT = 1.2 / (0.275 / 5.07)
POS_LIMIT = 5.0  # m/s^2
INERTIA = (0.0542, 0.0542, 0.1)  # kg m^2 (Ixx from Table 1 as above; Izz assumed)


def axis(kind: str, gains: AxisGains, limit: float) -> AxisController:
    cls = {"ftsmc": FtsmcAxis, "pid": PidAxis, "asmc": AsmcAxis}[kind]
    return cls(gains, 30.0, limit)


def fly_double_integrator(
    ax: AxisController, eps0: float, eps_dot0: float, dt: float, t_end: float, disturbance: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x_ddot = u + sigma with the controller sampled every dt (zero-order hold) and the plant integrated with
    5 semi-implicit Euler substeps; setpoint 0, so eps = -x. Returns arrays t, eps, s."""
    x, v = -eps0, -eps_dot0
    n = round(t_end / dt)
    ts, eps, ss = np.empty(n), np.empty(n), np.empty(n)
    h = dt / 5.0
    for k in range(n):
        u = ax.update_error(-x, -v, v, 0.0, dt)
        ts[k], eps[k], ss[k] = k * dt, -x, ax.s
        for _ in range(5):
            v += (u + disturbance) * h
            x += v * h
    return ts, eps, ss


def settling_time(ts: np.ndarray, eps: np.ndarray, band: float = 0.02) -> float:
    """Last time |eps| is outside band * |eps(0)| (2 % criterion)."""
    outside = np.nonzero(np.abs(eps) > band * abs(eps[0]))[0]
    return float(ts[outside[-1] + 1]) if outside.size else 0.0


def overshoot_pct(eps: np.ndarray) -> float:
    return float(max(0.0, np.max(-np.sign(eps[0]) * eps)) / abs(eps[0]) * 100.0)


# ---------------------------------------------------------------------------------------------- one axis


@pytest.mark.parametrize(
    "gains,dt,limit,eps_max,rate_max,t_end",
    [
        (ATT_FTSMC, ATT_DT, ATT_LIMIT, math.radians(40.0), 1.0, 3.0),
        (POS_FTSMC, POS_DT, POS_LIMIT, 1.5, 0.5, 8.0),
    ],
    ids=["attitude", "position"],
)
def test_ftsmc_reaches_the_sliding_band_before_the_bound_15(
    gains: FtsmcGains, dt: float, limit: float, eps_max: float, rate_max: float, t_end: float
) -> None:
    """GIVEN random initial errors (seeded) and the Table 2 F-time gains on x_ddot = u
    WHEN the loop runs at its rate with its output limit
    THEN |s| enters 2 % of |s0| before the bound (15) (delta = 0, as in section IV-B), stays within 3 % after,
    and the error goes to ~0: below 1 % of s0 / a, the error that s0 stands for (the integral of s gathered
    while reaching leaves a small, slowly decaying tail, (5))."""
    rng = np.random.default_rng(20240611)
    for _ in range(6):
        eps0 = float(rng.uniform(-eps_max, eps_max))
        eps_dot0 = float(rng.uniform(-rate_max, rate_max))
        s0 = initial_sliding_variable(gains, eps0, eps_dot0)
        bound = reach_time_bound(gains, s0)
        ts, eps, ss = fly_double_integrator(axis("ftsmc", gains, limit), eps0, eps_dot0, dt, t_end)
        inside = np.nonzero(np.abs(ss) <= 0.02 * abs(s0))[0]
        assert inside.size, f"s never reached the band (eps0={eps0}, eps_dot0={eps_dot0})"
        k = inside[0]
        assert ts[k] < bound, f"reach {ts[k]:.3f} s > bound {bound:.3f} s (eps0={eps0}, eps_dot0={eps_dot0})"
        assert np.max(np.abs(ss[k:])) <= 0.03 * abs(s0)
        assert abs(eps[-1]) < 0.01 * abs(s0) / gains.kp1


@pytest.mark.parametrize(
    "gains,dt,limit,sigma,t_end",
    [(ATT_FTSMC, ATT_DT, ATT_LIMIT, 0.35, 10.0), (POS_FTSMC, POS_DT, POS_LIMIT, 0.2, 20.0)],
    ids=["attitude", "position"],
)
def test_ftsmc_rejects_a_constant_disturbance(
    gains: FtsmcGains, dt: float, limit: float, sigma: float, t_end: float
) -> None:
    """GIVEN a constant disturbance sigma (0.35 rad/s^2 is the small mg h_y / Ixx of Table 1) switched on
    at rest at the setpoint WHEN the F-time axis regulates THEN |s| stays below (sigma/d)^(1/e) (where the
    reaching law (5) alone balances sigma; the integral only helps), so |eps| <= that / a, and the error keeps
    shrinking as c int(s) takes over from d |s|^e (8)-(9)."""
    _, eps, ss = fly_double_integrator(axis("ftsmc", gains, limit), 0.0, 0.0, dt, t_end, sigma)
    s_bound = (sigma / gains.kp2) ** (1.0 / gains.beta)
    assert np.max(np.abs(ss)) < 1.05 * s_bound
    assert np.max(np.abs(eps)) < 1.05 * s_bound / gains.kp1
    half = len(eps) // 2
    assert abs(eps[-1]) < abs(eps[half])
    assert eps[-1] < 0.0  # the disturbance pushes x up, so x stays above 0: eps = -x < 0


@pytest.mark.parametrize("kind", ["pid", "asmc"])
@pytest.mark.parametrize("loop", ["attitude", "position"])
def test_baselines_converge_from_random_initial_errors(kind: str, loop: str) -> None:
    """GIVEN random initial errors (seeded) WHEN the PID (24) or the ASMC regulates x_ddot = u
    THEN the error goes to ~0."""
    rng = np.random.default_rng(11)
    gains, dt, limit, eps_max, t_end = (
        (ATT_GAINS[kind], ATT_DT, ATT_LIMIT, 0.7, 5.0)
        if loop == "attitude"
        else (POS_GAINS[kind], POS_DT, POS_LIMIT, 1.5, 20.0)
    )
    for _ in range(3):
        eps0 = float(rng.uniform(-eps_max, eps_max))
        eps_dot0 = float(rng.uniform(-eps_max, eps_max))
        _, eps, _ = fly_double_integrator(axis(kind, gains, limit), eps0, eps_dot0, dt, t_end)
        assert abs(eps[-1]) < 0.01


def test_pid_integral_removes_a_constant_disturbance() -> None:
    """GIVEN sigma = 0.35 rad/s^2 WHEN the attitude PID regulates THEN the error is below the
    proportional-only steady state sigma / (K_P1 K_P2 + K_I) of (24) and shrinking (K_P1 K_I int eps takes
    over)."""
    _, eps, _ = fly_double_integrator(axis("pid", ATT_PID, ATT_LIMIT), 0.3, 0.0, ATT_DT, 5.0, 0.35)
    half = len(eps) // 2
    assert np.max(np.abs(eps[half:])) < 0.35 / (3.0 * 9.5 + 3.7)
    assert abs(eps[-1]) < 0.5 * abs(eps[half])


def test_asmc_residual_error_under_a_constant_disturbance() -> None:
    """GIVEN sigma = 0.35 rad/s^2 WHEN the ASMC regulates THEN |s| <= sigma / eta (the eta s term alone
    holds it), so |eps| <= sigma / (lam eta), and the adaptive gain has grown (k_hat_dot = gamma |s| > 0)."""
    g = DEFAULT_ATTITUDE_ASMC_GAINS
    ax = axis("asmc", g, ATT_LIMIT)
    _, eps, _ = fly_double_integrator(ax, 0.3, 0.0, ATT_DT, 5.0, 0.35)
    assert np.max(np.abs(eps[len(eps) // 2 :])) < 0.35 / (g.lam * g.eta)
    assert ax.k_hat > g.k0


@pytest.mark.parametrize(
    "kind,paper_ts",
    [("pid", 0.78), ("ftsmc", 0.8), ("asmc", 0.78)],
)
def test_roll_step_settling_matches_table_3(kind: str, paper_ts: float) -> None:
    """GIVEN roll -30 deg -> 0 on the decoupled double integrator (Table 3, no uncertainty)
    THEN the 2 % settling time is within 0.1 s of the paper's (PID 0.78 s, F-time 0.8 s; ASMC gains were
    chosen to match the PID, section IV-B) and the overshoot is below 1 % (paper: 0 %, 0.37 %)."""
    ts, eps, _ = fly_double_integrator(
        axis(kind, ATT_GAINS[kind], ATT_LIMIT), math.radians(30.0), 0.0, ATT_DT, 3.0
    )
    assert settling_time(ts, eps) == pytest.approx(paper_ts, abs=0.1)
    assert overshoot_pct(eps) < 1.0


@pytest.mark.parametrize("kind", ["pid", "ftsmc", "asmc"])
def test_position_step_settling_matches_table_3(kind: str) -> None:
    """GIVEN a 0.5 m position step on the decoupled double integrator (Table 3) THEN the 2 % settling time is
    within [3.0, 4.2] s (paper: PID 3.8 s, F-time 3.6 s) with under 1 % overshoot (paper: 0 %)."""
    ts, eps, _ = fly_double_integrator(axis(kind, POS_GAINS[kind], POS_LIMIT), 0.5, 0.0, POS_DT, 10.0)
    assert 3.0 <= settling_time(ts, eps) <= 4.2
    assert overshoot_pct(eps) < 1.0


# ---------------------------------------------------------------------------------------------- attitude


def make_attitude(kind: str, inertia: tuple[float, float, float] = INERTIA) -> AttitudeController:
    g = ATT_GAINS[kind]
    return AttitudeController(kind, g, g, g, inertia, (0.0, 0.0, 0.0), (ATT_LIMIT, ATT_LIMIT, 10.0), 30.0)


@pytest.mark.parametrize("kind", ["ftsmc", "pid", "asmc"])
def test_attitude_controller_recovers_a_30deg_roll_error(kind: str) -> None:
    """GIVEN three decoupled double integrators (roll, pitch, yaw) with roll = -30 deg
    WHEN the attitude controller runs at 200 Hz THEN roll settles in under 1 s, pitch and yaw stay at 0,
    and every output is within its limit."""
    ctl = make_attitude(kind)
    ang, rate = [math.radians(-30.0), 0.0, 0.0], [0.0, 0.0, 0.0]
    sp = AttitudeSetpoint(0.0, 0.0, 0.0, 0.0, G)
    h = ATT_DT / 5.0
    roll = []
    for _ in range(400):
        u = ctl.update((ang[0], ang[1], ang[2]), (rate[0], rate[1], rate[2]), sp, ATT_DT)
        assert abs(u[0]) <= ATT_LIMIT and abs(u[1]) <= ATT_LIMIT and abs(u[2]) <= 10.0
        roll.append(ang[0])
        for _ in range(5):
            for i in range(3):
                rate[i] += u[i] * h
                ang[i] += rate[i] * h
    roll_a = np.array(roll)
    ts = np.arange(len(roll)) * ATT_DT
    assert settling_time(ts, -roll_a) < 1.0
    assert abs(roll[-1]) < math.radians(0.3)  # 1 % of the initial error
    assert ang[1] == 0.0 and ang[2] == 0.0
    assert ctl.axes[0].u != 0.0


def test_ftsmc_attitude_feeds_forward_minus_zeta_3d_corrected() -> None:
    """GIVEN zero attitude and rate errors (setpoint rates = measured rates, so s = 0) and asymmetric inertia
    WHEN the F-time attitude controller runs THEN (U2, U3, U4) = -zeta of (3d) with the typo corrected:
    zeta4 = (Iyy - Izz) q r / Ixx (theta_dot psi_dot), zeta5 = (Izz - Ixx) p r / Iyy,
    zeta6 = (Ixx - Iyy) p q / Izz."""
    inertia = (0.03, 0.05, 0.09)
    ctl = make_attitude("ftsmc", inertia)
    p, q, r = 1.5, -2.0, 0.7
    sp = AttitudeSetpoint(0.0, 0.1, -0.2, 0.3, G, roll_rate_rads=p, pitch_rate_rads=q, yaw_rate_rads=r)
    u = ctl.update((0.1, -0.2, 0.3), (p, q, r), sp, ATT_DT)
    ixx, iyy, izz = inertia
    assert u[0] == pytest.approx(-(iyy - izz) * q * r / ixx)
    assert u[1] == pytest.approx(-(izz - ixx) * p * r / iyy)
    assert u[2] == pytest.approx(-(ixx - iyy) * p * q / izz)
    for kind in ("pid", "asmc"):  # the baselines have no model feedforward
        assert make_attitude(kind, inertia).update((0.1, -0.2, 0.3), (p, q, r), sp, ATT_DT) == (0.0, 0.0, 0.0)


def test_ftsmc_attitude_cancels_gyroscopic_coupling() -> None:
    """GIVEN the paper's attitude model x_ddot_i = U_i + zeta_i (2) with asymmetric inertia and large initial
    rates WHEN regulated by the F-time controller THEN all three angles converge to 0."""
    inertia = (0.03, 0.05, 0.09)
    ctl = make_attitude("ftsmc", inertia)
    ang, rate = [0.3, -0.2, 0.5], [3.0, -2.0, 2.5]
    sp = AttitudeSetpoint(0.0, 0.0, 0.0, 0.0, G)
    h = ATT_DT / 5.0
    for _ in range(600):
        u = ctl.update((ang[0], ang[1], ang[2]), (rate[0], rate[1], rate[2]), sp, ATT_DT)
        for _ in range(5):
            z = ctl.zeta((rate[0], rate[1], rate[2]))
            for i in range(3):
                rate[i] += (u[i] + z[i]) * h
            for i in range(3):
                ang[i] += rate[i] * h
    assert max(abs(a) for a in ang) < math.radians(0.2)


def test_yaw_error_is_wrapped() -> None:
    """GIVEN yaw = -179 deg and yaw setpoint +179 deg WHEN the attitude loop runs THEN the yaw error is
    wrap_pi(358 deg) = -2 deg, so U4 < 0 (the short way round), and it equals a plain -2 deg error."""
    for kind in ("ftsmc", "pid", "asmc"):
        ctl = make_attitude(kind)
        sp = AttitudeSetpoint(0.0, 0.0, 0.0, math.radians(179.0), G)
        u4 = ctl.update((0.0, 0.0, math.radians(-179.0)), (0.0, 0.0, 0.0), sp, ATT_DT)[2]
        assert ctl.axes[2].eps == pytest.approx(math.radians(-2.0))
        ref = make_attitude(kind).update(
            (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), AttitudeSetpoint(0.0, 0.0, 0.0, math.radians(-2.0), G), ATT_DT
        )[2]
        assert u4 < 0.0
        assert u4 == pytest.approx(ref)


def test_attitude_set_gains_and_validation() -> None:
    """set_gains reaches the named axis only; a gain type that does not match the kind is refused."""
    ctl = make_attitude("ftsmc")
    g2 = FtsmcGains(3.0, 1.0, 5.0, 0.5, 0.2, 0.9, 0.0)
    ctl.set_gains("pitch", g2)
    assert ctl.axes[1].gains == g2 and ctl.axes[0].gains == ATT_FTSMC
    with pytest.raises(TypeError):
        ctl.set_gains("roll", ATT_PID)
    with pytest.raises(ValueError):
        ctl.set_gains("heading", g2)
    with pytest.raises(TypeError):
        AttitudeController("pid", ATT_FTSMC, ATT_FTSMC, ATT_FTSMC, INERTIA, (0, 0, 0), (1, 1, 1), 30.0)
    with pytest.raises(ValueError):
        AttitudeController("lqr", ATT_FTSMC, ATT_FTSMC, ATT_FTSMC, INERTIA, (0, 0, 0), (1, 1, 1), 30.0)


# ---------------------------------------------------------------------------------------------- position


def make_position(
    kind: str = "ftsmc", max_tilt_deg: float = 60.0, u1_max: float = 30.0
) -> PositionController:
    g = POS_GAINS[kind]
    return PositionController(
        kind, g, g, g, G, (0.0, 0.0, 0.0), math.radians(max_tilt_deg), 0.5, u1_max, (50.0, 50.0, 50.0), 30.0
    )


def thrust_world(sp: AttitudeSetpoint) -> tuple[float, float, float]:
    """U1 R e_z, R = Rz(psi) Ry(theta) Rx(phi): the thrust acceleration of (2), via the rotation module."""
    q = euler_to_quat(sp.roll_rad, sp.pitch_rad, sp.yaw_rad)
    t = quat_rotate(q, (0.0, 0.0, 1.0))
    return (sp.u1_mps2 * t[0], sp.u1_mps2 * t[1], sp.u1_mps2 * t[2])


small_accel = st.floats(min_value=-3.0, max_value=3.0)
yaws = st.floats(min_value=-math.pi, max_value=math.pi)


@settings(max_examples=200, deadline=None)
@given(ax=small_accel, ay=small_accel, az=small_accel, yaw=yaws)
def test_16_17_invert_2(ax: float, ay: float, az: float, yaw: float) -> None:
    """GIVEN virtual controls (u_x, u_y, u_z) (here: the acceleration feedforward at zero error, which (6)
    passes through on the first tick) and any desired yaw WHEN U1 (16, corrected) and phi_d, theta_d (17) are
    computed THEN the thrust U1 R e_z of (2) equals (u_x, u_y, u_z + g)."""
    ctl = make_position("ftsmc")
    p = (1.0, 2.0, 3.0)
    sp = ctl.update(p, (0.0, 0.0, 0.0), PositionSetpoint(p, (0.0, 0.0, 0.0), (ax, ay, az), yaw), POS_DT, 0.0)
    assert ctl.u_virtual == pytest.approx((ax, ay, az), abs=1e-12)
    assert not ctl.tilt_limited and not ctl.thrust_limited
    assert sp.yaw_rad == yaw
    assert thrust_world(sp) == pytest.approx((ax, ay, az + G), abs=1e-9)
    assert sp.u1_mps2 == pytest.approx(math.sqrt(ax * ax + ay * ay + (az + G) ** 2))  # (16), (u_z + g)^2


@settings(max_examples=200, deadline=None)
@given(
    ax=st.floats(min_value=-40.0, max_value=40.0),
    ay=st.floats(min_value=-40.0, max_value=40.0),
    az=st.floats(min_value=-5.0, max_value=5.0),
    yaw=yaws,
    tilt_deg=st.floats(min_value=5.0, max_value=45.0),
)
def test_tilt_limit_keeps_vertical_thrust(
    ax: float, ay: float, az: float, yaw: float, tilt_deg: float
) -> None:
    """GIVEN large horizontal virtual controls WHEN the tilt limit acts THEN the tilt of the thrust vector
    is at most max_tilt, its vertical part still equals u_z + g (altitude priority) and its horizontal
    direction is that of (u_x, u_y)."""
    ctl = make_position("ftsmc", max_tilt_deg=tilt_deg, u1_max=100.0)
    p = (0.0, 0.0, 1.0)
    sp = ctl.update(p, (0.0, 0.0, 0.0), PositionSetpoint(p, (0.0, 0.0, 0.0), (ax, ay, az), yaw), POS_DT, 0.0)
    tilt = math.acos(math.cos(sp.roll_rad) * math.cos(sp.pitch_rad))
    assert tilt <= math.radians(tilt_deg) + 1e-9
    tx, ty, tz = thrust_world(sp)
    assert tz == pytest.approx(az + G, rel=1e-9)
    if math.hypot(ax, ay) > 1e-6:
        assert tx * ay - ty * ax == pytest.approx(0.0, abs=1e-6 * (1.0 + math.hypot(ax, ay)))  # parallel
        assert tx * ax + ty * ay >= 0.0  # same direction
    assert ctl.tilt_limited == (
        math.hypot(ax, ay) > (az + G) * math.tan(math.radians(tilt_deg)) * (1 + 1e-12)
    )


def test_thrust_limits_keep_vertical_first_and_floor_u1() -> None:
    """GIVEN a demand above u1_max WHEN limited THEN U1 = u1_max, the vertical part is kept and the horizontal
    part gives way; GIVEN free fall (u_z = -g) THEN the vehicle is levelled and U1 = u1_min."""
    ctl = make_position("ftsmc", max_tilt_deg=45.0, u1_max=15.0)
    p = (0.0, 0.0, 1.0)
    sp = ctl.update(p, (0.0, 0.0, 0.0), PositionSetpoint(p, accel_mps2=(8.0, 0.0, 3.0)), POS_DT, 0.0)
    assert ctl.thrust_limited
    assert sp.u1_mps2 == pytest.approx(15.0)
    tx, ty, tz = thrust_world(sp)
    assert tz == pytest.approx(3.0 + G)
    assert tx == pytest.approx(math.sqrt(15.0**2 - (3.0 + G) ** 2)) and ty == pytest.approx(0.0, abs=1e-9)
    ctl = make_position("ftsmc")
    sp = ctl.update(p, (0.0, 0.0, 0.0), PositionSetpoint(p, accel_mps2=(2.0, 1.0, -G)), POS_DT, 0.0)
    assert (sp.roll_rad, sp.pitch_rad) == (0.0, 0.0)
    assert sp.u1_mps2 == 0.5 and ctl.thrust_limited


@pytest.mark.parametrize("kind", ["ftsmc", "pid", "asmc"])
def test_position_loop_flies_a_point_mass_to_the_setpoint(kind: str) -> None:
    """GIVEN a point mass p_ddot = U1 R(phi_d, theta_d, psi_d) e_z - g e_z (2) with an ideal attitude loop,
    an offset of (1, -1, 0.5) m and a desired yaw of 2 rad WHEN the position loop runs at 120 Hz for 12 s
    THEN the position converges to the setpoint (this fails if a sign in (16)/(17) is wrong)."""
    g = POS_GAINS[kind]
    ctl = PositionController(
        kind, g, g, g, G, (0.0, 0.0, 0.0), math.radians(30.0), 1.0, 20.0, (POS_LIMIT,) * 3, 30.0
    )
    target = (2.0, 1.0, 1.5)
    sp_pos = PositionSetpoint(target, yaw_rad=2.0)
    p = [target[0] - 1.0, target[1] + 1.0, target[2] - 0.5]
    v = [0.0, 0.0, 0.0]
    h = POS_DT / 5.0
    for k in range(round(12.0 / POS_DT)):
        att = ctl.update((p[0], p[1], p[2]), (v[0], v[1], v[2]), sp_pos, POS_DT, k * POS_DT)
        assert att.yaw_rad == 2.0
        a = thrust_world(att)
        for _ in range(5):
            for i in range(3):
                v[i] += (a[i] - (G if i == 2 else 0.0)) * h
                p[i] += v[i] * h
    err = math.dist(p, target)
    assert err < 0.02


@pytest.mark.parametrize("kind, fed", [("ftsmc", True), ("asmc", True), ("pid", False)])
def test_attitude_feeds_the_setpoint_acceleration_where_the_law_has_it(kind: str, fed: bool) -> None:
    """GIVEN the same state and setpoint but for the setpoint's angular accelerations x_ddot_d (roll, pitch, yaw)
    WHEN the attitude controller runs THEN the finite-time law (18) and the ASMC add x_ddot_d to U2..U4 exactly;
    the P-PID of Fig. 3 / (24), which has no such term, ignores it."""
    acc = (7.0, -3.0, 1.5)
    outs = []
    for a in ((0.0, 0.0, 0.0), acc):
        ctl = make_attitude(kind)
        sp = AttitudeSetpoint(0.0, 0.02, -0.01, 0.0, G, 0.1, 0.0, 0.0, *a)
        outs.append(ctl.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), sp, ATT_DT))
    diff = tuple(b - a for a, b in zip(*outs))
    assert diff == pytest.approx(acc if fed else (0.0, 0.0, 0.0), abs=1e-12)


def test_feedforward_of_the_setpoint_acceleration_removes_tracking_lag() -> None:
    """GIVEN the roll axis of the attitude model x_ddot = U behind a 30 ms first-order actuator lag, commanded a
    10 deg, 2 Hz sine with its analytic rate WHEN the finite-time controller flies it with and without the
    sine's acceleration x_ddot_d = -A w^2 sin(wt) of (18) (27.6 rad/s^2 amplitude) THEN with it the phase delay
    of the roll behind the command (last second, from the fundamental) is less than 2/3 of the delay without."""
    amp, w, tau = math.radians(10.0), 2.0 * math.pi * 2.0, 0.03
    delays = []
    for feed in (False, True):
        ctl = make_attitude("ftsmc")
        x = v = act = 0.0
        ts, xs = [], []
        for k in range(800):
            t = k * ATT_DT
            acc = -amp * w * w * math.sin(w * t) if feed else 0.0
            sp = AttitudeSetpoint(t, amp * math.sin(w * t), 0.0, 0.0, G, amp * w * math.cos(w * t), 0.0, 0.0,
                                  acc, 0.0)
            u = ctl.update((x, 0.0, 0.0), (v, 0.0, 0.0), sp, ATT_DT)[0]
            for _ in range(10):
                h = ATT_DT / 10.0
                act += (u - act) * h / tau
                v += act * h
                x += v * h
            ts.append(t + ATT_DT)
            xs.append(x)
        t_a, x_a = np.array(ts[-200:]), np.array(xs[-200:])
        # phase of the fundamental: x ~ c sin(wt) + d cos(wt) -> delay = -atan2(d, c)
        c = 2.0 * np.mean(x_a * np.sin(w * t_a))
        d = 2.0 * np.mean(x_a * np.cos(w * t_a))
        delays.append(-math.atan2(d, c))
    assert delays[0] > 0.05
    assert delays[1] < (2.0 / 3.0) * delays[0]


def test_roll_sine_gives_its_acceleration_analytically() -> None:
    """GIVEN the roll-sine phase THEN its attitude override is A sin(wt), its rate and its acceleration
    -A w^2 sin(wt) (27.6 rad/s^2 amplitude for 10 deg at 2 Hz), with U1 left to the altitude loop (NaN)."""
    from flightstack.setpoints.missions import AttitudeSine

    ph = AttitudeSine(10.0, 2.0, 5.0)
    ph.t0 = 0.0
    a, w = math.radians(10.0), 4.0 * math.pi
    assert a * w * w == pytest.approx(27.56, abs=0.01)
    for t in (0.0, 0.0625, 0.1, 0.37):
        roll, pitch, rr, pr, u1, ra, pa = ph.attitude(t)
        assert (roll, rr, ra) == pytest.approx((a * math.sin(w * t), a * w * math.cos(w * t),
                                                -a * w * w * math.sin(w * t)))
        assert pitch == pr == pa == 0.0 and math.isnan(u1)


def test_second_order_derivative_filter_keeps_the_slope_and_cuts_the_noise() -> None:
    """GIVEN a ramp of slope 2 /s plus white noise (sigma 1e-3) sampled at 200 Hz WHEN differentiated through
    FilteredDerivative with a 30 Hz cutoff of order 1 and of order 2 THEN both settle on the slope within 2 %
    (noise-free ramp), and order 2 leaves less than 0.6 x order 1's output noise (the difference of white noise
    rises with frequency, where the second stage cuts it)."""
    from flightstack.control.filters import FilteredDerivative

    rng = np.random.default_rng(3)
    dt = 1.0 / 200.0
    noise = rng.normal(0.0, 1e-3, 4000)
    spread = {}
    for order in (1, 2):
        clean, noisy = FilteredDerivative(30.0, order), FilteredDerivative(30.0, order)
        ys = []
        for k in range(4000):
            y_clean = clean.update(2.0 * k * dt, dt)
            ys.append(noisy.update(noise[k], dt))
        assert y_clean == pytest.approx(2.0, rel=0.02)
        spread[order] = float(np.std(ys[100:]))
    assert spread[2] < 0.6 * spread[1]
    with pytest.raises(ValueError, match="order"):
        FilteredDerivative(30.0, 3)


def _fly_shaped(kind: str, phase, psi: float = 0.3):
    """The position controller on a shaped setpoint with zero tracking error (u = x_ddot_d): its attitude setpoints."""
    g = POS_GAINS[kind]
    pc = PositionController(kind, g, g, g, G, (0.0, 0.0, 0.0), math.radians(30.0), 2.0, 16.0, (6.0, 6.0, 6.0), 10.0)
    phase.start(0.0, None, PositionSetpoint((0.5, 0.0, 1.0), yaw_rad=psi))
    out = []
    for i in range(1, 1200):
        t = i * POS_DT
        sp = phase.setpoint(t, None)
        out.append(pc.update(sp.position_m, sp.velocity_mps, sp, POS_DT, t))
    return out


def test_position_loop_gives_the_attitude_rate_and_acceleration_of_the_setpoints_shaping() -> None:
    """GIVEN the circle of the demo (spun up, 3 turns at 0.33 Hz, yaw 0.3 rad) tracked with zero error, so that
    the finite-time position law's output is the setpoint's acceleration WHEN the position loop turns it into roll
    and pitch by (17) THEN the attitude setpoint's rates are the derivatives of its roll and pitch (central
    differences, within 1e-3 rad/s) and its accelerations (from the snap) their second derivatives (within 2e-2
    rad/s^2 on the turns at full speed); the P-PID of (24), which has no x_ddot_d, posts neither."""
    from flightstack.setpoints.missions import Circle

    out = _fly_shaped("ftsmc", Circle(0.5, 0.33, 3.0, center_m=(0.0, 0.0, 1.0)))
    circle = Circle(0.5, 0.33, 3.0, center_m=(0.0, 0.0, 1.0))
    circle.start(0.0, None, PositionSetpoint((0.5, 0.0, 1.0), yaw_rad=0.3))
    h = POS_DT
    steady = range(260, 1080)  # the turns at full speed: the spin-up ends at r w / a = 2.07 s (248 ticks)
    for k in steady:
        a0, a1, a2 = out[k - 1], out[k], out[k + 1]
        assert a1.roll_rate_rads == pytest.approx((a2.roll_rad - a0.roll_rad) / (2 * h), abs=1e-3)
        assert a1.pitch_rate_rads == pytest.approx((a2.pitch_rad - a0.pitch_rad) / (2 * h), abs=1e-3)
        assert a1.roll_accel_rads2 == pytest.approx((a2.roll_rad - 2 * a1.roll_rad + a0.roll_rad) / h**2, abs=2e-2)
        assert a1.pitch_accel_rads2 == pytest.approx((a2.pitch_rad - 2 * a1.pitch_rad + a0.pitch_rad) / h**2,
                                                     abs=2e-2)
    assert max(abs(a.roll_rate_rads) for a in out) > 0.3  # r w^3 / g ~ 0.45 rad/s: not a vacuous check
    assert max(abs(a.roll_accel_rads2) for a in out) > 0.5  # r w^4 / g ~ 0.95 rad/s^2
    pid = _fly_shaped("pid", Circle(0.5, 0.33, 3.0, center_m=(0.0, 0.0, 1.0)))
    assert all(a.roll_rate_rads == a.pitch_rate_rads == a.roll_accel_rads2 == 0.0 for a in pid)
