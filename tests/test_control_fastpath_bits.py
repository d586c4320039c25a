"""The controllers' per-tick fast paths are the law's formulas bit for bit: the finite-time axis (4)-(6) with its
constants precomputed, a p'(eps) eps_dot formed once, the s_dot filter step (FilteredDerivative.update /
update_known) and the conditional integration with its clamps (AxisBase._integrate_and_clamp) written out, and the
attitude loop's inlined yaw wrap, against the
expressions they replaced, on random inputs (inside and outside both cubic cores, measured and differenced s_dot,
near and at the output limit). Float arithmetic is not associative: a reordering would show here as a differing bit
long before a flight digest moved."""

from __future__ import annotations

import math
import random
import struct

import pytest

from flightstack.control.filters import FilteredDerivative
from flightstack.control.ftsmc import FtsmcAxis
from flightstack.control.gains import FtsmcGains
from flightstack.rotation import wrap_pi


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


class _Reference:
    """FtsmcAxis.update_error as written before the fast path (each constant formed per call, in this order)."""

    def __init__(self, g: FtsmcGains, cutoff_hz: float, out_limit: float, drag: float, order: int) -> None:
        self.a, self.b, self.d, self.c, self.kd, self.e = g.kp1, g.alpha, g.kp2, g.ki, g.kd, g.beta
        self.band, self.rband = g.band, g.reach_band
        self.band_k = 0.5 * self.band ** (self.b - 3.0) if self.band > 0.0 else 0.0
        self.rband_k = 0.5 * self.rband ** (self.e - 3.0) if self.rband > 0.0 else 0.0
        self.lim, self.drag = out_limit, drag
        self.i_max = out_limit / self.c if self.c > 0.0 else 0.0
        self.deriv = FilteredDerivative(cutoff_hz, order)
        self.s_int = 0.0

    def reset(self) -> None:
        self.deriv.reset()
        self.s_int = 0.0

    def update_error(self, eps, eps_dot, x_dot, x_ddot_d, dt, feedforward, x_ddot):
        a, b, band = self.a, self.b, self.band
        ae = eps if eps >= 0.0 else -eps
        if ae >= band:
            r = ae ** (b - 1.0)
            pd = b * r
            p = r * ae if eps >= 0.0 else -r * ae
        else:
            k = self.band_k
            e2 = eps * eps
            bb = band * band
            p = k * ((b - 1.0) * e2 + (3.0 - b) * bb) * eps
            pd = k * (3.0 * (b - 1.0) * e2 + (3.0 - b) * bb)
        s = eps_dot + a * p
        if x_ddot == x_ddot:
            s_dot = self.deriv.update_known(s, x_ddot_d - x_ddot + a * pd * eps_dot, dt)
        else:
            s_dot = self.deriv.update(s, dt)
        e, rb = self.e, self.rband
        if (s if s >= 0.0 else -s) >= rb:
            reach = self.d * (s**e if s >= 0.0 else -((-s) ** e))
        else:
            rr = rb * rb
            reach = self.d * self.rband_k * ((e - 1.0) * s * s + (3.0 - e) * rr) * s
        base = x_ddot_d + self.drag * x_dot + a * pd * eps_dot + reach + self.kd * s_dot + feedforward
        i = self.s_int
        if self.c > 0.0 and dt > 0.0:
            u_old = base + self.c * i
            if not ((u_old >= self.lim and s > 0.0) or (u_old <= -self.lim and s < 0.0)):
                i += s * dt
                i = min(max(i, -self.i_max), self.i_max)
                self.s_int = i
        u = base + self.c * i
        saturated = u > self.lim or u < -self.lim
        return (self.lim if u > self.lim else (-self.lim if u < -self.lim else u)), s, s_dot, saturated


@pytest.mark.parametrize("seed", range(4))
def test_the_finite_time_axis_is_its_formula_bit_for_bit(seed: int) -> None:
    rng = random.Random(seed)
    g = FtsmcGains(kp1=rng.uniform(0.5, 8.0), alpha=rng.uniform(0.55, 1.6), kp2=rng.uniform(0.5, 20.0),
                   ki=rng.choice((0.0, rng.uniform(0.05, 2.0))), kd=rng.uniform(0.0, 0.5), beta=rng.uniform(0.3, 0.95),
                   band=rng.uniform(0.005, 0.2), reach_band=rng.choice((0.0, rng.uniform(0.01, 0.5))))
    cutoff, limit, drag, order = rng.choice((10.0, 30.0, math.inf)), rng.uniform(1.0, 30.0), rng.uniform(0, 0.3), \
        rng.choice((1, 2))
    fast, ref = FtsmcAxis(g, cutoff, limit, drag, order), _Reference(g, cutoff, limit, drag, order)
    if rng.random() < 0.5:
        fast.set_derivative_trim(0.1)
        ref.deriv.set_trim(0.1)
    for _ in range(3000):
        if rng.random() < 0.01:  # the filter unprimed again: its first call goes through FilteredDerivative
            fast.reset()
            ref.reset()
        scale = 10.0 ** rng.uniform(-4, 1)  # from deep inside the cores to far outside them (and the limit)
        args = (rng.gauss(0, scale), rng.gauss(0, scale), rng.gauss(0, 1), rng.gauss(0, 2),
                rng.choice((1 / 120, 0.005, 0.0, 0.0051)), rng.gauss(0, 0.5),
                rng.gauss(0, 3) if rng.random() < 0.5 else math.nan)
        u_ref, s_ref, sdot_ref, sat_ref = ref.update_error(*args)
        u = fast.update_error(*args)
        assert (_bits(u), _bits(fast.s), _bits(fast.s_dot), _bits(fast.s_int), fast.saturated) == \
            (_bits(u_ref), _bits(s_ref), _bits(sdot_ref), _bits(ref.s_int), sat_ref), args


def test_the_inlined_yaw_wrap_is_wrap_pi_bit_for_bit() -> None:
    from flightstack.control.attitude import _PI, _TWO_PI

    rng = random.Random(7)
    for _ in range(20000):
        yaw_sp, psi = rng.uniform(-10.0, 10.0), rng.uniform(-4.0, 4.0)
        assert _bits((yaw_sp - psi + _PI) % _TWO_PI - _PI) == _bits(wrap_pi(yaw_sp - psi))
