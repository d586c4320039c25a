"""What the three axis controllers (ftsmc.py, pid.py, asmc.py) share: limits, the filtered derivative, the state
that telemetry and the failsafes read, `reset()`, the message-based `update()` and the bumpless integral rescale."""

from __future__ import annotations

import math
from typing import Any

from flightstack.control.filters import FilteredDerivative
from flightstack.messages import AxisSetpoint, AxisState


class AxisBase:
    """Common state: eps, eps_dot, s, s_int, s_dot, u, saturated (units of the axis; see each subclass)."""

    __slots__ = ("gains", "out_limit", "drag", "_deriv", "_igain", "_i_max", "eps", "eps_dot", "s", "s_int", "s_dot",
                 "u", "saturated")

    def __init__(self, gains: Any, derivative_cutoff_hz: float, out_limit: float, drag: float,
                 derivative_order: int = 1) -> None:
        if not (out_limit > 0.0):
            raise ValueError(f"out_limit = {out_limit!r}: must be > 0")
        self.out_limit = float(out_limit)
        self.drag = float(drag)
        self._deriv = FilteredDerivative(derivative_cutoff_hz, derivative_order)
        self.s_int = 0.0
        self._load_gains(gains)
        self.reset()

    def _load_gains(self, gains: Any) -> None:
        """Store the gains; set `_igain` (the integral's gain, 0 if none) and `_i_max` (its clamp)."""
        raise NotImplementedError

    def set_gains(self, gains: Any) -> None:
        """Swap gains in flight, bumpless in the integral term: gain * int stays continuous."""
        old = self._igain
        self._load_gains(gains)
        self._rescale_integral(old, self._igain, self._i_max)

    def set_derivative_trim(self, trim_hz: float) -> None:
        """A measured s_dot (update_error's x_ddot) keeps its content below trim_hz [Hz] from the difference
        (FilteredDerivative.set_trim)."""
        self._deriv.set_trim(trim_hz)

    def reset(self) -> None:
        """Forget the integral and the derivative filter (e.g. on arming)."""
        self._deriv.reset()
        self.eps = 0.0
        self.eps_dot = 0.0
        self.s = 0.0
        self.s_int = 0.0
        self.s_dot = 0.0
        self.u = 0.0
        self.saturated = False

    def update(self, meas: AxisState, sp: AxisSetpoint, dt: float, feedforward: float = 0.0) -> float:
        """Control output for measured state `meas` and setpoint `sp`, dt [s] after the previous call."""
        return self.update_error(sp.x - meas.x, sp.x_dot - meas.x_dot, meas.x_dot, sp.x_ddot, dt, feedforward)

    def update_error(self, eps: float, eps_dot: float, x_dot: float, x_ddot_d: float, dt: float,
                     feedforward: float = 0.0, x_ddot: float = math.nan) -> float:
        raise NotImplementedError

    def _integrate_and_clamp(self, base: float, gain: float, integrand: float, i_max: float, dt: float) -> float:
        """u = base + gain * int(integrand), clamped to +-out_limit; sets s_int and saturated.

        Anti-windup: conditional integration (the integral is held while the output is clamped and the integrand
        would push it further) plus a clamp of the integral itself to +-i_max (gain * i_max = out_limit).
        FtsmcAxis.update_error writes this out (the same expressions; tests/test_control_fastpath_bits.py)."""
        i = self.s_int
        lim = self.out_limit
        if gain > 0.0 and dt > 0.0:
            u_old = base + gain * i
            if not ((u_old >= lim and integrand > 0.0) or (u_old <= -lim and integrand < 0.0)):
                i += integrand * dt
                if i > i_max:
                    i = i_max
                elif i < -i_max:
                    i = -i_max
                self.s_int = i
        u = base + gain * i
        # `_clamp` written out: this runs once per axis and tick (a call is a tenth of the whole)
        if u > lim:
            self.saturated = True
            return lim
        if u < -lim:
            self.saturated = True
            return -lim
        self.saturated = False
        return u

    def _clamp(self, u: float) -> float:
        lim = self.out_limit
        if u > lim:
            self.saturated = True
            return lim
        if u < -lim:
            self.saturated = True
            return -lim
        self.saturated = False
        return u

    def _rescale_integral(self, gain_old: float, gain_new: float, i_max: float) -> None:
        """Keep gain * s_int continuous across a gain change (bumpless), within the integral clamp."""
        if gain_new > 0.0:
            i = gain_old * self.s_int / gain_new
            self.s_int = i_max if i > i_max else (-i_max if i < -i_max else i)
        else:
            self.s_int = 0.0
