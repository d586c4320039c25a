"""The geofence as a box: what every setpoint source and the MAVLink checks test targets against.

Frame: world NWU (m), the local origin at home on the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from flightstack.messages import Vec3


@dataclass(frozen=True)
class Fence:
    """An axis-aligned box in the world frame (NWU, m): min_m <= p <= max_m per axis."""

    min_m: Vec3
    max_m: Vec3

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (*self.min_m, *self.max_m)) or any(
                lo > hi for lo, hi in zip(self.min_m, self.max_m)):
            raise ValueError(f"fence: finite min_m <= max_m expected, found {self.min_m}, {self.max_m}")

    @classmethod
    def from_config(cls, cfg: Any) -> Fence:
        sf = cfg.safety
        return cls(tuple(float(v) for v in sf.geofence_min_m), tuple(float(v) for v in sf.geofence_max_m))

    def contains(self, p: Vec3) -> bool:
        return all(lo <= v <= hi for v, lo, hi in zip(p, self.min_m, self.max_m))

    def outside_axes(self, p: tuple[float | None, float | None, float | None]) -> list[int]:
        """Axes (0 x, 1 y, 2 z) on which p lies outside; None components are not checked."""
        return [i for i, v in enumerate(p) if v is not None and not self.min_m[i] <= v <= self.max_m[i]]

    def clamp(self, p: Vec3) -> Vec3:
        return tuple(min(max(v, lo), hi) for v, lo, hi in zip(p, self.min_m, self.max_m))  # type: ignore[return-value]

    def describe(self, axis: int) -> str:
        return f"[{self.min_m[axis]:.2f}, {self.max_m[axis]:.2f}] m"
