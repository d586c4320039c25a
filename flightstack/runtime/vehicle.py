"""The runtime shell: the stages of a tick wired to the chips, the mocap socket and two loops on one thread.

Built by `flightstack.runtime.build.build_vehicle` (the one composition root); the same `Vehicle` flies on the Pi
(smbus2 bus, real clock) and in SITL (emulated bus, simulated clock). Nothing here imports `sim`.

Each tick is a short sequence of stage calls, in a fixed order, meeting only through messages:

attitude tick (200 Hz)
    sense      IMU burst read -> `ImuHealth`                                       (sense/imu.py)
    estimate   the filter and the observer on the sample; the mocap heading        (estimate/stage.py)
    supervise  IMU health, tip-over, estimate vs mocap, overruns, sliding (15)     (supervise/supervisor.py)
    control    the attitude the supervisor trusts -> (18) -> U2, U3, U4            (control/stage.py)
    actuate    allocation (3b), thrust curve, output gate -> `MotorOutput`, PWM    (actuate/stage.py)
    supervise  the write's health, control authority
    snapshot
position tick (120 Hz)
    estimate   the newest pose corrects the observer; the trusted position
    supervise  mocap consistency and age, the geofence; the failsafe's setpoint source
    setpoints  the active source's position setpoint; arming requests             (setpoints/)
    control    position loop (6), (16), (17) -> attitude setpoint + U1 (mailbox), or the blind descent
    snapshot

Position loop timing: the position task runs on its own 120 Hz absolute deadline and uses the newest pose, rather
than running on pose arrival. A fixed period keeps the integral and filtered-derivative terms of (6) on the
discretisation they were tuned for and makes the schedule independent of network jitter (mocap over Wi-Fi arrives
in bursts); the pose age is measured and checked instead.

After every tick the vehicle holds one frozen `Snapshot` (flightstack/messages.py): telemetry, the flight log, the
SITL recorder, the experiments and the run summary read it and `report()`, nothing else of the runtime.
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

from drivers.mpu9250 import Mpu9250
from drivers.pca9685 import Pca9685
from flightstack.actuate.stage import Actuator, MotorOutput
from flightstack.config import Config
from flightstack.control.attitude import AttitudeController
from flightstack.control.stage import Control
from flightstack.estimate.stage import StateEstimator
from flightstack.estimate.latency import PoseLatencyEstimator
from flightstack.io.mocap import MocapReceiver
from flightstack.messages import AttitudeTick, AxisTrace, PositionSetpoint, PositionTick, Snapshot, Vec3
from flightstack.rotation import angle_between, tilt_of
from flightstack.runtime.scheduler import Clock, Scheduler, Task, TaskStats
from flightstack.sense.imu import ImuSense
from flightstack.setpoints.selector import SetpointSelector
from flightstack.setpoints.source import SetpointSource
from flightstack.supervise.failsafe import ACTUATORS_BIT, Action, Failsafe, Source
from flightstack.supervise.failsafe import ESTIMATE_BIT as _ESTIMATE
from flightstack.supervise.failsafe import IMU_BIT as _IMU
from flightstack.supervise.failsafe import MOCAP_BIT as _MOCAP
from flightstack.supervise.failsafe import bits_and as _AND
from flightstack.supervise.supervisor import Supervisor

EVENTS_MAX = 1000  # events kept in memory (the log and STATUSTEXT have them all)
SAFE_WRITE_ATTEMPTS = 200  # shutdown's disarmed-pulse writes while the chip refuses them: 1 s at 200 Hz
ARM_GIVE_UP_S = 10.0  # a setpoint source that cannot arm for this long is abandoned (its pre-arm reasons were said)
_NAN3 = (math.nan, math.nan, math.nan)
# The ticks' trust checks use failsafe.py's plain-int bits and `bits_and` (imported above as _IMU, _AND, ...): an
# IntFlag `|` costs ~1.4 µs here (a Pi ten times that), several per tick.
_IMU_ACTUATORS = _IMU | ACTUATORS_BIT
_IMU_ESTIMATE = _IMU | _ESTIMATE
_BLIND_DESCENT = Action.BLIND_DESCENT
_SOURCE_ESTIMATE = int(Source.ESTIMATE)  # what `attitude_source` says while the estimate is trusted
_new = tuple.__new__  # the per-tick NamedTuples built without their generated __new__'s extra call


@dataclass(slots=True)  # slots: step() reads its attributes every tick
class DtClamp:
    """dt from sample timestamps, clamped to [lo, hi] x nominal; every clamp is counted.

    nominal_s, lo and hi are fixed at construction: the bounds lo x nominal and hi x nominal [s] are formed then
    (`lo_s`, `hi_s`: the same products step() once formed per tick)."""

    nominal_s: float
    lo: float = 0.5
    hi: float = 2.0
    clamps: int = 0
    last_t_s: float | None = None
    lo_s: float = field(init=False)
    hi_s: float = field(init=False)

    def __post_init__(self) -> None:
        self.lo_s = self.lo * self.nominal_s
        self.hi_s = self.hi * self.nominal_s

    def step(self, t_s: float) -> float:
        last, self.last_t_s = self.last_t_s, t_s
        if last is None:
            return self.nominal_s
        dt = t_s - last
        lo, hi = self.lo_s, self.hi_s
        if dt < lo or dt > hi:
            self.clamps += 1
            return lo if dt < lo else hi
        return dt


class Hardware(NamedTuple):
    """The chips behind the I2C bus."""

    imu: Mpu9250
    pwm: Pca9685


class EventLog:
    """Events with their stack time: said at once (log, STATUSTEXT through the endpoint), the last EVENTS_MAX kept."""

    __slots__ = ("clock", "say", "items", "total")

    def __init__(self, clock: Clock, say: Callable[[str], None]):
        self.clock = clock
        self.say = say
        self.items: deque[tuple[float, str]] = deque(maxlen=EVENTS_MAX)
        self.total = 0  # events said since start (the kept ones are the last min(total, EVENTS_MAX))

    def __call__(self, text: str) -> None:
        t = self.clock.now_ns() * 1e-9
        self.items.append((t, text))
        self.total += 1
        self.say(f"[{t:8.3f}] {text}")

    def since(self, seen: int) -> tuple[int, list[tuple[float, str]]]:
        """(total, the events after the first `seen` that are still kept, oldest first): a reader that keeps the
        total it got never sees an event twice, and loses only what fell out of the last EVENTS_MAX."""
        new = min(self.total - seen, len(self.items))
        return self.total, (list(self.items)[-new:] if new > 0 else [])

    def __iter__(self) -> Iterator[tuple[float, str]]:
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)

    def __bool__(self) -> bool:  # an event log is there even before its first event
        return True


@dataclass(slots=True)  # slots: both ticks read and set its flags several times
class FlightState:
    """The shell's own flags."""

    auto_arm: bool
    armed: bool = False
    aborted: bool = False  # a failsafe ended the flight: the setpoint source does not re-arm
    stop_requested: bool = False
    closed: bool = False
    gyro_calibrated: bool = False
    refused_since: float | None = None
    last_refusal: str = ""
    last_prearm_reasons: list[str] = field(default_factory=list)
    next_recheck_s: float = 0.0
    recheck_failures: int = 0
    max_tilt_rad: float = math.nan  # the position loop's tilt limit last applied
    tilt_degraded: bool | None = None  # `Supervisor.degraded` when it was applied (None: never)


class Loops(NamedTuple):
    scheduler: Scheduler
    attitude_task: Task
    position_task: Task
    attitude_dt: DtClamp
    position_dt: DtClamp


@dataclass(frozen=True)
class VehicleReport:
    """What a run summary or SYS_STATUS needs beyond the per-tick snapshot (read on demand, not per tick)."""

    loops: dict[str, TaskStats]
    dt_clamps: dict[str, int]
    mocap_counters: Any  # flightstack.io.mocap.MocapCounters (read-only use)
    imu_failures: int
    imu_consecutive_failures: int
    imu_recheck_failures: int
    pwm_consecutive_failures: int
    events: tuple[tuple[float, str], ...]
    failsafes: tuple[tuple[float, str, str], ...]  # (t, failsafe, action)
    aborted: bool
    stop_requested: bool
    imu_glitches: int = 0  # samples the sense stage did not use (sense/imu.py: physically impossible steps)


class Vehicle:
    """See the module docstring. Build with `build_vehicle`; `start()` opens the hardware, `run()` flies."""

    def __init__(self, cfg: Config, clock: Clock, events: EventLog, auto_arm: bool, *, hardware: Hardware,
                 mocap: MocapReceiver, signing_key: bytes | None, sense: ImuSense, estimate: StateEstimator,
                 supervisor: Supervisor, control: Control, actuate: Actuator, setpoints: SetpointSelector,
                 latency: PoseLatencyEstimator):
        self.cfg = cfg
        self.clock = clock
        self.event = events
        self.hw = hardware
        self.mocap = mocap
        self.signing_key = signing_key  # the MAVLink 2 key poses are checked with (the SITL emitter signs with it)
        self.sense = sense
        self.estimate = estimate
        self.supervisor = supervisor
        self.control = control
        self.actuate = actuate
        self.setpoints = setpoints
        # The mocap pose delay measured against the gyro: fed here, read by the pre-arm check and the snapshot.
        self.latency = latency
        self._latency_seq = -1  # the last pose fed to it
        self._pose_off: float | None = None  # that pose's attitude against the trusted estimate's (rad; None: no estimate)
        self._compensate_delay = cfg.estimator.mocap_delay_compensation
        self.state = FlightState(auto_arm)
        position_task = Task("position", cfg.loops.position_hz, self.position_tick)
        attitude_task = Task("attitude", cfg.loops.attitude_hz, self.attitude_tick)
        # Position first: at a shared deadline the attitude tick then uses the fresh setpoint.
        self.loops = Loops(Scheduler(clock, [position_task, attitude_task]), attitude_task, position_task,
                           DtClamp(1.0 / cfg.loops.attitude_hz), DtClamp(1.0 / cfg.loops.position_hz))
        self.snapshot = self._first_snapshot()
        # Read by both ticks, hoisted here (fixed for the vehicle's life: the configuration is not reloaded in flight).
        self._mocap_timeout_s = cfg.mocap.timeout_s
        # The loops' statistics, read by every armed attitude tick (the overruns); each task keeps its stats object.
        self._attitude_stats = attitude_task.stats
        self._position_stats = position_task.stats

    # ------------------------------------------------------------------------------------------------ lifecycle

    def now_s(self) -> float:
        return self.clock.now_ns() * 1e-9

    def start(self) -> None:
        """Open the hardware in a safe order: PWM first (disarmed pulses), then IMU, calibration, mocap."""
        imu, cfg = self.hw.imu, self.cfg
        self.hw.pwm.open()  # writes the disarmed pulse on every motor channel
        imu.open()
        bias = imu.calibrate_gyro(cfg.imu.calibration_samples)
        self.state.gyro_calibrated = True
        self.event(f"gyro bias calibrated: ({bias[0]:+.4f}, {bias[1]:+.4f}, {bias[2]:+.4f}) rad/s")
        sample = None
        for _ in range(20):
            sample = imu.read(self.now_s())
            if sample is not None:
                break
            self.clock.sleep(1.0 / cfg.loops.attitude_hz)
        if sample is None:
            raise RuntimeError("IMU: no sample after calibration")
        self.estimate.initialize(sample)
        self.mocap.open()
        self.loops.scheduler.add_reader(self.mocap, self._on_mocap)
        self.state.next_recheck_s = self.now_s() + cfg.imu.recheck_period_s
        self.loops.scheduler.start()
        self.event(f"loops running: attitude {cfg.loops.attitude_hz:g} Hz, position "
                   f"{cfg.loops.position_hz:g} Hz, mocap UDP {self.mocap.port}")

    def _on_mocap(self) -> None:
        self.mocap.drain(self.now_s())

    def add_reader(self, fileobj: Any, callback: Callable[[], None]) -> None:
        """Another socket served by the loop between deadlines (the MAVLink links)."""
        self.loops.scheduler.add_reader(fileobj, callback)

    def run(self, should_stop: Callable[[], bool] | None = None,
            on_tick: Callable[[Task], None] | None = None) -> None:
        """Run the loops until the flight is over (or should_stop() is true); disarmed pulses on exit.

        on_tick(task) is called after every tick (telemetry, logs, the SITL recorder: they read `snapshot`)."""
        stop = should_stop or (lambda: False)
        step = self.loops.scheduler.step
        st = self.state
        try:
            while not (st.stop_requested or stop() or self._flight_over()):
                task = step()
                if on_tick is not None:
                    on_tick(task)
        finally:
            self.shutdown()

    def _flight_over(self) -> bool:
        """The setpoint source finished, or a failsafe ended the flight and the vehicle is disarmed — and the last
        PWM write was acknowledged: while the chip refuses writes its outputs may still hold a throttle pulse, so
        the loops go on writing the disarmed pulse every tick until one is acknowledged (a stop request or a
        signal still ends the run at once; `shutdown` then retries)."""
        st = self.state
        return (self.setpoints.finished or (st.aborted and not st.armed)) and self.hw.pwm.consecutive_failures == 0

    def request_stop(self) -> None:
        self.state.stop_requested = True

    def request_landing(self, reason: str) -> bool:
        """Land now on the position loop and disarm on touchdown, through the setpoint source a failsafe landing
        uses (the source in progress is set aside, as for a failsafe). For a supervisor that must end a flight
        without disarming in the air, e.g. the SITL's time-out. Returns False (and does nothing) when disarmed or
        already landing."""
        if not self.state.armed or self.setpoints.landing:
            return False
        self.event(f"landing: {reason}")
        return self.setpoints.request_landing()

    def shutdown(self) -> None:
        """SAFETY-CRITICAL: every exit path ends here and writes the disarmed pulse to every motor."""
        st = self.state
        st.armed = False
        try:
            if self.hw.pwm.is_open:  # never opened (it did not answer): nothing of ours was written to it
                self._write_safe()
        finally:
            if not st.closed:
                st.closed = True
                self.mocap.close()
                self.loops.scheduler.close()

    def _write_safe(self) -> None:
        """The disarmed pulse, retried once per attitude period up to SAFE_WRITE_ATTEMPTS times while the chip
        refuses it (a NACKing PCA9685 keeps its last pulses); said if it never answered (the systemd unit's
        ExecStopPost tries again)."""
        pwm, period = self.hw.pwm, 1.0 / self.cfg.loops.attitude_hz
        for attempt in range(SAFE_WRITE_ATTEMPTS):
            if pwm.safe():
                return
            if attempt + 1 < SAFE_WRITE_ATTEMPTS:
                self.clock.sleep(period)
        self.event(f"outputs: the disarmed pulse was not acknowledged after {SAFE_WRITE_ATTEMPTS} writes")

    # ---------------------------------------------------------------------------------------------- arming

    @property
    def armed(self) -> bool:
        return self.state.armed

    @property
    def ready(self) -> bool:
        return (self.mocap.latest is not None and self.mocap.age_s(self.now_s()) < self.cfg.mocap.timeout_s
                and self.estimate.yaw_initialized and self.hw.imu.consecutive_failures == 0)

    def arm(self) -> bool:
        """Arm if every pre-arm check passes; otherwise say why (once per distinct reason set) and refuse."""
        st = self.state
        if st.armed:
            return True
        if not self.ready:
            return False
        reasons = self.prearm_reasons()
        st.last_prearm_reasons = reasons
        if reasons:
            key = re.sub(r"[-+0-9.]+", "#", "; ".join(reasons))  # the same checks failing: say it once
            if key != st.last_refusal:
                st.last_refusal = key
                self.event(f"arming refused: {'; '.join(reasons)}")
            return False
        st.last_refusal = ""
        self.control.reset_attitude()
        self.control.position_ctrl.reset()
        loops = self.loops
        # the overruns so far are the ground's (the pre-arm check judged the recent ones): the in-flight check
        # counts from here, or a busy hour on the ground is a LOOP_OVERRUN at the first armed tick
        self.supervisor.arming(loops.attitude_task.stats.overruns + loops.position_task.stats.overruns)
        st.armed = True
        self.event("armed")
        return True

    def disarm(self, reason: str = "") -> None:
        if self.state.armed:
            self.state.armed = False
            self.event("disarmed" + (f" ({reason})" if reason else ""))

    def kill(self, reason: str) -> None:
        """SAFETY-CRITICAL: motors off now, and the kill failsafe latched until re-armed on the ground."""
        if self.state.armed:
            self.supervisor.monitor.kill(self.now_s())
        self.disarm(reason)

    def prearm_reasons(self) -> list[str]:
        """Every reason the vehicle must not arm now, in words a pilot reads (empty: clear to arm)."""
        now = self.now_s()
        pose, est, cfg = self.mocap.latest, self.estimate, self.cfg
        age = self.mocap.age_s(now)
        fresh = pose is not None and age < cfg.mocap.timeout_s
        recent = self.loops.attitude_task.stats.recent.at(self.clock.now_ns())  # the last 0.5-1 s, not since start
        sf = cfg.safety
        return self.supervisor.prearm_reasons(
            imu_ok=self.hw.imu.consecutive_failures == 0 and self.hw.imu.samples > 0,
            gyro_calibrated=self.state.gyro_calibrated, accel=est.last_accel, gyro=est.ahrs.rates_rads,
            est_tilt_rad=tilt_of(est.ahrs.q), mocap_age_s=age, mocap_rate_hz=self.mocap.rate_hz,
            mocap_tilt_rad=tilt_of(pose.q_wxyz) if fresh else None,
            mocap_yaw_rate_rads=est.mocap_yaw_rate_rads if fresh else None,
            lateness_p99_us=recent.quantile(0.99), overruns_recent=recent.overruns,
            inside_geofence=pose is None or all(lo <= v <= hi for v, lo, hi in zip(
                pose.position_m, sf.geofence_min_m, sf.geofence_max_m)),
            mocap_latency_s=self.latency.latency_s,
            mocap_stamped_latency_s=self.latency.stamps.latency_s if self.latency.stamps.stamped else math.nan)

    # ------------------------------------------------------------------------- setpoint sources' view of it

    @property
    def position_m(self) -> Vec3:
        """The trusted position (world NWU, m): estimate/stage.py `trusted_position`."""
        return self.estimate.trusted_position(self.mocap.latest, self.now_s())

    @property
    def velocity_mps(self) -> Vec3:
        return self.estimate.observer.velocity_mps

    @property
    def yaw_rad(self) -> float:
        return self.estimate.euler[2]

    # ------------------------------------------------------------------------------------------ attitude tick

    def attitude_tick(self, now_ns: int) -> None:
        """sense -> estimate -> supervise -> control -> actuate -> supervise the actuation -> snapshot.

        Per-tick cost is paid 200 times a second, ten times over on a Pi: the objects are read into locals once,
        the trust checks are the monitor's with plain-int sources (an IntFlag `|` or member lookup costs more than
        the check), and what only matters armed is evaluated only armed (`Supervisor.flight` returns None
        disarmed, and its arguments have no side effects)."""
        t = now_ns * 1e-9
        st, sup, est, ctrl = self.state, self.supervisor, self.estimate, self.control
        mon = sup.monitor  # its `distrusted` bits change inside the tick: read where each check is made
        imu_dev = self.hw.imu
        sample = imu_dev.read(t)  # sense
        imu = self.sense.update(sample, imu_dev.consecutive_failures)
        if not imu.sample_ok:
            sample = None  # a glitch (sense/imu.py): the tick runs as if the read had failed
        finite = imu.finite
        if sample is not None:
            if finite:
                self.latency.add_gyro(sample.t_s, sample.gyro_rads)
            dt = self.loops.attitude_dt.step(sample.t_s)
        else:
            dt = self.loops.attitude_dt.step(t)
        d = mon.distrusted
        est.imu(sample, finite, not _AND(d, _IMU), not _AND(d, _ESTIMATE), dt)  # estimate
        pose = self.mocap.latest
        fresh = (t - pose.t_s if pose is not None else math.inf) < self._mocap_timeout_s
        mocap_q = est.heading(pose, fresh, not _AND(mon.distrusted, _MOCAP), dt)
        if sup.sensors(t, st.armed, imu, fresh):  # supervise
            # The estimate just stopped being trusted: the attitude loop starts afresh on the mocap attitude
            # (its integrals were built on the wrong angles).
            ctrl.reset_attitude()
            est.restart_fallback()
        if sup.degraded is not st.tilt_degraded:  # `_apply_tilt_limit`'s change test, without its call per tick
            self._apply_tilt_limit()
        if st.armed:
            overruns = self._attitude_stats.overruns + self._position_stats.overruns
            reason = sup.flight(t, True, est.ahrs.q, mocap_q, est.observer.innovation_m, overruns, ctrl.sliding_s())
            if reason is not None:
                self.disarm(reason)
                st.aborted = True
        imu_ok = sample is not None and finite and not _AND(mon.distrusted, _IMU)
        # control, on what is trusted (the monitor's attitude_from_mocap needs the estimate distrusted, and
        # yaw_released is the actuators' bit: tested here, the property calls only when it matters)
        d = mon.distrusted
        rates = est.attitude(_AND(d, _ESTIMATE) != 0 and mon.attitude_from_mocap, sample, imu_ok, mocap_q, pose)
        u2, u3, u4 = ctrl.attitude(est.euler, rates, dt, _AND(d, ACTUATORS_BIT) != 0)
        armed = st.armed
        out = self.actuate.update(ctrl.mailbox.value.u1_mps2, u2, u3, u4, armed)  # actuate
        if not armed:
            ctrl.reset_attitude()
        write_ok = self.hw.pwm.write_pulses(out.pulses_us)
        self._supervise_actuation(t, sample, finite, write_ok, out, u2, u3, dt)
        if t >= st.next_recheck_s:
            self._recheck_imu(t)
        self._attitude_snapshot(sample, imu, out)

    def _supervise_actuation(self, t: float, sample: Any, finite: bool, write_ok: bool, out: MotorOutput,
                             u2: float, u3: float, dt: float) -> None:
        sup, st = self.supervisor, self.state
        if st.armed and sample is not None and finite and not _AND(sup.monitor.distrusted, _IMU_ESTIMATE):
            # the heading the gyro turned, for the mocap heading's check (supervise/heading.py), whatever the
            # actuators' state: a landing with yaw released turns the vehicle, and mocap sees it turn
            e = self.estimate.euler
            sup.heading.gyro(sample.gyro_rads, e[0], e[1], dt)
        if not (st.armed and sample is not None and finite and not _AND(sup.monitor.distrusted, _IMU_ACTUATORS)):
            sup.output(t, st.armed, write_ok)
        else:
            # body rates: the estimator's (bias-corrected gyro) while trusted, else the gyro less the bias learned
            # against mocap (estimate/mocap_attitude.py)
            if not _AND(sup.monitor.distrusted, _ESTIMATE):
                body = self.estimate.ahrs.rates_rads
            else:
                g, b = sample.gyro_rads, self.estimate.fallback.bias
                body = (g[0] - b[0], g[1] - b[1], g[2] - b[2])
            # the trusted height at the tick's time t (the `position_m` property reads the clock again: on the Pi a
            # few µs later, in SITL the same instant)
            height = self.estimate.trusted_position(self.mocap.latest, t)[2]
            # output + authority_check (False: the output check just distrusted the actuators, no authority check)
            if sup.actuation(t, write_ok, out.u, u2, u3, out.saturated, body, height, dt) and \
                    sup.degraded is not st.tilt_degraded:
                self._apply_tilt_limit()

    def _recheck_imu(self, t: float) -> None:
        """Sense, every imu.recheck_period_s: the MPU-9250's configuration registers read back."""
        st = self.state
        if t >= st.next_recheck_s and self.supervisor.trusts(Source.IMU):
            st.next_recheck_s = t + self.cfg.imu.recheck_period_s
            if self.hw.imu.check_config():
                st.recheck_failures += 1
                self.event("IMU configuration changed: re-configuring")
                try:
                    self.hw.imu.configure()
                except (OSError, RuntimeError) as exc:  # counted; the IMU failsafe decides what follows
                    self.event(f"IMU re-configuration failed: {exc}")

    def _apply_tilt_limit(self) -> None:
        """The position loop's tilt limit: gentler while a failsafe lands on a degraded source (the limit is a
        function of `Supervisor.degraded` alone, so the ticks call this only when that flag changed)."""
        sup = self.supervisor
        self.state.tilt_degraded = sup.degraded
        tilt = sup.max_tilt_rad
        if tilt != self.state.max_tilt_rad:
            self.state.max_tilt_rad = tilt
            self.control.set_max_tilt(tilt)

    # ------------------------------------------------------------------------------------------ position tick

    def position_tick(self, now_ns: int) -> None:
        """estimate -> supervise -> setpoints -> control (position loop, or the blind descent) -> snapshot.

        The trusted position is read once, after the estimate and the pose checks: nothing later in the tick moves
        the observer or the pose it is made of."""
        t = now_ns * 1e-9
        dt = self.loops.position_dt.step(t)
        st, sup, est, mocap, ctrl = self.state, self.supervisor, self.estimate, self.mocap, self.control
        mocap.service(t)  # NatNet: CONNECT until Motive answers, then KEEPALIVE (the MAVLink input: nothing)
        pose = mocap.latest
        latency = self.latency
        if pose is not None and pose.seq != self._latency_seq:
            self._latency_seq = pose.seq
            # the pose's attitude against the trusted estimate's: a lone outlier frame (estimator.mocap_attitude_gate_deg)
            # is fed neither to the delay search nor to the heading check, and is told from a lasting jump (supervisor)
            off = None if _AND(sup.monitor.distrusted, _IMU_ESTIMATE) else angle_between(pose.q_wxyz, est.ahrs.q)
            self._pose_off = off
            if off is None or off <= est.attitude_gate_rad:
                latency.add_pose(pose.t_s, pose.q_wxyz, pose.sender_t_s)
        latency.update(t)  # a few lags of the delay search per tick
        if est.use_latency(latency.trusted_s, self._compensate_delay):  # one latency: measured or configured
            self.event(f"mocap latency: flying on {est.latency_s * 1e3:.1f} ms "
                       f"({'measured against the gyro' if est.latency_measured else 'estimator.mocap_latency_s'})")
        age = t - pose.t_s if pose is not None else math.inf
        fresh = age < self._mocap_timeout_s
        # Mocap declared bad (MOCAP_INCONSISTENT, ...) while it still streams corrects nothing: the observer coasts on
        # the accelerometer, as the blind descent expects, and the tilt correction gets no mocap acceleration.
        if est.position(pose, fresh and not _AND(sup.monitor.distrusted, _MOCAP), st.armed, mocap.velocity_mps,
                        mocap.velocity_valid, dt):  # estimate
            sup.heading.latency_s = est.latency_s  # the heading check compares at capture time
            sup.pose(t, st.armed, pose, est.observer.innovation_m, self._pose_off)  # supervise
        position_m = est.trusted_position(mocap.latest, t)  # the `position_m` property at the tick's time t
        sup.position(t, st.armed, age, pose is not None, position_m, latency.flight_s, latency.stamps.stamped)
        setpoints = self.setpoints
        mon = sup.monitor
        setpoints.on_action(mon.action, st.armed)
        source = setpoints.active  # setpoints
        sp = source.update(t, self)
        self._arming(t, source)
        yaw = est.euler[2]  # control
        if not st.armed:
            if sup.failsafe != Failsafe.NONE and (pose is None or position_m[2] < 0.1):
                sup.ground_reset()  # disarmed on the ground
                self._apply_tilt_limit()
            ctrl.idle(t, yaw)
        elif mon.action == _BLIND_DESCENT:
            obs = est.observer
            att_sp, touchdown = sup.descend(t, obs.p[2], obs.velocity_mps, est.last_accel, yaw)
            if touchdown:
                self.disarm("failsafe: touchdown in blind descent")
                st.aborted = True
            ctrl.post(att_sp)
        elif pose is None:
            ctrl.idle(t, yaw)
        else:
            # A short mocap gap, or a pose outside the observer's gate, is ridden through on the prediction.
            ctrl.position(t, dt, position_m, est.observer.velocity_mps, sp, source.attitude_override(t),
                          est.accel_world_mps2)
        self._position_snapshot(sp, pose, t, source.phase, position_m)

    def _arming(self, t: float, source: SetpointSource) -> None:
        """The setpoint source's request: True = arm, False = disarm, None = no opinion (the GCS decides)."""
        st = self.state
        want = source.want_armed
        if want is True and not st.armed and st.auto_arm and not st.aborted:
            if self.arm():
                st.refused_since = None
            elif st.refused_since is None:
                st.refused_since = t
            elif t - st.refused_since > ARM_GIVE_UP_S:
                self.event(f"mission abandoned: arming refused for {ARM_GIVE_UP_S:g} s")
                st.aborted = True
        elif want is False and st.armed:
            self.disarm("mission: landed" if source.phase in ("done", "land") or source.finished else "mission")

    # --------------------------------------------------------------------------------------------- snapshot

    def _attitude_snapshot(self, sample: Any, imu: Any, out: MotorOutput) -> None:
        est, prev, ctrl = self.estimate, self.snapshot, self.control
        ahrs = est.ahrs
        mon = self.supervisor.monitor
        t_s = self.loops.attitude_dt.last_t_s
        u, thrust_n, pulses_us, saturated = out
        # the attitude source: the estimate while it is trusted (its bit, without the property's call), else the
        # monitor's verdict (the mocap attitude or none)
        source = _SOURCE_ESTIMATE if not _AND(mon.distrusted, _ESTIMATE) else int(mon.attitude_source)
        a = _new(AttitudeTick, (t_s, est.euler, ahrs.rates_rads, ahrs.q, ctrl.mailbox.value, ctrl.attitude_traces(),
                                u, thrust_n, pulses_us, saturated, est.last_accel,
                                sample.gyro_rads if sample is not None else prev.attitude.gyro_rads,
                                imu.consecutive_failures, imu.failures, source))
        self.snapshot = _new(Snapshot, ("attitude", t_s, self.state.armed, int(mon.state), int(mon.action), a,
                                        prev.position))

    def _position_snapshot(self, sp: PositionSetpoint, pose: Any, t: float, phase: str, position_m: Vec3) -> None:
        est, ctrl = self.estimate, self.control
        pc = ctrl.position_ctrl
        t_s = self.loops.position_dt.last_t_s
        if pose is None:
            pose_p, age = _NAN3, math.nan
        else:
            pose_p, age = pose.position_m, t_s - pose.t_s
        p = _new(PositionTick, (t_s, pose_p, age, position_m, est.observer.velocity_mps, sp, ctrl.position_traces(),
                                pc.u_virtual, ctrl.mailbox.value.u1_mps2, pc.tilt_limited, pc.thrust_limited, phase,
                                self.latency.latency_s))
        mon = self.supervisor.monitor
        self.snapshot = _new(Snapshot, ("position", t, self.state.armed, int(mon.state), int(mon.action),
                                        self.snapshot.attitude, p))

    def _first_snapshot(self) -> Snapshot:
        g = self.cfg.vehicle.gravity_mps2
        zero = AxisTrace(0.0, 0.0, 0.0, 0.0, 0.0)
        idle = self.actuate.idle
        a = AttitudeTick(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), self.control.mailbox.value,
                         (zero, zero, zero), idle.u, idle.thrust_n, idle.pulses_us, False, (0.0, 0.0, g),
                         (0.0, 0.0, 0.0), 0, 0, int(Source.ESTIMATE))
        p = PositionTick(0.0, _NAN3, math.nan, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), PositionSetpoint((0.0, 0.0, 0.0)),
                         (zero, zero, zero), (0.0, 0.0, 0.0), g, False, False, "init")
        return Snapshot("position", 0.0, False, 0, 0, a, p)

    def report(self) -> VehicleReport:
        loops = self.loops
        hw = self.hw
        return VehicleReport(
            loops={t.name: t.stats for t in (loops.attitude_task, loops.position_task)},
            dt_clamps={"attitude": loops.attitude_dt.clamps, "position": loops.position_dt.clamps},
            mocap_counters=self.mocap.counters, imu_failures=self.sense.failures,
            imu_consecutive_failures=hw.imu.consecutive_failures, imu_recheck_failures=self.state.recheck_failures,
            pwm_consecutive_failures=hw.pwm.consecutive_failures, events=tuple(self.event),
            failsafes=tuple(self.supervisor.monitor.history), aborted=self.state.aborted,
            stop_requested=self.state.stop_requested, imu_glitches=self.sense.glitches)

    # ------------------------------------------------------------------------------------------ public hooks

    def swap_attitude_controller(self, ctrl: AttitudeController, sliding_gains: list) -> None:
        """Fly `ctrl` (reset) from the next attitude tick on; the sliding-variable health check follows its
        finite-time roll and pitch gains (`sliding_gains`, [] for another controller kind)."""
        self.control.swap_attitude_controller(ctrl)
        self.supervisor.set_sliding_gains(sliding_gains)

    @property
    def setpoint_source(self) -> SetpointSource:
        """The source that flies now (the user's, or a failsafe's landing)."""
        return self.setpoints.active

    @property
    def pulses_us(self) -> tuple[float, ...]:
        """Per-motor pulses (µs) the outputs hold now: the last tick's, or the disarmed pulse once shut down."""
        return self.actuate.disarmed_pulses if self.state.closed else self.snapshot.attitude.pulses_us

    @property
    def last_prearm_reasons(self) -> list[str]:
        """The pre-arm failures of the last refused arm() (empty if it passed or none was tried)."""
        return self.state.last_prearm_reasons

    @property
    def failsafe(self) -> tuple[Failsafe, Action]:
        """(state, action) of the failsafe monitor now (between ticks too: a link check may change them)."""
        mon = self.supervisor.monitor
        return mon.state, mon.action

    def check_link(self, now_s: float, lost: bool) -> None:
        """The ground-station link check (hold, then land after safety.link_hold_s) with the endpoint's verdict."""
        self.supervisor.monitor.check_link(now_s, lost)

    @property
    def loop_tasks(self) -> tuple[Task, Task]:
        """(attitude, position): the loops' tasks, for their `stats` (lateness, compute, overruns)."""
        return self.loops.attitude_task, self.loops.position_task
