"""Gain sets of the three axis controllers, the paper's gain renaming (25) and the reach-time bound (14)/(15).

Names follow section IV-A of the paper: the finite-time (FTSMC) gains a, b, d, c, K_D, e of (4)-(6)/(18) are
renamed K_P1 = a, alpha = b, K_P2 = d, K_I = c, K_D = K_D, beta = e (25), so that a PID user can read them
against the cascaded P-PID of Fig. 3 / (24). Units are those of one axis (rad or m): the gains themselves are
in the units implied by u [rad/s^2 or m/s^2] = gain * error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightstack.control.power import power


def _check(name: str, value: float, ok: bool, what: str) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
        raise ValueError(f"{name} = {value!r}: must be a finite number {what}")


@dataclass(frozen=True, slots=True)
class FtsmcGains:
    """Finite-time sliding-mode gains of one axis, with the renaming of (25).

    kp1:   a    > 0, weight of p(eps) in the manifold s = eps_dot + a p(eps)            (4)
    alpha: b    > 0, exponent of the smooth power p of (4a)/(4b)
    kp2:   d    > 0, gain of the power-rate reaching term d |s|^e sgn(s)                 (5)
    ki:    c   >= 0, gain of the integral of s                                          (5)
    kd:    K_D >= 0, gain of s_dot                                                      (5)
    beta:  e    > 0, exponent of the reaching law; finite reach time needs 0 < e < 1   (15)
    band:  B   >= 0, half-width of the cubic core of p (axis unit: rad or m); must be > 0 when alpha < 1
           (4a); B = 0 means the pure power |eps|^b sgn(eps).
    reach_band: B_s >= 0, half-width of the same cubic core in the reaching law (axis unit per second: rad/s
           or m/s): d p(s; e, B_s) replaces d |s|^e sgn(s) of (5). Not in the paper. |s|^e with e < 1 has an
           infinite slope at s = 0, and behind the lag of an inner loop that infinite gain sustains a limit cycle
           (the finite-time position loop shook a windless hover at 1.2 Hz, 0.6-1.1 deg: flightstack/control/
           ftsmc.py gives the ablation); the core caps the slope at d (3 - e)/2 B_s^(e-1). Outside |s| >= B_s the
           law is (5) unchanged, so the reach-time bound (15) holds down to |s| = B_s. 0 = the pure power.
    """

    kp1: float
    alpha: float
    kp2: float
    ki: float
    kd: float
    beta: float
    band: float = 0.0
    reach_band: float = 0.0

    def __post_init__(self) -> None:
        _check("kp1", self.kp1, self.kp1 > 0.0, "> 0")
        _check("alpha", self.alpha, self.alpha > 0.0, "> 0")
        _check("kp2", self.kp2, self.kp2 > 0.0, "> 0")
        _check("ki", self.ki, self.ki >= 0.0, ">= 0")
        _check("kd", self.kd, self.kd >= 0.0, ">= 0")
        _check("beta", self.beta, self.beta > 0.0, "> 0")
        _check("band", self.band, self.band >= 0.0, ">= 0")
        _check("reach_band", self.reach_band, self.reach_band >= 0.0, ">= 0")
        if self.alpha < 1.0 and self.band <= 0.0:
            # (4a): p'(0) = b |0|^(b-1) is singular for b < 1 without the cubic core.
            raise ValueError(f"band must be > 0 when alpha = {self.alpha} < 1 (4a)")


@dataclass(frozen=True, slots=True)
class PidGains:
    """Gains of the cascaded P-PID of Fig. 3 / (24).

    kp1: outer P, angle (or position) error -> rate setpoint [1/s]
    kp2: inner P on the rate error [1/s]
    ki:  inner I on the rate error [1/s^2]
    kd:  inner D on the rate error [-]
    """

    kp1: float
    kp2: float
    ki: float
    kd: float

    def __post_init__(self) -> None:
        for name in ("kp1", "kp2", "ki", "kd"):
            v = getattr(self, name)
            _check(name, v, v >= 0.0, ">= 0")


@dataclass(frozen=True, slots=True)
class AsmcGains:
    """Gains of the adaptive sliding-mode baseline (asmc.py; ref. [37] of the paper).

    lam:   > 0,  slope of the linear surface s = eps_dot + lam eps [1/s]
    eta:   >= 0, proportional reaching gain on s [1/s]
    k0:    >= 0, initial value of the adaptive switching gain k_hat [axis unit / s^2]
    gamma: >= 0, adaptation rate, k_hat_dot = gamma |s| [axis unit / s^2 per (axis unit / s) per s]
    phi:   > 0,  boundary-layer width of sat(s / phi) [axis unit / s]
    """

    lam: float
    eta: float
    k0: float
    gamma: float
    phi: float

    def __post_init__(self) -> None:
        _check("lam", self.lam, self.lam > 0.0, "> 0")
        _check("eta", self.eta, self.eta >= 0.0, ">= 0")
        _check("k0", self.k0, self.k0 >= 0.0, ">= 0")
        _check("gamma", self.gamma, self.gamma >= 0.0, ">= 0")
        _check("phi", self.phi, self.phi > 0.0, "> 0")


def ftsmc_from_pid(pid: PidGains, alpha: float, beta: float, band: float) -> FtsmcGains:
    """Renaming (25): a = K_P1, d = K_P2, c = K_I, K_D = K_D; b = alpha, e = beta, B = band."""
    return FtsmcGains(kp1=pid.kp1, alpha=alpha, kp2=pid.kp2, ki=pid.ki, kd=pid.kd, beta=beta, band=band)


def pid_from_ftsmc(g: FtsmcGains) -> PidGains:
    """Inverse renaming (25); alpha, beta and band have no PID counterpart and are dropped."""
    return PidGains(kp1=g.kp1, kp2=g.kp2, ki=g.ki, kd=g.kd)


def linear_coefficients_pid(pid: PidGains) -> tuple[float, float, float, float]:
    """Coefficients of (eps, eps_dot, eps_ddot, int eps) in the P-PID output (24)."""
    return (
        pid.kp1 * pid.kp2 + pid.ki,  # (24)
        pid.kp1 * pid.kd + pid.kp2,
        pid.kd,
        pid.kp1 * pid.ki,
    )


def linear_coefficients_ftsmc(g: FtsmcGains) -> tuple[float, float, float, float]:
    """Coefficients of (eps, eps_dot, eps_ddot, int eps) of (18) with b = e = 1, no drag/gyro terms (25).

    The values are computed from (a, d, c, K_D) whatever alpha and beta are: they are what the controller
    would be if alpha = beta = 1. Compared with (24) the eps_dot coefficient has an extra K_P1.
    """
    a, d, c, kd = g.kp1, g.kp2, g.ki, g.kd
    return (a * d + c, a + d + a * kd, kd, a * c)  # (25)


def initial_sliding_variable(g: FtsmcGains, eps0: float, eps_dot0: float = 0.0) -> float:
    """s0 = eps_dot0 + a p(eps0) of (4); eps = x_d - x in the axis unit."""
    return eps_dot0 + g.kp1 * power(eps0, g.alpha, g.band)


def reach_time_bound(g: FtsmcGains, s0: float, delta: float = 0.0) -> float:
    """Upper bound [s] on the time for s to reach 0 from s0: (14) if V0 < c delta^2/2, else (15).

    V0 = (1 + K_D) s0^2 / 2 is (8) with the integral of s initially 0 and delta >= |int s + sigma/c| (13).
    Returns math.inf when beta >= 1 (15). The paper evaluates it with delta = 0 (section IV-B).
    """
    e = g.beta
    if e >= 1.0:
        return math.inf  # (15), 1 <= e
    if delta < 0.0:
        raise ValueError("delta must be >= 0")
    kd1 = 1.0 + g.kd
    v0 = 0.5 * kd1 * s0 * s0
    w = 0.5 * g.ki * delta * delta
    k = kd1 ** ((e + 1.0) / 2.0) / (g.kp2 * (1.0 - e) * 2.0 ** ((e - 1.0) / 2.0))
    n = (1.0 - e) / 2.0
    if v0 < w:
        return k * (w**n - (w - v0) ** n)  # (14)
    return k * ((v0 - w) ** n + w**n)  # (15)


# ------------------------------------------------------------------------------ the bound with the CoM torque
#
# The centre-of-mass offset h (body frame) of (3c) gives the roll axis the angular acceleration
#     G(phi) = (m g / Ixx) (h_z sin(phi) - h_y cos(phi))  [rad/s^2]  (roll phi, pitch 0; (20))
# and pitch the same with (h_z, -h_x) / Iyy. A vehicle configures the two coefficients of each axis as
# z = m g h_z / I and y = m g h_y / I (Table 1 gives 12.28 and -0.35 rad/s^2 for roll): `vehicle.com_torque_rads2`.
#
# The bound (15) takes delta >= |int s dt - m g h_y / (c I)| of (19), the distance of the integral of s from
# the value that cancels the CoM torque at level attitude. At the onset of a transient the integral is (taken
# as) 0, so delta = |y| / c [rad] (the unit of int s dt: s is rad/s). This is the paper's own delta; it linearises
# the h_z sin(phi) term away near phi = 0 (22). That term is what (21) is about: the reaching law d |s|^e
# overcomes the CoM torque only where d |s|^e > G_max = max |G(phi)| + |y| over the tilts flown ((20)), i.e. for
# |s| above the floor (G_max / d)^(1/e) [rad/s]. If the transient starts at or below that floor, nothing makes s
# decrease until the tilt (and with it the torque) has come down by other means: (15) cannot hold, and
# `com_reach_bound` says so (time inf, `holds` False, the reason in one line).
#
# (14) (the branch V0 < c delta^2 / 2) is not used with the CoM delta: its derivation (13) bounds |s|^2 below
# by |2V - c delta^2| / (1 + K_D), which is false when 2V < c delta^2; taking delta = G_max / c (the tilt's torque)
# put every 30 deg recovery in that branch and gave 0.01 s against 0.5 s measured. With delta = |y| / c the
# 30 deg recoveries are in (15) (V0 >= c delta^2 / 2), and a case in (14) is reported as not holding.


def com_torque_max(z: float, y: float, tilt_rad: float) -> float:
    """max |z sin(phi) - y cos(phi)| [rad/s^2] over |phi| <= tilt_rad: the largest CoM angular acceleration of one
    axis (z = m g h_z / I, y = m g h_y / I, rad/s^2) over the tilt envelope."""
    t = abs(tilt_rad)
    candidates = [t, -t]
    if z != 0.0 or y != 0.0:
        stationary = math.atan2(-z, y)  # d/dphi (z sin - y cos) = 0
        for phi in (stationary, stationary - math.pi, stationary + math.pi):
            if abs(phi) <= t:
                candidates.append(phi)
    return max(abs(z * math.sin(p) - y * math.cos(p)) for p in candidates)


def com_delta(g: FtsmcGains, y: float) -> float:
    """delta of (19) [rad] at a transient's onset (int s dt = 0): |y| / c, y = m g h_y / I [rad/s^2] the CoM
    torque at level attitude. 0 without a level torque; inf when y != 0 and c = 0 (nothing cancels it)."""
    if y == 0.0:
        return 0.0
    return abs(y) / g.ki if g.ki > 0.0 else math.inf


@dataclass(frozen=True, slots=True)
class ReachBound:
    """The reach-time bound of one transient with the CoM torque. time_s: (15) with `delta` [s], inf when it cannot
    hold; delta [rad]; floor_rads: |s| [rad/s] above which the reaching law dominates the CoM torque (21);
    torque_max_rads2: G_max of (20) over the tilt envelope [rad/s^2]; holds; reason: why not (one line)."""

    time_s: float
    delta: float
    floor_rads: float
    torque_max_rads2: float
    holds: bool
    reason: str = ""


def com_reach_bound(g: FtsmcGains, s0: float, z: float, y: float, tilt_rad: float) -> ReachBound:
    """(15) from |s0| [rad/s] with delta = `com_delta` and the reaching condition (21) over |phi| <= tilt_rad.

    z, y: the axis' CoM coefficients m g h_z / I and m g h_y / I [rad/s^2] (0, 0: the bound of section IV-B,
    delta = 0). The one bound `gains reach-time --delta auto`, the sliding-variable failsafe and the experiments
    use."""
    a = abs(s0)
    delta = com_delta(g, y)
    torque = com_torque_max(z, y, tilt_rad) + abs(y)  # (20): the tilt's torque plus the level offset of (19)
    floor = (torque / g.kp2) ** (1.0 / g.beta) if torque > 0.0 else 0.0
    if g.beta >= 1.0:
        return ReachBound(math.inf, delta, floor, torque, False, "beta >= 1: no finite-time guarantee (15)")
    if not math.isfinite(delta):
        return ReachBound(math.inf, delta, floor, torque, False,
                          f"K_I (c) = 0 cancels no CoM torque ({abs(y):.3g} rad/s^2 at level): delta unbounded (19)")
    if a <= floor:
        return ReachBound(math.inf, delta, floor, torque, False,
                          f"(21): the reaching law d |s0|^e = {g.kp2 * a ** g.beta:.3g} rad/s^2 does not exceed the "
                          f"CoM torque {torque:.3g} rad/s^2 (|s0| = {a:.3g} <= {floor:.3g} rad/s)")
    v0 = 0.5 * (1.0 + g.kd) * a * a
    if v0 < 0.5 * g.ki * delta * delta:
        return ReachBound(math.inf, delta, floor, torque, False,
                          f"V0 = {v0:.3g} < c delta^2 / 2 = {0.5 * g.ki * delta * delta:.3g}: only (14), whose "
                          f"derivation does not hold there")
    return ReachBound(reach_time_bound(g, a, delta), delta, floor, torque, True)
