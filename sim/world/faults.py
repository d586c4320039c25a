"""Fault injection for SITL: `flightstack sitl --fault KIND@T[:DURATION[:ARG]]` (repeatable).

Faults act on the world only (the emulated bus, the plant, the mocap emitter, the simulated clock), never on the
flight code, so the stack meets them as it would on the Pi. T and DURATION are seconds of simulated time from
the start of the flight loops (finite, at most `MAX_FAULT_TIME_S`); a numeric ARG must lie in its kind's `ARG_RANGES`.

| kind | effect | ARG |
|---|---|---|
| mocap-loss | the mocap emitter stops sending for DURATION (default: for good) | |
| mocap-axes | the bridge sends another axis convention for DURATION | convention (default yup) |
| mocap-jump | the poses jump ARG metres along +x for DURATION (a reflection, a swapped marker) | metres (default 5) |
| mocap-spin | the poses' heading turns at ARG rad/s for DURATION while the vehicle does not (a wrong rigid body) | rad/s (default 0.5) |
| mocap-delay | the poses' capture-to-send delay becomes ARG ms for DURATION (default: for good), then the configured one again | ms (default 100) |
| mocap-flip | the poses' attitude is turned by ARG degrees about the body x axis for DURATION (default 1/120 s: one 120 Hz frame), the position is not (markers swapped for a frame) | degrees (default 180) |
| mocap-restart | the mocap bridge restarts at T: silent for DURATION (default 0), then its timestamps count from ARG s (a new time base) | seconds (default 0) |
| i2c-nack | the MPU-9250 NACKs (errno 121) for DURATION | |
| pwm-nack | the PCA9685 NACKs (errno 121) for DURATION: the motor writes fail | |
| imu-stuck | the MPU-9250 returns the same bytes for DURATION | |
| imu-glitch | the next ARG burst reads of the MPU-9250 come back with the sign bits of gyro x and accel z flipped on the wire (I2C has no checksum: -2000 deg/s, about -15 g) | reads (default 1) |
| motor-efficiency | motor 0 gives ARG of its thrust from T on (a damaged prop) | fraction (default 0.5) |
| wind-gust | a gust of ARG m/s along +x for DURATION (force through the plant's drag) | speed (default 5) |
| loop-stall | the flight process is paused ARG ms at T (the world runs on) | ms (default 200) |
| torque | a roll torque disturbance of ARG N·m for DURATION | N·m (default 0.5) |
| gyro-bias | the MPU-9250's gyro gains a bias of ARG rad/s on x for DURATION (a drifting, failing sensor) | rad/s (default 1.0) |
| gcs-loss | the MAVLink links to the ground stations drop every datagram for DURATION (sim/world/link_relay.py) | |

`imu-nan` cannot happen at register level (the chip's data are 16-bit integers), so it is not offered; the stack
still checks its samples for non-finite values.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

KINDS = ("mocap-loss", "mocap-axes", "mocap-jump", "mocap-spin", "mocap-flip", "mocap-restart", "mocap-delay", "i2c-nack",
         "pwm-nack", "imu-stuck", "imu-glitch",
         "motor-efficiency", "wind-gust", "loop-stall", "torque", "gcs-loss", "gyro-bias")


class FaultSpecError(ValueError):
    pass


@dataclass(frozen=True)
class Fault:
    kind: str
    t_s: float
    duration_s: float | None = None
    arg: str | None = None

    @property
    def end_s(self) -> float:
        return float("inf") if self.duration_s is None else self.t_s + self.duration_s


#: The numeric ARG of each kind: (lowest, highest, what it is). Finite and bounded, so a typo or a NaN is refused
#: before the flight instead of reaching the plant (a 1e300 m/s gust flew the vehicle out of float32's range and
#: the emulated mocap bridge could not pack its position; a NaN torque stopped the emulated MPU-9250).
ARG_RANGES: dict[str, tuple[float, float, str]] = {
    "mocap-jump": (-1000.0, 1000.0, "the jump in metres"),
    "mocap-spin": (-100.0, 100.0, "the heading rate in rad/s"),
    "mocap-flip": (-360.0, 360.0, "the flip in degrees"),
    "mocap-delay": (0.0, 5000.0, "the mocap delay in milliseconds"),
    "mocap-restart": (0.0, 1e9, "the new time base in seconds"),
    "motor-efficiency": (0.0, 1.0, "the fraction of motor 0's thrust left"),
    "wind-gust": (-100.0, 100.0, "the gust speed in m/s"),
    "loop-stall": (0.0, 60000.0, "the pause in milliseconds"),
    "imu-glitch": (1.0, 100000.0, "the number of corrupted reads"),
    "torque": (-100.0, 100.0, "the roll torque in N·m"),
    "gyro-bias": (-100.0, 100.0, "the gyro bias in rad/s"),
}
#: T and DURATION at most (seconds): a flight is never longer; larger is a typo.
MAX_FAULT_TIME_S = 1e7


def parse_fault(spec: str) -> Fault:
    """KIND@T[:DURATION[:ARG]], e.g. `mocap-loss@12:3`, `motor-efficiency@10::0.6`. Raises FaultSpecError with
    what was expected: T and DURATION finite seconds (T >= 0, DURATION > 0), ARG in its kind's `ARG_RANGES`."""
    kind, sep, rest = spec.partition("@")
    if not sep or kind not in KINDS:
        raise FaultSpecError(f"--fault {spec!r}: expected KIND@T[:DURATION[:ARG]] with KIND one of "
                             f"{', '.join(KINDS)}")
    parts = rest.split(":")
    try:
        t = float(parts[0])
        duration = float(parts[1]) if len(parts) > 1 and parts[1] != "" else None
    except ValueError:
        raise FaultSpecError(f"--fault {spec!r}: T and DURATION must be numbers (seconds)") from None
    if not (0.0 <= t <= MAX_FAULT_TIME_S and (duration is None or 0.0 < duration <= MAX_FAULT_TIME_S)):
        raise FaultSpecError(f"--fault {spec!r}: expected T >= 0 and DURATION > 0, finite seconds "
                             f"(at most {MAX_FAULT_TIME_S:g})")
    arg = parts[2] if len(parts) > 2 and parts[2] != "" else None
    if kind in ARG_RANGES and arg is not None:
        low, high, what = ARG_RANGES[kind]
        try:
            value = float(arg)
        except ValueError:
            raise FaultSpecError(f"--fault {spec!r}: ARG must be a number ({what})") from None
        if not low <= value <= high:  # NaN fails both
            raise FaultSpecError(f"--fault {spec!r}: ARG is {what}, {low:g} to {high:g}")
    elif arg is not None and kind != "mocap-axes":
        raise FaultSpecError(f"--fault {spec!r}: {kind} takes no ARG")
    if kind == "mocap-flip" and duration is None:
        duration = 1.0 / 120.0  # one 120 Hz frame
    if kind == "mocap-axes" and arg is not None and arg not in ("ned", "nwu", "zup", "yup"):
        raise FaultSpecError(f"--fault {spec!r}: ARG is an axis convention: ned, nwu, zup or yup")
    return Fault(kind, t, duration, arg)


class FaultInjector:
    """Applies faults to the world at their times; `step(world, t0_s)` runs after every tick of the stack."""

    def __init__(self, faults: list[Fault], imu_address: int = 0x68, realtime: bool = False, pwm_address: int = 0x40):
        self.realtime = realtime
        self.pending = sorted(faults, key=lambda f: f.t_s)
        self.active: list[Fault] = []
        self.log: list[tuple[float, str]] = []
        self.imu_address = imu_address
        self.pwm_address = pwm_address
        self._axes_before: str | None = None
        self._bias_before = (0.0, 0.0, 0.0)
        self._delay_before_s: float | None = None

    def step(self, world, t0_s: float) -> None:
        t = world.t_ns * 1e-9 - t0_s
        while self.pending and self.pending[0].t_s <= t:
            fault = self.pending.pop(0)
            self._start(world, fault, t0_s)
            self.active.append(fault)
            self.log.append((world.t_ns * 1e-9, f"{fault.kind} started"))
        for fault in list(self.active):
            if t >= fault.end_s:
                self._stop(world, fault)
                self.active.remove(fault)
                self.log.append((world.t_ns * 1e-9, f"{fault.kind} ended"))

    def _start(self, world, f: Fault, t0_s: float) -> None:
        plant, bus = world.plant, world.bus
        if f.kind == "mocap-loss":
            world.emitter.pause(t0_s + f.end_s)
        elif f.kind == "mocap-axes":
            self._axes_before = world.emitter.axes.name
            world.emitter.set_axes(f.arg or "yup")
        elif f.kind == "mocap-jump":
            world.emitter.offset_m = (float(f.arg or 5.0), 0.0, 0.0)
        elif f.kind == "mocap-spin":
            world.emitter.spin = (float(f.arg or 0.5), world.t_ns * 1e-9)
        elif f.kind == "mocap-flip":
            half = 0.5 * math.radians(float(f.arg or 180.0))
            world.emitter.flip = (math.cos(half), math.sin(half), 0.0, 0.0)
        elif f.kind == "mocap-delay":
            if self._delay_before_s is None:
                self._delay_before_s = world.emitter.latency_s
            world.emitter.set_latency(float(f.arg or 100.0) * 1e-3)
        elif f.kind == "mocap-restart":
            now = world.t_ns * 1e-9
            gap = f.duration_s or 0.0
            if gap > 0.0:
                world.emitter.pause(now + gap)
            world.emitter.restart_time_base(now + gap, float(f.arg or 0.0))  # counts from ARG once it is back
        elif f.kind == "i2c-nack":
            # transactions to refuse: reads and retries at 200 Hz (~10 min when no duration is given)
            reads = 250_000 if f.duration_s is None else int(f.duration_s * 400) + 1
            bus.inject_nack(self.imu_address, reads)
        elif f.kind == "pwm-nack":
            # the writes to refuse: one per attitude tick at 200 Hz (~10 min when no duration is given)
            writes = 120_000 if f.duration_s is None else int(f.duration_s * 200) + 1
            bus.inject_nack(self.pwm_address, writes)
        elif f.kind == "imu-stuck":
            bus.set_stuck(self.imu_address, True)
        elif f.kind == "imu-glitch":
            # the driver's 15-byte burst from INT_STATUS (0x3A): byte 5 is ACCEL_ZOUT_H, byte 9 GYRO_XOUT_H
            reads = int(float(f.arg or 1.0))
            bus.inject_bitflips(self.imu_address, reads, ((9, 0x80), (5, 0x80)))
        elif f.kind == "motor-efficiency":
            plant.set_motor_efficiency(0, float(f.arg or 0.5))
        elif f.kind == "wind-gust":
            speed = float(f.arg or 5.0)
            k = plant.params.drag_per_s[0] * plant.params.mass_kg
            plant.set_external_force((k * speed, 0.0, 0.0))
        elif f.kind == "torque":
            plant.set_external_force((0.0, 0.0, 0.0), (float(f.arg or 0.5), 0.0, 0.0))
        elif f.kind == "gcs-loss":
            for relay in getattr(world, "link_relays", ()):
                relay.blocked = True
        elif f.kind == "gyro-bias":
            self._bias_before = world.mpu.gyro_bias_rads
            bx, by, bz = self._bias_before
            world.mpu.gyro_bias_rads = (bx + float(f.arg or 1.0), by, bz)
        elif f.kind == "loop-stall":
            # The flight process is paused: the world runs on without it. In real time the process really
            # sleeps (the systemd watchdog sees the missing pings); the paced clock then catches up.
            ms = float(f.arg or 200.0)
            if self.realtime:
                time.sleep(ms * 1e-3)
            else:
                world.advance_to(world.t_ns + int(ms * 1e6))

    def _stop(self, world, f: Fault) -> None:
        plant, bus = world.plant, world.bus
        if f.kind == "mocap-axes" and self._axes_before is not None:
            world.emitter.set_axes(self._axes_before)
        elif f.kind == "mocap-jump":
            world.emitter.offset_m = (0.0, 0.0, 0.0)
        elif f.kind == "mocap-spin":
            world.emitter.spin = None
        elif f.kind == "mocap-flip":
            world.emitter.flip = None
        elif f.kind == "mocap-delay" and self._delay_before_s is not None:
            world.emitter.set_latency(self._delay_before_s)
            self._delay_before_s = None
        elif f.kind == "i2c-nack":
            bus.clear_faults(self.imu_address)
        elif f.kind == "pwm-nack":
            bus.clear_faults(self.pwm_address)
        elif f.kind == "imu-stuck":
            bus.set_stuck(self.imu_address, False)
        elif f.kind == "motor-efficiency":
            plant.set_motor_efficiency(0, 1.0)
        elif f.kind in ("wind-gust", "torque"):
            plant.set_external_force((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        elif f.kind == "gcs-loss":
            for relay in getattr(world, "link_relays", ()):
                relay.blocked = False
        elif f.kind == "gyro-bias":
            world.mpu.gyro_bias_rads = self._bias_before
