"""The HOLD's brake stops inside the fence: a setpoint moving towards a wall closer than its stop distance is
brought to rest at the wall (a higher deceleration, on the same straight line), at the wall already at once."""

from __future__ import annotations

import pytest

from flightstack.messages import PositionSetpoint
from flightstack.setpoints.fence import Fence
from flightstack.setpoints.offboard_follow import Brake

BOX = Fence((-4.0, -4.0, -1.0), (4.0, 4.0, 3.0))


def _path(brake: Brake, last: PositionSetpoint, n: int = 200) -> list[PositionSetpoint]:
    brake.start(0.0, None, last)
    return [brake.setpoint(k * brake.duration / n if brake.duration > 0 else 0.0, None) for k in range(n + 1)]


@pytest.mark.parametrize("y0, vy", [(-3.9, -1.0), (-3.999, -0.5), (-4.0, -2.0), (3.5, 2.0)])
def test_a_brake_towards_a_near_wall_stops_inside(y0: float, vy: float) -> None:
    last = PositionSetpoint((1.0, y0, 1.5), (-0.3, vy, 0.0))
    path = _path(Brake(1.0, BOX), last)
    assert all(BOX.contains(sp.position_m) for sp in path), [sp.position_m for sp in path if not BOX.contains(sp.position_m)]
    assert path[0].position_m == last.position_m  # no jump where it takes over
    end = path[-1]
    assert end.velocity_mps == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_a_brake_with_room_is_the_plain_constant_deceleration() -> None:
    last = PositionSetpoint((0.0, 0.0, 1.5), (1.0, 0.0, 0.0))
    boxed, free = Brake(1.0, BOX), Brake(1.0)
    _path(boxed, last), _path(free, last)
    assert boxed.duration == free.duration == pytest.approx(1.0)
    assert boxed.stop_m == free.stop_m == pytest.approx((0.5, 0.0, 1.5))
