"""The actuate stage: U -> motor thrusts (allocation (3b), with its desaturation) -> pulse widths (the thrust curve)
-> the output gate.

SAFETY-CRITICAL output gate: the motors get the disarmed pulse unless the vehicle is armed. It is in both of
`update`'s returns (the one-pass common tick's and the general path's), each the last step before the `MotorOutput`
is handed back (tests/test_actuate.py checks it disarmed on every input class), and the disarmed pulse is what
every exit path writes (flightstack/runtime/vehicle.py `shutdown`).

Pure: numbers in, a `MotorOutput` out; the runtime writes the pulses to the PCA9685 and reports the write's health
to the supervisor.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flightstack.actuate.allocation import Allocator
from flightstack.actuate.thrust_curve import ThrustCurve


class MotorOutput(NamedTuple):
    u: tuple[float, float, float, float]  # U1..U4 the allocation achieves [m/s², rad/s²]
    thrust_n: tuple[float, ...]  # per motor
    pulses_us: tuple[float, ...]  # per motor, after the output gate
    saturated: bool  # the allocation could not meet U


class Actuator:
    """allocation -> thrust curve -> output gate, once per attitude tick (`update`).

    The common tick (U within the input limits, roll/pitch/yaw fitting the motors together: `Allocator.allocate`'s
    fast path, a symmetric vehicle's uniform collective range) runs as one function: the allocation's (3b), its
    collective clamp, Lambda F of (3a) and the thrust curve in one pass over the motors, with the constants the
    allocator and the curve fixed at construction (`Allocator.fast_tables`, `ThrustCurve.coefficients`). The same
    expressions in the same order as `allocate` + `pulses_from_thrusts`, so the same floats (tests/test_actuate.py
    holds the two to it); anything else (saturation, clipped inputs, an unequal collective range) goes through
    `allocate` itself. One call and no intermediate result record per tick instead of five calls and an
    `AllocationResult`: ~9 -> ~5 µs here, a Pi ten times that."""

    __slots__ = ("allocator", "curve", "disarmed_pulses", "idle", "_alloc", "_curve")

    def __init__(self, allocator: Allocator, curve: ThrustCurve, disarmed_pulse_us: float, gravity_mps2: float):
        self.allocator = allocator
        self.curve = curve
        n = allocator.n_motors
        self.disarmed_pulses = tuple(disarmed_pulse_us for _ in range(n))
        self.idle = MotorOutput((gravity_mps2, 0.0, 0.0, 0.0), tuple(0.0 for _ in range(n)), self.disarmed_pulses,
                                False)
        self._alloc = allocator.fast_tables()
        self._curve = curve.coefficients()

    def update(self, u1: float, u2: float, u3: float, u4: float, armed: bool) -> MotorOutput:
        """U1 [m/s^2], U2..U4 [rad/s^2] -> the achieved U, motor thrusts [N], pulses [µs] (gated), saturation."""
        (l1, l2, l3, l4), cols, mu, rows, fmax, inv_mass = self._alloc
        if mu is not None and -l1 <= u1 <= l1 and -l2 <= u2 <= l2 and -l3 <= u3 <= l3 and -l4 <= u4 <= l4:
            w = []  # (3b) without U1, in collective units (allocation.py `allocate`)
            for c2, c3, c4 in cols:
                w.append(u2 * c2 + u3 * c3 + u4 * c4)
            lo = -min(w)
            hi = mu - max(w)
            if lo <= hi:  # roll, pitch and yaw fit together; only the collective may need to move
                t = lo if u1 < lo else (hi if u1 > hi else u1)
                pmin, span, inv, lin, lin2, four_e = self._curve
                f = []
                pulses = []
                s1 = s2 = s3 = s4 = 0.0
                for (ai, r2, r3, r4), wi in zip(rows, w):  # allocation.py `_finish`, then the thrust curve
                    fi = ai * (t + wi)
                    fi = (fmax if fi > fmax else fi) if fi > 0.0 else 0.0
                    f.append(fi)
                    s1 += fi
                    s2 += r2 * fi
                    s3 += r3 * fi
                    s4 += r4 * fi
                    x = fi * inv
                    if x >= 1.0:
                        a = 1.0
                    elif not x > 0.0:
                        a = 0.0
                    else:
                        a = 2.0 * x / (lin + _sqrt(lin2 + four_e * x))
                    pulses.append(pmin + a * span)
                # SAFETY-CRITICAL output gate: motors get the disarmed pulse unless the vehicle is armed.
                return _new(MotorOutput, ((s1 * inv_mass, s2, s3, s4), tuple(f),
                                          tuple(pulses) if armed else self.disarmed_pulses, t != u1))
        result = self.allocator.allocate(u1, u2, u3, u4)
        pulses = self.curve.pulses_from_thrusts(result.thrust_n)
        # SAFETY-CRITICAL output gate: motors get the disarmed pulse unless the vehicle is armed.
        if not armed:
            pulses = self.disarmed_pulses
        return _new(MotorOutput, (result.achieved, result.thrust_n, pulses, result.saturated))


class QuadActuator(Actuator):
    """`Actuator` for four motors with a uniform collective range (the quad): its common tick's two loops over the
    motors written out motor by motor, the same expressions in the same order (the sums of Lambda F from 0.0, left
    to right; `min` / `max` of the same four values), so the same floats (tests/test_actuate.py holds it to
    `allocate` + `pulses_from_thrusts` and to `Actuator`). No lists, no per-motor loop: ~600 -> ~250 bytecodes a
    tick. Anything but the common tick goes through `Actuator.update` (the general path). `make_actuator` picks it."""

    __slots__ = ("_quad",)

    def __init__(self, allocator: Allocator, curve: ThrustCurve, disarmed_pulse_us: float, gravity_mps2: float):
        super().__init__(allocator, curve, disarmed_pulse_us, gravity_mps2)
        lims, cols, mu, rows, fmax, inv_mass = self._alloc
        if len(cols) != 4 or mu is None:
            raise ValueError("QuadActuator: needs four motors with a uniform collective range (use make_actuator)")
        self._quad = (lims, cols, rows, mu, fmax, inv_mass, self._curve)

    def update(self, u1: float, u2: float, u3: float, u4: float, armed: bool) -> MotorOutput:
        """`Actuator.update` (the same results): U1 [m/s^2], U2..U4 [rad/s^2] -> MotorOutput (gated)."""
        (l1, l2, l3, l4), cols, rows, mu, fmax, inv_mass, curve = self._quad
        if -l1 <= u1 <= l1 and -l2 <= u2 <= l2 and -l3 <= u3 <= l3 and -l4 <= u4 <= l4:
            (c02, c03, c04), (c12, c13, c14), (c22, c23, c24), (c32, c33, c34) = cols
            w0 = u2 * c02 + u3 * c03 + u4 * c04  # (3b) without U1, in collective units
            w1 = u2 * c12 + u3 * c13 + u4 * c14
            w2 = u2 * c22 + u3 * c23 + u4 * c24
            w3 = u2 * c32 + u3 * c33 + u4 * c34
            lo = -min(w0, w1, w2, w3)
            hi = mu - max(w0, w1, w2, w3)
            if lo <= hi:  # roll, pitch and yaw fit together; only the collective may need to move
                t = lo if u1 < lo else (hi if u1 > hi else u1)
                (a0, r02, r03, r04), (a1, r12, r13, r14), (a2, r22, r23, r24), (a3, r32, r33, r34) = rows
                f0 = a0 * (t + w0)  # allocation.py `_finish`: F clamped to [0, thrust_max_n]
                f0 = (fmax if f0 > fmax else f0) if f0 > 0.0 else 0.0
                f1 = a1 * (t + w1)
                f1 = (fmax if f1 > fmax else f1) if f1 > 0.0 else 0.0
                f2 = a2 * (t + w2)
                f2 = (fmax if f2 > fmax else f2) if f2 > 0.0 else 0.0
                f3 = a3 * (t + w3)
                f3 = (fmax if f3 > fmax else f3) if f3 > 0.0 else 0.0
                u = ((0.0 + f0 + f1 + f2 + f3) * inv_mass, 0.0 + r02 * f0 + r12 * f1 + r22 * f2 + r32 * f3,
                     0.0 + r03 * f0 + r13 * f1 + r23 * f2 + r33 * f3, 0.0 + r04 * f0 + r14 * f1 + r24 * f2 + r34 * f3)
                if not armed:  # SAFETY-CRITICAL output gate: motors get the disarmed pulse unless armed.
                    return _new(MotorOutput, (u, (f0, f1, f2, f3), self.disarmed_pulses, t != u1))
                # the thrust curve (`ThrustCurve.pulses_from_thrusts`): a = 2x / ((1-e) + sqrt((1-e)^2 + 4ex)),
                # x = F / thrust_max in (0, 1); 1 at or above it, 0 at or below 0
                pmin, span, inv, lin, lin2, four_e = curve
                x0, x1, x2, x3 = f0 * inv, f1 * inv, f2 * inv, f3 * inv
                pulses = (pmin + (1.0 if x0 >= 1.0 else (2.0 * x0 / (lin + _sqrt(lin2 + four_e * x0)) if x0 > 0.0
                                                          else 0.0)) * span,
                          pmin + (1.0 if x1 >= 1.0 else (2.0 * x1 / (lin + _sqrt(lin2 + four_e * x1)) if x1 > 0.0
                                                          else 0.0)) * span,
                          pmin + (1.0 if x2 >= 1.0 else (2.0 * x2 / (lin + _sqrt(lin2 + four_e * x2)) if x2 > 0.0
                                                          else 0.0)) * span,
                          pmin + (1.0 if x3 >= 1.0 else (2.0 * x3 / (lin + _sqrt(lin2 + four_e * x3)) if x3 > 0.0
                                                          else 0.0)) * span)
                return _new(MotorOutput, (u, (f0, f1, f2, f3), pulses, t != u1))
        return Actuator.update(self, u1, u2, u3, u4, armed)


def make_actuator(allocator: Allocator, curve: ThrustCurve, disarmed_pulse_us: float,
                  gravity_mps2: float) -> Actuator:
    """The actuate stage for this allocator: `QuadActuator` for a quad with a uniform collective range, else
    `Actuator` (the same results either way)."""
    if allocator.n_motors == 4 and allocator.fast_tables()[2] is not None:
        return QuadActuator(allocator, curve, disarmed_pulse_us, gravity_mps2)
    return Actuator(allocator, curve, disarmed_pulse_us, gravity_mps2)


_new = tuple.__new__  # the NamedTuple built without its generated __new__'s extra call (once per attitude tick)
_sqrt = math.sqrt
