"""The SITL recorder's exact running sum: its mean is the correctly rounded one (math.fsum) for any floats."""

from __future__ import annotations

import math
import random

from sim.recorder import ExactSum


def _mean_of(values: list[float]) -> float:
    s = ExactSum()
    for v in values:
        s.add(v)
    return s.mean()


def test_exact_sum_equals_fsum_over_values_where_a_naive_sum_rounds():
    rng = random.Random(7)
    cases = [
        [1e16, 1.0, -1e16, 1.0],  # the naive sum loses both ones
        [5e-324, 5e-324, 1.0, -1.0],  # subnormals
        [1e308, -1e308, 3.0],
        [rng.uniform(-1, 1) * 10.0 ** rng.randint(-300, 300) for _ in range(2000)],
        [rng.random() * 0.3 for _ in range(5000)],  # squared estimator errors (deg²)
    ]
    for values in cases:
        assert _mean_of(values) == math.fsum(values) / len(values)
    assert sum(cases[0]) / 4 != math.fsum(cases[0]) / 4  # the cases do tell an exact sum from a naive one


def test_exact_sum_of_non_finite_values_is_what_float_addition_gives():
    assert _mean_of([1.0, math.inf, 2.0]) == math.inf
    assert math.isnan(_mean_of([math.inf, -math.inf]))
    assert math.isnan(_mean_of([1.0, math.nan]))
    assert math.isnan(ExactSum().mean())  # no value: no mean
