"""The position tick's setpoint shaping, derived once per phase start (flightstack/setpoints/missions.py
ShapedMove), gives the same floats as the per-call `trapezoid` and `trapezoid_jerk_snap` it replaces in the
phases: the reference flights (tests/test_flight_digests.py) depend on it bit for bit."""

from __future__ import annotations

import math
import random
import struct

import pytest

from flightstack.setpoints.missions import (MIN_RAMP_S, SHAPE_ACCEL_MPS2, ShapedMove, trapezoid,
                                            trapezoid_duration, trapezoid_jerk_snap)


def _bits(values: tuple[float, ...]) -> bytes:
    """The exact bit patterns (so -0.0 differs from 0.0 and a NaN is compared by its bits)."""
    return struct.pack(f"<{len(values)}d", *values)


@pytest.mark.parametrize("seed", range(4))
def test_shaped_move_is_trapezoid_and_its_jerk_snap_bit_for_bit(seed: int) -> None:
    """GIVEN random moves (triangles, trapezoids, moves slowed to MIN_RAMP_S, an endless one, none at all) THEN
    ShapedMove.at(t) equals trapezoid(...) + trapezoid_jerk_snap(...) bit for bit at random times and at the
    phase boundaries (ramp end, cruise end, the end itself), before the start included."""
    rng = random.Random(seed)
    moves = [(0.0, 0.4, 0.5), (math.inf, 0.4, 0.5), (-1.0, 0.4, 0.5), (math.nan, 0.4, 0.5), (1e-3, 0.4, 0.5),
             (2.0 * math.pi * 2.0, 2.0 * math.pi * 0.33, SHAPE_ACCEL_MPS2 / 0.5)]
    moves += [(rng.uniform(0.0, 3.0) ** 3, rng.uniform(0.05, 3.0), rng.uniform(0.1, 4.0)) for _ in range(60)]
    checked = 0
    for distance, speed, accel in moves:
        move = ShapedMove(distance, speed, accel)
        end = trapezoid_duration(distance, speed, accel)
        end = end if math.isfinite(end) else 30.0
        times = [rng.uniform(-0.5, end + 1.0) for _ in range(50)]
        times += [0.0, move.t_acc, move.t_cruise_end, end, end - 1e-12, MIN_RAMP_S]
        for t in times:
            want = trapezoid(distance, speed, accel, t) + trapezoid_jerk_snap(distance, speed, accel, t)
            assert _bits(move.at(t)) == _bits(want), (distance, speed, accel, t)
            checked += 1
    assert checked > 3000


def test_shaped_move_is_at_rest_before_the_start_and_after_the_end() -> None:
    """GIVEN a 1 m move at 0.4 m/s THEN it is at rest at 0 before it starts and at 1 m after it ends (the shape's
    end points, which a wrong constant in the ramp would move)."""
    move = ShapedMove(1.0, 0.4, 0.5)
    assert move.at(-1.0) == (0.0, 0.0, 0.0, 0.0, 0.0)
    end = trapezoid_duration(1.0, 0.4, 0.5)
    assert move.at(end + 0.1) == (1.0, 0.0, 0.0, 0.0, 0.0)
    s, v, a, _, _ = move.at(0.5 * end)
    assert 0.4 < s < 0.6 and v == pytest.approx(0.4) and a == 0.0
