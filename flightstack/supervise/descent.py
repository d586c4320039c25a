"""The blind descent: down without a position, on the IMU alone (pure logic: numbers in, a setpoint out).

When mocap is lost or not trusted (flightstack.supervise.failsafe: MOCAP_LOST, MOCAP_INCONSISTENT) the vehicle has an attitude
(the estimator) and an inertial velocity (the velocity observer coasting on the accelerometer) but no position. It
then:

- descends at `rate_mps` on the observer's vertical speed: U1 = g + vz_gain (-rate - vz), clamped to
  [u1_min_frac, u1_max_frac] g;
- damps its horizontal velocity on the observer's horizontal speed: a desired acceleration -velocity_gain v_h,
  turned into roll/pitch setpoints by (17) at small angles and limited to `max_tilt_rad`. Without it a steady
  torque (a high centre of mass, a damaged prop) leaves a steady tilt the attitude loop does not remove, the
  vehicle drifts sideways, and the accelerometer (which then reads thrust, not gravity) pulls the estimate wrong
  too; holding the vehicle unaccelerated keeps both the drift and the estimator right;
- detects touchdown from thrust and the accelerometer: once the vehicle should be down (height at entry / rate +
  `eta_margin_s`), U1 is lowered to `probe_frac` g. On the ground the accelerometer still reads 1 g (the ground
  carries the rest): within `still_frac` g for `quiet_s` means down, and it disarms. In the air it reads the lower
  thrust (below `airborne_frac` g): the descent resumes and probes again after `probe_retry_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class DescentParams:
    """Constants of the blind descent (YAML `safety.blind_descent_mps` and `safety.descent`)."""

    rate_mps: float = 0.5
    vz_gain_per_s: float = 2.0
    velocity_gain_per_s: float = 2.0
    max_tilt_rad: float = math.radians(15.0)
    u1_min_frac: float = 0.5
    u1_max_frac: float = 1.3
    probe_frac: float = 0.85
    still_frac: float = 0.03
    airborne_frac: float = 0.92
    quiet_s: float = 0.5
    probe_retry_s: float = 1.0
    eta_margin_s: float = 1.0


@dataclass(frozen=True)
class DescentCommand:
    """One position tick of the descent: level-ish attitude setpoints (rad), U1 (m/s^2), touchdown seen."""

    roll_rad: float
    pitch_rad: float
    u1_mps2: float
    touchdown: bool


class BlindDescent:
    """See the module docstring. `start(t, height_m)` at entry, `update(...)` every position tick."""

    __slots__ = ("p", "g", "_eta", "_quiet_since", "_probe_until", "started")

    def __init__(self, params: DescentParams, gravity_mps2: float):
        self.p = params
        self.g = gravity_mps2
        self.started = False
        self._eta = 0.0
        self._quiet_since: float | None = None
        self._probe_until = 0.0

    def start(self, t_s: float, height_m: float) -> None:
        """Entry: the touchdown probe begins once the vehicle should be down from `height_m` (m)."""
        self.started = True
        self._eta = t_s + max(0.0, height_m) / self.p.rate_mps + self.p.eta_margin_s
        self._quiet_since = None
        self._probe_until = 0.0

    def reset(self) -> None:
        self.started = False

    def update(self, t_s: float, velocity_mps: Vec3, accel_mps2: Vec3, yaw_rad: float) -> DescentCommand:
        """velocity_mps: the observer's inertial velocity (world NWU); accel_mps2: the last specific force
        (body); yaw_rad: the heading the setpoints are turned into."""
        p, g = self.p, self.g
        vx, vy, vz = velocity_mps
        u1 = min(max(g + p.vz_gain_per_s * (-p.rate_mps - vz), p.u1_min_frac * g), p.u1_max_frac * g)
        # horizontal damping: desired world acceleration -k v, (17) at small angles in the heading frame
        axd, ayd = -p.velocity_gain_per_s * vx, -p.velocity_gain_per_s * vy
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        lim = math.tan(p.max_tilt_rad)
        pitch_t = max(-lim, min(lim, (axd * c + ayd * s) / g))
        roll_t = max(-lim, min(lim, (axd * s - ayd * c) / g))
        touchdown = False
        if t_s >= self._eta and t_s >= self._probe_until:
            u1 = p.probe_frac * g
            roll_t = pitch_t = 0.0  # level for the probe: the accelerometer then reads the ground's support
            ax, ay, az = accel_mps2
            f = math.sqrt(ax * ax + ay * ay + az * az)
            if abs(f - g) < p.still_frac * g:
                if self._quiet_since is None:
                    self._quiet_since = t_s
                elif t_s - self._quiet_since > p.quiet_s:
                    touchdown = True
            elif f < p.airborne_frac * g:  # still in the air: resume the descent, probe again later
                self._quiet_since = None
                self._probe_until = t_s + p.probe_retry_s
        return DescentCommand(math.atan(roll_t), math.atan(pitch_t), u1, touchdown)
