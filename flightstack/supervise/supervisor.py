"""The supervise stage: the failsafe monitor fed from each tick, the actions it imposes, the pre-arm checks.

What it watches, tick by tick (the runtime calls these in this order; each reads only the message it is given):

- `sensors` (attitude tick, after the estimate): the IMU's health (sense/imu.py). When the estimate stops being
  trusted the attitude loop is switched onto the mocap attitude and restarted (its integrals were built on the
  wrong angles): `sensors` says so, once, and the failsafe landing that follows flies gentler
  (`safety.degraded_max_tilt_deg`).
- `flight` (attitude tick): tip-over, the estimate against the mocap attitude, loop overruns, the sliding variables
  against the reach-time bound (15). A DISARM comes back as the reason to disarm.
- `output` and `authority_check` (attitude tick, after the outputs were computed and written): the PWM write's
  health, and control authority (supervise/failsafe.py `AuthorityMonitor`: commanded vs measured angular
  acceleration while saturated).
- `pose` and `position` (position tick): mocap positions the accelerometer cannot explain, mocap attitude jumps,
  a mocap heading the gyro did not turn (supervise/heading.py: `heading.gyro` each armed attitude tick with a
  trusted, finite sample),
  the mocap age, the geofence on the trusted position.
- `descend` (position tick, BLIND_DESCENT): the blind descent's setpoint and its touchdown (supervise/descent.py).
- `ground_reset` (disarmed on the ground): every failsafe and detector cleared.

The decisions themselves are the monitor's (supervise/failsafe.py: the trust table and the total order of actions).
Pure: numbers and messages in, decisions out; no I/O.
"""

from __future__ import annotations

import math
from typing import Sequence

from flightstack.messages import AttitudeSetpoint, Pose, Quat, Vec3
from flightstack.rotation import angle_between
from flightstack.sense.imu import ImuHealth
from flightstack.supervise.descent import BlindDescent
from flightstack.supervise.failsafe import ACTUATORS_BIT
from flightstack.supervise.heading import HeadingCheck
from flightstack.supervise.failsafe import ESTIMATE_BIT as _ESTIMATE
from flightstack.supervise.failsafe import IMU_BIT as _IMU
from flightstack.supervise.failsafe import MOCAP_BIT as _MOCAP
from flightstack.supervise.failsafe import bits_and as _AND
from flightstack.supervise.failsafe import (Action, AuthorityMonitor, Failsafe, FailsafeMonitor, PreArmLimits, Source,
                                            prearm_failures)

# Enum members as module names for the per-tick checks (Source.X / Action.X go through the enum class, ~0.1 µs).
# (the trust checks' bits and `&`: failsafe.py, bits_and)
_DISARM = Action.DISARM
_IMU_ACTUATORS = _IMU | ACTUATORS_BIT
_LATENCY = Failsafe.MOCAP_LATENCY
_IMU_ESTIMATE = _IMU | _ESTIMATE
#: how long a mocap attitude jump is judged before mocap is no longer trusted (s): shorter than the estimator-divergence
#: hold (0.1 s), so that a lasting jump is blamed on mocap before the divergence check could blame the estimate
MOCAP_JUMP_HOLD_S = 0.05
#: a pose within this of the estimate's attitude (rad) is "back with the estimate" after a jump: the two agree to
#: ~0.1-1 deg in flight (noise, the pose latency times the body rate), a jump that lasts does not come back
MOCAP_OUTLIER_BACK_RAD = math.radians(3.0)


class Supervisor:
    """See the module docstring."""

    __slots__ = ("monitor", "authority", "descent", "prearm_limits", "degraded_max_tilt_rad", "normal_max_tilt_rad",
                 "u_limits", "ground_band_m", "degraded", "_on_mocap", "_overruns_seen", "_rate_prev",
                 "output_max_failures", "_output_failures", "heading", "_jump", "mocap_outliers")

    def __init__(self, monitor: FailsafeMonitor, authority: AuthorityMonitor, descent: BlindDescent,
                 prearm_limits: PreArmLimits, *, normal_max_tilt_rad: float, degraded_max_tilt_rad: float,
                 u_limits_rads2: tuple[float, float], ground_band_m: float, output_max_failures: int,
                 heading_gap_s: float = 0.25):
        self.monitor = monitor
        self.authority = authority
        self.descent = descent
        self.prearm_limits = prearm_limits
        self.normal_max_tilt_rad = normal_max_tilt_rad
        self.degraded_max_tilt_rad = min(degraded_max_tilt_rad, normal_max_tilt_rad)
        self.u_limits = u_limits_rads2  # the attitude controller's roll/pitch output limits (rad/s²)
        self.ground_band_m = ground_band_m
        self.degraded = False  # flying a failsafe landing on a degraded source: the gentler tilt limit
        self._on_mocap = False
        self._overruns_seen = 0
        self._rate_prev: tuple[Quat, float] | None = None  # (q, sender t) of the previous pose
        self.output_max_failures = output_max_failures  # safety.output_max_consecutive_failures
        self._output_failures = 0
        self.heading = HeadingCheck(heading_gap_s)  # the mocap heading against the gyro (heading_gap_s: mocap.timeout_s)
        # A mocap attitude jump (faster than safety.mocap_max_rate_rads between two poses) with the estimate trusted:
        # (t, rate) of the jump while it is being judged (`pose`), and the lone outliers forgiven since start.
        self._jump: tuple[float, float] | None = None
        self.mocap_outliers = 0

    # ----------------------------------------------------------------------------------------- what to fly on

    @property
    def action(self) -> Action:
        return self.monitor.action

    @property
    def attitude_from_mocap(self) -> bool:
        return self.monitor.attitude_from_mocap

    @property
    def yaw_released(self) -> bool:
        return self.monitor.yaw_released

    @property
    def max_tilt_rad(self) -> float:
        return self.degraded_max_tilt_rad if self.degraded else self.normal_max_tilt_rad

    def trusts(self, source: Source) -> bool:
        return self.monitor.trusts(source)

    # ------------------------------------------------------------------------------------------- attitude tick

    def sensors(self, t_s: float, armed: bool, imu: ImuHealth, mocap_fresh: bool) -> bool:
        """The IMU's health. True once, on the tick the attitude loop must restart on the mocap attitude."""
        m = self.monitor
        if armed and not _AND(m.distrusted, _IMU):  # m.trusts(_IMU) without the call (every attitude tick)
            p = m.p  # check_imu acts only on one of these (its conditions, tested here first: a call fewer per tick)
            if (imu.consecutive_failures >= p.imu_max_consecutive_failures or imu.same_samples >= p.imu_stuck_samples
                    or not imu.finite):
                m.check_imu(t_s, imu.consecutive_failures, imu.same_samples, imu.finite, mocap_fresh)
        # attitude_from_mocap needs the estimate distrusted: tested first, the property only then
        if _AND(m.distrusted, _ESTIMATE) and not self._on_mocap and m.attitude_from_mocap:
            self._on_mocap = True
            self.degraded = True
            return True
        return False

    def flight(self, t_s: float, armed: bool, estimate_q: Quat, mocap_q: Quat | None, innovation_m: float,
               overruns_total: int, sliding_s: tuple[float, ...]) -> str | None:
        """Tip-over, estimate vs mocap, overruns, sliding variables. Returns the reason to disarm, or None."""
        if not armed:
            return None
        m = self.monitor
        # the tilt of the attitude the loop flies on (the estimate may be the thing that failed), the estimate vs
        # mocap, the overruns, the sliding variables: one call (FailsafeMonitor.check_flight)
        m.check_flight(t_s, estimate_q, mocap_q, innovation_m, overruns_total - self._overruns_seen, sliding_s)
        self._overruns_seen = overruns_total
        if m.action == _DISARM:
            return f"failsafe {m.state.name.lower()}"
        return None

    def output(self, t_s: float, armed: bool, write_ok: bool) -> None:
        """The PWM write's health: OUTPUT_FAILED after `output_max_failures` failed writes in a row."""
        self._output_failures = 0 if write_ok else self._output_failures + 1
        if armed and self._output_failures >= self.output_max_failures:
            self.monitor.check_output(t_s, self._output_failures)

    def actuation(self, t_s: float, write_ok: bool, achieved: Sequence[float], u2: float, u3: float,
                  saturated: bool, body_rates_rads: Vec3, height_m: float, dt: float) -> bool:
        """`output` (armed) and then `authority_check` of one armed attitude tick whose sample is finite and whose IMU
        and actuators are trusted, in one call (the attitude tick's common case: the same checks in the same order,
        a call fewer). False, and no authority check, when the output check just distrusted the IMU or the
        actuators (as the caller's trust test made after `output` would have found)."""
        self._output_failures = 0 if write_ok else self._output_failures + 1
        if self._output_failures >= self.output_max_failures:
            m = self.monitor
            m.check_output(t_s, self._output_failures)
            if _AND(m.distrusted, _IMU_ACTUATORS):
                return False
        # `authority_check(t_s, achieved, u2, u3, saturated, body_rates_rads, height_m, dt)` written out (the same
        # tests in the same order, a call fewer per armed tick; tests/test_supervise_fused.py holds the two together)
        if height_m < self.ground_band_m:
            self.authority.reset()
            return True
        lim_r, lim_p = self.u_limits
        limited = saturated or abs(u2) >= 0.999 * lim_r or abs(u3) >= 0.999 * lim_p
        if self.authority.update(achieved[1], achieved[2], body_rates_rads[0], body_rates_rads[1], limited, dt):
            self._authority_lost(t_s)
        return True

    def authority_check(self, t_s: float, achieved: Sequence[float], u2: float, u3: float, saturated: bool,
                        body_rates_rads: Vec3, height_m: float, dt: float) -> None:
        """Control authority (armed, with a finite sample; airborne only: the ground pushes back)."""
        if height_m < self.ground_band_m:
            self.authority.reset()
            return
        lim_r, lim_p = self.u_limits
        limited = saturated or abs(u2) >= 0.999 * lim_r or abs(u3) >= 0.999 * lim_p
        auth = self.authority
        if auth.update(achieved[1], achieved[2], body_rates_rads[0], body_rates_rads[1], limited, dt):
            self._authority_lost(t_s)

    def _authority_lost(self, t_s: float) -> None:
        """The authority monitor's verdict: degraded, AUTHORITY_LOST (land with the yaw released)."""
        auth = self.authority
        k = auth.suspect_motor()
        rx, ry = auth.residual
        self.degraded = True
        self.monitor.check_authority(
            t_s, True, f"angular acceleration {math.hypot(rx, ry):.1f} rad/s^2 short of the command while "
            "saturated" + (f"; motor {k + 1} weakest" if k is not None else "") + ": landing with yaw released")

    # ------------------------------------------------------------------------------------------- position tick

    def pose(self, t_s: float, armed: bool, pose: Pose, innovation_m: float,
             attitude_off_rad: float | None = None) -> None:
        """A pose that corrected the observer: positions the accelerometer cannot explain, attitude jumps, the
        heading against the gyro. attitude_off_rad: the pose's attitude against the trusted estimate's (rad; None
        when the estimate is not trusted).

        An attitude jump between two poses faster than any vehicle turns is mocap's fault. With a trusted estimate to
        compare with, a lone outlier frame (a marker swap) is told from a lasting change: the jump is judged for
        MOCAP_JUMP_HOLD_S, and if a pose within that time agrees with the estimate again (within
        MOCAP_OUTLIER_BACK_RAD) it was an outlier, counted in `mocap_outliers` and forgiven (the estimate did not
        fuse it if it was further than estimator.mocap_attitude_gate_deg: estimate/stage.py); else mocap is not
        trusted. Without a trusted estimate every jump distrusts mocap."""
        m = self.monitor
        if not (armed and m.trusts(_MOCAP)):
            return
        m.check_mocap_consistency(t_s, innovation_m)
        q = pose.q_wxyz
        prev = self._rate_prev
        if prev is not None and pose.sender_t_s > prev[1]:
            rate = angle_between(prev[0], q) / (pose.sender_t_s - prev[1])
            if attitude_off_rad is None:
                m.check_mocap_rate(t_s, rate)
            elif rate > m.p.mocap_max_rate_rads and self._jump is None:
                self._jump = (t_s, rate)
        self._rate_prev = (q, pose.sender_t_s)
        jump = self._jump
        if jump is not None:
            if attitude_off_rad is not None and attitude_off_rad <= MOCAP_OUTLIER_BACK_RAD:
                self._jump = None  # back with the estimate: an outlier
                self.mocap_outliers += 1
            elif attitude_off_rad is None or t_s - jump[0] >= MOCAP_JUMP_HOLD_S:
                self._jump = None
                m.check_mocap_rate(t_s, jump[1])
        if _AND(m.distrusted, _IMU_ESTIMATE | _MOCAP) or attitude_off_rad is None:  # nothing to compare the heading
            self.heading.reset()  # with (or mocap just went)
        elif self._jump is None:  # (a jump being judged is not a heading; a heading that drifts away is)
            disagreement = self.heading.pose(q, pose.sender_t_s)
            if disagreement is not None:
                m.check_mocap_heading(t_s, disagreement, self.heading.noise_floor_rad)

    def position(self, t_s: float, armed: bool, mocap_age_s: float, have_pose: bool, position_m: Vec3,
                 latency_s: float = math.nan, latency_stamped: bool = False) -> None:
        """The mocap age, the pose delay (s, estimate/latency.py `flight_s`; stamped: followed by the sender's
        stamps) and the geofence, on the trusted (filtered) position, never the raw pose."""
        m = self.monitor
        if armed and not _AND(m.distrusted, _MOCAP):  # m.trusts(_MOCAP) without the call (every position tick)
            m.check_mocap(t_s, mocap_age_s)
            m.check_latency(t_s, latency_s, latency_stamped)
            if have_pose and not _AND(m.distrusted, _MOCAP):  # check_mocap / check_latency may just have distrusted it
                m.check_geofence(t_s, position_m)
        elif armed and _LATENCY in m.active:  # descending without mocap: a delay back under the limit is said
            m.check_latency(t_s, latency_s, latency_stamped)

    def descend(self, t_s: float, height_m: float, velocity_mps: Vec3, accel_mps2: Vec3,
                yaw_rad: float) -> tuple[AttitudeSetpoint, bool]:
        """The blind descent's attitude setpoint, and whether it saw the touchdown."""
        d = self.descent
        if not d.started:
            d.start(t_s, height_m)
        cmd = d.update(t_s, velocity_mps, accel_mps2, yaw_rad)
        return AttitudeSetpoint(t_s, cmd.roll_rad, cmd.pitch_rad, yaw_rad, cmd.u1_mps2), cmd.touchdown

    def arming(self, overruns_total: int) -> None:
        """The vehicle arms now: the loops' overruns so far (overruns_total) happened on the ground, where the
        pre-arm check judged them (its recent window); LOOP_OVERRUN counts the ones after this."""
        self._overruns_seen = overruns_total
        self.heading.reset()  # the gyro was not integrated on the ground: compare from the first armed pose on
        self._jump = None

    def ground_reset(self) -> None:
        """Disarmed on the ground: every failsafe and detector cleared (the record stays)."""
        self.monitor.reset()
        self.descent.reset()
        self.authority.reset()
        self._on_mocap = False
        self.degraded = False

    # ------------------------------------------------------------------------------------------------ pre-arm

    def prearm_reasons(self, **inputs) -> list[str]:
        """Every reason the vehicle must not arm now (supervise/failsafe.py `prearm_failures`), in words."""
        return prearm_failures(self.prearm_limits, failsafe=self.monitor.state, **inputs)

    def set_sliding_gains(self, gains: Sequence) -> None:
        """The sliding-variable health check follows the finite-time gains that fly (an experiment's swap)."""
        self.monitor.set_sliding_gains(gains)

    @property
    def failsafe(self) -> Failsafe:
        return self.monitor.state
