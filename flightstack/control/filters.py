"""Filtered derivative used for s_dot, the K_D term of (5), (6) and (18)."""

from __future__ import annotations

import math


class FilteredDerivative:
    """Backward difference followed by a low-pass of `order` 1 or 2 with cutoff `cutoff_hz` [Hz].

    Order 1: y_k = y_{k-1} + dt / (tau + dt) * ((x_k - x_{k-1}) / dt - y_{k-1}),  tau = 1 / (2 pi cutoff_hz)
    (the backward-Euler discretisation of tau y' + y = x'). Order 2: the same stage twice, in cascade (a critically
    damped second-order low-pass, -40 dB/decade above the cutoff, -6 dB at it): the difference of a noisy signal is
    white-ish noise rising with frequency, and the first-order stage lets its high-frequency part through at
    -20 dB/decade only. cutoff_hz = math.inf gives the raw backward difference (either order). The first call after
    construction or reset() only stores x and returns 0, so a controller that starts with a large error gets no
    derivative kick. A call with dt <= 0 returns the previous output.

    `FtsmcAxis.update_error` (ftsmc.py) runs the common call of `update` and `update_known` written out on these
    slots (a call fewer per axis and tick): a change to either method's arithmetic or state must be made there too
    (tests/test_control_fastpath_bits.py holds the two to each other bit for bit).
    """

    __slots__ = ("cutoff_hz", "order", "_tau", "_prev", "_y", "_z", "_primed", "_tau_trim", "_trimmed", "trim")

    def __init__(self, cutoff_hz: float, order: int = 1) -> None:
        if not (cutoff_hz > 0.0):
            raise ValueError(f"cutoff_hz = {cutoff_hz!r}: must be > 0 (math.inf for no filtering)")
        if order not in (1, 2):
            raise ValueError(f"order = {order!r}: expected 1 or 2")
        self.cutoff_hz = float(cutoff_hz)
        self.order = order
        self._tau = 0.0 if math.isinf(cutoff_hz) else 1.0 / (2.0 * math.pi * cutoff_hz)
        self._prev = 0.0
        self._y = 0.0
        self._z = 0.0  # the first stage's output (order 2)
        self._primed = False
        self._tau_trim = math.inf  # update_known's trim: off
        self._trimmed = False  # = self._tau_trim != math.inf, kept as a flag (read per call)
        self.trim = 0.0  # update_known: the low-passed (difference - known derivative) added to it

    def set_trim(self, trim_hz: float) -> None:
        """Let update_known() take the low frequencies from the difference: below trim_hz [Hz] (0: off) the known
        derivative is corrected by the low-passed (difference - known), so a constant offset of the known
        derivative (an accelerometer bias) is removed while above trim_hz the known derivative's lower noise is
        kept: a complementary split of the two."""
        if not (trim_hz >= 0.0 and math.isfinite(trim_hz)):
            raise ValueError(f"trim_hz = {trim_hz!r}: must be finite and >= 0")
        self._tau_trim = 1.0 / (2.0 * math.pi * trim_hz) if trim_hz > 0.0 else math.inf
        self._trimmed = self._tau_trim != math.inf

    @property
    def value(self) -> float:
        """Last output [unit of x per s]."""
        return self._y

    def update(self, x: float, dt: float) -> float:
        """Feed sample x taken dt [s] after the previous one; return the filtered dx/dt."""
        if not self._primed:
            self._prev = x
            self._primed = True
            return 0.0
        if dt <= 0.0:
            return self._y
        k = dt / (self._tau + dt)
        d = (x - self._prev) / dt
        if self.order == 2:
            z = self._z + k * (d - self._z)
            self._z = z
            d = z
        y = self._y + k * (d - self._y)
        self._prev = x
        self._y = y
        return y

    def update_known(self, x: float, dx: float, dt: float) -> float:
        """Feed sample x whose derivative dx [unit of x per s] is known (measured, not differenced): the same
        low-pass of dx, no difference taken (with set_trim, the low frequencies of dx are the difference's). x is
        stored, so a later update() differences from it without a kick."""
        if dt <= 0.0:
            self._prev = x
            self._primed = True
            return self._y
        if self._trimmed and self._primed:
            b = self.trim
            b += dt / (self._tau_trim + dt) * ((x - self._prev) / dt - dx - b)
            self.trim = b
            dx += b
        self._prev = x
        self._primed = True
        k = dt / (self._tau + dt)
        if self.order == 2:
            z = self._z + k * (dx - self._z)
            self._z = z
            dx = z
        y = self._y + k * (dx - self._y)
        self._y = y
        return y

    def reset(self) -> None:
        self.trim = 0.0
        self._prev = 0.0
        self._y = 0.0
        self._z = 0.0
        self._primed = False
