"""The pose-delay estimator's lag cost (flightstack/estimate/latency.py `_lag_cost`) interpolates the gyro integral
once per pose instead of twice per increment: the same floats as the two-interpolation form it replaced, which the
reference flights (tests/test_flight_digests.py) were made with."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.estimate.latency import PoseLatencyEstimator, _lag_cost


def _two_interpolation_cost(t0, t1, d, tg, gyro, lag) -> float:
    """J(L) as the estimator computed it before: np.interp at t1 - L and at t0 - L, per axis."""
    total = 0.0
    for axis in range(3):
        g = gyro[:, axis]
        inc = np.interp(t1 - lag, tg, g) - np.interp(t0 - lag, tg, g)
        r = d[:, axis] - (inc - inc.mean())
        total += float(r @ r)
    return total


@pytest.mark.parametrize("seed", range(5))
def test_lag_cost_equals_the_two_interpolation_form_bit_for_bit(seed: int) -> None:
    """GIVEN random gyro histories (uneven sample times, queries at and between samples and at the ends) and pose
    increments m poses apart THEN _lag_cost equals the two-interpolation cost exactly, for every lag of the grid."""
    rng = np.random.default_rng(seed)
    n_g = int(rng.integers(200, 1500))
    tg = np.cumsum(rng.uniform(0.001, 0.004, n_g))
    gyro = np.cumsum(rng.normal(size=(n_g, 3)), axis=0) * 1e-3
    n_a = int(rng.integers(40, 400))
    a = np.sort(rng.uniform(tg[0] + 0.16, tg[-1], n_a))
    a[:3] = tg[40:43] + 0.05  # queries that land exactly on gyro samples for the 50 ms lag (numpy's x == xp case)
    a.sort()
    a[-1] = tg[-1]  # and one at the history's end
    m = int(rng.integers(1, 10))
    ok = rng.random(n_a - m) < 0.9
    i0 = np.flatnonzero(ok)
    i1 = i0 + m
    d = rng.normal(size=(len(i0), 3))
    d_axes, g_axes = tuple(d.T.copy()), tuple(gyro.T.copy())
    for lag in np.arange(0.0, 0.15 + 0.001, 0.002):
        want = _two_interpolation_cost(a[:-m][ok], a[m:][ok], d, tg, gyro, lag)
        got = _lag_cost(a - lag, i0, i1, d_axes, tg, g_axes)
        assert got.hex() == want.hex(), (seed, lag)


def test_the_estimator_still_finds_a_known_delay() -> None:
    """GIVEN poses that lag a rocking gyro by 30 ms THEN an evaluation finds 30 ms within a grid step (the cost
    the faster form computes still has its minimum at the delay)."""
    est = PoseLatencyEstimator(lags_per_update=200)
    delay, w, amp = 0.030, 2.0 * math.pi * 1.5, 0.4  # roll rate amp sin(w t) [rad/s]
    for k in range(int(4.0 / 0.0025)):
        t = k * 0.0025
        est.add_gyro(t, (amp * math.sin(w * t), 0.0, 0.0))
        if k % 3 == 0:  # poses at ~133 Hz, arriving `delay` after the attitude they show
            roll = -amp / w * math.cos(w * (t - delay)) + amp / w
            est.add_pose(t, (math.cos(roll / 2.0), math.sin(roll / 2.0), 0.0, 0.0))
    assert est.update(4.0)
    assert est.last_raw_s == pytest.approx(delay, abs=0.002)


def test_add_reduce_over_n_is_numpys_mean_bit_for_bit() -> None:
    """GIVEN 1-D float64 arrays of every length regime (sequential below 8 elements, pairwise above, several
    pairwise blocks) and scales THEN np.add.reduce(x) / n, which _lag_cost uses for the increments' mean, is
    x.mean() exactly."""
    rng = np.random.default_rng(3)
    for n in [*range(1, 40), 127, 128, 129, 355, 1000, 8191, 8192, 8193, 20000]:
        for _ in range(20):
            x = rng.normal(size=n) * 10.0 ** rng.uniform(-6, 6) + rng.normal()
            assert float(np.add.reduce(x) / n).hex() == float(x.mean()).hex(), n


def test_add_gyro_skips_exactly_the_non_finite_samples() -> None:
    """add_gyro tests a sample's finiteness once (its sum) and each value only when that fails: NaN and infinite
    rates or times are skipped as before, finite ones whose sum overflows are not. The gyro integral it keeps is the
    trapezoid of the accepted samples, written into its ring in place."""
    est = PoseLatencyEstimator()
    samples = [(1.000, (0.1, 0.2, 0.3)), (1.005, (math.nan, 0.0, 0.0)), (1.010, (0.0, math.inf, 0.0)),
               (math.inf, (0.0, 0.0, 0.0)), (1.015, (1e308, 1e308, 0.0)), (1.020, (0.1, 0.2, 0.3))]
    for t, g in samples:
        est.add_gyro(t, g)
    rows = est._gyro.rows()
    assert rows[:, 0].tolist() == [1.000, 1.015, 1.020]  # the NaN, inf and inf-time samples skipped
    dt1, dt2 = 1.015 - 1.000, 1.020 - 1.015
    x1 = 0.5 * (0.1 + 1e308) * dt1
    assert rows[1, 1:].tolist() == [x1, 0.5 * (0.2 + 1e308) * dt1, 0.5 * (0.3 + 0.0) * dt1]
    assert rows[2, 1] == x1 + 0.5 * (1e308 + 0.1) * dt2
