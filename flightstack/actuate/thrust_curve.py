"""Motor thrust <-> ESC pulse width: the ArduPilot thrust-expo model (MOT_THST_EXPO).

A normalised command a in [0, 1] maps linearly to the pulse width,

    pulse = pulse_min + a (pulse_max - pulse_min),

and the static thrust of one rotor is modelled as

    T = thrust_max ((1 - e) a + e a^2),            e = expo (ArduPilot MOT_THST_EXPO).

``pulse_min`` is the *minimum spinning* pulse (zero modelled thrust, motor turning); the separate
``disarmed_pulse_us`` is what the output stage sends when the motors must stop. This module never
chooses between the two: a thrust of 0 N gives ``pulse_min``; the safety layer decides when to send the
disarmed pulse. Battery-voltage compensation is not modelled here (thrust goes roughly as V²: ArduPilot divides the command by a
filtered V / MOT_BAT_VOLT_MAX; here the integral terms absorb the sag).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class ThrustCurve:
    """Invertible thrust <-> pulse map for one motor/ESC/propeller type.

    Args:
        thrust_max_n: thrust at full command a = 1 [N], > 0.
        pulse_min_us: pulse at a = 0, the minimum spinning pulse [us].
        pulse_max_us: pulse at a = 1 [us], > pulse_min_us.
        disarmed_pulse_us: pulse that stops the motor (sent while disarmed) [us], <= pulse_min_us.
        expo: thrust expo e in [0, 1] (0 = thrust linear in command, 1 = quadratic) [-].
    """

    __slots__ = (
        "thrust_max_n",
        "pulse_min_us",
        "pulse_max_us",
        "disarmed_pulse_us",
        "expo",
        "_span_us",
        "_inv_tmax",
        "_lin",
        "_lin2",
        "_four_e",
    )

    def __init__(
        self,
        thrust_max_n: float,
        pulse_min_us: float,
        pulse_max_us: float,
        disarmed_pulse_us: float,
        expo: float,
    ) -> None:
        values = {
            "thrust_max_n": thrust_max_n,
            "pulse_min_us": pulse_min_us,
            "pulse_max_us": pulse_max_us,
            "disarmed_pulse_us": disarmed_pulse_us,
            "expo": expo,
        }
        for name, v in values.items():
            if not math.isfinite(float(v)):
                raise ValueError(f"ThrustCurve: {name} must be finite, got {v!r}")
        if not thrust_max_n > 0.0:
            raise ValueError(f"ThrustCurve: thrust_max_n must be > 0 N, got {thrust_max_n!r}")
        if not 0.0 <= expo <= 1.0:
            raise ValueError(f"ThrustCurve: expo must be in [0, 1], got {expo!r}")
        if not pulse_min_us < pulse_max_us:
            raise ValueError(
                f"ThrustCurve: need pulse_min_us < pulse_max_us, got {pulse_min_us!r} >= {pulse_max_us!r}"
            )
        if not disarmed_pulse_us <= pulse_min_us:
            raise ValueError(
                "ThrustCurve: need disarmed_pulse_us <= pulse_min_us (the disarmed pulse must not spin the "
                f"motor), got {disarmed_pulse_us!r} > {pulse_min_us!r}"
            )
        self.thrust_max_n = float(thrust_max_n)
        self.pulse_min_us = float(pulse_min_us)
        self.pulse_max_us = float(pulse_max_us)
        self.disarmed_pulse_us = float(disarmed_pulse_us)
        self.expo = float(expo)
        self._span_us = self.pulse_max_us - self.pulse_min_us
        self._inv_tmax = 1.0 / self.thrust_max_n
        self._lin = 1.0 - self.expo
        self._lin2 = self._lin * self._lin
        self._four_e = 4.0 * self.expo

    def command_from_thrust(self, thrust_n: float) -> float:
        """Normalised command a in [0, 1] that gives ``thrust_n`` [N] (clamped)."""
        x = thrust_n * self._inv_tmax
        if x >= 1.0:
            return 1.0
        if not x > 0.0:  # also catches NaN: fail towards the minimum spinning pulse
            return 0.0
        # Root of e a^2 + (1 - e) a - x = 0 in the cancellation-free form 2x / ((1-e) + sqrt(...)):
        # valid for e = 0 (a = x) and e = 1 (a = sqrt(x)) alike; x > 0 keeps the denominator > 0.
        return 2.0 * x / (self._lin + math.sqrt(self._lin2 + self._four_e * x))

    def pulse_from_thrust(self, thrust_n: float) -> float:
        """Pulse width [us] for a thrust [N], clamped to [pulse_min_us, pulse_max_us].

        T <= 0 (or NaN) gives pulse_min_us, the minimum spinning pulse, never the disarmed pulse.
        """
        return self.pulse_min_us + self.command_from_thrust(thrust_n) * self._span_us

    def thrust_from_pulse(self, pulse_us: float) -> float:
        """Modelled thrust [N] for a pulse [us]: 0 below pulse_min_us, thrust_max_n above pulse_max_us."""
        a = (pulse_us - self.pulse_min_us) / self._span_us
        if not a > 0.0:
            return 0.0
        if a >= 1.0:
            return self.thrust_max_n
        return self.thrust_max_n * (self._lin * a + self.expo * a * a)

    def coefficients(self) -> tuple[float, float, float, float, float, float]:
        """(pulse_min_us, pulse span [us], 1 / thrust_max_n [1/N], 1 - e, (1 - e)^2, 4 e): what
        `pulses_from_thrusts` computes with, for a caller that runs it inline (flightstack/actuate/stage.py)."""
        return self.pulse_min_us, self._span_us, self._inv_tmax, self._lin, self._lin2, self._four_e

    def pulses_from_thrusts(self, thrusts_n: Sequence[float]) -> tuple[float, ...]:
        """Pulse widths [us] for a sequence of motor thrusts [N] (same order)."""
        # command_from_thrust inlined (one call per motor per tick saved); the same expressions, the same floats.
        pmin = self.pulse_min_us
        span = self._span_us
        inv, lin, lin2, four_e = self._inv_tmax, self._lin, self._lin2, self._four_e
        sqrt = math.sqrt
        out = []
        for t in thrusts_n:
            x = t * inv
            if x >= 1.0:
                a = 1.0
            elif not x > 0.0:
                a = 0.0
            else:
                a = 2.0 * x / (lin + sqrt(lin2 + four_e * x))
            out.append(pmin + a * span)
        return tuple(out)
