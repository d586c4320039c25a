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
    """

    __slots__ = ("cutoff_hz", "order", "_tau", "_prev", "_y", "_z", "_primed")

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

    def reset(self) -> None:
        self._prev = 0.0
        self._y = 0.0
        self._z = 0.0
        self._primed = False
