"""The estimate stage: attitude, velocity and position from the IMU and the mocap poses; the mocap-attitude fallback.

Per attitude tick (`imu`, `heading`, `attitude`):

- the Mahony filter (estimate/attitude.py) integrates the gyro and corrects it, while a trusted pose is fresh, with
  the whole mocap attitude (gains `estimator.mocap_tilt_gain`, `estimator.mocap_yaw_gain`), as PX4 fuses an
  external-vision attitude and the Crazyflie its extpose. The pose describes the vehicle `latency_s` before it
  arrived (the delay measured against the gyro once it is trusted, estimate/latency.py; until then the configured
  `estimator.mocap_latency_s`; `use_latency`): it is carried forward to the present with the gyro increments of the ticks since (a ring of
  the last MAX_LATENCY_S), and then forward tick by tick until the next pose. Without mocap (lost, not trusted,
  `mocap_tilt_gain` 0) the tilt is corrected with the accelerometer less the linear acceleration mocap saw (a
  multirotor's accelerometer reads thrust, not gravity: in a turn it points away from "down"; the derivative of
  the mocap velocity, low-passed at `estimator.mocap_accel_cutoff_hz`, is removed first), at a gain that falls
  with | |a| - g | and the rotation rate, and the yaw towards the mocap heading. Why the mocap attitude and not
  the accelerometer: after a 30 deg manoeuvre the compensated accelerometer still leaves ~0.5-1 deg of tilt error
  (the mocap acceleration lags the lateral acceleration), more than the 2 % settling band of the paper's roll
  step (0.6 deg); the mocap attitude's noise (2 mrad) averaged at 5 /s is ~0.02 deg. The velocity observer
  (estimate/velocity.py) is propagated with the accelerometer, or coasts when the IMU or the estimate is not
  trusted;
- the attitude the attitude loop flies on comes from the source the supervisor trusts: the estimate (ZYX angles,
  Euler rates from the body rates), or the mocap attitude (estimate/mocap_attitude.py).

Per position tick (`position`): the mean world acceleration the observer integrated since the previous tick
(`accel_world_mps2`, NaN when the IMU was not trusted) is taken for the position loop's s_dot; a new fresh pose
corrects the observer (or restarts it after a gap or a new time base); the mocap linear acceleration for the next
attitude ticks is updated. `trusted_position` is the position every consumer of "where the vehicle is" reads: the
newest pose while fresh and inside the observer's gate, else the observer's prediction.

Before arming (`mocap_yaw_rate`): the yaw rate that consecutive poses show, low-passed, for the pre-arm check that
compares it with the gyro (a mocap axis mapping that turns the vehicle's yaw into another axis shows up when the
vehicle is turned on the ground).

Pure: poses and samples in, estimates out; the runtime reads the sockets and the bus.
"""

from __future__ import annotations

import math
from collections import deque

from flightstack.control.filters import FilteredDerivative
from flightstack.estimate.attitude import MahonyEstimator
from flightstack.estimate.mocap_attitude import MocapAttitude
from flightstack.estimate.velocity import VelocityObserver
from flightstack.messages import ImuSample, Pose, Quat, Vec3
from flightstack.rotation import angle_between, quat_mul, wrap_pi, yaw_of

LATENCY_AGREE_S = 0.005  # a measured pose latency this close to the configured one does not replace it (s)
LATENCY_REPORT_S = 0.002  # a flown latency that moved less than this since it was last said is not said again (s)
MAX_LATENCY_S = 0.1  # the gyro history kept to carry a pose forward (a later pose is not fused, see heading())
#: The newest pose is the position (trusted_position) while it arrived less than this many stream intervals ago: a
#: 120 Hz stream's poses arrive every 8.3 ms, so 2.5 intervals is one pose missed and most of the next.
POSE_CURRENT_PERIODS = 2.5
_YAW_RATE_BASELINE_S = 0.25  # the pre-arm yaw rate: heading change over this much sender time (noise / 0.25 s)


class StateEstimator:
    """See the module docstring. Build with `from_config`-style arguments; call its methods from the ticks."""

    __slots__ = ("ahrs", "observer", "fallback", "timeout_s", "pose_delay_s", "euler", "last_accel", "yaw_initialized",
                 "_accel_filters", "_accel_world", "_last_seq", "_last_sender_t", "_yaw", "mocap_yaw_rate_rads",
                 "latency_s", "configured_latency_s", "latency_measured", "_latency_said", "gyro_delay_s", "_gyro_hist", "_ref", "_ref_seq", "accel_world_mps2",
                 "_current_s", "attitude_gate_rad", "attitude_outliers")

    def __init__(self, ahrs: MahonyEstimator, observer: VelocityObserver, fallback: MocapAttitude,
                 mocap_accel_cutoff_hz: float, mocap_timeout_s: float, gravity_mps2: float,
                 mocap_latency_s: float = 0.0, attitude_hz: float = 200.0, gyro_delay_s: float = 0.0):
        self.ahrs = ahrs
        self.observer = observer
        self.fallback = fallback
        self.timeout_s = mocap_timeout_s
        self._current_s = mocap_timeout_s  # the newest pose is the position while younger (trusted_position)
        # a pose whose attitude, carried to now, is further than this from the estimate is not fused (rad;
        # estimator.mocap_attitude_gate_deg): a lone outlier frame must not kick the estimate. Counted.
        self.attitude_gate_rad = math.pi
        self.attitude_outliers = 0
        # How long before its arrival a pose was captured (s): the Vehicle sets it from the measured latency when
        # estimator.mocap_delay_compensation is on; the observer then compares the pose with its state back then.
        self.pose_delay_s = 0.0
        self.euler: Vec3 = (0.0, 0.0, 0.0)  # the attitude the loop flies on (rad)
        self.last_accel: Vec3 = (0.0, 0.0, gravity_mps2)  # newest trusted specific force (body)
        self.yaw_initialized = False
        self._accel_filters = tuple(FilteredDerivative(mocap_accel_cutoff_hz) for _ in range(3))
        self._accel_world: Vec3 = (0.0, 0.0, 0.0)  # linear acceleration from mocap (world NWU)
        self._last_seq = -1
        self._last_sender_t = 0.0
        self._yaw: tuple[int, float, float] | None = None  # (seq, yaw, sender t) of the last pose, for the yaw rate
        self.mocap_yaw_rate_rads = 0.0
        # The pose latency both the attitude fusion and (compensation on) the observer use: the configured one
        # until `use_latency` is given a trusted measurement (estimate/latency.py).
        self.latency_s = mocap_latency_s
        self.configured_latency_s = mocap_latency_s
        self.latency_measured = False  # True once latency_s is the trusted measurement
        self._latency_said = (mocap_latency_s, False)  # the latency and its source the caller last said
        self.gyro_delay_s = gyro_delay_s  # the gyro's own low-pass delay (s): the measurement is behind the gyro
        # (t_end s, bias-corrected body rate rad/s, dt s) of each filter step, newest last
        self._gyro_hist: deque[tuple[float, Vec3, float]] = deque(maxlen=int(MAX_LATENCY_S * attitude_hz) + 2)
        self._ref: Quat | None = None  # the mocap attitude carried forward to the present, or None
        self._ref_seq = -1
        # the measured world acceleration of the last position tick (NWU, m/s^2; NaN: none), `position`
        self.accel_world_mps2: Vec3 = (math.nan, math.nan, math.nan)

    def use_latency(self, measured_s: float, compensate: bool) -> bool:
        """The one pose latency (s) for the attitude fusion's carry-forward and, with `compensate`
        (estimator.mocap_delay_compensation), the velocity observer's correction. True when it changed its source
        or moved by LATENCY_REPORT_S since last said (the caller says so in the event log).

        measured_s is the trusted delay measured *behind the gyro* (estimate/latency.py; NaN while not trusted):
        the capture-to-arrival delay less the gyro's own low-pass delay. Adding `gyro_delay_s` (the first-order
        delay 1/(2 pi f) of the configured gyro bandwidth: 1.7 ms at 92 Hz) gives the delay the fusion needs
        (measured in SITL, 2 Hz roll sine at 50 ms, estimate - truth roll RMS: told 48.6 ms, the raw measurement,
        0.44 deg; told 50 ms 0.075 deg). The configured estimator.mocap_latency_s is kept while the measurement
        agrees with it within LATENCY_AGREE_S (the real chip's filter delays more than a first-order one: 3.9 ms
        at 92 Hz by its datasheet, so a measurement cannot pin the delay closer than that); a configured value the
        measurement contradicts is replaced by it."""
        measured = measured_s == measured_s and \
            abs(measured_s + self.gyro_delay_s - self.configured_latency_s) > LATENCY_AGREE_S  # NaN: not trusted
        use = measured_s + self.gyro_delay_s if measured else self.configured_latency_s
        delay = use if compensate else 0.0
        if use == self.latency_s and delay == self.pose_delay_s and measured == self.latency_measured:
            return False
        self.latency_s = use
        self.pose_delay_s = delay
        self.latency_measured = measured
        said, said_measured = self._latency_said
        if measured == said_measured and abs(use - said) < LATENCY_REPORT_S:
            return False  # the measurement's tick-to-tick wander: flown, not said (one STATUSTEXT a second otherwise)
        self._latency_said = (use, measured)
        return True

    def initialize(self, sample: ImuSample) -> None:
        """Level from the accelerometer at start-up (yaw 0 until the first pose)."""
        self.ahrs.initialize(sample.accel_mps2, 0.0)
        self.last_accel = sample.accel_mps2

    # ------------------------------------------------------------------------------------------ attitude tick

    def imu(self, sample: ImuSample | None, finite: bool, trust_imu: bool, trust_estimate: bool, dt: float) -> None:
        """The IMU part of an attitude tick: the filter and the observer on a trusted, finite sample."""
        both = trust_imu and trust_estimate
        if sample is not None:
            accel = sample.accel_mps2
            if finite and both:
                ahrs = self.ahrs
                ax, ay, az = accel
                # remove the linear acceleration seen by mocap, so the tilt correction sees gravity alone: R(q)^T a,
                # rotation.py `quat_rotate_inv` written out (the same operations, a call fewer per tick)
                w, x, y, z = ahrs.q
                x, y, z = -x, -y, -z
                vx, vy, vz = self._accel_world
                tx = 2.0 * (y * vz - z * vy)
                ty = 2.0 * (z * vx - x * vz)
                tz = 2.0 * (x * vy - y * vx)
                lx = vx + w * tx + (y * tz - z * ty)
                ly = vy + w * ty + (z * tx - x * tz)
                lz = vz + w * tz + (x * ty - y * tx)
                ref = self._ref  # valid at the time of the estimate before this step
                p0x, p0y, p0z = ahrs.rates_rads
                ahrs.update(sample.gyro_rads, (ax - lx, ay - ly, az - lz), dt, ref)
                p1x, p1y, p1z = ahrs.rates_rads
                # the increment the filter integrated (its trapezoidal mean rate) carries the reference forward
                mean = (0.5 * (p0x + p1x), 0.5 * (p0y + p1y), 0.5 * (p0z + p1z))
                self._gyro_hist.append((sample.t_s, mean, dt))
                if ref is not None:
                    self._ref = _rotate_by(ref, mean, dt)
                self.observer.predict(accel, ahrs.q, dt)
                self.last_accel = accel
                return
            if finite and trust_imu:
                self.last_accel = accel
        # no sample, or not trusted, or not finite
        self._ref = None  # nothing to carry the reference forward with
        self._gyro_hist.clear()
        if sample is None or not both:
            self.observer.coast(dt)

    def heading(self, pose: Pose | None, fresh: bool, trust_mocap: bool, dt: float) -> Quat | None:
        """The mocap attitude usable this tick (fresh, inside the observer's gate, mocap trusted) or None; it
        initialises the estimate's yaw once and then pulls the yaw towards it."""
        # a pose the accelerometer cannot explain (outside the observer's gate) is not used for yaw either, and
        # nothing of mocap is used once it is declared bad
        if not (fresh and trust_mocap) or self.observer.last_rejected:
            self._ref = None
            return None
        q = pose.q_wxyz  # type: ignore[union-attr]
        if not self.yaw_initialized:
            self.ahrs.initialize(self.last_accel, yaw_of(q))
            self.yaw_initialized = True
        elif self.ahrs.mocap_tilt_gain > 0.0:
            if pose.seq != self._ref_seq:  # type: ignore[union-attr]
                self._ref_seq = pose.seq  # type: ignore[union-attr]
                ref = self._carry_forward(q, pose.t_s - self.latency_s)  # type: ignore[union-attr]
                if ref is not None and angle_between(ref, self.ahrs.q) > self.attitude_gate_rad:
                    # an outlier (a marker swap, a flipped frame): the last good pose, carried on by the gyro,
                    # keeps correcting; the divergence check still compares the estimate with every pose
                    self.attitude_outliers += 1
                else:
                    self._ref = ref
        else:
            self.ahrs.correct_yaw(yaw_of(q), dt)
        return q

    def _carry_forward(self, q: Quat, t_capture_s: float) -> Quat | None:
        """The attitude q the vehicle had at t_capture_s (stack clock), rotated by the gyro increments since then
        to the time of the newest filter step; None if the history does not reach back that far."""
        hist = self._gyro_hist
        if not hist or hist[0][0] - hist[0][2] > t_capture_s:
            return None
        # The steps' end times are the stack's monotonic clock, so the steps that end after the capture are the
        # newest few: found from the newest end, then applied oldest first (the history holds MAX_LATENCY_S of
        # steps, the pose delay is a fraction of it).
        n = k = len(hist)
        for entry in reversed(hist):
            if not entry[0] - t_capture_s > 0.0:
                break
            k -= 1
        for i in range(k, n):
            t_end, rate, dt = hist[i]
            h = t_end - t_capture_s
            q = _rotate_by(q, rate, h if h < dt else dt)
        return q

    def attitude(self, from_mocap: bool, sample: ImuSample | None, imu_ok: bool, mocap_q: Quat | None,
                 pose: Pose | None) -> Vec3:
        """The attitude the loop flies on (self.euler) and its Euler rates, from the estimate or, when the
        supervisor no longer trusts it, the mocap attitude (the gyro less a bias learned against mocap while the
        IMU answers, imu_ok)."""
        if from_mocap:
            fb = self.fallback
            if imu_ok:
                fb.gyro(sample.gyro_rads)  # type: ignore[union-attr]
            if mocap_q is not None:
                fb.pose(pose.seq, mocap_q, pose.sender_t_s)  # type: ignore[union-attr]
            if fb.euler is not None:
                self.euler = fb.euler
            return fb.rates(imu_ok)
        # rotation.py `quat_to_euler` of the estimate, then `euler_rates_from_body`, written out (the same
        # expressions in the same order: the same floats; two calls and a tuple fewer every attitude tick)
        ahrs = self.ahrs
        w, x, y, z = ahrs.q
        roll = _atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        sp = 2.0 * (w * y - z * x)
        pitch = _asin(1.0 if sp > 1.0 else (-1.0 if sp < -1.0 else sp))
        self.euler = (roll, pitch, _atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
        p, q, r = ahrs.rates_rads
        sr, cr = _sin(roll), _cos(roll)
        cp = _cos(pitch)
        if abs(cp) < 1e-6:
            cp = 1e-6 if cp >= 0.0 else -1e-6
        qr = q * sr + r * cr
        return (p + qr * (_sin(pitch) / cp), q * cr - r * sr, qr / cp)

    # ------------------------------------------------------------------------------------------ position tick

    def position(self, pose: Pose | None, fresh: bool, armed: bool, mocap_velocity_mps: Vec3,
                 mocap_velocity_valid: bool, dt: float) -> bool:
        """A new fresh pose corrects the observer (True: corrected, the supervisor may judge the innovation) or
        restarts it (the first pose, a gap, a new time base); then the mocap linear acceleration is updated."""
        corrected = False
        obs = self.observer
        self.accel_world_mps2 = obs.take_mean_accel()  # the position loop's s_dot source (control/position.py)
        if fresh and pose.seq != self._last_seq:  # type: ignore[union-attr]
            interval = pose.sender_t_s - self._last_sender_t  # type: ignore[union-attr]
            if self._last_seq < 0 or not 0.0 < interval < self.timeout_s:
                obs.reset(pose.position_m, obs.velocity_mps if armed else mocap_velocity_mps)  # type: ignore
            else:
                obs.correct(pose.position_m, interval, self.pose_delay_s)  # type: ignore[union-attr]
                corrected = True
                current = POSE_CURRENT_PERIODS * interval
                self._current_s = current if current < self.timeout_s else self.timeout_s
            self._last_seq = pose.seq  # type: ignore[union-attr]
            self._last_sender_t = pose.sender_t_s  # type: ignore[union-attr]
        elif not fresh:
            self._last_seq = -1
        if fresh and mocap_velocity_valid:
            vx, vy, vz = mocap_velocity_mps
            fx, fy, fz = self._accel_filters
            self._accel_world = (fx.update(vx, dt), fy.update(vy, dt), fz.update(vz, dt))
        else:
            self._accel_world = (0.0, 0.0, 0.0)
            for f in self._accel_filters:
                f.reset()
        if pose is not None and fresh:
            self._track_yaw(pose)
        return corrected

    def trusted_position(self, pose: Pose | None, now_s: float) -> Vec3:
        """World NWU (m): the newest pose while current and inside the observer's gate, else the observer's
        prediction (a gap, a rejected glitch). The position loop, the fence, the landings and the setpoint sources
        read this. Current: arrived less than POSE_CURRENT_PERIODS stream intervals ago (the interval between the
        last two poses; 21 ms for a 120 Hz stream), never more than mocap.timeout_s: a pose that stayed the newest
        for longer is a gap, and the prediction is where the vehicle is now (at 1 m/s a 0.25 s old pose is 0.25 m
        behind; flying on it cost the circle 0.044 m against 0.028 m on the prediction, 0.2 s gap, demo seed 1)."""
        if pose is None:
            return (0.0, 0.0, 0.0)
        if now_s - pose.t_s < self._current_s and not self.observer.last_rejected:
            return pose.position_m
        p = self.observer.p
        return (p[0], p[1], p[2])

    def _track_yaw(self, pose: Pose) -> None:
        """The yaw rate the poses show (rad/s): the heading change over >= _YAW_RATE_BASELINE_S of sender time (a
        longer baseline than one pose period: 2 mrad of attitude noise over 8 ms would be 0.3 rad/s of rate noise,
        over 0.25 s it is 0.01 rad/s). A gap or a new time base restarts the window."""
        yaw = yaw_of(pose.q_wxyz)
        start = self._yaw
        if start is None or not 0.0 < pose.sender_t_s - start[2] < self.timeout_s + _YAW_RATE_BASELINE_S:
            self._yaw = (pose.seq, yaw, pose.sender_t_s)
            return
        h = pose.sender_t_s - start[2]
        if h >= _YAW_RATE_BASELINE_S:
            self.mocap_yaw_rate_rads = wrap_pi(yaw - start[1]) / h
            self._yaw = (pose.seq, yaw, pose.sender_t_s)

    def restart_fallback(self) -> None:
        """The supervisor switched the loop onto the mocap attitude: its rate history starts afresh."""
        self.fallback.reset()


def _rotate_by(q: Quat, rate: Vec3, dt: float) -> Quat:
    """q (x) exp(rate dt / 2): q turned by a constant body rate [rad/s] over dt [s], exp(rate dt / 2) being the unit
    quaternion of that rotation. One function, not `quat_mul(q, exp(...))` (the same operations in the same order,
    so the same floats, tests/test_estimator.py), without the second call and its tuple: it runs every attitude
    tick, and once per history step when a new pose is carried forward."""
    x, y, z = rate
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        bw, bx, by, bz = 1.0, 0.5 * x * dt, 0.5 * y * dt, 0.5 * z * dt
    else:
        half = 0.5 * n * dt
        s = math.sin(half) / n
        bw, bx, by, bz = math.cos(half), x * s, y * s, z * s
    return quat_mul(q, (bw, bx, by, bz))


_atan2, _asin, _sin, _cos = math.atan2, math.asin, math.sin, math.cos
