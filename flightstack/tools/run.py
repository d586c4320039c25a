"""`flightstack run`: the vehicle on the Pi — smbus2 on /dev/i2c-<imu.bus>, the real clock, the MAVLink endpoint, the
flight log, SCHED_FIFO and sd_notify — wired through the composition root (flightstack/runtime/build.py).
SIGINT/SIGTERM -> disarmed pulses, exit 0."""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from flightstack.config import Config

from flightstack.runtime.scheduler import Task


def run_on_hardware(args: Any, cfg: Config) -> int:
    """`flightstack run`: the runtime on the Pi with smbus2 and the real clock. SIGINT/SIGTERM -> disarmed, exit 0."""
    from drivers.bus import BusUnavailableError, open_smbus
    from drivers.mpu9250 import ImuError
    from drivers.pca9685 import PwmError
    from flightstack.tools.cli_common import params_choice, startup_failure
    from flightstack.runtime.clock import RealClock
    from flightstack.config import BindError
    from flightstack.runtime.build import build_vehicle
    from flightstack.setpoints.missions import MissionError, load_mission

    try:
        if args.mission == "gcs":
            from flightstack.setpoints.ground_station import GcsMission

            mission = GcsMission.from_config(cfg)
        elif args.mission.endswith(".plan"):  # a QGroundControl plan (flightstack/mavlink/plan.py)
            from flightstack.mavlink.plan import plan_mission

            mission = plan_mission(args.mission, cfg)
        else:
            mission = load_mission(args.mission, cfg)
    except MissionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from flightstack.io.flightlog import run_metadata
    from flightstack.io.logdir import ArmedLogger, default_log_dir, unique_base

    if not args.log_max_mb > 0.0:
        print(f"error: --log-max-mb: expected a size > 0 MB, found {args.log_max_mb:g}", file=sys.stderr)
        return 2
    log_dir = None if args.no_log else Path(args.log) if args.log else default_log_dir()
    logger = None
    if log_dir is not None:  # before the chips are touched: a directory that cannot be written stops nothing
        try:
            logger = ArmedLogger(log_dir, cfg.n_motors, None, run_metadata(cfg, mission=args.mission),
                                 max_total_bytes=int(args.log_max_mb * 1024**2))
        except OSError as exc:
            print(f"error: logs directory {log_dir}: {exc.strerror or exc} (--log DIR elsewhere, or --no-log)",
                  file=sys.stderr)
            return 1
    try:
        bus = open_smbus(cfg.imu.bus)
    except BusUnavailableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    clock = RealClock(spin_us=0.0)
    from flightstack.mavlink.endpoint import attach_endpoint
    from flightstack.mavlink.signing import KeyFileError

    tlog = args.tlog or (f"{unique_base(log_dir, 'mavlink')}.tlog" if log_dir is not None else None)
    try:  # nothing is written to the chips before stack.start(): only the bus needs closing on a failure here
        stack = build_vehicle(cfg, bus, clock, mission, auto_arm=args.auto_arm)
        endpoint = attach_endpoint(stack, cfg, links=args.mavlink or None, tlog_path=tlog,
                                   overlay_path=params_choice(args) or None)  # where the overlay was read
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
        if logger is not None:  # one log per arming, with the vehicle's events
            logger.events = stack.event
            logger.say = stack.event
            log = logger
            stack.event(f"flight logs: {log_dir} (one per arming)")
        notifier.ready()  # READY=1 once the self-tests passed and the loops run; the watchdog starts now
        notifier.status(rt.short_summary())


        def on_tick(task: Task) -> None:
            notifier.watchdog_if_due(clock.now_ns())  # WATCHDOG=1 from the control loop itself
            endpoint.on_tick(task)
            if log is not None:
                log.on_tick(stack.snapshot, task)
            if rt.gc_pending and task.name == "attitude" and task.stats.ticks >= warmup_ticks:
                freeze_gc_after_warmup(rt)
                stack.event(rt.summary())

        stack.run(on_tick=on_tick)
    finally:
        notifier.stopping()
        stack.shutdown()  # the disarmed pulse (if the PCA9685 never opened, nothing can be written to it)
        endpoint.close()
        if log is not None:
            log.close()
        bus.close()
    return 0


