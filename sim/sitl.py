"""SITL: the unmodified runtime against the simulated world.

`emulated_vehicle` is the one place the simulator wires a vehicle: the world and the `Vehicle` (built by the
composition root, flightstack.runtime.build) on its emulated bus. `Sitl` adds the simulated clock and flies it:
`Sitl.run` is the one place a SITL flight starts and ends (the command, the experiments, the benchmarks and the
MAVLink test harness `sim/sitl_mavlink.py` all fly through it). It records the truth beside what the stack saw
(`sim/recorder.py`: the recorder reads both after each tick; the stack never sees the truth), lets the world run on
after the flight code stops, and summarises the flight (`sim/sitl_report.py` prints it). The command
`flightstack sitl` around it is `sim/sitl_command.py`.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from flightstack.config import Config
from flightstack.setpoints.missions import Mission
from flightstack.rotation import quat_to_euler
from flightstack.rotation import tilt_of
from flightstack.runtime.build import build_vehicle
from flightstack.runtime.scheduler import Clock, Task
from flightstack.runtime.vehicle import Vehicle
from sim.recorder import ATT_COLUMNS, DEFAULT_MAX_ROWS, POS_COLUMNS, ExactSum, Recorder
from sim.sitl_report import EXIT_FAILED, EXIT_FAILSAFE, EXIT_OK, EXIT_USAGE, exit_code, format_summary
from sim.world.faults import Fault, FaultInjector
from sim.world.lockstep import SimClock
from sim.world.world import InitialState, World

# The recorder's and the summary's names, where the experiments, the campaign and the tests import them from
__all__ = ["ATT_COLUMNS", "DEFAULT_MAX_ROWS", "EXIT_FAILED", "EXIT_FAILSAFE", "EXIT_OK", "EXIT_USAGE",
           "POS_COLUMNS", "EmulatedVehicle", "ExactSum", "Recorder", "Sitl", "emulated_vehicle", "exit_code",
           "format_summary"]

_SWITCH_INTERVAL_S = 0.0002  # GIL switch interval in real time (see Sitl.__init__)


class EmulatedVehicle(NamedTuple):
    """The unmodified Vehicle on the emulated bus of a simulated world, with the clock it runs on."""

    world: World
    clock: Clock
    stack: Vehicle


def _failsafe_text(events: Sequence[tuple[float, str]], t_s: float, kind: str) -> str:
    """The event the failsafe said when it fired ("FAILSAFE mocap latency: blind descent (... 148 ms ...)"), the
    figure behind it; "" if the event log no longer holds it."""
    head = f"FAILSAFE {kind.lower().replace('_', ' ')}"
    for t, text in events:
        if abs(t - t_s) < 1e-6 and text.startswith(head):
            return text
    return ""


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
        wall_ns = time.monotonic_ns
        self._was_armed = stack.armed

        def on_tick(task: Task) -> None:
            notifier.watchdog_if_due(wall_ns())
            for hook in hooks:
                hook(task)
            rec.on_tick(task, stack, world)
            if inputs is not None:
                inputs.snapshot(stack.snapshot)  # = inputs.tick(loop, tick_outputs(tick_record(snapshot)))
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
        # poses whose attitude was too far from the estimate to be fused, and the attitude jumps forgiven as outliers
        out["mocap"]["attitude_outliers"] = self.stack.estimate.attitude_outliers
        out["mocap"]["outliers_forgiven"] = self.stack.supervisor.mocap_outliers
        lat = self.stack.latency
        emitted_s = getattr(world.emitter, "latency_s", self.cfg.sim.mocap.latency_s)  # at the end (a fault steps it)
        flight_s = lat.flight_s
        out["mocap_latency"] = {"ms": None if not lat.known else round(lat.latency_s * 1e3, 2),
                                "estimates": lat.estimates, "emitted_ms": round(emitted_s * 1e3, 2),
                                "configured_emitted_ms": round(self.cfg.sim.mocap.latency_s * 1e3, 2),
                                # what the in-flight failsafe judged last (MOCAP_LATENCY): the stamps or the gyro
                                "flight_ms": None if not math.isfinite(flight_s) else round(flight_s * 1e3, 2),
                                "flight_by": "sender stamps" if lat.stamps.stamped else "gyro",
                                # the one latency the fusion (and a compensating observer) flew on at the end
                                "used_ms": round(self.stack.estimate.latency_s * 1e3, 2),
                                "used": "measured" if self.stack.estimate.latency_measured else "configured"}
        out["imu"] = {"failures": report.imu_failures, "consecutive_failures": report.imu_consecutive_failures,
                      "glitches": report.imu_glitches}
        out["dt_clamps"] = dict(report.dt_clamps)
        out["final_tilt_deg"] = round(math.degrees(tilt_of(plant.q_wxyz)), 2)
        pwm = world.pca.pulses_us(world.t_ns * 1e-9 + 0.01)  # what the emulated PCA9685 outputs after the exit
        out["outputs_at_exit_us"] = [round(pwm[c], 1) for c in world.channels]
        out["stopped_by_signal"] = self.stop_reason == "signal"
        out["failsafes"] = [{"t_s": round(t, 3), "failsafe": kind, "action": action,
                             "why": _failsafe_text(report.events, t, kind)} for t, kind, action in report.failsafes]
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
