"""`flightstack sitl`: the unmodified runtime against the simulated world.

`Sitl` builds the world and the `FlightStack` on the emulated bus with the simulated clock, records the truth
beside what the stack saw (the recorder reads both after each tick; the stack never sees the truth), and
summarises the flight. `run_sitl(args)` is the command.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.config import Config
from flightstack.missions import Mission, load_mission
from flightstack.rotation import quat_to_euler, wrap_pi
from flightstack.runtime import FlightStack, tilt_of
from flightstack.scheduler import Task
from sim.faults import Fault, FaultInjector
from sim.lockstep import SimClock
from sim.world import InitialState, World

ATT_COLUMNS = ("t", "armed", "x", "y", "z", "roll", "pitch", "yaw", "est_roll", "est_pitch", "est_yaw",
               "sp_roll", "sp_pitch", "sp_yaw", "u1", "u2", "u3", "u4", "saturated")
POS_COLUMNS = ("t", "phase", "x", "y", "z", "vx", "vy", "vz", "sp_x", "sp_y", "sp_z", "mocap_x", "mocap_y",
               "mocap_z")


@dataclass
class Recorder:
    """Per-tick rows of truth and stack state, kept as lists of tuples and turned into arrays at the end."""

    att_rows: list[tuple] = field(default_factory=list)
    pos_rows: list[tuple] = field(default_factory=list)
    pulse_rows: list[tuple] = field(default_factory=list)
    phases: dict[str, int] = field(default_factory=dict)

    def phase_id(self, name: str) -> int:
        return self.phases.setdefault(name, len(self.phases))

    def on_tick(self, task: Task, stack: FlightStack, world: World) -> None:
        plant = world.plant
        t = world.t_ns * 1e-9
        if task is stack.attitude_task:
            roll, pitch, yaw = quat_to_euler(plant.q_wxyz)
            er, ep, ey = stack.euler
            sp = stack.mailbox.value
            u = stack.u
            x, y, z = plant.position_m
            self.att_rows.append((t, float(stack.armed), x, y, z, roll, pitch, yaw, er, ep, ey, sp.roll_rad,
                                  sp.pitch_rad, sp.yaw_rad, u[0], u[1], u[2], u[3], float(stack.saturated)))
            self.pulse_rows.append(stack.pulses_us)
        else:
            x, y, z = plant.position_m
            vx, vy, vz = plant.velocity_mps
            sp = stack.position_sp.position_m
            m = stack.position_m
            self.pos_rows.append((t, float(self.phase_id(stack.mission.phase)), x, y, z, vx, vy, vz, sp[0], sp[1],
                                  sp[2], m[0], m[1], m[2]))

    def arrays(self) -> dict[str, np.ndarray]:
        att = np.array(self.att_rows, dtype=float).reshape(-1, len(ATT_COLUMNS))
        pos = np.array(self.pos_rows, dtype=float).reshape(-1, len(POS_COLUMNS))
        out = {f"att_{c}": att[:, i] for i, c in enumerate(ATT_COLUMNS)}
        out.update({f"pos_{c}": pos[:, i] for i, c in enumerate(POS_COLUMNS)})
        out["att_pulses_us"] = np.array(self.pulse_rows, dtype=float)
        return out


class Sitl:
    """One SITL flight: world + clock + the unmodified FlightStack."""

    def __init__(self, cfg: Config, mission: Mission, seed: int | None = None, lockstep: bool = True,
                 initial: InitialState | None = None, mocap_port: int = 0, quiet: bool = True,
                 faults: list[Fault] | None = None, log_dir: str | Path | None = None):
        self.cfg = cfg
        self.seed = cfg.sim.seed if seed is None else seed
        if initial is None:
            initial = InitialState(euler_rad=(0.0, 0.0, cfg.sim.initial_yaw_rad))
        self.world = World(cfg, self.seed, initial)
        self.clock = SimClock(self.world, realtime=not lockstep)
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.messages: list[str] = []
        self.stack = FlightStack(cfg, self.world.bus, self.clock, mission, mocap_port=mocap_port, log=self._log)
        self.recorder = Recorder()
        self.hooks: list = []  # called with each task after every tick (e.g. the MAVLink endpoint)
        self.faults = FaultInjector(list(faults or ()), imu_address=cfg.imu.address, realtime=not lockstep)
        self.log_dir = log_dir
        self.flight_log = None
        self._status_next = 0.0

    def _log(self, text: str) -> None:
        self.messages.append(text)
        if not self.quiet:
            print(f"\r\033[K{text}" if self.tty else text, file=sys.stderr)

    def run(self, duration_s: float | None = None, timeout_s: float = 300.0) -> dict[str, Any]:
        stack, world, rec = self.stack, self.world, self.recorder
        stack.start()
        world.connect_mocap(stack.mocap.port, signing_key=stack.signing_key)
        self.clock.attach(world.datagrams_sent, lambda: stack.mocap.counters.datagrams_read)
        t0 = world.t_ns * 1e-9
        t_end = (t0 + duration_s) if duration_s is not None else t0 + timeout_s
        faults = self.faults
        log = self._open_log()
        from flightstack.sdnotify import SdNotifier

        notifier = SdNotifier.from_env()  # the same READY/WATCHDOG protocol as `flightstack run` under systemd
        notifier.ready()
        wall_ns = time.monotonic_ns

        hooks = self.hooks

        def on_tick(task: Task) -> None:
            notifier.watchdog_if_due(wall_ns())
            for hook in hooks:
                hook(task)
            rec.on_tick(task, stack, world)
            if log is not None:
                plant = world.plant
                if task is stack.attitude_task:
                    log.attitude_row(stack, task, (*plant.position_m, *quat_to_euler(plant.q_wxyz)))
                else:
                    log.position_row(stack, task, (*plant.position_m, *plant.velocity_mps))
            if faults.pending or faults.active:
                faults.step(world, t0)
            if not self.quiet and self.tty and task is stack.position_task and world.t_ns * 1e-9 >= self._status_next:
                self._status_next = world.t_ns * 1e-9 + 0.25
                self._status()

        def should_stop() -> bool:
            return world.plant.crashed or world.t_ns * 1e-9 >= t_end

        try:
            stack.run(should_stop, on_tick)
        finally:
            notifier.stopping()
            notifier.close()
            world.close()
            if log is not None:
                log.close()
        if not self.quiet and self.tty:
            print("\r\033[K", end="", file=sys.stderr)
        summary = self.summary(timed_out=duration_s is None and not stack.mission.finished and not stack.aborted
                               and not stack._stop)
        summary["stopped_at_duration"] = duration_s is not None and not stack.mission.finished
        return summary

    def attach_mavlink(self, links: list[str], **kw: Any):
        """The MAVLink endpoint on the stack, its `udpout:` links through world-side relays (so a `gcs-loss`
        fault can cut them)."""
        from flightstack.mavlink.endpoint import attach_endpoint
        from sim.link_relay import relay_links

        relayed, relays = relay_links(links)
        self.world.link_relays = relays
        endpoint = attach_endpoint(self.stack, self.cfg, links=relayed, **kw)
        for relay in relays:
            self.hooks.append(lambda task, r=relay: r.service())
        self.hooks.append(endpoint.on_tick)
        return endpoint

    def _open_log(self):
        if self.log_dir is None:
            return None
        from flightstack.flightlog import FlightLogWriter, run_metadata

        d = Path(self.log_dir)
        d.mkdir(parents=True, exist_ok=True)
        mission = self.stack.mission.name
        self.flight_log = FlightLogWriter(
            d / f"sitl-{mission}-seed{self.seed}", self.cfg.n_motors,
            extra_attitude_columns=("true_x", "true_y", "true_z", "true_roll", "true_pitch", "true_yaw"),
            extra_position_columns=("true_x", "true_y", "true_z", "true_vx", "true_vy", "true_vz"),
            metadata=run_metadata(self.cfg, seed=self.seed, mission=mission))
        return self.flight_log.open()

    def _status(self) -> None:
        stack, plant = self.stack, self.world.plant
        sp = stack.position_sp.position_m
        err = math.dist(plant.position_m, sp)
        a = stack.attitude_task.stats
        print(f"\r\033[K t={self.world.t_ns * 1e-9:6.2f} s  {stack.mission.phase:<9} "
              f"{'ARMED' if stack.armed else 'disarmed':<8} pos=({plant.position_m[0]:+.2f},"
              f"{plant.position_m[1]:+.2f},{plant.position_m[2]:+.2f}) err={err:.3f} m  "
              f"att p99 {a.compute.quantile(0.99):.0f} µs overruns {a.overruns}", end="", file=sys.stderr)

    def summary(self, timed_out: bool = False) -> dict[str, Any]:
        stack, world = self.stack, self.world
        plant = world.plant
        arr = self.recorder.arrays()
        mission = stack.mission
        phase_names = {v: k for k, v in self.recorder.phases.items()}
        pos_phase = arr["pos_phase"]
        pos_err = np.sqrt((arr["pos_x"] - arr["pos_sp_x"]) ** 2 + (arr["pos_y"] - arr["pos_sp_y"]) ** 2
                          + (arr["pos_z"] - arr["pos_sp_z"]) ** 2)
        out: dict[str, Any] = {"mission": mission.name, "seed": self.seed,
                               "sim_time_s": round(world.t_ns * 1e-9, 3),
                               "finished": mission.finished, "timed_out": timed_out,
                               "crashed": plant.crashed, "crash_reason": plant.crash_reason,
                               "landed": plant.on_ground, "armed_at_end": stack.armed}
        tracking = {}
        for pid, name in phase_names.items():
            mask = pos_phase == pid
            if name in ("circle", "hold", "goto", "step") and mask.any():
                tracking[name] = {"mean_m": round(float(pos_err[mask].mean()), 4),
                                  "max_m": round(float(pos_err[mask].max()), 4)}
        out["tracking_error"] = tracking
        # Airborne samples only: on touchdown the plant levels the vehicle at once, which no estimator follows.
        armed = (arr["att_armed"] > 0.5) & (arr["att_z"] > 0.05)
        if armed.any():
            e_roll = np.degrees(np.array([wrap_pi(v) for v in (arr["att_est_roll"] - arr["att_roll"])[armed]]))
            e_pitch = np.degrees((arr["att_est_pitch"] - arr["att_pitch"])[armed])
            out["estimator_rms_deg"] = {"roll": round(float(np.sqrt(np.mean(e_roll ** 2))), 3),
                                        "pitch": round(float(np.sqrt(np.mean(e_pitch ** 2))), 3)}
            out["max_tilt_deg"] = round(float(np.degrees(np.max(np.hypot(arr["att_roll"][armed],
                                                                          arr["att_pitch"][armed])))), 2)
        out["touchdowns"] = [{"t_s": round(td.t_s, 3), "speed_mps": round(td.speed_mps, 3),
                              "tilt_deg": round(math.degrees(td.tilt_rad), 2)} for td in plant.touchdowns]
        out["phases"] = [(name, round(t, 3)) for name, t in mission.phase_log]
        out["loops"] = {t.name: t.stats.summary() for t in (stack.attitude_task, stack.position_task)}
        out["mocap"] = dataclasses.asdict(stack.mocap.counters)
        out["imu"] = {"failures": stack.imu_failures, "consecutive_failures": stack.imu.consecutive_failures}
        out["dt_clamps"] = {"attitude": stack.att_dt.clamps, "position": stack.pos_dt.clamps}
        out["final_tilt_deg"] = round(math.degrees(tilt_of(plant.q_wxyz)), 2)
        pwm = world.pca.pulses_us(world.t_ns * 1e-9 + 0.01)  # what the emulated PCA9685 outputs after the exit
        out["outputs_at_exit_us"] = [round(pwm[c], 1) for c in world.channels]
        out["stopped_by_signal"] = stack._stop
        out["failsafes"] = [{"t_s": round(t, 3), "failsafe": kind, "action": action}
                            for t, kind, action in stack.safety.history]
        out["faults"] = [{"t_s": round(t, 3), "event": text} for t, text in self.faults.log]
        out["prearm_refusals"] = [text for _, text in stack.events if text.startswith("arming refused")]
        landed_safely = not plant.crashed and not stack.armed and plant.on_ground
        ended_by_failsafe = any(action in ("LAND", "BLIND_DESCENT", "DISARM") for _, _, action in
                                stack.safety.history)
        out["ok"] = bool(mission.finished and landed_safely and not ended_by_failsafe)
        out["failsafe_landed"] = bool(landed_safely and ended_by_failsafe)
        return out

    def save_recording(self, directory: str | Path) -> Path:
        """The SITL recorder's arrays (truth beside the stack's view) as .npz, next to the flight log."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        path = d / f"sitl-{self.stack.mission.name}-seed{self.seed}.truth.npz"
        np.savez_compressed(path, **self.recorder.arrays())
        return path


def format_summary(s: dict[str, Any]) -> str:
    if s.get("stopped_by_signal") and not s["crashed"]:
        verdict = "STOPPED (signal)"
    elif s["ok"]:
        verdict = "OK"
    elif s.get("failsafe_landed"):
        verdict = "LANDED BY FAILSAFE"
    elif s.get("stopped_at_duration") and not s["crashed"]:
        verdict = "STOPPED (--duration)"
    else:
        verdict = "FAILED"

    lines = [f"mission {s['mission']} (seed {s['seed']}): {verdict} after {s['sim_time_s']:.2f} s simulated"]
    if s["crashed"]:
        lines.append(f"  CRASHED: {s['crash_reason']}")
    if s.get("timed_out"):
        lines.append("  mission did not finish before the time-out")
    for name, e in s["tracking_error"].items():
        lines.append(f"  tracking error during {name:<6}: mean {e['mean_m']:.3f} m, max {e['max_m']:.3f} m")
    if "estimator_rms_deg" in s:
        e = s["estimator_rms_deg"]
        lines.append(f"  estimator RMS error: roll {e['roll']:.3f} deg, pitch {e['pitch']:.3f} deg")
    for f in s.get("failsafes", []):
        lines.append(f"  failsafe at {f['t_s']:.2f} s: {f['failsafe'].lower()} -> {f['action'].lower()}")
    for f in s.get("faults", []):
        lines.append(f"  fault at {f['t_s']:.2f} s: {f['event']}")
    for td in s["touchdowns"]:
        lines.append(f"  touchdown at {td['t_s']:.2f} s: {td['speed_mps']:.2f} m/s, tilt {td['tilt_deg']:.1f} deg")
    for name, st in s["loops"].items():
        lat, comp = st["lateness"], st["compute"]
        lines.append(f"  {name} loop: {st['ticks']} ticks, overruns {st['overruns']}, lateness p99 "
                     f"{lat['p99_us']:.0f} µs, compute p50 {comp['p50_us']:.0f} µs / p99 {comp['p99_us']:.0f} µs")
    m = s["mocap"]
    lines.append(f"  mocap: {m.get('accepted', 0)} poses accepted, {m.get('datagrams_read', 0)} datagrams read")
    lines.append(f"  landed: {s['landed']}, armed at end: {s['armed_at_end']}; motor outputs at exit "
                 f"{s['outputs_at_exit_us']} µs")
    return "\n".join(lines)


def _mission(cfg: Config, name: str) -> Mission:
    """`gcs`: the vehicle waits for a ground station (MAVLink); otherwise a built-in mission or a YAML file."""
    if name == "gcs":
        from flightstack.mavlink.gcs_mission import GcsMission

        return GcsMission.from_config(cfg)
    return load_mission(name)


def run_sitl(args: Any) -> int:
    from drivers.mpu9250 import ImuError
    from drivers.pca9685 import PwmError
    from flightstack.cli import _load, startup_failure
    from flightstack.config import BindError, link_url_problem
    from flightstack.missions import MissionError
    from flightstack.mavlink.signing import KeyFileError
    from sim.faults import FaultSpecError, parse_fault

    cfg = _load(args)
    try:
        mission = _mission(cfg, args.mission)
        faults = [parse_fault(f) for f in (args.fault or ())]
    except (MissionError, FaultSpecError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    # command-line values that reach the world and the stack: refused here with the option, not deep inside
    port = cfg.mocap.port if getattr(args, "mocap_port", None) is None else args.mocap_port
    problems = []
    if not 0 <= port <= 65535:
        problems.append(f"--mocap-port: expected 0..65535, found {port}")
    if args.seed is not None and not 0 <= args.seed <= 2**32 - 1:
        problems.append(f"--seed: expected 0..{2**32 - 1}, found {args.seed}")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration >= 0.0):
        problems.append(f"--duration: expected a finite number of seconds >= 0, found {args.duration}")
    for url in args.mavlink or ():
        reason = link_url_problem(url)
        if reason:
            problems.append(f"--mavlink: expected {reason}, found {url!r}")
    if problems:
        for line in problems:
            print(f"error: {line}", file=sys.stderr)
        return 2
    try:
        sitl = Sitl(cfg, mission, seed=args.seed, lockstep=args.lockstep, mocap_port=port, quiet=args.quiet,
                    faults=faults, log_dir=args.log)
    except (KeyFileError, ValueError) as exc:  # the key file changed since the check, or the world refused a value
        print(f"error: {exc}", file=sys.stderr)
        return 2
    import signal

    def on_signal(signum: int, frame: Any) -> None:  # SIGTERM / SIGINT: disarmed pulses, clean exit
        sitl.stack.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    endpoint = None
    try:
        if args.mission == "gcs" or args.mavlink or not args.lockstep:
            # MAVLink links: the YAML's (QGroundControl/MAVProxy on 14550, MAVSDK on 14540) or --mavlink URL ...
            tlog = args.tlog or (str(Path(args.log) / "mavlink.tlog") if args.log else None)
            endpoint = sitl.attach_mavlink(args.mavlink or list(cfg.mavlink.links), tlog_path=tlog)
        summary = sitl.run(duration_s=args.duration,
                           timeout_s=math.inf if args.mission == "gcs" else 300.0)
    except (BindError, ImuError, PwmError) as exc:
        # Start-up failed (a socket the configuration names; the IMU calibration at rest refused): outputs to the
        # disarmed pulse if the PWM was opened, everything closed. In SITL the world is configuration too.
        if sitl.stack.pwm.is_open:
            sitl.stack.shutdown()
        sitl.world.close()
        hint = ("" if isinstance(exc, BindError) else
                " (in SITL, sim.imu noise and biases and sim.disturbance decide how still the vehicle is at rest)")
        code = startup_failure(exc, hint)
        return code if isinstance(exc, BindError) else 2
    finally:
        if endpoint is not None:
            endpoint.close()
        for relay in sitl.world.link_relays:
            relay.close()
    print(format_summary(summary))
    if args.log:
        print(f"flight log: {sitl.flight_log.base}.json (+ .attitude.bin, .position.bin); "
              f"truth: {sitl.save_recording(args.log)}")
    if getattr(args, "plot", None):
        from flightstack.flightlog import load_log
        from flightstack.plot import plot_log, reach_times

        if sitl.flight_log is None:
            print("error: --plot needs --log DIR", file=sys.stderr)
            return 2
        log = load_log(sitl.flight_log.base)
        att_c, pos_c = reach_times(cfg, log)
        print(f"plot: {plot_log(log, Path(args.plot), reach_time_s=att_c, reach_time_position_s=pos_c)}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2))
    if summary["crashed"]:
        return 1
    if summary["stopped_by_signal"]:
        return 0
    if summary["failsafe_landed"]:
        return 3
    if args.duration is not None:
        return 0
    return 0 if summary["ok"] else 1
