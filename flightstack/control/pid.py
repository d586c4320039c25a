"""One axis of the cascaded P-PID baseline of the paper's Fig. 3, equation (24)."""

from __future__ import annotations

import math

from flightstack.control.axis import AxisBase
from flightstack.control.gains import PidGains


class PidAxis(AxisBase):
    """Cascaded P-PID of Fig. 3: outer P on the error, inner PID on the rate error.

        rate setpoint  r_d = K_P1 eps + x_dot_d,      eps = x_d - x
        rate error     e_r = r_d - x_dot = K_P1 eps + eps_dot
        u = K_P2 e_r + K_I int(e_r) dt + K_D de_r/dt + K x_dot + feedforward [+ x_ddot_d]

    Expanding e_r gives exactly (24): u = (K_P1 K_P2 + K_I) eps + (K_P1 K_D + K_P2) eps_dot + K_D eps_ddot
    + K_P1 K_I int(eps) (the integrator starts at 0, so int(e_r) = K_P1 int(eps) + eps - eps(0)).
    de_r/dt is the filtered derivative of e_r (derivative on the error, as in (24); a setpoint step therefore
    gives a derivative kick when K_D > 0). e_r is a linear sliding variable with slope K_P1; it is exposed as
    `s` so that telemetry reads the same fields for every controller kind.

    Anti-windup as in FtsmcAxis: conditional integration (the integral of e_r is held when the output is at
    the limit and e_r would push it further) plus a clamp of K_I int(e_r) to +-out_limit.

    Parameters
    ----------
    gains: PidGains of this axis.
    derivative_cutoff_hz: cutoff of the de_r/dt low-pass [Hz] (math.inf: raw backward difference).
    out_limit: symmetric output limit [rad/s^2 or m/s^2].
    drag: K_i of (2) [1/s] (term K x_dot; 0 reproduces the pure (24)).
    accel_feedforward: add x_ddot_d to the output (off by default: Fig. 3 has no feedforward).

    Attributes: eps, eps_dot, s (= e_r) [unit/s], s_int (= int e_r) [unit], s_dot (= de_r/dt), u, saturated.
    """

    __slots__ = (
        "accel_feedforward",
        "_kp1",
        "_kp2",
        "_ki",
        "_kd",
    )

    def __init__(
        self,
        gains: PidGains,
        derivative_cutoff_hz: float,
        out_limit: float,
        drag: float = 0.0,
        accel_feedforward: bool = False,
        derivative_order: int = 1,
    ) -> None:
        self.accel_feedforward = bool(accel_feedforward)
        super().__init__(gains, derivative_cutoff_hz, out_limit, drag, derivative_order)

    def _load_gains(self, g: PidGains) -> None:
        self.gains = g
        self._kp1 = float(g.kp1)
        self._kp2 = float(g.kp2)
        self._ki = float(g.ki)
        self._kd = float(g.kd)
        self._igain = self._ki
        self._i_max = self.out_limit / self._ki if self._ki > 0.0 else 0.0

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
        e_r = self._kp1 * eps + eps_dot  # inner-loop rate error, Fig. 3
        de_r = self._deriv.update(e_r, dt)
        base = self._kp2 * e_r + self._kd * de_r + self.drag * x_dot + feedforward
        if self.accel_feedforward:
            base += x_ddot_d
        u = self._integrate_and_clamp(base, self._ki, e_r, self._i_max, dt)  # (24)
        self.eps = eps
        self.eps_dot = eps_dot
        self.s = e_r
        self.s_dot = de_r
        self.u = u
        return u
