"""`flightstack sitl`: the unmodified runtime against the simulated world.

`emulated_vehicle` is the one place the simulator wires a vehicle: the world and the `Vehicle` (built by the
composition root, flightstack.runtime.build) on its emulated bus. `Sitl` adds the simulated clock and flies it:
`Sitl.run` is the one place a SITL flight starts and ends (the command, the experiments, the benchmarks and the MAVLink test harness `sim/sitl_mavlink.py` all fly through it).
It records the truth beside what the stack saw (the recorder reads both after each tick; the stack never sees the
truth), lets the world run on after the flight code stops, and summarises the flight. `run_sitl(args, cfg)` is the
command (the command line loads `cfg`); it hands the flight log's path back, and the command line plots it (--plot).
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from flightstack.config import Config
from flightstack.setpoints.missions import Mission, load_mission
from flightstack.rotation import quat_to_euler, wrap_pi
from flightstack.rotation import tilt_of
from flightstack.runtime.build import build_vehicle
from flightstack.runtime.scheduler import Clock, Task
from flightstack.runtime.vehicle import Vehicle
from sim.world.faults import Fault, FaultInjector
from sim.world.lockstep import SimClock
from sim.world.world import InitialState, World

ATT_COLUMNS = ("t", "armed", "x", "y", "z", "roll", "pitch", "yaw", "est_roll", "est_pitch", "est_yaw",
               "sp_roll", "sp_pitch", "sp_yaw", "u1", "u2", "u3", "u4", "saturated")
POS_COLUMNS = ("t", "phase", "x", "y", "z", "vx", "vy", "vz", "sp_x", "sp_y", "sp_z", "mocap_x", "mocap_y",
               "mocap_z")


#: Raw rows the default recorder keeps per loop: the last 60 s of the 200 Hz attitude loop (100 s of the 120 Hz
#: position loop); about 15 MB. The summary does not need them (it streams into accumulators).
DEFAULT_MAX_ROWS = 12_000
_SWITCH_INTERVAL_S = 0.0002  # GIL switch interval in real time (see Sitl.__init__)


class ExactSum:
    """A running float sum without rounding error (Shewchuk's partials, as math.fsum): a mean over a 45-minute
    flight is the same number as the mean of the whole array would be, with a handful of floats of state."""

    __slots__ = ("partials", "n")

    def __init__(self) -> None:
        self.partials: list[float] = []
        self.n = 0

    def add(self, x: float) -> None:
        self.n += 1
        partials = self.partials
        i = 0
        for y in partials:
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo:
                partials[i] = lo
                i += 1
            x = hi
        partials[i:] = [x]

    def mean(self) -> float:
        return math.fsum(self.partials) / self.n if self.n else math.nan


class _Track:
    """Tracking error |p - p_sp| (m) during one phase: exact sum, max, count."""

    __slots__ = ("sum", "max")

    def __init__(self) -> None:
        self.sum = ExactSum()
        self.max = 0.0


class Recorder:
    """Truth beside the stack's view after every tick, in bounded memory.

    What the summary needs is streamed into running accumulators: the tracking error per phase (exact sum, max),
    the airborne estimator error (exact sums of squares) and the largest airborne tilt. The raw rows (ATT_COLUMNS,
    POS_COLUMNS, pulses) are kept for `arrays()` in rings of the last `max_rows` ticks of each loop; `max_rows=None`
    keeps every row (short runs that want whole arrays: the experiments). The full record of a long flight goes to
    the flight log (`--log`).
    """

    def __init__(self, max_rows: int | None = DEFAULT_MAX_ROWS):
        self.max_rows = max_rows
        self.att_rows: deque[tuple] = deque(maxlen=max_rows)
        self.pos_rows: deque[tuple] = deque(maxlen=max_rows)
        self.pulse_rows: deque[tuple] = deque(maxlen=max_rows)
        self.phases: dict[str, int] = {}
        self.phase_changes: deque[tuple[str, float]] = deque(maxlen=1000)  # (phase, t_s) at each change
        self.ticks = {"attitude": 0, "position": 0}
        self.tracking: dict[str, _Track] = {}  # by phase name, in the order the phases were first seen
        self.est_sq = (ExactSum(), ExactSum())  # airborne (est - true)² of roll and pitch, deg²
        self.max_tilt: tuple[float, float] | None = None  # (roll, pitch) of the largest airborne tilt, rad
        self._max_tilt_h = -1.0
        self._phase = ""

    def phase_id(self, name: str) -> int:
        return self.phases.setdefault(name, len(self.phases))

    def on_tick(self, task: Task, stack: Vehicle, world: World) -> None:
        """After each tick: the truth from the world beside the vehicle's snapshot (nothing else of the stack)."""
        plant = world.plant
        t = world.t_ns * 1e-9
        snap = stack.snapshot
        if snap.loop == "attitude":
            self.ticks["attitude"] += 1
            a = snap.attitude
            roll, pitch, yaw = quat_to_euler(plant.q_wxyz)
            er, ep, ey = a.euler_rad
            sp = a.setpoint
            u = a.u
            x, y, z = plant.position_m
            armed = snap.armed
            self.att_rows.append((t, float(armed), x, y, z, roll, pitch, yaw, er, ep, ey, sp.roll_rad,
                                  sp.pitch_rad, sp.yaw_rad, u[0], u[1], u[2], u[3], float(a.saturated)))
            self.pulse_rows.append(a.pulses_us)
            # Airborne samples only: at touchdown the ground, not the controller, moves the vehicle.
            if armed and z > 0.05:
                e_roll = math.degrees(wrap_pi(er - roll))
                e_pitch = math.degrees(ep - pitch)
                self.est_sq[0].add(e_roll * e_roll)
                self.est_sq[1].add(e_pitch * e_pitch)
                h = math.hypot(roll, pitch)
                if h > self._max_tilt_h:
                    self._max_tilt_h = h
                    self.max_tilt = (roll, pitch)
        else:
            self.ticks["position"] += 1
            ps = snap.position
            x, y, z = plant.position_m
            vx, vy, vz = plant.velocity_mps
            sp = ps.setpoint.position_m
            m = ps.position_m
            phase = ps.phase
            if phase != self._phase:
                self._phase = phase
                self.phase_changes.append((phase, t))
            self.pos_rows.append((t, float(self.phase_id(phase)), x, y, z, vx, vy, vz, sp[0], sp[1],
                                  sp[2], m[0], m[1], m[2]))
            dx, dy, dz = x - sp[0], y - sp[1], z - sp[2]
            err = math.sqrt(dx * dx + dy * dy + dz * dz)
            track = self.tracking.get(phase)
            if track is None:
                track = self.tracking[phase] = _Track()
            track.sum.add(err)
            if err > track.max:
                track.max = err

    def tracking_error(self, phases: tuple[str, ...] = ("circle", "hold", "goto", "step")) -> dict[str, dict]:
        """Mean and max tracking error (m) during each of these phases that was flown."""
        return {name: {"mean_m": round(tr.sum.mean(), 4), "max_m": round(tr.max, 4)}
                for name, tr in self.tracking.items() if name in phases and tr.sum.n}

    def estimator_rms_deg(self) -> dict[str, float] | None:
        """RMS of the estimator's roll and pitch error (deg) over the airborne attitude ticks; None if none."""
        r, p = self.est_sq
        if not r.n:
            return None
        return {"roll": round(math.sqrt(r.mean()), 3), "pitch": round(math.sqrt(p.mean()), 3)}

    def max_tilt_deg(self) -> float | None:
        if self.max_tilt is None:
            return None
        return round(float(np.degrees(np.hypot(*self.max_tilt))), 2)

    def arrays(self) -> dict[str, np.ndarray]:
        """The rows held (all of them with max_rows=None, else the last max_rows per loop) as arrays."""
        att = np.array(self.att_rows, dtype=float).reshape(-1, len(ATT_COLUMNS))
        pos = np.array(self.pos_rows, dtype=float).reshape(-1, len(POS_COLUMNS))
        out = {f"att_{c}": att[:, i] for i, c in enumerate(ATT_COLUMNS)}
        out.update({f"pos_{c}": pos[:, i] for i, c in enumerate(POS_COLUMNS)})
        out["att_pulses_us"] = np.array(self.pulse_rows, dtype=float)
        return out


class EmulatedVehicle(NamedTuple):
    """The unmodified Vehicle on the emulated bus of a simulated world, with the clock it runs on."""

    world: World
    clock: Clock
    stack: Vehicle


def emulated_vehicle(cfg: Config, mission: Mission, seed: int, *, initial: InitialState | None = None,
                     clock: Clock | None = None, realtime: bool = False, mocap_port: int = 0,
                     log: Callable[[str], None] | None = None, auto_arm: bool = True,
                     wrap_bus: Callable[[Any], Any] | None = None, speedup: float = 1.0) -> EmulatedVehicle:
    """The one place the simulator wires a vehicle: a new World (seeded; at rest on the ground at `initial`,
    default the origin at sim.initial_yaw_rad) and the Vehicle on its emulated I2C bus, not started.

    clock: the stack's clock; None = the world's SimClock, in lockstep or (realtime) paced to the wall clock.
    `flightstack bench jitter` passes a RealClock and never advances the world. mocap_port: the stack's mocap
    receiver (0 = any free port, so concurrent SITLs do not collide). log: the stack's event lines. speedup: real
    time at N x the wall clock (1..20)."""
    if initial is None:
        initial = InitialState(euler_rad=(0.0, 0.0, cfg.sim.initial_yaw_rad))
    world = World(cfg, seed, initial)
    if cfg.sim.mocap.protocol == "natnet":  # the stack's NatNet client is pointed at the emulated Motive
        cfg = _natnet_server_at(cfg, world.open_natnet_server())
    if clock is None:
        clock = SimClock(world, realtime=realtime, speedup=speedup)
    bus = world.bus if wrap_bus is None else wrap_bus(world.bus)  # wrap_bus: the inputs recording's tap
    stack = build_vehicle(cfg, bus, clock, mission, mocap_port=mocap_port, log=log, auto_arm=auto_arm)
    return EmulatedVehicle(world, clock, stack)


def _natnet_server_at(cfg: Config, command_port: int) -> Config:
    """cfg with the NatNet server at 127.0.0.1:command_port (the SITL's Motive listens on an ephemeral port)."""
    natnet = dataclasses.replace(cfg.mocap.natnet, server_address="127.0.0.1", command_port=command_port)
    return dataclasses.replace(cfg, mocap=dataclasses.replace(cfg.mocap, natnet=natnet))


class Sitl:
    """One SITL flight: world + clock + the unmodified Vehicle. `run()` is the one place a SITL flight is
    started and ended (`flightstack sitl`, the experiments, the benchmarks and the MAVLink harness all use it)."""

    def __init__(self, cfg: Config, mission: Mission, seed: int | None = None, lockstep: bool = True,
                 initial: InitialState | None = None, mocap_port: int = 0, quiet: bool = True,
                 faults: list[Fault] | None = None, log_dir: str | Path | None = None, fault_clock: str = "loops",
                 speedup: float = 1.0):
        self.cfg = cfg
        self.seed = cfg.sim.seed if seed is None else seed
        if not lockstep:
            # Real time measures lateness on the wall clock. A test or demo may run a ground station in another
            # thread of this process; with the default 5 ms GIL switch interval a busy thread holds the loops off
            # for a whole attitude period (an overrun the Pi's single-threaded loop would not see). 0.2 ms makes
            # the GIL a small share of the lateness. Process-wide, left set (it only makes threads switch sooner).
            sys.setswitchinterval(min(sys.getswitchinterval(), _SWITCH_INTERVAL_S))
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.messages: deque[str] = deque(maxlen=1000)  # the stack's event lines (the newest)
        # With a log directory the raw inputs are recorded too (BASE.inputs.bin, flightstack/io/inputs.py), from
        # the first I2C read on: `flightstack replay BASE` feeds them back through the stack.
        self.inputs = None
        if log_dir is not None:
            from flightstack.io.inputs import InputRecorder

            self.inputs = InputRecorder(Path(log_dir) / f"sitl-{mission.name}-seed{self.seed}", {})
        self.world, self.clock, self.stack = emulated_vehicle(
            cfg, mission, self.seed, initial=initial, realtime=not lockstep, mocap_port=mocap_port, log=self._log,
            wrap_bus=self.inputs.bus if self.inputs is not None else None, speedup=speedup)
        if self.inputs is not None:
            from flightstack.config.loader import config_to_dict

            self.inputs.header = {"config": config_to_dict(self.stack.cfg), "mission": mission.name,
                                  "seed": self.seed, "lockstep": lockstep}
            self.stack.mocap.tap = self.inputs.mocap
        self.mission = mission  # the flight's own mission (the stack swaps in a landing source when it lands)
        self.recorder = Recorder()
        self.disarms: deque[dict[str, Any]] = deque(maxlen=100)  # every disarm: when, how, airborne, height
        self.end_landing_t_s: float | None = None  # when the time-out / --duration asked for a landing
        self.stop_state: dict[str, Any] = {}
        self.stop_reason: str | None = None  # set by request_stop
        self.run_on_s = 0.0
        self._was_armed = False
        self.hooks: list[Callable[[Task], None]] = []  # called with each task after every tick (MAVLink, tests)
        self.endpoint: Any = None  # the MAVLink endpoint attach_mavlink opened, if any
        self.faults = FaultInjector(list(faults or ()), imu_address=cfg.imu.address, realtime=not lockstep,
                                    pwm_address=cfg.pwm.address)
        # A fault's T counts from the loops' start ("loops", the API's and the reference flights') or on the stack
        # clock of the summary, the flight log and the events ("stack", `flightstack sitl --fault`).
        if fault_clock not in ("loops", "stack"):
            raise ValueError(f"fault_clock = {fault_clock!r}: expected 'loops' or 'stack'")
        self.fault_clock = fault_clock
        self.faults_never_fired: list[str] = []
        self.loops_start_t_s: float | None = None
        self.log_dir = log_dir
        self.flight_log = None
        self._status_next = 0.0

    def _log(self, text: str) -> None:
        self.messages.append(text)
        if not self.quiet:
            print(f"\r\033[K{text}" if self.tty else text, file=sys.stderr)

    def request_stop(self, reason: str = "signal") -> None:
        """End the flight at the next tick: disarmed pulses, the run-on, the summary (stop reason `reason`).
        Only sets flags, so a signal handler or another thread (a test harness) may call it."""
        self.stop_reason = reason
        self.stack.request_stop()

    def run(self, duration_s: float | None = None, timeout_s: float = 300.0, landing_timeout_s: float = 60.0,
            on_start: Callable[[], None] | None = None) -> dict[str, Any]:
        """Fly until the mission ends (or a failsafe ends it, `request_stop` or a signal stops it, the vehicle
        crashes), then let the world run on until the vehicle rests on the ground, and summarise.

        duration_s / timeout_s (s of simulated time from the start of the loops): at that time a vehicle still
        armed is landed through `Vehicle.request_landing` (the failsafe landing's setpoint source) and the run
        ends once it is down and disarmed; landing_timeout_s later the run ends regardless (the run-on then shows
        the fall). No time-out disarms a flying vehicle; timeout_s = inf flies until something else ends it.
        on_start: called once the loops are about to run (after the start-up and the gyro calibration).
        A start-up failure (a socket, the IMU calibration at rest) is raised with the outputs disarmed.
        """
        # Real time mirrors `flightstack run`'s process set-up where it matters for timing: no collector pauses in
        # the loops (a full collection takes ~25 ms here: an overrun). The collection runs before the loops are
        # armed, the freeze right after (it costs nothing); nothing in the loops or the world creates reference
        # cycles, so memory stays bounded. Undone when the run ends.
        freeze_gc = self.clock.realtime
        gc_was_enabled = gc.isenabled()
        self._start(freeze_gc)
        t0 = self.world.t_ns * 1e-9
        t_end = (t0 + duration_s) if duration_s is not None else t0 + timeout_s
        self.loops_start_t_s = t0
        self._check_fault_times(t0, t_end)
        error: BaseException | None = None
        log = notifier = None
        flew = False
        try:
            log = self._open_log()
            from flightstack.runtime.sdnotify import SdNotifier

            notifier = SdNotifier.from_env()  # the same READY/WATCHDOG protocol as `flightstack run` under systemd
            notifier.ready()
            if on_start is not None:
                on_start()
            flew = True  # from here on the stack's run() ends in its shutdown (disarmed pulses), however it ends
            self.stack.run(self._stop_condition(t_end, duration_s, landing_timeout_s),
                           self._tick_handler(t0, log, notifier))
        except BaseException as exc:  # the outputs are disarmed (below if the loops never ran); re-raised
            error = exc
            raise
        finally:
            self._end_loops(flew, freeze_gc, gc_was_enabled, notifier, log)
            self._record_stop(error, duration_s, t_end)
        # The world runs on without the flight code, motors at what the PCA9685 outputs (the disarmed pulse),
        # until the vehicle rests on the ground: a disarm in the air shows as the fall and impact it causes.
        self.run_on_s = self.world.run_on_until_rest()
        if not self.quiet and self.tty:
            print("\r\033[K", end="", file=sys.stderr)
        summary = self.summary(timed_out=self.stop_state["reason"] == "time-out")
        summary["stopped_at_duration"] = duration_s is not None and not self.mission.finished
        return summary

    def _check_fault_times(self, t0: float, t_end: float) -> None:
        """Before the loops: say which faults can never fire (scheduled at or after the end of the run) and which
        start with the loops (scheduled before them, on the stack clock); the summary lists the first kind."""
        origin = t0 if self.fault_clock == "loops" else 0.0
        for f in list(getattr(self.faults, "pending", None) or ()):
            if not isinstance(f, Fault):  # an injector of a test's own (hostile traffic) schedules what it likes
                continue
            t = origin + f.t_s
            spec = f"{f.kind}@{f.t_s:g}"
            if t >= t_end:
                self.faults_never_fired.append(spec)
                self._warn(f"warning: --fault {spec}: at t = {t:.2f} s, but the run ends at t = {t_end:.2f} s "
                           f"(the loops started at {t0:.2f} s): it will never fire")
            elif t < t0:
                self._warn(f"warning: --fault {spec}: before the loops start (t = {t0:.2f} s, after the gyro "
                           f"calibration): it starts with them")

    def _warn(self, text: str) -> None:
        self.messages.append(text)
        print(text, file=sys.stderr)

    def _end_loops(self, flew: bool, froze_gc: bool, gc_was_enabled: bool, notifier: Any, log: Any) -> None:
        """After the loops (or a failure between the start-up and the loops: the log directory, say): outputs
        disarmed, the collector as it was, the systemd notifier, the world's sockets and the log closed."""
        if not flew:
            self.stack.shutdown()
        if self.inputs is not None:
            self.inputs.close(self.world.t_ns * 1e-9)
        if froze_gc:
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()
        if notifier is not None:
            notifier.stopping()
            notifier.close()
        self.world.close()
        if log is not None:
            log.close()

    def _start(self, freeze_gc: bool) -> None:
        """Start the stack (PWM at the disarmed pulse, IMU configured and its gyro calibrated at rest, the loops
        armed), switch the mocap system on and tie the lockstep clock to its stream. A start-up that fails
        leaves the outputs disarmed and the world closed, then raises."""
        stack, world = self.stack, self.world
        if freeze_gc:
            gc.collect()
        try:
            stack.start()
        except BaseException:
            if stack.hw.pwm.is_open:  # opened first, so the chip holds the disarmed pulse: written again, closed
                stack.shutdown()
            world.close()
            raise
        if freeze_gc:
            gc.freeze()
            gc.disable()
        world.connect_mocap(stack.mocap.port, signing_key=stack.signing_key)
        self.clock.attach(world.datagrams_sent, lambda: stack.mocap.counters.datagrams_read)

    def _tick_handler(self, t0: float, log: Any, notifier: Any) -> Callable[[Task], None]:
        """What runs after every tick, in this order: the systemd watchdog, the hooks (MAVLink), the recorder,
        the flight log, the faults, the disarm bookkeeping, the status line. Locals for speed (the hot path of a
        lockstep run)."""
        stack, world, rec = self.stack, self.world, self.recorder
        faults, hooks, disarms, plant = self.faults, self.hooks, self.disarms, world.plant
        fault_t0 = t0 if self.fault_clock == "loops" else 0.0
        inputs = self.inputs
        from flightstack.io.inputs import tick_outputs, tick_record
        wall_ns = time.monotonic_ns
        self._was_armed = stack.armed

        def on_tick(task: Task) -> None:
            notifier.watchdog_if_due(wall_ns())
            for hook in hooks:
                hook(task)
            rec.on_tick(task, stack, world)
            if inputs is not None:
                inputs.tick(stack.snapshot.loop, tick_outputs(tick_record(stack.snapshot)))
            if log is not None:
                snap = stack.snapshot
                if snap.loop == "attitude":
                    log.attitude_row(snap, task, (*plant.position_m, *quat_to_euler(plant.q_wxyz)))
                else:
                    log.position_row(snap, task, (*plant.position_m, *plant.velocity_mps))
            if faults.pending or faults.active:
                faults.step(world, fault_t0)
            armed = stack.armed
            if armed != self._was_armed:
                self._was_armed = armed
                if not armed:
                    disarms.append(self._disarm_record("in flight"))
            if (not self.quiet and self.tty and stack.snapshot.loop == "position"
                    and world.t_ns * 1e-9 >= self._status_next):
                self._status_next = world.t_ns * 1e-9 + 0.25
                self._status()

        return on_tick

    def _stop_condition(self, t_end: float, duration_s: float | None,
                        landing_timeout_s: float) -> Callable[[], bool]:
        """The run's own end (the stack ends it too: mission finished, failsafe, request_stop): a crash, or the
        time being up on the ground; time up in the air lands first and waits landing_timeout_s at most."""
        stack, world, plant = self.stack, self.world, self.world.plant

        def should_stop() -> bool:
            if plant.crashed:
                return True
            t = world.t_ns * 1e-9
            if t < t_end:
                return False
            if not stack.armed:
                return True
            if self.end_landing_t_s is None:  # time is up in the air: land first, the run ends on the ground
                self.end_landing_t_s = t
                reason = "--duration reached" if duration_s is not None else "SITL time-out"
                stack.request_landing(reason)
                if self.inputs is not None:  # a command to the vehicle: replayed at the same point
                    self.inputs.command("request_landing", reason)
            return t >= self.end_landing_t_s + landing_timeout_s

        return should_stop

    def _record_stop(self, error: BaseException | None, duration_s: float | None, t_end: float) -> None:
        """How the run ended: the disarm by the stop (if it ended armed) and the reason, before the run-on."""
        world, plant = self.world, self.world.plant
        report = self.stack.report()
        armed_at_stop = self._was_armed
        if armed_at_stop:  # the run ended armed: the stack's shutdown has just disarmed the motors
            self.disarms.append(self._disarm_record("by the stop" if error is None else "by an error"))
        t_stop = world.t_ns * 1e-9
        if error is not None:
            reason = f"error: {type(error).__name__}"
        elif plant.crashed:
            reason = "crash"
        elif self.stop_reason is not None:  # request_stop: a signal (`flightstack sitl`) or a harness
            reason = self.stop_reason
        elif self.mission.finished:
            reason = "mission finished"
        elif self.stack.setpoints.pilot_landed:
            reason = "landed by the ground station"
        elif self.end_landing_t_s is not None or t_stop >= t_end:
            reason = "--duration" if duration_s is not None else "time-out"
        elif report.aborted:
            reason = "failsafe" if report.failsafes else "mission abandoned: arming refused"
        else:
            reason = "failsafe landing"
        self.stop_state = {"t_s": round(t_stop, 3), "reason": reason, "armed": armed_at_stop,
                           "airborne": not plant.on_ground, "height_m": round(plant.position_m[2], 3)}

    def _disarm_record(self, how: str) -> dict[str, Any]:
        plant = self.world.plant
        return {"t_s": round(self.world.t_ns * 1e-9, 3), "how": how, "airborne": not plant.on_ground,
                "height_m": round(plant.position_m[2], 3)}

    def attach_mavlink(self, links: list[str], **kw: Any) -> Any:
        """The MAVLink endpoint on the stack (`attach_endpoint`, as `flightstack run` does; kw: its keyword
        arguments), its `udpout:` links through world-side relays (so a `gcs-loss` fault can cut them), served
        after every tick. Returns the endpoint; `close_mavlink` closes it and the relays."""
        from flightstack.mavlink.endpoint import attach_endpoint
        from sim.world.link_relay import relay_links

        relayed, relays = relay_links(links)
        self.world.link_relays = relays
        try:
            kw.setdefault("wall_speedup", getattr(self.clock, "speedup", 1.0))
            endpoint = attach_endpoint(self.stack, self.cfg, links=relayed, **kw)
        except BaseException:  # a link that cannot open (port in use): nothing of it stays open
            self.close_mavlink()
            raise
        for relay in relays:
            self.hooks.append(lambda task, r=relay: r.service())
        self.hooks.append(endpoint.on_tick)
        self.endpoint = endpoint
        return endpoint

    def close_mavlink(self) -> None:
        """Close the endpoint attach_mavlink opened (it flushes the parameter overlay) and the link relays."""
        if self.endpoint is not None:
            self.endpoint.close()
        for relay in self.world.link_relays:
            relay.close()

    def _open_log(self):
        if self.log_dir is None:
            return None
        from flightstack.io.flightlog import FlightLogWriter, run_metadata

        d = Path(self.log_dir)
        d.mkdir(parents=True, exist_ok=True)
        mission = self.mission.name
        from flightstack.io.logdir import unique_base

        # A new name per run (the clock's time, then -2, -3, ...): a second run never overwrites the first. The
        # raw inputs go next to the flight log, under the same name (BASE.inputs.bin).
        base = unique_base(d, f"sitl-{mission}-seed{self.seed}")
        if self.inputs is not None:
            self.inputs.retarget(base)
            self.inputs.open()
        # The truth of the simulated world (NWU, ZYX Euler of the FLU body), beside the stack's estimate.
        self.flight_log = FlightLogWriter(
            base, self.cfg.n_motors,
            extra_attitude_columns=(("true_x", "m"), ("true_y", "m"), ("true_z", "m"), ("true_roll", "rad"),
                                    ("true_pitch", "rad"), ("true_yaw", "rad")),
            extra_position_columns=(("true_x", "m"), ("true_y", "m"), ("true_z", "m"), ("true_vx", "m/s"),
                                    ("true_vy", "m/s"), ("true_vz", "m/s")),
            metadata=run_metadata(self.cfg, seed=self.seed, mission=mission), events=self.stack.event,
            exclusive=True)
        return self.flight_log.open()

    def _status(self) -> None:
        stack, plant = self.stack, self.world.plant
        snap = stack.snapshot
        err = math.dist(plant.position_m, snap.position.setpoint.position_m)
        a = stack.report().loops["attitude"]
        print(f"\r\033[K t={self.world.t_ns * 1e-9:6.2f} s  {snap.position.phase:<9} "
              f"{'ARMED' if stack.armed else 'disarmed':<8} pos=({plant.position_m[0]:+.2f},"
              f"{plant.position_m[1]:+.2f},{plant.position_m[2]:+.2f}) err={err:.3f} m  "
              f"att p99 {a.compute.quantile(0.99):.0f} µs overruns {a.overruns}", end="", file=sys.stderr)

    def summary(self, timed_out: bool = False) -> dict[str, Any]:
        """The flight in numbers, measured on the true state of the simulated world (see the README for each key).
        Call after `run` (the world has run on until the vehicle rests on the ground)."""
        stack, world = self.stack, self.world
        plant = world.plant
        rec = self.recorder
        mission = self.mission
        disarms = list(self.disarms)
        in_air = self._disarms_in_air(disarms)
        out: dict[str, Any] = {"mission": mission.name, "seed": self.seed,
                               "sim_time_s": round(world.t_ns * 1e-9, 3),
                               "finished": mission.finished, "timed_out": timed_out,
                               "crashed": plant.crashed, "crash_reason": plant.crash_reason,
                               "landed": plant.on_ground and not plant.crashed and not in_air,
                               "armed_at_end": self.stop_state.get("armed", stack.armed)}
        out["stop"] = dict(self.stop_state)
        out["run_on_s"] = round(self.run_on_s, 3)
        if self.end_landing_t_s is not None:
            out["landing_at_end_t_s"] = round(self.end_landing_t_s, 3)
        out["disarms"] = disarms
        out["disarmed_in_air"] = in_air
        out["tracking_error"] = rec.tracking_error()
        est = rec.estimator_rms_deg()
        if est is not None:
            out["estimator_rms_deg"] = est
            out["max_tilt_deg"] = rec.max_tilt_deg()
        out["touchdowns"] = [{"t_s": round(td.t_s, 3), "speed_mps": round(td.speed_mps, 3),
                              "tilt_deg": round(math.degrees(td.tilt_rad), 2)} for td in plant.touchdowns]
        out["phases"] = [(name, round(t, 3)) for name, t in rec.phase_changes]  # as the snapshots showed them
        out["timing"] = self.clock.timing  # what lateness and overruns measure: the wall clock, or nothing
        report = stack.report()
        out["loops"] = {name: st.summary() for name, st in report.loops.items()}
        if not self.clock.realtime:  # lateness is 0 by construction in lockstep: no fake figure
            for st in out["loops"].values():
                st["lateness"] = self.clock.timing
        out["mocap"] = dataclasses.asdict(report.mocap_counters)
        lat = self.stack.latency
        out["mocap_latency"] = {"ms": None if not lat.known else round(lat.latency_s * 1e3, 2),
                                "estimates": lat.estimates, "emitted_ms": round(self.cfg.sim.mocap.latency_s * 1e3, 2),
                                # the one latency the fusion (and a compensating observer) flew on at the end
                                "used_ms": round(self.stack.estimate.latency_s * 1e3, 2),
                                "used": "measured" if self.stack.estimate.latency_measured else "configured"}
        out["imu"] = {"failures": report.imu_failures, "consecutive_failures": report.imu_consecutive_failures}
        out["dt_clamps"] = dict(report.dt_clamps)
        out["final_tilt_deg"] = round(math.degrees(tilt_of(plant.q_wxyz)), 2)
        pwm = world.pca.pulses_us(world.t_ns * 1e-9 + 0.01)  # what the emulated PCA9685 outputs after the exit
        out["outputs_at_exit_us"] = [round(pwm[c], 1) for c in world.channels]
        out["stopped_by_signal"] = self.stop_reason == "signal"
        out["failsafes"] = [{"t_s": round(t, 3), "failsafe": kind, "action": action}
                            for t, kind, action in report.failsafes]
        out["faults"] = [{"t_s": round(t, 3), "event": text} for t, text in self.faults.log]
        out["faults_never_fired"] = list(self.faults_never_fired)
        if self.loops_start_t_s is not None:
            out["loops_start_t_s"] = round(self.loops_start_t_s, 3)
        out["prearm_refusals"] = [text for _, text in report.events if text.startswith("arming refused")]
        landed_safely = out["landed"] and not out["armed_at_end"]
        ended_by_failsafe = any(action in ("LAND", "BLIND_DESCENT", "DISARM") for _, _, action in report.failsafes)
        # a pilot who took the flight over and landed it ended it as the pilot wanted: a clean end (README,
        # "Pilot authority"), reported as such
        out["pilot_landed"] = bool(stack.setpoints.pilot_landed and landed_safely)
        out["taken_over"] = stack.setpoints.takeovers > 0
        out["ok"] = bool((mission.finished or out["pilot_landed"]) and landed_safely and not ended_by_failsafe)
        out["failsafe_landed"] = bool(landed_safely and ended_by_failsafe)
        return out

    def _disarms_in_air(self, disarms: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Every disarm in the air with what it led to: the impact speed and tilt of the next ground contact."""
        plant = self.world.plant
        in_air = [dict(d) for d in disarms if d["airborne"]]
        for d in in_air:
            td = next((td for td in plant.touchdowns if td.t_s >= d["t_s"]), None)
            if td is not None:
                d["impact_speed_mps"] = round(td.speed_mps, 3)
                d["impact_tilt_deg"] = round(math.degrees(td.tilt_rad), 2)
                d["crash"] = plant.crash_t_s is not None and abs(plant.crash_t_s - td.t_s) < 1e-9
        return in_air

    def save_recording(self, directory: str | Path) -> Path:
        """The SITL recorder's arrays (truth beside the stack's view) as .npz, next to the flight log."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        name = self.flight_log.base.name if self.flight_log is not None else f"sitl-{self.mission.name}-seed{self.seed}"
        path = d / f"{name}.truth.npz"
        np.savez_compressed(path, **self.recorder.arrays())
        return path


_LIST_MAX = 20  # lines per list (failsafes, faults, touchdowns) in the printed summary; the JSON has them all


def _tail(items: list, label: str, lines: list[str]) -> list:
    if len(items) > _LIST_MAX:
        lines.append(f"  ... {len(items) - _LIST_MAX} earlier {label} not shown (--json has them)")
        return items[-_LIST_MAX:]
    return items


def _verdict(s: dict[str, Any]) -> str:
    """The first words of the summary: how the flight ended, checked in this order."""
    if s.get("error"):
        verdict = "FAILED (error in the flight code)"
    elif s.get("stopped_by_signal"):
        verdict = "STOPPED (signal)"
    elif s["ok"] and s.get("pilot_landed"):
        verdict = "LANDED BY GROUND STATION"
    elif s["ok"]:
        verdict = "OK"
    elif s.get("failsafe_landed"):
        verdict = "LANDED BY FAILSAFE"
    elif s.get("stopped_at_duration") and not s["crashed"]:
        verdict = "STOPPED (--duration)"
    else:
        verdict = "FAILED"
    if s["crashed"] and not verdict.startswith("FAILED"):
        verdict += ", CRASHED"
    return verdict


def format_summary(s: dict[str, Any]) -> str:
    """The summary as the text `flightstack sitl` prints: a verdict line, then one line per fact."""
    verdict = _verdict(s)
    lines = [f"mission {s['mission']} (seed {s['seed']}): {verdict} after {s['sim_time_s']:.2f} s simulated"]
    stop = s.get("stop") or {}
    if stop:
        lines.append(f"  run ended at {stop['t_s']:.2f} s ({stop['reason']})"
                     + (f"; the world ran on {s['run_on_s']:.2f} s until the vehicle was at rest"
                        if s.get("run_on_s") else ""))
    if s.get("error"):
        lines.append(f"  ERROR: {s['error']}")
    if s["crashed"]:
        lines.append(f"  CRASHED: {s['crash_reason']}")
    if "landing_at_end_t_s" in s:
        lines.append(f"  still flying when the time was up ({s['landing_at_end_t_s']:.2f} s): landed first")
    if s.get("timed_out"):
        lines.append("  mission did not finish before the time-out")
    for d in s.get("disarmed_in_air", []):
        line = f"  disarmed in the air at {d['t_s']:.2f} s ({d['how']}), {d['height_m']:.2f} m up"
        if "impact_speed_mps" in d:
            line += (f": fell, impact {d['impact_speed_mps']:.2f} m/s, tilt {d['impact_tilt_deg']:.1f} deg"
                     + (" (crash)" if d["crash"] else ""))
        lines.append(line)
    for name, e in s["tracking_error"].items():
        lines.append(f"  tracking error during {name:<6}: mean {e['mean_m']:.3f} m, max {e['max_m']:.3f} m")
    if "estimator_rms_deg" in s:
        e = s["estimator_rms_deg"]
        lines.append(f"  estimator RMS error: roll {e['roll']:.3f} deg, pitch {e['pitch']:.3f} deg")
    for f in _tail(s.get("failsafes", []), "failsafes", lines):
        lines.append(f"  failsafe at {f['t_s']:.2f} s: {f['failsafe'].lower()} -> {f['action'].lower()}")
    for f in _tail(s.get("faults", []), "fault events", lines):
        lines.append(f"  fault at {f['t_s']:.2f} s: {f['event']}")
    for spec in s.get("faults_never_fired", []):
        lines.append(f"  fault {spec}: never fired (scheduled after the end of the run)")
    for td in _tail(s["touchdowns"], "touchdowns", lines):
        lines.append(f"  touchdown at {td['t_s']:.2f} s: {td['speed_mps']:.2f} m/s, tilt {td['tilt_deg']:.1f} deg")
    for name, st in s["loops"].items():
        lat, comp = st["lateness"], st["compute"]
        if isinstance(lat, dict):
            timing = (f"overruns {st['overruns']}, lateness p99 {lat['p99_us']:.0f} µs / max "
                      f"{lat['max_us'] / 1000:.1f} ms (wall clock)")
        else:
            timing = f"overruns {st['overruns']} (simulated stalls only), lateness {lat}"
        lines.append(f"  {name} loop: {st['ticks']} ticks, {timing}, compute p50 {comp['p50_us']:.0f} µs / p99 "
                     f"{comp['p99_us']:.0f} µs")
    m = s["mocap"]
    lines.append(f"  mocap: {m.get('accepted', 0)} poses accepted, {m.get('datagrams_read', 0)} datagrams read"
                 + (f", {m['time_base_resyncs']} time-base re-synchronisations" if m.get("time_base_resyncs")
                    else ""))
    ml = s.get("mocap_latency")
    if ml is not None:
        lines.append("  mocap latency measured against the gyro: "
                     + ("not yet (no motion)" if ml["ms"] is None else f"{ml['ms']:.1f} ms")
                     + f" (the emulated mocap's {ml['emitted_ms']:.1f} ms); the fusion flew on {ml['used_ms']:.1f} ms, "
                     + ("the measurement" if ml["used"] == "measured" else "estimator.mocap_latency_s"))
    lines.append(f"  landed: {s['landed']}, armed at end: {s['armed_at_end']}; motor outputs at exit "
                 f"{s['outputs_at_exit_us']} µs")
    return "\n".join(lines)


def _mission(cfg: Config, name: str) -> Mission:
    """`gcs`: the vehicle waits for a ground station (MAVLink); otherwise a built-in mission, a YAML file or a
    QGroundControl `.plan` file."""
    if name == "gcs":
        from flightstack.setpoints.ground_station import GcsMission

        return GcsMission.from_config(cfg)
    if name.endswith(".plan"):  # a QGroundControl plan, through the fixed home (flightstack/mavlink/plan.py)
        from flightstack.mavlink.plan import plan_mission

        return plan_mission(name, cfg)
    return load_mission(name, cfg)


#: `flightstack sitl` exit codes (README, "Commands").
EXIT_OK = 0  # the mission flown and landed (or taken over and landed by a ground station); or stopped by a
# signal or --duration without a crash
EXIT_FAILED = 1  # crashed, the mission did not complete (time-out, arming abandoned), or the flight code raised
EXIT_USAGE = 2  # a bad configuration, mission file or --fault spec (nothing flew)
EXIT_FAILSAFE = 3  # a failsafe ended the flight and the vehicle landed under control


def exit_code(summary: dict[str, Any]) -> int:
    """The exit code of a flight from its summary (EXIT_* above, checked in this order)."""
    if summary["crashed"] or summary.get("error"):
        return EXIT_FAILED
    if summary["stopped_by_signal"]:
        return EXIT_OK
    if summary["failsafe_landed"]:
        return EXIT_FAILSAFE
    if summary.get("stopped_at_duration"):
        return EXIT_OK
    return EXIT_OK if summary["ok"] else EXIT_FAILED


class SitlOutcome(NamedTuple):
    """What `flightstack sitl` hands back to the command line: the exit code, the flight log's base path (None
    without --log, or when nothing flew), the configuration flown, and the flight code's error (one line) if it
    raised."""

    code: int
    log_path: Path | None = None
    cfg: Config | None = None
    error: str | None = None


def run_sitl(args: Any, cfg: Config) -> SitlOutcome:
    """`flightstack sitl`: fly, print the summary on every exit path (end of mission, failsafe, crash, time-out,
    --duration, SIGINT, SIGTERM, an exception in the flight code); the outcome's code is exit_code(summary).
    Plotting the log (--plot) is the command's, after this returns (flightstack/tools/cli.py)."""
    from flightstack.mavlink.signing import KeyFileError
    from flightstack.setpoints.missions import MissionError
    from sim.world.faults import FaultSpecError, parse_fault

    try:
        mission = _mission(cfg, args.mission)
        faults = [parse_fault(f) for f in (args.fault or ())]
    except (MissionError, FaultSpecError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return SitlOutcome(EXIT_USAGE)
    if getattr(args, "plot", None) and not args.log:
        print("error: --plot needs --log DIR", file=sys.stderr)
        return SitlOutcome(EXIT_USAGE)
    port, problems = _command_line_problems(args, cfg)
    if problems:
        for line in problems:
            print(f"error: {line}", file=sys.stderr)
        return SitlOutcome(EXIT_USAGE)
    try:
        sitl = Sitl(cfg, mission, seed=args.seed, lockstep=args.lockstep, mocap_port=port, quiet=args.quiet,
                    faults=faults, log_dir=args.log, fault_clock="stack", speedup=getattr(args, "speedup", 1.0))
    except (KeyFileError, ValueError) as exc:  # the key file changed since the check, or the world refused a value
        print(f"error: {exc}", file=sys.stderr)
        return SitlOutcome(EXIT_USAGE)
    import signal

    def on_signal(signum: int, frame: Any) -> None:  # SIGTERM / SIGINT: disarmed pulses, summary, exit 0
        sitl.request_stop("signal")

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    flown = _fly(sitl, args, cfg)
    if isinstance(flown, int):  # the start-up failed: said in one line, nothing flew
        return SitlOutcome(flown, cfg=cfg)
    summary, error = flown
    print(format_summary(summary))
    log_path = None
    if args.log:
        held = "" if sitl.recorder.max_rows is None else f" (the last {sitl.recorder.max_rows} ticks of each loop)"
        log_path = sitl.flight_log.base
        print(f"flight log: {log_path}.json (+ .attitude.bin, .position.bin, .events.jsonl); "
              f"truth{held}: {sitl.save_recording(args.log)}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    return SitlOutcome(exit_code(summary), log_path, cfg, error)


def _command_line_problems(args: Any, cfg: Config) -> tuple[int, list[str]]:
    """The mocap port the command flies with, and what is wrong with the command-line values that reach the world
    and the stack: refused here with the option, not deep inside."""
    from flightstack.config import link_url_problem

    port = cfg.mocap.port if getattr(args, "mocap_port", None) is None else args.mocap_port
    problems = []
    if not 0 <= port <= 65535:
        problems.append(f"--mocap-port: expected 0..65535, found {port}")
    if args.seed is not None and not 0 <= args.seed <= 2**32 - 1:
        problems.append(f"--seed: expected 0..{2**32 - 1}, found {args.seed}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 0.0):
        problems.append(f"--duration: expected a finite number of seconds >= 0, found {args.duration}")
    speedup = getattr(args, "speedup", 1.0)
    if not (math.isfinite(speedup) and 1.0 <= speedup <= 20.0):
        problems.append(f"--speedup: expected 1..20 (times the wall clock), found {speedup:g}")
    elif speedup != 1.0 and args.lockstep:
        problems.append(f"--speedup: real time only (--lockstep already runs as fast as it can), found {speedup:g}")
    for url in args.mavlink or ():
        reason = link_url_problem(url)
        if reason:
            problems.append(f"--mavlink: expected {reason}, found {url!r}")
    if cfg.mocap.source == "natnet" and cfg.sim.mocap.protocol != "natnet":
        problems.append(f"sim.mocap.protocol: expected natnet (mocap.source is natnet), found {cfg.sim.mocap.protocol}")
    if args.log and Path(args.log).exists() and not Path(args.log).is_dir():
        problems.append(f"--log: expected a directory, found a file: {args.log}")
    for opt, value in (("--json", args.json), ("--tlog", args.tlog), ("--plot", getattr(args, "plot", None))):
        if value and not Path(value).parent.is_dir():  # refused now, not after the flight
            problems.append(f"{opt}: expected a file in an existing directory, found {value} "
                            f"({Path(value).parent} does not exist)")
        elif value and Path(value).is_dir():
            problems.append(f"{opt}: expected a file, found a directory: {value}")
    return port, problems


def _fly(sitl: Sitl, args: Any, cfg: Config) -> tuple[dict[str, Any], str | None] | int:
    """The flight of `flightstack sitl`, with the MAVLink links it opens: (summary, the flight code's error or
    None), or the exit code of a start-up that failed (outputs disarmed, everything closed)."""
    from drivers.mpu9250 import ImuError
    from drivers.pca9685 import PwmError
    from flightstack.config import BindError
    from flightstack.tools.cli_common import params_choice, startup_failure

    try:
        if args.mission == "gcs" or args.mavlink or not args.lockstep or args.log or args.tlog:
            # MAVLink links: the YAML's (QGroundControl/MAVProxy on 14550, MAVSDK on 14540) or --mavlink URL ...;
            # in lockstep too when a log is asked for: the .tlog is part of it (each message once, however many links)
            tlog = args.tlog or (str(Path(args.log) / "mavlink.tlog") if args.log else None)
            # PARAM_SETs persist where the configuration's overlay was read from (--params FILE, --no-params)
            sitl.attach_mavlink(args.mavlink or list(cfg.mavlink.links), tlog_path=tlog,
                                overlay_path=params_choice(args) or None)
        summary = sitl.run(duration_s=args.duration, timeout_s=math.inf if args.mission == "gcs" else 300.0)
        return summary, None
    except (BindError, ImuError, PwmError) as exc:
        # Start-up failed (a socket the configuration names; the IMU calibration at rest refused): Sitl.run has
        # left the outputs at the disarmed pulse and closed the world. In SITL the world is configuration too.
        hint = ("" if isinstance(exc, BindError) else
                " (in SITL, sim.imu noise and biases and sim.disturbance decide how still the vehicle is at rest)")
        code = startup_failure(exc, hint)
        return code if isinstance(exc, BindError) else EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 -- a bug in the flight code: said in one line, the summary follows
        tb = exc.__traceback__
        while tb is not None and tb.tb_next is not None:
            tb = tb.tb_next
        where = f" at {Path(tb.tb_frame.f_code.co_filename).name}:{tb.tb_lineno}" if tb is not None else ""
        error = f"{type(exc).__name__}: {exc}{where}"
        print(f"error: the flight stopped on an exception in the flight code ({error}); motors disarmed",
              file=sys.stderr)
        sitl.run_on_s = sitl.world.run_on_until_rest()
        summary = sitl.summary()
        summary["error"] = error
        return summary, error
    finally:
        sitl.close_mavlink()
