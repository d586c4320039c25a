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
