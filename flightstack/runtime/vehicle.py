"""The flight runtime: drivers, estimator, controllers and allocation wired into a 200 Hz attitude task and a
120 Hz position task on one thread.

The same `FlightStack` flies on the Pi (smbus2 bus, real clock) and in SITL (emulated bus, simulated clock): only
the bus object and the clock are injected. Nothing here imports `sim`.

Position loop timing: the position task runs on its own 120 Hz absolute deadline and uses the newest pose, rather
than running on pose arrival. A fixed period keeps the integral and filtered-derivative terms of (6) on the
discretisation they were tuned for and makes the schedule independent of network jitter (mocap over Wi-Fi arrives
in bursts); the pose age is measured and checked instead.
"""

from __future__ import annotations

import math
import re
import signal
import sys
import time
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Callable

from drivers.mpu9250 import Mpu9250
from drivers.pca9685 import Pca9685
from flightstack.config import Config
# The stages built from the configuration (the loader builds them too, to check a configuration); re-exported.
from flightstack.config.build import (build_allocator, build_attitude_controller,  # noqa: F401
                                      build_position_controller, build_thrust_curve, mounting_matrix)
from flightstack.control.filters import FilteredDerivative
from flightstack.supervise.descent import BlindDescent, DescentParams
from flightstack.estimate.attitude import MahonyEstimator
from flightstack.messages import AttitudeSetpoint, PositionSetpoint, Vec3
from flightstack.setpoints.missions import Land, Mission
from flightstack.io.mocap import MocapReceiver
from flightstack.estimate.mocap_attitude import MocapAttitude
from flightstack.supervise.failsafe import (Action, AuthorityMonitor, AuthorityParams, Failsafe, FailsafeMonitor, PreArmLimits,
                                SafetyParams, SlidingHealth, Source, prearm_failures)
from flightstack.rotation import euler_rates_from_body, quat_rotate_inv, quat_to_euler, wrap_pi
from flightstack.runtime.scheduler import Clock, Scheduler, Task
from flightstack.estimate.velocity import VelocityObserver


class Mailbox:
    """Latest-value mailbox between the loops: the reader never blocks and always gets the newest value."""

    __slots__ = ("value", "writes")

    def __init__(self, initial: Any):
        self.value = initial
        self.writes = 0

    def put(self, value: Any) -> None:
        self.value = value
        self.writes += 1


@dataclass
class DtClamp:
    """dt from sample timestamps, clamped to [lo, hi] x nominal; every clamp is counted."""

    nominal_s: float
    lo: float = 0.5
    hi: float = 2.0
    clamps: int = 0
    last_t_s: float | None = None

    def step(self, t_s: float) -> float:
        last, self.last_t_s = self.last_t_s, t_s
        if last is None:
            return self.nominal_s
        dt = t_s - last
        lo, hi = self.lo * self.nominal_s, self.hi * self.nominal_s
        if dt < lo or dt > hi:
            self.clamps += 1
            return lo if dt < lo else hi
        return dt


class FlightStack:
    """The unmodified flight runtime. Build with an I2C bus and a clock; `start()` opens the hardware."""

    ARM_GIVE_UP_S = 10.0  # a mission that cannot arm for this long is abandoned (its pre-arm reasons were said)

    def __init__(self, cfg: Config, bus: Any, clock: Clock, mission: Mission,
                 mocap_port: int | None = None, log: Callable[[str], None] | None = None,
                 auto_arm: bool = True):
        self.cfg = cfg
        self.bus = bus
        self.clock = clock
        self.mission = mission
        self.say = log or (lambda text: print(text, file=sys.stderr))
        # auto_arm: the mission may arm the vehicle at take-off (SITL). `flightstack run` leaves it off unless
        # --auto-arm is given, so a stack started on the Pi never spins the motors on its own.
        self.auto_arm = auto_arm
        sleep_s = clock.sleep
        now_s = self.now_s
        self.imu = Mpu9250(bus, cfg.imu.address, sleep_s=sleep_s, now_s=now_s, dlpf_cfg=cfg.imu.dlpf_cfg,
                           gyro_fs_dps=cfg.imu.gyro_fs_dps, accel_fs_g=cfg.imu.accel_fs_g,
                           sample_rate_hz=int(round(cfg.loops.attitude_hz)),
                           mounting=mounting_matrix(cfg.imu.mounting_rpy_rad))
        self.pwm = Pca9685(bus, cfg.pwm.address, sleep_s=sleep_s,
                           channels=[m.channel for m in cfg.vehicle.motors], pwm_rate_hz=cfg.output.pwm_rate_hz,
                           oscillator_hz=cfg.pwm.oscillator_hz, disarmed_pulse_us=cfg.output.disarmed_pulse_us)
        e = cfg.estimator
        self.estimator = MahonyEstimator(kp=e.kp, ki=e.ki, accel_gate_frac=e.accel_gate_frac,
                                         mocap_yaw_gain=e.mocap_yaw_gain, gravity_mps2=cfg.vehicle.gravity_mps2)
        self.att_ctrl = build_attitude_controller(cfg)
        self.pos_ctrl = build_position_controller(cfg)
        self.allocator = build_allocator(cfg)
        self.curve = build_thrust_curve(cfg)
        m = cfg.mocap
        from flightstack.mavlink.signing import key_path_for, load_key

        key_path = key_path_for(cfg)
        # With a signing key, unsigned or wrongly signed poses are refused (MAVLink 2 signing, as on the GCS links).
        self.signing_key = load_key(key_path) if key_path is not None else None
        self.mocap = MocapReceiver(m.port if mocap_port is None else mocap_port, bind_address=m.bind_address,
                                   allowlist=m.allowlist, axes=m.axes, velocity_cutoff_hz=m.velocity_cutoff_hz,
                                   signing_key=self.signing_key)
        g = cfg.vehicle.gravity_mps2
        self.mailbox = Mailbox(AttitudeSetpoint(0.0, 0.0, 0.0, 0.0, g))
        self.accel_filters = tuple(FilteredDerivative(e.mocap_accel_cutoff_hz) for _ in range(3))
        self.accel_world: Vec3 = (0.0, 0.0, 0.0)  # linear acceleration from mocap (world NWU)
        self.observer = VelocityObserver(e.velocity_bandwidth_hz, cfg.vehicle.gravity_mps2,
                                         gate_m=cfg.safety.mocap_innovation_m)
        self._last_pose_seq = -1
        self._last_pose_sender_t = 0.0
        self.att_dt = DtClamp(1.0 / cfg.loops.attitude_hz)
        self.pos_dt = DtClamp(1.0 / cfg.loops.position_hz)
        self.position_task = Task("position", cfg.loops.position_hz, self.position_tick)
        self.attitude_task = Task("attitude", cfg.loops.attitude_hz, self.attitude_tick)
        # Position first: at a shared deadline the attitude tick then uses the fresh setpoint.
        self.scheduler = Scheduler(clock, [self.position_task, self.attitude_task])
        self.disarmed_pulses = tuple(cfg.output.disarmed_pulse_us for _ in cfg.vehicle.motors)
        # State read by telemetry, logs and the SITL recorder.
        self.armed = False
        self.pulses_us: tuple[float, ...] = self.disarmed_pulses
        self.thrust_n: tuple[float, ...] = tuple(0.0 for _ in cfg.vehicle.motors)
        self.u = (g, 0.0, 0.0, 0.0)
        self.saturated = False
        self.position_sp = PositionSetpoint((0.0, 0.0, 0.0))
        self.euler = (0.0, 0.0, 0.0)
        self.imu_failures = 0
        self.imu_recheck_failures = 0
        self.yaw_initialized = False
        self.last_accel: Vec3 = (0.0, 0.0, g)
        self.events: list[tuple[float, str]] = []
        self._next_recheck_s = 0.0
        # Safety: pre-arm checks and failsafes (flightstack/supervise/failsafe.py).
        sf = cfg.safety
        self.safety = FailsafeMonitor(
            SafetyParams(mocap_fresh_s=cfg.mocap.timeout_s, mocap_ride_through_s=sf.mocap_ride_through_s,
                         blind_descent_mps=sf.blind_descent_mps,
                         imu_max_consecutive_failures=sf.imu_max_consecutive_failures,
                         imu_stuck_samples=sf.imu_stuck_samples, tipover_tilt_rad=sf.tipover_tilt_rad,
                         tipover_time_s=sf.tipover_time_s, geofence_min_m=sf.geofence_min_m,
                         geofence_max_m=sf.geofence_max_m, overrun_window_s=sf.overrun_window_s,
                         overrun_max_per_window=sf.overrun_max_per_window,
                         estimator_divergence_rad=sf.estimator_divergence_rad,
                         estimator_divergence_time_s=sf.estimator_divergence_time_s,
                         sliding_trigger=sf.sliding_trigger, sliding_band=sf.sliding_band,
                         sliding_slack_s=sf.sliding_slack_s, link_hold_s=sf.link_hold_s,
                         mocap_innovation_m=sf.mocap_innovation_m,
                         mocap_max_rate_rads=sf.mocap_max_rate_rads),
            sliding=[SlidingHealth(g_, sf.sliding_trigger, sf.sliding_band, sf.sliding_slack_s)
                     for g_ in (cfg.control.attitude.ftsmc.roll, cfg.control.attitude.ftsmc.pitch)]
            if cfg.control.attitude.controller == "ftsmc" else [],
            on_event=self.event)
        self.sliding_axes = self.att_ctrl.axes[:2] if cfg.control.attitude.controller == "ftsmc" else ()
        au = sf.authority
        lam = self.allocator.effectiveness
        self.authority = AuthorityMonitor(
            AuthorityParams(residual_rads2=au.residual_rads2, time_s=au.time_s, filter_hz=au.filter_hz,
                            motor_time_constant_s=au.motor_time_constant_s, noise_factor=au.noise_factor,
                            noise_window_s=au.noise_window_s),
            motor_columns=[(lam[1][i], lam[2][i]) for i in range(len(cfg.vehicle.motors))])
        att = cfg.control.attitude
        self._u_limits = (att.torque_limit_nm / cfg.vehicle.inertia_kgm2[0],
                          att.torque_limit_nm / cfg.vehicle.inertia_kgm2[1])
        self.ground_band_m = sf.authority.ground_band_m
        de = sf.descent
        self.descent = BlindDescent(DescentParams(
            rate_mps=sf.blind_descent_mps, vz_gain_per_s=de.vz_gain_per_s, velocity_gain_per_s=de.velocity_gain_per_s,
            max_tilt_rad=de.max_tilt_rad, u1_min_frac=de.u1_min_frac, u1_max_frac=de.u1_max_frac,
            probe_frac=de.probe_frac, still_frac=de.still_frac, airborne_frac=de.airborne_frac, quiet_s=de.quiet_s,
            probe_retry_s=de.probe_retry_s, eta_margin_s=de.eta_margin_s), g)
        self._mocap_rate_q: tuple[float, float, float, float] | None = None
        self._mocap_rate_t = 0.0
        pa = sf.prearm
        self.prearm_limits = PreArmLimits(
            max_tilt_rad=pa.max_tilt_rad, max_gyro_rads=pa.max_gyro_rads,
            max_estimator_error_rad=pa.max_estimator_error_rad, max_mocap_age_s=pa.max_mocap_age_s,
            min_mocap_rate_hz=pa.min_mocap_rate_hz, max_mocap_tilt_error_rad=pa.max_mocap_tilt_error_rad,
            max_mocap_yaw_rate_error_rads=pa.max_mocap_yaw_rate_error_rads,
            max_lateness_p99_us=pa.max_lateness_p99_us)
        self._on_mocap_attitude = False
        self.mocap_att = MocapAttitude(e.mocap_rate_cutoff_hz, e.mocap_gyro_bias_tau_s)
        self.gyro_calibrated = False
        self.imu_same_samples = 0
        self._last_gyro: Vec3 = (0.0, 0.0, 0.0)
        self._last_raw_accel: Vec3 = (0.0, 0.0, 0.0)
        self._overruns_seen = 0
        self._overruns_at_start = 0
        self.last_prearm_reasons: list[str] = []
        self._last_refusal = ""
        self._landing = False
        self._mission_before_failsafe: Any = None
        self.aborted = False  # a failsafe ended the flight: the mission does not re-arm
        self._refused_since: float | None = None
        self._started = False
        self._closed = False
        self._stop = False

    # -------------------------------------------------------------------------------------------- clock

    def now_s(self) -> float:
        return self.clock.now_ns() * 1e-9

    def event(self, text: str) -> None:
        t = self.now_s()
        self.events.append((t, text))
        self.say(f"[{t:8.3f}] {text}")

    # ---------------------------------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Open the hardware in a safe order: PWM first (disarmed pulses), then IMU, calibration, mocap."""
        self.pwm.open()  # writes the disarmed pulse on every motor channel
        self.imu.open()
        bias = self.imu.calibrate_gyro(self.cfg.imu.calibration_samples)
        self.gyro_calibrated = True
        self.event(f"gyro bias calibrated: ({bias[0]:+.4f}, {bias[1]:+.4f}, {bias[2]:+.4f}) rad/s")
        sample = None
        for _ in range(20):
            sample = self.imu.read(self.now_s())
            if sample is not None:
                break
            self.clock.sleep(1.0 / self.cfg.loops.attitude_hz)
        if sample is None:
            raise RuntimeError("IMU: no sample after calibration")
        self.estimator.initialize(sample.accel_mps2, 0.0)
        self.last_accel = sample.accel_mps2
        self.mocap.open()
        self.scheduler.add_reader(self.mocap, self._on_mocap)
        self._next_recheck_s = self.now_s() + self.cfg.imu.recheck_period_s
        self.scheduler.start()
        self._started = True
        self.event(f"loops running: attitude {self.cfg.loops.attitude_hz:g} Hz, position "
                   f"{self.cfg.loops.position_hz:g} Hz, mocap UDP {self.mocap.port}")

    def _on_mocap(self) -> None:
        self.mocap.drain(self.now_s())

    def run(self, should_stop: Callable[[], bool] | None = None,
            on_tick: Callable[[Task], None] | None = None) -> None:
        """Run the loops until the mission is finished (or should_stop() is true); disarmed pulses on exit.

        on_tick(task) is called after every tick (telemetry, logs, the SITL recorder)."""
        stop = should_stop or (lambda: False)
        step = self.scheduler.step
        try:
            while not (self._stop or (self.mission.finished and not self._resumable()) or stop()
                       or (self.aborted and not self.armed)):
                task = step()
                if on_tick is not None:
                    on_tick(task)
        finally:
            self.shutdown()

    def _resumable(self) -> bool:
        """A finished failsafe landing under ground-station control gives the vehicle back to the GCS."""
        return self._landing and self._commanded_by_gcs()

    def request_stop(self) -> None:
        self._stop = True

    def request_landing(self, reason: str) -> bool:
        """Land now on the position loop and disarm on touchdown, through the setpoint source a failsafe landing
        uses (the mission in progress is set aside, as for a failsafe). For a supervisor that must end a flight
        without disarming in the air, e.g. the SITL's time-out. Returns False (and does nothing) when disarmed or
        already landing."""
        if not self.armed or self._landing:
            return False
        self.event(f"landing: {reason}")
        self._landing = True
        self._mission_before_failsafe = self.mission
        self.mission = Mission("land", [Land(self.cfg.safety.blind_descent_mps)], preflight=False)
        return True

    def shutdown(self) -> None:
        """SAFETY-CRITICAL: every exit path ends here and writes the disarmed pulse to every motor."""
        self.armed = False
        self.pulses_us = self.disarmed_pulses
        try:
            self.pwm.safe()
        finally:
            if not self._closed:
                self._closed = True
                self.mocap.close()
                self.scheduler.close()

    # ------------------------------------------------------------------------------------------ arming

    @property
    def ready(self) -> bool:
        now = self.now_s()
        return (self.mocap.latest is not None and self.mocap.age_s(now) < self.cfg.mocap.timeout_s
                and self.yaw_initialized and self.imu.consecutive_failures == 0)

    def arm(self) -> bool:
        """Arm if every pre-arm check passes; otherwise say why (once per distinct reason set) and refuse."""
        if self.armed:
            return True
        if not self.ready:
            return False
        reasons = self.prearm_reasons()
        self.last_prearm_reasons = reasons
        if reasons:
            key = re.sub(r"[-+0-9.]+", "#", "; ".join(reasons))  # the same checks failing: say it once
            if key != self._last_refusal:
                self._last_refusal = key
                self.event(f"arming refused: {'; '.join(reasons)}")
            return False
        self._last_refusal = ""
        self.att_ctrl.reset()
        self.pos_ctrl.reset()
        self.armed = True
        self.event("armed")
        return True

    def disarm(self, reason: str = "") -> None:
        if self.armed:
            self.armed = False
            self.event("disarmed" + (f" ({reason})" if reason else ""))

    @property
    def failsafe_code(self) -> int:
        """The active failsafe (flightstack.supervise.failsafe.Failsafe value; 0 = none), for the flight log."""
        return int(self.safety.state)

    # VehicleView for missions: the stack's own estimates.
    @property
    def position_m(self) -> Vec3:
        """The trusted position (world NWU, m): the newest pose while it is fresh and inside the observer's gate,
        else the observer's prediction (a short gap, a rejected glitch). Missions, the geofence and the landings
        all read this one, so a rejected pose never moves the vehicle."""
        pose = self.mocap.latest
        if pose is None:
            return (0.0, 0.0, 0.0)
        if self.now_s() - pose.t_s < self.cfg.mocap.timeout_s and not self.observer.last_rejected:
            return pose.position_m
        p = self.observer.p
        return (p[0], p[1], p[2])

    @property
    def velocity_mps(self) -> Vec3:
        return self.observer.velocity_mps

    @property
    def yaw_rad(self) -> float:
        return self.euler[2]

    # -------------------------------------------------------------------------------------------- ticks

    def attitude_tick(self, now_ns: int) -> None:
        """IMU read -> estimator -> attitude controller -> allocation -> thrust curve -> PCA9685."""
        t = now_ns * 1e-9
        sample = self.imu.read(t)
        est = self.estimator
        if sample is not None:
            dt = self.att_dt.step(sample.t_s)
            ax, ay, az = sample.accel_mps2
            finite = math.isfinite(ax + ay + az + sum(sample.gyro_rads))
            if sample.accel_mps2 == self._last_raw_accel and sample.gyro_rads == self._last_gyro:
                self.imu_same_samples += 1
            else:
                self.imu_same_samples = 0
            self._last_gyro = sample.gyro_rads
            self._last_raw_accel = sample.accel_mps2
            if finite and self.safety.trusts(Source.IMU | Source.ESTIMATE):
                # remove the linear acceleration seen by mocap, so the tilt correction sees gravity alone
                lx, ly, lz = quat_rotate_inv(est.q, self.accel_world)
                est.update(sample.gyro_rads, (ax - lx, ay - ly, az - lz), dt)
                self.observer.predict(sample.accel_mps2, est.q, dt)
            if finite and self.safety.trusts(Source.IMU):
                self.last_accel = sample.accel_mps2
        else:
            dt = self.att_dt.step(t)
            finite = True
            self.imu_failures += 1
        if sample is None or not self.safety.trusts(Source.IMU | Source.ESTIMATE):
            self.observer.coast(dt)
        pose = self.mocap.latest
        mocap_age = t - pose.t_s if pose is not None else math.inf
        fresh = mocap_age < self.cfg.mocap.timeout_s
        # a pose the accelerometer cannot explain (outside the observer's gate) is not used for yaw either, and
        # nothing of mocap is used once it is declared bad
        mocap_q = (pose.q_wxyz if fresh and not self.observer.last_rejected and self.safety.trusts(Source.MOCAP)
                   else None)
        if mocap_q is not None:
            yaw_mocap = quat_to_euler(mocap_q)[2]
            if not self.yaw_initialized:
                est.initialize(self.last_accel, yaw_mocap)
                self.yaw_initialized = True
            else:
                est.correct_yaw(yaw_mocap, dt)
        safety = self.safety
        if self.armed and safety.trusts(Source.IMU):
            safety.check_imu(t, self.imu.consecutive_failures, self.imu_same_samples, finite, fresh)
        if safety.attitude_from_mocap and not self._on_mocap_attitude:
            # The estimate just stopped being trusted: start the attitude loop afresh on the mocap attitude
            # (its integrals were built on the wrong angles).
            self._on_mocap_attitude = True
            self.att_ctrl.reset()
            self.mocap_att.reset()
            self.pos_ctrl.set_max_tilt(min(self.cfg.safety.degraded_max_tilt_rad,
                                           self.cfg.control.position.max_tilt_rad))
        if safety.attitude_from_mocap:
            # IMU failed or the estimator diverged: the attitude loop flies on the mocap attitude
            # (flightstack.estimate.mocap_attitude: the gyro less a bias learned against mocap while the IMU answers)
            ma = self.mocap_att
            imu_ok = sample is not None and finite and safety.trusts(Source.IMU)
            if imu_ok:
                ma.gyro(sample.gyro_rads)
            if mocap_q is not None:
                ma.pose(pose.seq, mocap_q, pose.sender_t_s)
            if ma.euler is not None:
                self.euler = ma.euler
            rates = ma.rates(imu_ok)
        else:
            roll, pitch, yaw = est.euler()
            self.euler = (roll, pitch, yaw)
            rates = euler_rates_from_body(roll, pitch, est.rates_rads)
        if self.armed:
            q = est.q
            # tilt from the attitude the loop flies on (the estimate may be the thing that failed)
            tilt = tilt_of(mocap_q) if safety.attitude_from_mocap and mocap_q is not None else tilt_of(q)
            if safety.attitude_source == Source.NONE:
                tilt = 0.0  # nothing to measure it with; the monitor is disarming anyway
            safety.check_attitude(t, tilt, _tilt_between(q, mocap_q) if mocap_q is not None else None,
                                  self.observer.innovation_m)
            overruns = self.attitude_task.stats.overruns + self.position_task.stats.overruns
            safety.check_overruns(t, overruns - self._overruns_seen)
            self._overruns_seen = overruns
            if self.sliding_axes:
                roll_ax, pitch_ax = self.sliding_axes
                safety.check_sliding(t, (roll_ax.s, pitch_ax.s))
            if safety.action == Action.DISARM:
                self.disarm(f"failsafe {safety.state.name.lower()}")
                self.aborted = True
        sp: AttitudeSetpoint = self.mailbox.value
        u2, u3, u4 = self.att_ctrl.update(self.euler, rates, sp, dt)
        if safety.yaw_released:
            u4 = 0.0  # authority lost: every motor's thrust goes to roll, pitch and collective (the yaw spins)
        result = self.allocator.allocate(sp.u1_mps2, u2, u3, u4)
        self.u = result.achieved
        self.saturated = result.saturated
        self.thrust_n = result.thrust_n
        pulses = self.curve.pulses_from_thrusts(result.thrust_n)
        # SAFETY-CRITICAL output gate: motors get the disarmed pulse unless the vehicle is armed.
        if not self.armed:
            pulses = self.disarmed_pulses
            self.att_ctrl.reset()
        self.pulses_us = pulses
        self.pwm.write_pulses(pulses)
        if self.armed and sample is not None and finite and safety.trusts(Source.IMU | Source.ACTUATORS):
            # body rates: the estimator's (bias-corrected gyro) while trusted, else the gyro less the bias learned
            # against mocap (flightstack.estimate.mocap_attitude)
            if safety.trusts(Source.ESTIMATE):
                body_rates = est.rates_rads
            else:
                g, b = sample.gyro_rads, self.mocap_att.bias
                body_rates = (g[0] - b[0], g[1] - b[1], g[2] - b[2])
            self._check_authority(t, result.achieved, u2, u3, result.saturated, body_rates, dt)
        if t >= self._next_recheck_s and safety.trusts(Source.IMU):
            self._next_recheck_s = t + self.cfg.imu.recheck_period_s
            if self.imu.check_config():
                self.imu_recheck_failures += 1
                self.event("IMU configuration changed: re-configuring")
                try:
                    self.imu.configure()
                except (OSError, RuntimeError) as exc:  # counted; the IMU failsafe decides what follows
                    self.event(f"IMU re-configuration failed: {exc}")

    def position_tick(self, now_ns: int) -> None:
        """Newest pose -> mission setpoint -> position controller -> attitude setpoint + U1 (mailbox)."""
        t = now_ns * 1e-9
        dt = self.pos_dt.step(t)
        g = self.cfg.vehicle.gravity_mps2
        pose = self.mocap.latest
        mocap_age = t - pose.t_s if pose is not None else math.inf
        fresh = mocap_age < self.cfg.mocap.timeout_s
        if fresh and pose.seq != self._last_pose_seq:
            interval = pose.sender_t_s - self._last_pose_sender_t
            if self._last_pose_seq < 0 or not 0.0 < interval < self.cfg.mocap.timeout_s:
                self.observer.reset(pose.position_m, self.observer.velocity_mps if self.armed
                                    else self.mocap.velocity_mps)
            else:
                self.observer.correct(pose.position_m, interval)
                if self.armed and self.safety.trusts(Source.MOCAP):
                    self.safety.check_mocap_consistency(t, self.observer.innovation_m)
                    self._check_mocap_rate(t, pose)
            self._last_pose_seq = pose.seq
            self._last_pose_sender_t = pose.sender_t_s
        elif not fresh:
            self._last_pose_seq = -1
        if fresh and self.mocap.velocity_valid:
            vx, vy, vz = self.mocap.velocity_mps
            fx, fy, fz = self.accel_filters
            self.accel_world = (fx.update(vx, dt), fy.update(vy, dt), fz.update(vz, dt))
        else:
            self.accel_world = (0.0, 0.0, 0.0)
            for f in self.accel_filters:
                f.reset()
        safety = self.safety
        if self.armed and safety.trusts(Source.MOCAP):
            safety.check_mocap(t, mocap_age)
            if pose is not None and safety.trusts(Source.MOCAP):
                # the filtered position (a pose the observer rejected is not believed), never the raw pose
                safety.check_geofence(t, self.position_m)
        self._apply_failsafe(t)
        mission = self.mission
        sp = mission.update(t, self)
        self.position_sp = sp
        # want_armed: True = the setpoint source asks to arm, False = to disarm, None = no opinion (the GCS decides)
        want = mission.want_armed
        if want is True and not self.armed and self.auto_arm and not self.aborted:
            if self.arm():
                self._refused_since = None
            elif self._refused_since is None:
                self._refused_since = t
            elif t - self._refused_since > self.ARM_GIVE_UP_S:
                self.event(f"mission abandoned: arming refused for {self.ARM_GIVE_UP_S:g} s")
                self.aborted = True
        elif want is False and self.armed:
            self.disarm("mission: landed" if mission.phase in ("done", "land") or mission.finished else "mission")
        if not self.armed:
            if self.safety.state != Failsafe.NONE and self._on_ground():
                self.safety.reset()
                self.descent.reset()
                self.authority.reset()
                self._on_mocap_attitude = False
                self.pos_ctrl.set_max_tilt(self.cfg.control.position.max_tilt_rad)
            self.pos_ctrl.reset()
            self.mailbox.put(AttitudeSetpoint(t, 0.0, 0.0, self.euler[2], g))
            return
        if safety.action == Action.BLIND_DESCENT:
            self.mailbox.put(self._blind_descent(t, dt))
            return
        if pose is None:
            self.pos_ctrl.reset()
            self.mailbox.put(AttitudeSetpoint(t, 0.0, 0.0, self.euler[2], g))
            return
        # A short mocap gap, or a pose outside the observer's gate, is ridden through on the prediction.
        position = self.position_m
        out = self.pos_ctrl.update(position, self.observer.velocity_mps, sp, dt, t)
        override = getattr(mission, "attitude_override", None)
        att = override(t) if override is not None else None
        if att is not None:
            # Attitude experiment: the phase commands roll/pitch; the position loop keeps the altitude only
            # (U1 from u_z of (6) and (2): u_z + g = cos(phi) cos(theta) U1).
            roll, pitch, roll_rate, pitch_rate = att[:4]
            if len(att) > 4:  # the source commands the collective thrust too (offboard attitude)
                u1 = att[4]
            else:
                c = max(0.5, math.cos(roll) * math.cos(pitch))
                u1 = (self.pos_ctrl.u_virtual[2] + g) / c
            out = AttitudeSetpoint(t, roll, pitch, sp.yaw_rad, u1, roll_rate, pitch_rate, 0.0)
        self.mailbox.put(out)

    # --------------------------------------------------------------------------------------- failsafes

    def _apply_failsafe(self, t: float) -> None:
        """Switch the setpoint source when a failsafe asks for a landing (once)."""
        action = self.safety.action
        if action == Action.LAND and not self._landing:
            self._landing = True
            self._mission_before_failsafe = self.mission
            self.mission = Mission("failsafe-land", [Land(self.cfg.safety.blind_descent_mps)], preflight=False)
        elif self._landing and self.mission.finished and not self.armed and self._commanded_by_gcs():
            # Landed and disarmed by the failsafe: a vehicle flown from a ground station stays up and listening
            # (the GCS sees the failsafe in STATUSTEXT and may fly again once it clears); a scripted mission ends.
            self.mission = self._mission_before_failsafe
            self._landing = False

    def _blind_descent(self, t: float, dt: float) -> AttitudeSetpoint:
        """No position: flightstack.supervise.descent.BlindDescent on the observer's inertial velocity and the accelerometer;
        disarm on the touchdown it detects."""
        d = self.descent
        if not d.started:
            d.start(t, self.observer.p[2])
        cmd = d.update(t, self.observer.velocity_mps, self.last_accel, self.euler[2])
        if cmd.touchdown:
            self.disarm("failsafe: touchdown in blind descent")
            self.aborted = True
        return AttitudeSetpoint(t, cmd.roll_rad, cmd.pitch_rad, self.euler[2], cmd.u1_mps2)

    def _commanded_by_gcs(self) -> bool:
        return hasattr(self._mission_before_failsafe, "set_mode")

    def _on_ground(self) -> bool:
        return self.mocap.latest is None or self.position_m[2] < 0.1

    def _check_authority(self, t: float, achieved: tuple[float, ...], u2: float, u3: float, saturated: bool,
                         rates: Vec3, dt: float) -> None:
        """Loss of control authority (safety.AuthorityMonitor): airborne only, where the ground cannot push."""
        if self.position_m[2] < self.ground_band_m:
            self.authority.reset()
            return
        lim_r, lim_p = self._u_limits
        limited = saturated or abs(u2) >= 0.999 * lim_r or abs(u3) >= 0.999 * lim_p
        if self.authority.update(achieved[1], achieved[2], rates[0], rates[1], limited, dt):
            m = self.authority.suspect_motor()
            rx, ry = self.authority.residual
            self.pos_ctrl.set_max_tilt(min(self.cfg.safety.degraded_max_tilt_rad,
                                           self.cfg.control.position.max_tilt_rad))
            self.safety.check_authority(t, True, f"angular acceleration {math.hypot(rx, ry):.1f} rad/s^2 short of "
                                        "the command while saturated" +
                                        (f"; motor {m + 1} weakest" if m is not None else "") +
                                        ": landing with yaw released")

    def _check_mocap_rate(self, t: float, pose: Any) -> None:
        """Attitude change between consecutive poses, over the sender's time step (safety.check_mocap_rate)."""
        q = pose.q_wxyz
        if self._mocap_rate_q is not None and pose.sender_t_s > self._mocap_rate_t:
            h = pose.sender_t_s - self._mocap_rate_t
            self.safety.check_mocap_rate(t, _angle_between(self._mocap_rate_q, q) / h)
        self._mocap_rate_q, self._mocap_rate_t = q, pose.sender_t_s

    def prearm_reasons(self) -> list[str]:
        now = self.now_s()
        pose = self.mocap.latest
        age = self.mocap.age_s(now)
        mocap_tilt = tilt_of(pose.q_wxyz) if pose is not None and age < self.cfg.mocap.timeout_s else None
        recent = self.attitude_task.stats.recent.at(self.clock.now_ns())  # the last 0.5-1 s, not since start
        return prearm_failures(
            self.prearm_limits, imu_ok=self.imu.consecutive_failures == 0 and self.imu.samples > 0,
            gyro_calibrated=self.gyro_calibrated, accel=self.last_accel, gyro=self.estimator.rates_rads,
            est_tilt_rad=tilt_of(self.estimator.q), mocap_age_s=age, mocap_rate_hz=self.mocap.rate_hz,
            mocap_tilt_rad=mocap_tilt, mocap_yaw_rate_rads=None, lateness_p99_us=recent.quantile(0.99),
            overruns_recent=recent.overruns,
            failsafe=self.safety.state,
            inside_geofence=pose is None or _inside(pose.position_m, self.cfg.safety))


def _inside(p: Vec3, sf: Any) -> bool:
    return all(lo <= v <= hi for v, lo, hi in zip(p, sf.geofence_min_m, sf.geofence_max_m))


def _tilt_between(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """Angle (rad) between the body z axes of two attitudes: how far apart they say "up" is. Yaw is left out: the
    estimate's heading follows mocap by design, and a fast yaw (a vehicle that gave yaw up) shows mocap's latency
    as a heading difference that says nothing of the tilt the loops depend on."""
    ax = 2.0 * (a[1] * a[3] + a[0] * a[2]), 2.0 * (a[2] * a[3] - a[0] * a[1]), 1.0 - 2.0 * (a[1] ** 2 + a[2] ** 2)
    bx = 2.0 * (b[1] * b[3] + b[0] * b[2]), 2.0 * (b[2] * b[3] - b[0] * b[1]), 1.0 - 2.0 * (b[1] ** 2 + b[2] ** 2)
    c = ax[0] * bx[0] + ax[1] * bx[1] + ax[2] * bx[2]
    return math.acos(max(-1.0, min(1.0, c)))


def _angle_between(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    d = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    return 2.0 * math.acos(min(1.0, d))



def run_on_hardware(args: Any, cfg: Config) -> int:
    """`flightstack run`: the runtime on the Pi with smbus2 and the real clock. SIGINT/SIGTERM -> disarmed, exit 0."""
    from drivers.bus import BusUnavailableError, open_smbus
    from drivers.mpu9250 import ImuError
    from drivers.pca9685 import PwmError
    from flightstack.tools.cli_common import startup_failure
    from flightstack.runtime.clock import RealClock
    from flightstack.config import BindError
    from flightstack.setpoints.missions import MissionError, load_mission

    try:
        if args.mission == "gcs":
            from flightstack.setpoints.ground_station import GcsMission

            mission = GcsMission.from_config(cfg)
        else:
            mission = load_mission(args.mission)
    except MissionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        bus = open_smbus(cfg.imu.bus)
    except BusUnavailableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    clock = RealClock(spin_us=0.0)
    from flightstack.mavlink.endpoint import attach_endpoint
    from flightstack.mavlink.signing import KeyFileError

    tlog = args.tlog or (str(Path(args.log) / time.strftime("mavlink-%Y%m%d-%H%M%S.tlog")) if args.log else None)
    try:  # nothing is written to the chips before stack.start(): only the bus needs closing on a failure here
        stack = FlightStack(cfg, bus, clock, mission, auto_arm=args.auto_arm)
        endpoint = attach_endpoint(stack, cfg, links=args.mavlink or None, tlog_path=tlog)
    except KeyFileError as exc:  # the key file changed since the configuration was checked
        bus.close()
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BindError as exc:
        bus.close()
        return startup_failure(exc)
    except BaseException:
        bus.close()
        raise

    def on_signal(signum: int, frame: Any) -> None:
        stack.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    from flightstack.runtime.realtime import DEFAULT_FIFO_PRIORITY, apply_realtime, freeze_gc_after_warmup
    from flightstack.runtime.sdnotify import SdNotifier

    notifier = SdNotifier.from_env()
    warmup_ticks = int(cfg.loops.attitude_hz)  # 1 s of attitude ticks, then freeze the garbage collector
    log = None
    try:
        try:
            stack.start()  # PWM disarmed, IMU configured and checked, gyro calibrated at rest
        except (BindError, ImuError, PwmError) as exc:  # the finally below leaves the outputs disarmed
            return startup_failure(exc)
        rt = apply_realtime(DEFAULT_FIFO_PRIORITY, None, True, True)
        stack.event(rt.summary())
        for w in rt.warnings:
            stack.event("warning: " + w)
        if args.log:
            from flightstack.io.flightlog import FlightLogWriter, run_metadata

            log = FlightLogWriter(Path(args.log) / time.strftime("run-%Y%m%d-%H%M%S"), cfg.n_motors,
                                  metadata=run_metadata(cfg, mission=args.mission)).open()
        notifier.ready()  # READY=1 once the self-tests passed and the loops run; the watchdog starts now
        notifier.status(rt.short_summary())


        def on_tick(task: Task) -> None:
            notifier.watchdog_if_due(clock.now_ns())  # WATCHDOG=1 from the control loop itself
            endpoint.on_tick(task)
            if log is not None:
                log.on_tick(stack, task)
            if rt.gc_pending and task is stack.attitude_task and task.stats.ticks >= warmup_ticks:
                freeze_gc_after_warmup(rt)
                stack.event(rt.summary())

        stack.run(on_tick=on_tick)
    finally:
        notifier.stopping()
        if stack.pwm.is_open:
            stack.shutdown()
        else:  # the PCA9685 never opened (it did not answer): nothing can be written to it; close the rest
            stack.mocap.close()
            stack.scheduler.close()
        endpoint.close()
        if log is not None:
            log.close()
        bus.close()
    return 0


def tilt_of(q: tuple[float, float, float, float]) -> float:
    """Angle between body z and world z (rad)."""
    w, x, y, z = q
    c = 1.0 - 2.0 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, c)))
