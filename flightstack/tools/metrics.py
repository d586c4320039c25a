"""Performance metrics of a flight, defined once: settling time, overshoot, rise time, tracking error, phase delay,
RMS. These are the quantities the paper reports (Tables 3 and 4, Figs. 5-10).

Conventions: `t` in seconds, increasing; the step (or the start of the manoeuvre) is at ``t[0]``, so the caller
slices the log from the step on. A step goes from `initial` (default ``y[0]``) to `target`; the step size is
``|target - initial|`` and must be > 0. Signals are 1-D float arrays (NumPy; these run offline, not in a loop).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike


def _arrays(t: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or t.shape != y.shape or t.size < 2:
        raise ValueError(f"t and y must be 1-D of the same length >= 2, got {t.shape} and {y.shape}")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("t must be strictly increasing")
    return t, y


def _step(y: np.ndarray, target: float, initial: float | None) -> tuple[float, float]:
    y0 = float(y[0]) if initial is None else float(initial)
    size = abs(float(target) - y0)
    if not size > 0.0:
        raise ValueError(f"step size |target - initial| = {size!r}: must be > 0")
    return y0, size


def settling_time(t: ArrayLike, y: ArrayLike, target: float, band_frac: float = 0.02,
                  initial: float | None = None) -> float:
    """Time [s] after t[0] from which y stays within +-band_frac x step size of target (2 % by default).

    The entry into the band is interpolated linearly between the last sample outside it and the next one.
    Returns 0 if y is never outside the band, inf if the last sample is outside (never settles)."""
    t, y = _arrays(t, y)
    _, size = _step(y, target, initial)
    band = band_frac * size
    err = np.abs(y - float(target))
    outside = np.flatnonzero(err > band)
    if outside.size == 0:
        return 0.0
    i = int(outside[-1])
    if i == len(y) - 1:
        return math.inf
    e0, e1 = err[i], err[i + 1]  # e0 > band >= e1
    frac = (e0 - band) / (e0 - e1) if e0 != e1 else 1.0
    return float(t[i] + frac * (t[i + 1] - t[i]) - t[0])


def overshoot_pct(t: ArrayLike, y: ArrayLike, target: float, initial: float | None = None) -> float:
    """Largest excursion beyond target, in the direction of the step, in percent of the step size (>= 0)."""
    t, y = _arrays(t, y)
    y0, size = _step(y, target, initial)
    direction = 1.0 if target > y0 else -1.0
    beyond = float(np.max((y - float(target)) * direction))
    return max(0.0, beyond) / size * 100.0


def rise_time(t: ArrayLike, y: ArrayLike, target: float, initial: float | None = None, lo: float = 0.1,
              hi: float = 0.9) -> float:
    """Time [s] from the first crossing of lo to the first crossing of hi (fractions of the step, 10-90 % by
    default), each interpolated linearly; inf if y never reaches hi."""
    if not 0.0 <= lo < hi <= 1.0:
        raise ValueError("need 0 <= lo < hi <= 1")
    t, y = _arrays(t, y)
    y0, _ = _step(y, target, initial)
    frac = (y - y0) / (float(target) - y0)  # progress of the step: 0 at initial, 1 at target
    t_lo, t_hi = _first_crossing(t, frac, lo), _first_crossing(t, frac, hi)
    return t_hi - t_lo


def _first_crossing(t: np.ndarray, f: np.ndarray, level: float) -> float:
    idx = np.flatnonzero(f >= level)
    if idx.size == 0:
        return math.inf
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    f0, f1 = f[i - 1], f[i]
    return float(t[i - 1] + (level - f0) / (f1 - f0) * (t[i] - t[i - 1]))


def mean_tracking_error(ref_xyz: ArrayLike, act_xyz: ArrayLike) -> float:
    """Mean Euclidean distance between reference and actual positions (N x 3 arrays, same instants) [m].

    Rows with a NaN in either (no mocap pose yet) are left out; raises if none remain."""
    ref = np.asarray(ref_xyz, dtype=float)
    act = np.asarray(act_xyz, dtype=float)
    if ref.shape != act.shape or ref.ndim != 2:
        raise ValueError(f"ref and act must be N x d arrays of one shape, got {ref.shape} and {act.shape}")
    d = np.sqrt(np.sum((act - ref) ** 2, axis=1))
    d = d[np.isfinite(d)]
    if d.size == 0:
        raise ValueError("no finite samples")
    return float(d.mean())


def rms(x: ArrayLike) -> float:
    """Root mean square of x (same unit as x)."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        raise ValueError("rms of an empty signal")
    return float(np.sqrt(np.mean(x * x)))


def phase_delay_rad(t: ArrayLike, ref: ArrayLike, act: ArrayLike, freq_hz: float,
                    samples_per_period: int = 256) -> float:
    """Phase lag [rad] of act behind ref at freq_hz, in [0, 2 pi), by cross-correlation.

    Both signals (sampled at the instants t, which need not be uniform) are resampled on a uniform grid of
    `samples_per_period` points per period, their means removed; for each lag tau in [0, T) of one period
    T = 1/freq_hz, the correlation coefficient of ref(t) with act(t + tau) over the overlap is computed; the
    best lag is refined by a parabola through the peak and its neighbours (circularly, as the correlation of
    periodic signals is T-periodic in tau); phase = 2 pi freq_hz tau. Needs at least two periods of data."""
    if not freq_hz > 0.0:
        raise ValueError("freq_hz must be > 0")
    t, r = _arrays(t, ref)
    _, a = _arrays(t, act)
    period = 1.0 / freq_hz
    span = t[-1] - t[0]
    if span < 2.0 * period:
        raise ValueError(f"need at least two periods ({2 * period:g} s) of data, got {span:g} s")
    h = period / samples_per_period
    grid = t[0] + h * np.arange(int(span / h) + 1)
    rg = np.interp(grid, t, r)
    ag = np.interp(grid, t, a)
    n, m = grid.size, samples_per_period
    corr = np.empty(m)
    for k in range(m):
        x = rg[: n - k]
        y = ag[k:]
        x = x - x.mean()
        y = y - y.mean()
        den = math.sqrt(float(np.dot(x, x)) * float(np.dot(y, y)))
        corr[k] = float(np.dot(x, y)) / den if den > 0.0 else 0.0
    k = int(np.argmax(corr))
    c_m, c_0, c_p = corr[(k - 1) % m], corr[k], corr[(k + 1) % m]
    curv = c_m - 2.0 * c_0 + c_p
    shift = 0.5 * (c_m - c_p) / curv if curv < 0.0 else 0.0
    tau = (k + shift) * h
    phase = (2.0 * math.pi * freq_hz * tau) % (2.0 * math.pi)
    return float(phase) if phase < 2.0 * math.pi else 0.0  # a tiny negative tau rounds to 2 pi
