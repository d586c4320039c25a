"""Nonlinear rigid-body plant of the simulated quadrotor (the SITL's "physics").

This is *not* the paper's small-angle model (2): the controller may use (2), the world does not.

State (frames: world NWU z-up, body FLU):
  p  position of the body origin, world (m)        v  its velocity, world (m/s)
  q  attitude quaternion (w, x, y, z), body->world  ω  body rates, body (rad/s)
  F_i per-motor thrust (N), a first-order lag behind the thrust the ESC command asks for.

Dynamics:
  m v̇ = R (0, 0, ΣF_i) + (0, 0, -m g) - m K_t ⊙ (v - wind) + F_dist                   (world)
  I ω̇ = τ_motors + τ_com - ω × (I ω + (0, 0, h_r)) - I K_rot ⊙ ω + τ_dist               (body)
  q̇  = ½ q ⊗ (0, ω)
with τ_motors = (Σ y_i F_i, -Σ x_i F_i, -Σ spin_i c F_i) (the rows of Λ in (3a)), the centre-of-mass torque
τ_com = h × m Rᵀ (0, 0, -g) of (3c), and the rotor angular momentum h_r = I_r Σ spin_i Ω_i,
Ω_i = sqrt(F_i / k_f) (the gyroscopic term -I_r x11 Ω / Ixx, +I_r x10 Ω / Iyy of (2)). The full ω × Iω
term gives the paper's ζ4..ζ6 of (3d); note the paper's typo there: ζ4 must use x11·x12 (θ̇ψ̇), not x10·x12.
The rotor spin-up reaction I_r Ω̇ and the translation of the CoM offset (the body origin is taken as the
point that translates) are neglected, as in the paper.

Integration: classic RK4 with a fixed step ≤ step_s; `advance_to(t)` ends exactly at t (last step shortened)
and also ends a step exactly where a disturbance changes (gust edge, random-force redraw), so inside a step
every input is smooth. The motor lag is integrated in closed form: the command is piecewise constant, so
F_i(t) = Fc_i + (F_i(t_cmd) - Fc_i) exp(-(t - t_cmd)/τ_m), and RK4 samples that exact F(t) at its stage
times (t, t + h/2, t + h); all motor sums are therefore one scalar decay factor times precomputed constants.
The quaternion is renormalised after each step.

Hot loop: plain Python floats in locals, constants precomputed in the constructor (no NumPy per step).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flightstack.rotation import quat_conj, quat_mul, quat_normalize, quat_rotate_inv, quat_to_euler
from sim.world.disturbances import DisturbanceParams, DisturbanceSchedule

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# Defaults: the paper's 550 mm quadrotor as in config/quad.yaml (the YAML is the source of truth; these only
# make PlantParams() the same vehicle). Plus layout, arm L = 0.275 m: front CCW, left CW, back CCW, right CW.
_ARM_M = 0.275
# Table 1: L/Ixx = L/Iyy = 5.07 -> Ixx = Iyy = 0.275 / 5.07; Izz = Ixx + Iyy (flat frame, assumption).
_IXX = _ARM_M / 5.07
_IZZ = 2.0 * _IXX
PLUS_XY_M: tuple[tuple[float, float], ...] = ((_ARM_M, 0.0), (0.0, _ARM_M), (-_ARM_M, 0.0), (0.0, -_ARM_M))
PLUS_SPIN: tuple[int, ...] = (1, -1, 1, -1)
_MAX_TOUCHDOWNS = 1000  # ground contacts kept in `touchdowns` (the newest)


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Physical constants of the simulated vehicle and the integrator settings (SI units).

    Defaults: the paper's quadrotor (Table 1 ratios) with stated assumptions for what the paper omits.
    """

    mass_kg: float = 1.2  # kg, Table 1
    gravity_mps2: float = 9.81  # m/s², magnitude of gravity (world -z)
    inertia_kgm2: Vec3 = (_IXX, _IXX, _IZZ)  # kg·m², principal inertia (Ixx, Iyy, Izz) about body FLU axes
    rotor_inertia_kgm2: float = 3.0e-5  # kg·m², I_r of one rotor (motor bell + 10" prop; assumption)
    motor_xy_m: tuple[tuple[float, float], ...] = PLUS_XY_M  # m, (x_i, y_i) of each motor in body FLU
    motor_spin: tuple[int, ...] = PLUS_SPIN  # +1 rotor turns CCW seen from above, -1 CW
    # m (N·m of yaw reaction per N of thrust): motor i gives τz = -spin_i * yaw_moment_m * F_i.
    # Table 1: C/Izz = 2.34 -> C = 2.34 * Izz.
    yaw_moment_m: float = 2.34 * _IZZ
    thrust_max_n: float = 5.4  # N, thrust of one motor at full pulse (Table 1: F_i in 0..5.4 N)
    motor_time_constant_s: float = 0.03  # s, first-order lag of the rotor thrust (assumption)
    rotor_thrust_coeff: float = 6.1e-6  # N/(rad/s)², k_f in F = k_f Ω² (5.4 N at ~940 rad/s; assumption)
    pulse_min_us: float = 1100.0  # µs, pulse for zero thrust (below it, e.g. 1000 µs disarmed: motor off)
    pulse_max_us: float = 1900.0  # µs, pulse for thrust_max_n
    thrust_expo: float = 0.65  # 1, ArduPilot MOT_THST_EXPO e in T = (1 - e) a + e a²
    # 1, per-motor thrust-curve error (model error); None = 1.0 for every motor
    thrust_scale: tuple[float, ...] | None = None
    # 1, initial per-motor efficiency in [0, 1] (damaged prop; see Plant.set_motor_efficiency); None = all 1.0
    motor_efficiency: tuple[float, ...] | None = None
    drag_per_s: Vec3 = (0.25, 0.25, 0.25)  # 1/s, K1..K3 of (2): drag accel. -K ⊙ (v - wind) (assumption)
    rot_drag_per_s: Vec3 = (0.0, 0.0, 0.0)  # 1/s, K4..K6 of (2) (Table 1: ≈ 0): ω̇ contribution -K ⊙ ω
    # (3c) centre-of-mass offset as the coefficients of Table 1 (m·rad/s², i.e. m g h / I):
    com_roll_z: float = 0.0  # m g h_z / Ixx  (paper: 12.28)
    com_roll_y: float = 0.0  # m g h_y / Ixx  (paper: -0.35)
    com_pitch_z: float = 0.0  # m g h_z / Iyy (paper: 12.56)
    com_pitch_x: float = 0.0  # m g h_x / Iyy (paper: -0.16)
    step_s: float = 0.001  # s, largest RK4 step (must be <= 0.002)
    crash_speed_mps: float = 2.0  # m/s, touchdown faster than this (speed norm) is a crash
    crash_tilt_rad: float = math.radians(60.0)  # rad, touchdown tilted more than this is a crash

    def __post_init__(self) -> None:
        n = len(self.motor_xy_m)
        if n < 1:
            raise ValueError("need at least one motor")
        # Frozen dataclass: normalise the optional per-motor tuples once, here.
        for name in ("thrust_scale", "motor_efficiency"):
            v = getattr(self, name)
            object.__setattr__(self, name, (1.0,) * n if v is None else tuple(float(c) for c in v))
        for name in ("motor_spin", "thrust_scale", "motor_efficiency"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} needs {n} entries (one per motor)")
        if any(s not in (1, -1) for s in self.motor_spin):
            raise ValueError("motor_spin entries must be +1 (CCW) or -1 (CW)")
        if not self.mass_kg > 0.0 or min(self.inertia_kgm2) <= 0.0:
            raise ValueError("mass and inertia must be positive")
        if not 0.0 < self.step_s <= 0.002:
            raise ValueError("step_s must be in (0, 0.002] s")
        if not self.motor_time_constant_s > 0.0:
            raise ValueError("motor_time_constant_s must be > 0")
        if not self.pulse_max_us > self.pulse_min_us:
            raise ValueError("pulse_max_us must exceed pulse_min_us")
        if not 0.0 <= self.thrust_expo <= 1.0:
            raise ValueError("thrust_expo must be in [0, 1]")
        if self.rotor_thrust_coeff <= 0.0:
            raise ValueError("rotor_thrust_coeff must be > 0")
        if any(not 0.0 <= e <= 1.0 for e in self.motor_efficiency or ()):
            raise ValueError("motor_efficiency entries must be in [0, 1]")

    @property
    def n_motors(self) -> int:
        return len(self.motor_xy_m)


def _scales(params: PlantParams) -> tuple[float, ...]:
    """thrust_scale as __post_init__ normalised it (one entry per motor, never None)."""
    scale = params.thrust_scale
    assert scale is not None
    return scale


def thrust_from_pulse(params: PlantParams, motor: int, pulse_us: float) -> float:
    """Nominal thrust (N) of `motor` for a pulse (µs): ArduPilot curve times thrust_scale, before efficiency.

    a = (pulse - pulse_min) / (pulse_max - pulse_min) clamped to [0, 1]; T = T_max ((1 - e) a + e a²).
    """
    a = (pulse_us - params.pulse_min_us) / (params.pulse_max_us - params.pulse_min_us)
    if not a > 0.0:  # also catches NaN: a missing/garbage pulse is no thrust
        return 0.0
    if a > 1.0:
        a = 1.0
    e = params.thrust_expo
    return params.thrust_max_n * ((1.0 - e) * a + e * a * a) * _scales(params)[motor]


def pulse_for_thrust(params: PlantParams, motor: int, thrust_n: float) -> float:
    """Inverse of `thrust_from_pulse` (µs) for the nominal curve of `motor` (test and harness helper)."""
    t = thrust_n / (params.thrust_max_n * _scales(params)[motor])
    t = min(max(t, 0.0), 1.0)
    e = params.thrust_expo
    if e == 0.0:
        a = t
    else:
        a = ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * t)) / (2.0 * e)
    return params.pulse_min_us + a * (params.pulse_max_us - params.pulse_min_us)


@dataclass(frozen=True, slots=True)
class Touchdown:
    """One ground contact of the body origin."""

    t_s: float  # s, simulated time of contact (end of the step that crossed z = 0)
    speed_mps: float  # m/s, norm of the velocity at contact
    tilt_rad: float  # rad, angle between body z and world z at contact


@dataclass(slots=True)
class _MotorState:
    """Closed-form lag: L_i(t) = lc_i + dl_i * decay, decay = exp(-(t - t_cmd)/τ_m). L is nominal thrust."""

    lc: list[float] = field(default_factory=list)  # N, commanded nominal thrust
    dl: list[float] = field(default_factory=list)  # N, nominal thrust minus command at the command time
    decay: float = 1.0


class Plant:
    """The simulated quadrotor: integrates the rigid body from the pulses the PWM chip outputs.

    Args:
      params: the vehicle (PlantParams).
      rng: the only source of randomness (random-force draws); same seed -> identical runs.
      position_m: initial position of the body origin, world NWU (m). z <= 0 starts resting on the ground
        (then it is set to 0 and the attitude levelled, keeping yaw).
      q_wxyz: initial attitude quaternion, body FLU -> world.
      velocity_mps: initial velocity, world (m/s).  omega_rads: initial body rates (rad/s).
      t_s: initial simulated time (s).
      motor_thrust_n: initial thrust of each motor (N; one float for all, or one per motor): "pre-spun"
        motors. Until the first `set_pulses`, the command holds this thrust. Default: motors stopped.
      disturbances: wind, gusts, random force, torque (DisturbanceParams); default none.

    Ground (z = 0, the body origin stands on it): while resting, the vehicle stays put (zero velocity and
    rates, level, yaw kept; horizontal forces and torques are taken by the ground) until the net vertical
    force (thrust + disturbances - weight) is positive, checked every step. When the body origin crosses
    z = 0 in flight, a `Touchdown` (time, speed norm, tilt) is appended to `touchdowns` (the last 1000 are
    kept); faster than crash_speed_mps or tilted more than crash_tilt_rad is a crash (`crashed`, `crash_reason`,
    `crash_t_s`).
    A landed vehicle is levelled and rests; a crashed one lies where it hit and never lifts off again.

    A tilted touchdown does not level the vehicle at once: it rocks onto its legs, its tilt decaying to level
    with time constant SETTLE_TIME_CONSTANT_S about the tilt's own axis, and the body rates of that rotation are
    what the gyro reads (an attitude that jumped without a rate would be a sensor no estimator could follow).
    Likewise the stop: the body origin rests at once, but the accelerometer reads the deceleration of a stop
    over CONTACT_TIME_CONSTANT_S (an exponential whose integral is the velocity at contact), so an inertial
    velocity estimate sees the vehicle come to rest.
    """

    SETTLE_TIME_CONSTANT_S = 0.04  # ASSUMPTION: ~0.1 s for a 550 mm quadrotor to rock level on its legs
    CONTACT_TIME_CONSTANT_S = 0.02  # ASSUMPTION: legs and ground stop the vehicle in a few tens of ms

    def __init__(
        self,
        params: PlantParams,
        rng: np.random.Generator,
        position_m: Sequence[float] = (0.0, 0.0, 0.0),
        q_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
        velocity_mps: Sequence[float] = (0.0, 0.0, 0.0),
        omega_rads: Sequence[float] = (0.0, 0.0, 0.0),
        t_s: float = 0.0,
        motor_thrust_n: float | Sequence[float] | None = None,
        disturbances: DisturbanceParams | None = None,
    ) -> None:
        self.params = params
        n = params.n_motors
        self._n = n
        self._t = float(t_s)
        self._p = tuple(float(c) for c in position_m)
        self._v = tuple(float(c) for c in velocity_mps)
        self._q = quat_normalize(tuple(float(c) for c in q_wxyz))  # type: ignore[arg-type]
        self._w = tuple(float(c) for c in omega_rads)
        self._eff = [float(e) for e in params.motor_efficiency or ()]
        self._ext_force: Vec3 = (0.0, 0.0, 0.0)
        self._ext_torque: Vec3 = (0.0, 0.0, 0.0)
        self._dist = DisturbanceSchedule(disturbances or DisturbanceParams(), rng, self._t)

        # Motors.
        if motor_thrust_n is None:
            f0 = [0.0] * n
        elif isinstance(motor_thrust_n, (int, float)):
            f0 = [float(motor_thrust_n)] * n
        else:
            f0 = [float(f) for f in motor_thrust_n]
            if len(f0) != n:
                raise ValueError(f"motor_thrust_n needs {n} entries")
        l0 = [f / e if e > 0.0 else 0.0 for f, e in zip(f0, self._eff)]
        self._m = _MotorState(lc=list(l0), dl=[0.0] * n, decay=1.0)

        # Ground and crash bookkeeping.
        self.touchdowns: list[Touchdown] = []
        self.crashed = False
        self.crash_reason: str | None = None
        self.crash_t_s: float | None = None
        self.on_ground = self._p[2] <= 0.0
        self._settle: tuple[tuple[float, float, float, float], Vec3, float, float] | None = None
        self._stop: tuple[Vec3, float] | None = None  # (velocity at contact, contact time) for the accelerometer
        if self.on_ground:
            self._rest(settle=False)

        self._build_constants()
        self._update_motor_sums()
        self._update_disturbance_terms()

    # ------------------------------------------------------------------ set-up helpers (not per step)

    def _build_constants(self) -> None:
        p = self.params
        ixx, iyy, izz = (float(c) for c in p.inertia_kgm2)
        self._ixx, self._iyy, self._izz = ixx, iyy, izz
        self._mass = float(p.mass_kg)
        self._g = float(p.gravity_mps2)
        self._step = float(p.step_s)
        self._tau_m = float(p.motor_time_constant_s)
        self._e_half = math.exp(-0.5 * self._step / self._tau_m)
        self._e_full = self._e_half * self._e_half
        # (3c) with h_roll = (0, com_roll_y Ixx/(mg), com_roll_z Ixx/(mg)) for τx,
        # h_pitch = (com_pitch_x Iyy/(mg), 0, com_pitch_z Iyy/(mg)) for τy and (h_x pitch, h_y roll) for τz.
        # With Rᵀ(0,0,-g) = -g (r31, r32, r33) (third row of R):
        #   τx = m(h_y g_z - h_z g_y) = Ixx (com_roll_z r32 - com_roll_y r33)
        #   τy = m(h_z g_x - h_x g_z) = Iyy (com_pitch_x r33 - com_pitch_z r31)
        #   τz = m(h_x g_y - h_y g_x) = Ixx com_roll_y r31 - Iyy com_pitch_x r32
        # At roll φ, pitch 0 (r32 = sin φ, r33 = cos φ): ṗ = com_roll_z sin φ - com_roll_y cos φ, as in (20).
        self._gxz = ixx * p.com_roll_z
        self._gxy = ixx * p.com_roll_y
        self._gyz = iyy * p.com_pitch_z
        self._gyx = iyy * p.com_pitch_x
        # Per-motor rows of (3a) in torque units: τx = Σ y_i F_i, τy = -Σ x_i F_i, τz = -Σ spin_i c F_i;
        # and the rotor momentum factor: h_r = I_r Σ spin_i Ω_i with Ω_i = sqrt(L_i / k_f).
        kr = p.rotor_inertia_kgm2 / math.sqrt(p.rotor_thrust_coeff)
        self._mcoef = tuple(
            (float(y), -float(x), -s * p.yaw_moment_m, s * kr)
            for (x, y), s in zip(p.motor_xy_m, p.motor_spin)
        )
        self._gyro_on = p.rotor_inertia_kgm2 != 0.0
        # Thrust curve per motor: T = tmax_i ((1 - e) a + e a²), a = (pulse - pulse_min) * pulse_gain.
        self._pulse_min = float(p.pulse_min_us)
        self._pulse_gain = 1.0 / (p.pulse_max_us - p.pulse_min_us)
        self._expo = float(p.thrust_expo)
        self._tmax = tuple(p.thrust_max_n * s for s in _scales(p))

    def _rest(self, settle: bool = True) -> None:
        """Put the vehicle at rest on the ground: z = 0, no motion, levelled (yaw kept) — at once at start-up,
        or by rocking onto its legs after a touchdown (`_settle_to`)."""
        self._p = (self._p[0], self._p[1], 0.0)
        self._v = (0.0, 0.0, 0.0)
        self._w = (0.0, 0.0, 0.0)
        self._settle = None
        if self.crashed:
            return
        yaw = quat_to_euler(self._q)[2]
        level = (math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))
        r = quat_mul(quat_conj(level), self._q)  # the tilt left once yaw is taken out
        if r[0] < 0.0:
            r = (-r[0], -r[1], -r[2], -r[3])
        sin_half = math.sqrt(r[1] * r[1] + r[2] * r[2] + r[3] * r[3])
        theta = 2.0 * math.atan2(sin_half, r[0])
        if not settle or theta < 1e-6:
            self._q = level
            return
        axis = (r[1] / sin_half, r[2] / sin_half, r[3] / sin_half)
        self._settle = (level, axis, theta, self._t)
        self._settle_to(self._t)

    def _settle_to(self, t: float) -> None:
        """Attitude and body rates at time t of the rocking after a tilted touchdown:
        q = level ⊗ rot(axis, θ), θ = θ0 exp(-(t - t0)/τ), body rate θ' axis."""
        level, axis, theta0, t0 = self._settle  # type: ignore[misc]
        tau = self.SETTLE_TIME_CONSTANT_S
        age = t - t0
        if age >= 8.0 * tau:  # tilt below 3e-4 of its start: level, at rest
            self._q = level
            self._w = (0.0, 0.0, 0.0)
            self._settle = None
            return
        theta = theta0 * math.exp(-age / tau)
        c, sn = math.cos(0.5 * theta), math.sin(0.5 * theta)
        self._q = quat_normalize(quat_mul(level, (c, axis[0] * sn, axis[1] * sn, axis[2] * sn)))
        rate = -theta / tau
        self._w = (axis[0] * rate, axis[1] * rate, axis[2] * rate)

    def _update_motor_sums(self) -> None:
        """Constants of the motor sums: S(t) = S_c + dS * decay for thrust and the three torques."""
        ms = self._m
        lc, dl, eff = ms.lc, ms.dl, self._eff
        tc = dt = xc = dx = yc = dy = zc = dz = 0.0
        gyro = []
        for i, (cx, cy, cz, kr) in enumerate(self._mcoef):
            e = eff[i]
            fc = e * lc[i]
            df = e * dl[i]
            tc += fc
            dt += df
            xc += cx * fc
            dx += cx * df
            yc += cy * fc
            dy += cy * df
            zc += cz * fc
            dz += cz * df
            gyro.append((kr, lc[i], dl[i]))
        self._sums = (tc, dt, xc, dx, yc, dy, zc, dz)
        self._gyro = tuple(gyro) if self._gyro_on else ()

    def _update_disturbance_terms(self) -> None:
        """Constant-over-the-segment parts of the accelerations (world) and torques (body)."""
        kx, ky, kz = self.params.drag_per_s
        wx, wy, wz = self._dist.wind_mps
        rx, ry, rz = self._dist.random_force_n
        ex, ey, ez = self._ext_force
        mi = 1.0 / self._mass
        # Wind acts through drag: -K (v - wind) = -K v + K wind (the paper's σ_i).
        self._acc_const = (
            kx * wx + (rx + ex) * mi,
            ky * wy + (ry + ey) * mi,
            kz * wz + (rz + ez) * mi - self._g,
        )
        tdx, tdy, tdz = self._dist.params.torque_nm
        ux, uy, uz = self._ext_torque
        self._torque_const = (tdx + ux, tdy + uy, tdz + uz)

    def _handle_events(self) -> None:
        self._dist.advance(self._t)
        self._update_disturbance_terms()

    # ------------------------------------------------------------------ commands and hooks

    def set_pulses(self, pulses_us: Sequence[float]) -> None:
        """Pulses (µs) the PWM chip outputs from now on, one per motor; below pulse_min: motor off.

        Same curve as `thrust_from_pulse`, with its constants precomputed.
        """
        if len(pulses_us) != self._n:
            raise ValueError(f"need {self._n} pulses")
        ms = self._m
        d = ms.decay
        lc, dl = ms.lc, ms.dl
        pmin, gain, ex = self._pulse_min, self._pulse_gain, self._expo
        lin = 1.0 - ex
        for i, tmax in enumerate(self._tmax):
            a = (pulses_us[i] - pmin) * gain
            if not a > 0.0:  # also NaN: no thrust
                new = 0.0
            else:
                if a > 1.0:
                    a = 1.0
                new = tmax * (lin * a + ex * a * a)
            now = lc[i] + dl[i] * d
            lc[i] = new
            dl[i] = now - new
        ms.decay = 1.0
        self._update_motor_sums()

    def set_motor_efficiency(self, motor: int, frac: float) -> None:
        """Scale the thrust of `motor` by frac in [0, 1] from now on (a damaged or lost prop; immediate)."""
        if not 0.0 <= frac <= 1.0:
            raise ValueError("efficiency must be in [0, 1]")
        self._eff[motor] = float(frac)
        self._update_motor_sums()

    def set_external_force(self, force_n: Sequence[float] = (0.0, 0.0, 0.0),
                           torque_nm: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Hook: an extra force (world, N) and torque (body, N·m) held from now on (added to disturbances)."""
        self._ext_force = (float(force_n[0]), float(force_n[1]), float(force_n[2]))
        self._ext_torque = (float(torque_nm[0]), float(torque_nm[1]), float(torque_nm[2]))
        self._update_disturbance_terms()

    # ------------------------------------------------------------------ integration

    def advance_to(self, t_s: float) -> None:
        """Integrate from the current time to exactly t_s (s); steps <= step_s, the last one shortened."""
        if t_s < self._t:
            raise ValueError(f"advance_to({t_s}) is before the plant time {self._t}")
        while self._t < t_s:
            seg_end = t_s
            ev = self._dist.next_event_s
            if ev < seg_end:
                seg_end = ev
            if self.on_ground:
                self._sit(seg_end)
            else:
                self._fly(seg_end)
            if self._t >= self._dist.next_event_s:
                self._handle_events()

    def _vertical_margin(self, decay: float) -> float:
        """Upward net force (N) on the level, resting vehicle at the given motor decay factor."""
        tc, dt = self._sums[0], self._sums[1]
        return tc + dt * decay + self._mass * self._acc_const[2]

    def _sit(self, t_end: float) -> None:
        """On the ground up to t_end, or until the net vertical force lifts the vehicle off."""
        self._sit_motors(t_end)
        if self._settle is not None:
            self._settle_to(self._t)

    def _sit_motors(self, t_end: float) -> None:
        ms = self._m
        t = self._t
        if self.crashed:
            # A crashed vehicle stays where it lies; motors still spin down/up.
            ms.decay *= math.exp(-(t_end - t) / self._tau_m)
            self._t = t_end
            return
        # Each F_i(t) lies between its value now and its command, so Σ max(.) bounds the thrust.
        p_eff = self._eff
        bound = 0.0
        for i in range(self._n):
            bound += p_eff[i] * max(ms.lc[i] + ms.dl[i] * ms.decay, ms.lc[i])
        if bound + self._mass * self._acc_const[2] <= 0.0:
            ms.decay *= math.exp(-(t_end - t) / self._tau_m)
            self._t = t_end
            return
        # Thrust may exceed the weight within this segment: step until it does.
        h_std = self._step
        e_full = self._e_full
        tau = self._tau_m
        while t < t_end:
            if self._vertical_margin(ms.decay) > 0.0:
                self._t = t
                self.on_ground = False
                return
            rem = t_end - t
            if rem > h_std * (1.0 + 1e-9):
                ms.decay *= e_full
                t += h_std
            else:
                ms.decay *= math.exp(-rem / tau)
                t = t_end
        self._t = t_end
        if self._vertical_margin(ms.decay) > 0.0:
            self.on_ground = False

    def _fly(self, t_end: float) -> None:
        """RK4 in the air up to t_end, or until the body origin reaches the ground."""
        m_inv = 1.0 / self._mass
        ixx, iyy, izz = self._ixx, self._iyy, self._izz
        ixx_i, iyy_i, izz_i = 1.0 / ixx, 1.0 / iyy, 1.0 / izz
        kx, ky, kz = self.params.drag_per_s
        krx, kry, krz = self.params.rot_drag_per_s
        acx, acy, acz = self._acc_const
        tdx, tdy, tdz = self._torque_const
        gxz, gxy, gyz, gyx = self._gxz, self._gxy, self._gyz, self._gyx
        tc, dtt, xc, dx, yc, dy, zc, dz = self._sums
        xc += tdx
        yc += tdy
        zc += tdz
        gyro = self._gyro
        sqrt = math.sqrt
        exp = math.exp
        tau = self._tau_m
        h_std = self._step
        eh_std = self._e_half
        ef_std = self._e_full
        lim = h_std * (1.0 + 1e-9)
        ms = self._m
        e = ms.decay
        t = self._t
        px, py, pz = self._p
        vx, vy, vz = self._v
        qw, qx, qy, qz = self._q
        wx, wy, wz = self._w
        hr1 = hr2 = hr4 = 0.0
        for k, lc, dl in gyro:
            hr1 += k * sqrt(lc + dl * e)

        while t < t_end:
            rem = t_end - t
            if rem > lim:
                h = h_std
                eh = eh_std
                ef = ef_std
                t_next = t + h
            else:
                h = rem
                eh = exp(-0.5 * h / tau)
                ef = eh * eh
                t_next = t_end
            e2 = e * eh
            e4 = e * ef
            # Motor inputs at the stage times t, t + h/2, t + h (exact lag).
            a1 = (tc + dtt * e) * m_inv
            a2 = (tc + dtt * e2) * m_inv
            a4 = (tc + dtt * e4) * m_inv
            x1 = xc + dx * e
            x2 = xc + dx * e2
            x4 = xc + dx * e4
            y1 = yc + dy * e
            y2 = yc + dy * e2
            y4 = yc + dy * e4
            z1 = zc + dz * e
            z2 = zc + dz * e2
            z4 = zc + dz * e4
            if gyro:
                # hr1 (at the step start) is the previous step's hr4: same command, same decay factor.
                hr2 = hr4 = 0.0
                for k, lc, dl in gyro:
                    hr2 += k * sqrt(lc + dl * e2)
                    hr4 += k * sqrt(lc + dl * e4)
            hh = 0.5 * h
            # The four stages written out, not called: a call per stage cost a third of the step (15 arguments
            # boxed, a tuple returned); the operations and their order are those of the one derivative.
            # k1 = f(v, q, w at stage 1): the derivative of (p, v, q, w); R(q)'s third column and row
            qxx2 = 2.0 * qx * qx
            qyy2 = 2.0 * qy * qy
            r33 = 1.0 - qxx2 - qyy2
            xz = qx * qz
            wy_ = qw * qy
            yz = qy * qz
            wx_ = qw * qx
            r13 = 2.0 * (xz + wy_)
            r23 = 2.0 * (yz - wx_)
            r31 = 2.0 * (xz - wy_)
            r32 = 2.0 * (yz + wx_)
            lx = ixx * wx
            ly = iyy * wy
            lz = izz * wz + hr1
            k1vx = a1 * r13 - kx * vx + acx
            k1vy = a1 * r23 - ky * vy + acy
            k1vz = a1 * r33 - kz * vz + acz
            k1qw = -0.5 * (qx * wx + qy * wy + qz * wz)
            k1qx = 0.5 * (qw * wx + qy * wz - qz * wy)
            k1qy = 0.5 * (qw * wy - qx * wz + qz * wx)
            k1qz = 0.5 * (qw * wz + qx * wy - qy * wx)
            k1wx = (x1 + gxz * r32 - gxy * r33 - (wy * lz - wz * ly)) * ixx_i - krx * wx
            k1wy = (y1 + gyx * r33 - gyz * r31 - (wz * lx - wx * lz)) * iyy_i - kry * wy
            k1wz = (z1 + gxy * r31 - gyx * r32 - (wx * ly - wy * lx)) * izz_i - krz * wz
            v2x = vx + hh * k1vx
            v2y = vy + hh * k1vy
            v2z = vz + hh * k1vz
            s2qw = qw + hh * k1qw
            s2qx = qx + hh * k1qx
            s2qy = qy + hh * k1qy
            s2qz = qz + hh * k1qz
            s2wx = wx + hh * k1wx
            s2wy = wy + hh * k1wy
            s2wz = wz + hh * k1wz
            # k2 = f(v, q, w at stage 2): the derivative of (p, v, q, w); R(q)'s third column and row
            qxx2 = 2.0 * s2qx * s2qx
            qyy2 = 2.0 * s2qy * s2qy
            r33 = 1.0 - qxx2 - qyy2
            xz = s2qx * s2qz
            wy_ = s2qw * s2qy
            yz = s2qy * s2qz
            wx_ = s2qw * s2qx
            r13 = 2.0 * (xz + wy_)
            r23 = 2.0 * (yz - wx_)
            r31 = 2.0 * (xz - wy_)
            r32 = 2.0 * (yz + wx_)
            lx = ixx * s2wx
            ly = iyy * s2wy
            lz = izz * s2wz + hr2
            k2vx = a2 * r13 - kx * v2x + acx
            k2vy = a2 * r23 - ky * v2y + acy
            k2vz = a2 * r33 - kz * v2z + acz
            k2qw = -0.5 * (s2qx * s2wx + s2qy * s2wy + s2qz * s2wz)
            k2qx = 0.5 * (s2qw * s2wx + s2qy * s2wz - s2qz * s2wy)
            k2qy = 0.5 * (s2qw * s2wy - s2qx * s2wz + s2qz * s2wx)
            k2qz = 0.5 * (s2qw * s2wz + s2qx * s2wy - s2qy * s2wx)
            k2wx = (x2 + gxz * r32 - gxy * r33 - (s2wy * lz - s2wz * ly)) * ixx_i - krx * s2wx
            k2wy = (y2 + gyx * r33 - gyz * r31 - (s2wz * lx - s2wx * lz)) * iyy_i - kry * s2wy
            k2wz = (z2 + gxy * r31 - gyx * r32 - (s2wx * ly - s2wy * lx)) * izz_i - krz * s2wz
            v3x = vx + hh * k2vx
            v3y = vy + hh * k2vy
            v3z = vz + hh * k2vz
            s3qw = qw + hh * k2qw
            s3qx = qx + hh * k2qx
            s3qy = qy + hh * k2qy
            s3qz = qz + hh * k2qz
            s3wx = wx + hh * k2wx
            s3wy = wy + hh * k2wy
            s3wz = wz + hh * k2wz
            # k3 = f(v, q, w at stage 3): the derivative of (p, v, q, w); R(q)'s third column and row
            qxx2 = 2.0 * s3qx * s3qx
            qyy2 = 2.0 * s3qy * s3qy
            r33 = 1.0 - qxx2 - qyy2
            xz = s3qx * s3qz
            wy_ = s3qw * s3qy
            yz = s3qy * s3qz
            wx_ = s3qw * s3qx
            r13 = 2.0 * (xz + wy_)
            r23 = 2.0 * (yz - wx_)
            r31 = 2.0 * (xz - wy_)
            r32 = 2.0 * (yz + wx_)
            lx = ixx * s3wx
            ly = iyy * s3wy
            lz = izz * s3wz + hr2
            k3vx = a2 * r13 - kx * v3x + acx
            k3vy = a2 * r23 - ky * v3y + acy
            k3vz = a2 * r33 - kz * v3z + acz
            k3qw = -0.5 * (s3qx * s3wx + s3qy * s3wy + s3qz * s3wz)
            k3qx = 0.5 * (s3qw * s3wx + s3qy * s3wz - s3qz * s3wy)
            k3qy = 0.5 * (s3qw * s3wy - s3qx * s3wz + s3qz * s3wx)
            k3qz = 0.5 * (s3qw * s3wz + s3qx * s3wy - s3qy * s3wx)
            k3wx = (x2 + gxz * r32 - gxy * r33 - (s3wy * lz - s3wz * ly)) * ixx_i - krx * s3wx
            k3wy = (y2 + gyx * r33 - gyz * r31 - (s3wz * lx - s3wx * lz)) * iyy_i - kry * s3wy
            k3wz = (z2 + gxy * r31 - gyx * r32 - (s3wx * ly - s3wy * lx)) * izz_i - krz * s3wz
            v4x = vx + h * k3vx
            v4y = vy + h * k3vy
            v4z = vz + h * k3vz
            s4qw = qw + h * k3qw
            s4qx = qx + h * k3qx
            s4qy = qy + h * k3qy
            s4qz = qz + h * k3qz
            s4wx = wx + h * k3wx
            s4wy = wy + h * k3wy
            s4wz = wz + h * k3wz
            # k4 = f(v, q, w at stage 4): the derivative of (p, v, q, w); R(q)'s third column and row
            qxx2 = 2.0 * s4qx * s4qx
            qyy2 = 2.0 * s4qy * s4qy
            r33 = 1.0 - qxx2 - qyy2
            xz = s4qx * s4qz
            wy_ = s4qw * s4qy
            yz = s4qy * s4qz
            wx_ = s4qw * s4qx
            r13 = 2.0 * (xz + wy_)
            r23 = 2.0 * (yz - wx_)
            r31 = 2.0 * (xz - wy_)
            r32 = 2.0 * (yz + wx_)
            lx = ixx * s4wx
            ly = iyy * s4wy
            lz = izz * s4wz + hr4
            k4vx = a4 * r13 - kx * v4x + acx
            k4vy = a4 * r23 - ky * v4y + acy
            k4vz = a4 * r33 - kz * v4z + acz
            k4qw = -0.5 * (s4qx * s4wx + s4qy * s4wy + s4qz * s4wz)
            k4qx = 0.5 * (s4qw * s4wx + s4qy * s4wz - s4qz * s4wy)
            k4qy = 0.5 * (s4qw * s4wy - s4qx * s4wz + s4qz * s4wx)
            k4qz = 0.5 * (s4qw * s4wz + s4qx * s4wy - s4qy * s4wx)
            k4wx = (x4 + gxz * r32 - gxy * r33 - (s4wy * lz - s4wz * ly)) * ixx_i - krx * s4wx
            k4wy = (y4 + gyx * r33 - gyz * r31 - (s4wz * lx - s4wx * lz)) * iyy_i - kry * s4wy
            k4wz = (z4 + gxy * r31 - gyx * r32 - (s4wx * ly - s4wy * lx)) * izz_i - krz * s4wz
            h6 = h / 6.0
            px += h6 * (vx + 2.0 * (v2x + v3x) + v4x)
            py += h6 * (vy + 2.0 * (v2y + v3y) + v4y)
            pz += h6 * (vz + 2.0 * (v2z + v3z) + v4z)
            vx += h6 * (k1vx + 2.0 * (k2vx + k3vx) + k4vx)
            vy += h6 * (k1vy + 2.0 * (k2vy + k3vy) + k4vy)
            vz += h6 * (k1vz + 2.0 * (k2vz + k3vz) + k4vz)
            qw += h6 * (k1qw + 2.0 * (k2qw + k3qw) + k4qw)
            qx += h6 * (k1qx + 2.0 * (k2qx + k3qx) + k4qx)
            qy += h6 * (k1qy + 2.0 * (k2qy + k3qy) + k4qy)
            qz += h6 * (k1qz + 2.0 * (k2qz + k3qz) + k4qz)
            wx += h6 * (k1wx + 2.0 * (k2wx + k3wx) + k4wx)
            wy += h6 * (k1wy + 2.0 * (k2wy + k3wy) + k4wy)
            wz += h6 * (k1wz + 2.0 * (k2wz + k3wz) + k4wz)
            n = 1.0 / sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw *= n
            qx *= n
            qy *= n
            qz *= n
            e = e4
            hr1 = hr4
            t = t_next
            if pz < 0.0:
                break

        ms.decay = e
        self._t = t
        self._p = (px, py, pz)
        self._v = (vx, vy, vz)
        self._q = (qw, qx, qy, qz)
        self._w = (wx, wy, wz)
        if pz < 0.0:
            self._contact()

    def _contact(self) -> None:
        """The body origin crossed z = 0: record the touchdown, decide crash, come to rest."""
        vx, vy, vz = self._v
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        qw, qx, qy, qz = self._q
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        tilt = math.acos(max(-1.0, min(1.0, r33)))
        self.touchdowns.append(Touchdown(self._t, speed, tilt))
        self._stop = ((vx, vy, vz), self._t)
        if len(self.touchdowns) > _MAX_TOUCHDOWNS:  # bounded over an endless session (the crash is kept apart)
            del self.touchdowns[0]
        p = self.params
        if speed > p.crash_speed_mps:
            self._crash(f"touchdown at {speed:.2f} m/s > {p.crash_speed_mps:.2f} m/s")
        elif tilt > p.crash_tilt_rad:
            lim = math.degrees(p.crash_tilt_rad)
            self._crash(f"touchdown tilted {math.degrees(tilt):.1f} deg > {lim:.1f} deg")
        self.on_ground = True
        self._rest()

    def _crash(self, reason: str) -> None:
        self.crashed = True
        self.crash_reason = reason
        self.crash_t_s = self._t

    # ------------------------------------------------------------------ read-out

    @property
    def t_s(self) -> float:
        """Simulated time (s)."""
        return self._t

    @property
    def position_m(self) -> Vec3:
        """Body origin, world NWU (m)."""
        return self._p  # type: ignore[return-value]

    @property
    def velocity_mps(self) -> Vec3:
        """Velocity of the body origin, world NWU (m/s)."""
        return self._v  # type: ignore[return-value]

    @property
    def q_wxyz(self) -> Quat:
        """Attitude quaternion (w, x, y, z), body FLU -> world."""
        return self._q  # type: ignore[return-value]

    @property
    def omega_rads(self) -> Vec3:
        """Body rates (p, q, r) about body FLU axes (rad/s)."""
        return self._w  # type: ignore[return-value]

    @property
    def motor_thrust_n(self) -> tuple[float, ...]:
        """Thrust of each motor now (N), after lag and efficiency."""
        ms = self._m
        d = ms.decay
        return tuple(e * (lc + dl * d) for e, lc, dl in zip(self._eff, ms.lc, ms.dl))

    @property
    def rotor_speed_rads(self) -> tuple[float, ...]:
        """Rotor speed Ω_i = sqrt(L_i / k_f) of each motor now (rad/s, unsigned)."""
        ms = self._m
        d = ms.decay
        kf = self.params.rotor_thrust_coeff
        return tuple(math.sqrt(max(lc + dl * d, 0.0) / kf) for lc, dl in zip(ms.lc, ms.dl))

    @property
    def wind_mps(self) -> Vec3:
        """Wind now (constant + gusts), world (m/s)."""
        return self._dist.wind_mps

    @property
    def disturbance_force_n(self) -> Vec3:
        """Random plus external force now, world (N); drag (and the wind through it) not included."""
        rx, ry, rz = self._dist.random_force_n
        ex, ey, ez = self._ext_force
        return (rx + ex, ry + ey, rz + ez)

    def euler(self) -> Vec3:
        """ZYX Euler angles (roll, pitch, yaw) in rad."""
        return quat_to_euler(self._q)

    def specific_force_body(self) -> Vec3:
        """What an ideal accelerometer at the body origin reads now: Rᵀ(a - g_vec), body FLU (m/s²).

        At rest on the ground the ground reaction cancels gravity: (0, 0, +g) when level.
        """
        q = self._q
        if self.on_ground:
            ax = ay = 0.0
            az = self._g
            if self._stop is not None:
                (v0x, v0y, v0z), t0 = self._stop
                tau = self.CONTACT_TIME_CONSTANT_S
                age = self._t - t0
                if age < 10.0 * tau:
                    k = -math.exp(-age / tau) / tau  # a = d/dt (v0 exp(-age/tau))
                    ax, ay, az = k * v0x, k * v0y, az + k * v0z
                else:
                    self._stop = None
            return quat_rotate_inv(q, (ax, ay, az))
        kx, ky, kz = self.params.drag_per_s
        vx, vy, vz = self._v
        wx, wy, wz = self._dist.wind_mps
        fx, fy, fz = self.disturbance_force_n
        mi = 1.0 / self._mass
        # Non-gravitational accelerations in the world: drag and disturbances; thrust is along body z.
        ax = -kx * (vx - wx) + fx * mi
        ay = -ky * (vy - wy) + fy * mi
        az = -kz * (vz - wz) + fz * mi
        bx, by, bz = quat_rotate_inv(q, (ax, ay, az))
        return (bx, by, bz + sum(self.motor_thrust_n) * mi)
