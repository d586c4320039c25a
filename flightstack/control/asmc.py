"""One axis of the adaptive sliding-mode baseline (ASMC) the paper compares with (its ref. [37])."""

from __future__ import annotations

import math

from flightstack.control.axis import AxisBase
from flightstack.control.gains import AsmcGains

# Default gains (the paper does not print its ASMC gains; section IV-B says they were chosen to give the same
# transient as the PID). On a double integrator x_ddot = u, sampled at the loop rate, with the output limit:
# - attitude (rad, 200 Hz, limit 22.1 rad/s^2 = 1.2 N m / Ixx): a 30 deg roll step settles into the 2 % band
#   in 0.78 s with no overshoot (Table 2 attitude PID: 0.80 s; paper's Table 3: 0.78 s);
# - position (m, 120 Hz, limit 5 m/s^2): a 0.5 m step settles in 3.75 s with no overshoot (Table 2 position
#   PID: 3.9 s; Table 3: 3.8 s). tests/test_control_loops.py checks both.
DEFAULT_ATTITUDE_ASMC_GAINS = AsmcGains(lam=6.0, eta=9.0, k0=0.5, gamma=5.0, phi=0.5)
DEFAULT_POSITION_ASMC_GAINS = AsmcGains(lam=1.2, eta=2.5, k0=0.05, gamma=0.1, phi=0.3)


class AsmcAxis(AxisBase):
    """Adaptive sliding-mode control of one axis with a linear surface and a boundary layer.

        s     = eps_dot + lam eps,                         eps = x_d - x
        u     = x_ddot_d + K x_dot + lam (x_dot_d - x_dot) + eta s + k_hat sat(s / phi) + feedforward
        k_hat_dot = gamma |s|,  k_hat(0) = k0               (explicit Euler, after computing u)

    sat(y) = y for |y| <= 1, sgn(y) otherwise. For x_ddot = u - K x_dot this gives s_dot = -eta s
    - k_hat sat(s / phi). The adaptation has no leakage and no dead zone: with sensor noise |s| never stays 0,
    so k_hat grows without bound, which is what the paper observes for the ASMC in Fig. 6b. Only the output is
    clamped (+-out_limit); k_hat is not.

    Parameters
    ----------
    gains: AsmcGains (see gains.py); defaults: DEFAULT_ATTITUDE_ASMC_GAINS, DEFAULT_POSITION_ASMC_GAINS.
    derivative_cutoff_hz: cutoff of the filtered s_dot [Hz]; s_dot is telemetry only (not in the law).
    out_limit: symmetric output limit [rad/s^2 or m/s^2].
    drag: K_i of (2) [1/s].

    Attributes: eps, eps_dot, s, s_int (always 0: no integral), s_dot, k_hat, u, saturated.
    """

    __slots__ = (
        "_lam",
        "_eta",
        "_gamma",
        "_inv_phi",
        "k_hat",
    )

    def __init__(
        self, gains: AsmcGains, derivative_cutoff_hz: float, out_limit: float, drag: float = 0.0,
        derivative_order: int = 1,
    ) -> None:
        super().__init__(gains, derivative_cutoff_hz, out_limit, drag, derivative_order)

    def _load_gains(self, g: AsmcGains) -> None:
        self.gains = g
        self._lam = float(g.lam)
        self._eta = float(g.eta)
        self._gamma = float(g.gamma)
        self._inv_phi = 1.0 / float(g.phi)
        self._igain = self._i_max = 0.0  # no integral term; set_gains keeps the adapted k_hat (k0 acts at reset)

    def reset(self) -> None:
        """k_hat back to k0; forget the derivative filter."""
        super().reset()
        self.k_hat = float(self.gains.k0)

    def update_error(
        self,
        eps: float,
        eps_dot: float,
        x_dot: float,
        x_ddot_d: float,
        dt: float,
        feedforward: float = 0.0,
        x_ddot: float = math.nan,
    ) -> float:
        """Same as update() from eps = x_d - x, eps_dot = x_dot_d - x_dot, x_dot, x_ddot_d (plain floats).
        x_ddot (the measured acceleration, FtsmcAxis) is not used by this law."""
        lam = self._lam
        s = eps_dot + lam * eps
        self.s_dot = self._deriv.update(s, dt)
        y = s * self._inv_phi
        sat = 1.0 if y > 1.0 else (-1.0 if y < -1.0 else y)
        k_hat = self.k_hat
        u = x_ddot_d + self.drag * x_dot + lam * eps_dot + self._eta * s + k_hat * sat + feedforward
        if dt > 0.0:
            self.k_hat = k_hat + self._gamma * (s if s >= 0.0 else -s) * dt  # k_hat_dot = gamma |s|
        u = self._clamp(u)
        self.eps = eps
        self.eps_dot = eps_dot
        self.s = s
        self.u = u
        return u
