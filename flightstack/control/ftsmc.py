"""One axis of the finite-time sliding-mode controller: position virtual control (6) or attitude control (18).

Plant of one axis (2): x_ddot = u - K x_dot + (disturbance). Error eps = x_d - x (section III-A).
"""

from __future__ import annotations

import math

from flightstack.control.axis import AxisBase
from flightstack.control.gains import FtsmcGains


class FtsmcAxis(AxisBase):
    """Finite-time sliding-mode control of one axis (4), (4a), (4b), (5), (6)/(18).

        s = eps_dot + a p(eps)                                                           (4)
        u = x_ddot_d + K x_dot + a p'(eps) (x_dot_d - x_dot)
            + d |s|^e sgn(s) + c int(s) dt + K_D s_dot + feedforward                     (6)/(18)

    with the renaming (25) a = kp1, b = alpha, d = kp2, c = ki, K_D = kd, e = beta, B = band. s_dot is the
    filtered derivative of s (filters.FilteredDerivative), or, given the measured acceleration, the derivative of (4)
    written out with it (`update_error`'s x_ddot). The attitude loop passes -zeta of (3d) as
    `feedforward` (18). The output is clamped to +-out_limit.

    Anti-windup, "conditional integration (clamping)": the integral of s is not advanced on a tick where the
    output, evaluated with the old integral, is already at the limit and s has the sign that would drive it
    further into the limit; in addition c int(s) is clamped to +-out_limit.

    Parameters
    ----------
    gains: FtsmcGains of this axis (units of the axis: rad or m).
    derivative_cutoff_hz: cutoff of the s_dot low-pass [Hz] (math.inf: raw backward difference).
    derivative_order: 1 or 2, the order of that low-pass (filters.FilteredDerivative).
    out_limit: symmetric output limit [rad/s^2 for attitude (U2..U4), m/s^2 for position (u_x, u_y, u_z)].
    drag: K_i of (2) [1/s]; the term K x_dot of (6) cancels the modelled drag.

    Attributes updated by each call (telemetry, logs, the sliding-variable health failsafe):
    eps [unit], eps_dot [unit/s], s [unit/s], s_int [unit], s_dot [unit/s^2], u [unit/s^2, clamped],
    saturated (bool: the output was clamped on the last tick).
    """

    __slots__ = (
        "_a",
        "_b",
        "_d",
        "_c",
        "_kd",
        "_e",
        "_band",
        "_band_k",
        "_rband",
        "_rband_k",
        "_k",
    )

    def __init__(
        self, gains: FtsmcGains, derivative_cutoff_hz: float, out_limit: float, drag: float = 0.0,
        derivative_order: int = 1,
    ) -> None:
        super().__init__(gains, derivative_cutoff_hz, out_limit, drag, derivative_order)

    def _load_gains(self, g: FtsmcGains) -> None:
        self.gains = g
        self._a = float(g.kp1)
        self._b = float(g.alpha)
        self._d = float(g.kp2)
        self._c = float(g.ki)
        self._kd = float(g.kd)
        self._e = float(g.beta)
        self._band = float(g.band)
        # B^(b-3)/2 of (4a)/(4b), computed once.
        self._band_k = 0.5 * self._band ** (self._b - 3.0) if self._band > 0.0 else 0.0
        self._rband = float(g.reach_band)
        self._rband_k = 0.5 * self._rband ** (self._e - 3.0) if self._rband > 0.0 else 0.0
        self._igain = self._c
        self._i_max = self.out_limit / self._c if self._c > 0.0 else 0.0
        # The per-tick constants in one tuple, read with one attribute load and one unpack (update_error runs six
        # times per position + attitude tick pair). Each is the same float update_error once formed per call:
        # (b - 1), 3 (b - 1), (3 - b) B^2 of (4a)/(4b); (e - 1), (3 - e) B_r^2 and d B_r^(e-3)/2 of the reaching
        # core (`d * k * (...)` is `(d * k) * (...)`, so the product taken here is the one taken there).
        b, e, band, rb = self._b, self._e, self._band, self._rband
        self._k = (self._a, b, band, self._band_k, b - 1.0, 3.0 * (b - 1.0), (3.0 - b) * (band * band), e, rb,
                   e - 1.0, (3.0 - e) * (rb * rb), self._d, self._d * self._rband_k, self._kd, self._c)

    def update_error(self, eps: float, eps_dot: float, x_dot: float, x_ddot_d: float, dt: float,
                     feedforward: float = 0.0, x_ddot: float = math.nan) -> float:
        """Same as update() from eps = x_d - x, eps_dot = x_dot_d - x_dot, x_dot and x_ddot_d (plain floats).

        x_ddot: the measured acceleration of the axis [unit/s^2] (the position loop's accelerometer-derived world
        acceleration), or NaN. Given, s_dot is taken from it, s_dot = x_ddot_d - x_ddot + a p'(eps) eps_dot (the
        derivative of (4), the disturbance included since the accelerometer feels it), low-passed by the same
        filter; NaN: s_dot is the filtered difference of s. The fast path of both loops (no message objects).
        """
        a, b, band, band_k, bm1, bm1x3, c_band, e, rb, em1, c_rband, d, d_rk, kd, c = self._k
        ae = eps if eps >= 0.0 else -eps
        if ae >= band:
            r = ae ** bm1
            pd = b * r  # (4b)
            p = r * ae if eps >= 0.0 else -r * ae  # (4a)
        else:
            e2 = eps * eps
            p = band_k * (bm1 * e2 + c_band) * eps  # (4a)
            pd = band_k * (bm1x3 * e2 + c_band)  # (4b)
        s = eps_dot + a * p  # (4)
        apd = a * pd * eps_dot  # a p'(eps) eps_dot, in s_dot (measured) and in (6)/(18)
        # s_dot: FilteredDerivative.update_known(s, x_ddot_d - x_ddot + apd, dt) (measured) or .update(s, dt) written
        # out for their common call (dt > 0; primed or measured), the same expressions in the same order; else the call
        f = self._deriv
        measured = x_ddot == x_ddot  # not NaN
        if dt > 0.0 and (measured or f._primed):
            if measured:  # update_known: the derivative of (4) from the measured acceleration
                dd = x_ddot_d - x_ddot + apd
                if f._trimmed and f._primed:  # its low frequencies from the difference (set_trim)
                    tb = f.trim
                    tb += dt / (f._tau_trim + dt) * ((s - f._prev) / dt - dd - tb)
                    f.trim = tb
                    dd += tb
                f._primed = True
            else:  # update: the backward difference
                dd = (s - f._prev) / dt
            k = dt / (f._tau + dt)
            if f.order == 2:  # the cascade's first stage
                z = f._z
                f._z = dd = z + k * (dd - z)
            y = f._y
            f._y = s_dot = y + k * (dd - y)
            f._prev = s
        else:
            s_dot = f.update_known(s, x_ddot_d - x_ddot + apd, dt) if measured else f.update(s, dt)
        if (s if s >= 0.0 else -s) >= rb:
            reach = d * (s**e if s >= 0.0 else -((-s) ** e))  # d |s|^e sgn(s)  (5)
        else:  # the cubic core of (4a) applied to s: a finite slope at s = 0 (FtsmcGains.reach_band)
            reach = d_rk * (em1 * s * s + c_rband) * s
        # (6)/(18) without the integral term
        base = x_ddot_d + self.drag * x_dot + apd + reach + kd * s_dot + feedforward
        # + c int(s): AxisBase._integrate_and_clamp(base, c, s, self._i_max, dt) written out, the same expressions
        i = self.s_int
        lim = self.out_limit
        if c > 0.0 and dt > 0.0:
            u_old = base + c * i
            if not ((u_old >= lim and s > 0.0) or (u_old <= -lim and s < 0.0)):  # conditional integration
                i += s * dt
                i_max = self._i_max
                self.s_int = i = i_max if i > i_max else (-i_max if i < -i_max else i)
        u = base + c * i
        self.saturated = sat = u > lim or u < -lim
        if sat:
            u = lim if u > lim else -lim
        self.eps = eps
        self.eps_dot = eps_dot
        self.s = s
        self.s_dot = s_dot
        self.u = u
        return u
