"""The actuate stage: U -> motor thrusts (allocation (3b), with its desaturation) -> pulse widths (the thrust curve)
-> the output gate.

SAFETY-CRITICAL output gate: the motors get the disarmed pulse unless the vehicle is armed. It is the last line of
`update`, and `disarmed` is what every exit path writes (flightstack/runtime/vehicle.py `shutdown`).

Pure: numbers in, a `MotorOutput` out; the runtime writes the pulses to the PCA9685 and reports the write's health
to the supervisor.
"""

from __future__ import annotations

from typing import NamedTuple

from flightstack.actuate.allocation import Allocator
from flightstack.actuate.thrust_curve import ThrustCurve


class MotorOutput(NamedTuple):
    u: tuple[float, float, float, float]  # U1..U4 the allocation achieves [m/s², rad/s²]
    thrust_n: tuple[float, ...]  # per motor
    pulses_us: tuple[float, ...]  # per motor, after the output gate
    saturated: bool  # the allocation could not meet U


class Actuator:
    __slots__ = ("allocator", "curve", "disarmed_pulses", "idle")

    def __init__(self, allocator: Allocator, curve: ThrustCurve, disarmed_pulse_us: float, gravity_mps2: float):
        self.allocator = allocator
        self.curve = curve
        n = allocator.n_motors
        self.disarmed_pulses = tuple(disarmed_pulse_us for _ in range(n))
        self.idle = MotorOutput((gravity_mps2, 0.0, 0.0, 0.0), tuple(0.0 for _ in range(n)), self.disarmed_pulses,
                                False)

    def update(self, u1: float, u2: float, u3: float, u4: float, armed: bool) -> MotorOutput:
        result = self.allocator.allocate(u1, u2, u3, u4)
        pulses = self.curve.pulses_from_thrusts(result.thrust_n)
        # SAFETY-CRITICAL output gate: motors get the disarmed pulse unless the vehicle is armed.
        if not armed:
            pulses = self.disarmed_pulses
        return _new(MotorOutput, (result.achieved, result.thrust_n, pulses, result.saturated))


_new = tuple.__new__  # the NamedTuple built without its generated __new__'s extra call (once per attitude tick)
