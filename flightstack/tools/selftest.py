"""`flightstack selftest`: is this Pi's bus and timing good enough to fly? Run it with the service stopped.

Steps (each recorded, none aborts the others unless it must):
1. bus scan of the configured addresses: the MPU-9250 (reads WHO_AM_I) and the PCA9685 (reads MODE1);
2. WHO_AM_I is a supported part (0x71 MPU-9250, 0x73 MPU-9255, 0x70 MPU-6500, see drivers/mpu9250.py);
3. PCA9685 present (MODE1 readable; 0x11 = power-on, asleep);
4. I2C time of one IMU sample (the runtime's 15-byte burst) and of one PCA9685 4-channel block write: median and
   p99 over N back-to-back transfers, µs;
5. the 200 Hz absolute-deadline loop for `seconds` doing one IMU read + one PCA write (the disarmed pulse) per tick:
   lateness, I/O time per tick, overruns, failed transfers, fraction of reads with a new sample (data ready).
Writes: the IMU is reset and configured by its driver; the PCA9685 is programmed and gets the disarmed pulse only
(the same as the flight stack's start-up), and the disarmed pulse again at the end.

Verdict: FAIL if a device is missing or wrong, or the loop cannot keep its rate; WARN for slow transfers or high
jitter (e.g. an IMU read over 1 ms: the burst is 0.41 ms of wire time at 400 kHz but 1.65 ms at 100 kHz, and a
Pi 3 running at the VPU's idle clock turns 400 kHz into 250 kHz: its I2C clock is divided from the core clock,
250 MHz idle and 400 MHz under load; pin the core clock, e.g. core_freq = core_freq_min); PASS otherwise.
"""

from __future__ import annotations

import errno as _errno
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from drivers import mpu9250_registers as R
from drivers import pca9685_registers as P
from drivers.mpu9250 import KNOWN_PARTS, ImuError, Mpu9250
from drivers.pca9685 import Pca9685, PwmError
from flightstack.runtime.realtime import deadline_loop, percentiles_us

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"

# Wire time of the 15-byte burst (µs), for the messages: a register read is 30 + 9 N bits on the wire (start,
# address/W, register, repeated start, address/R, N bytes, stop), 165 bits for N = 15: 0.41 ms at 400 kHz.
IMU_BURST_WIRE_US_400K = 410.0
IMU_BURST_WIRE_US_100K = 1650.0


@dataclass(frozen=True)
class SelftestLimits:
    """Thresholds of the verdict (µs unless named otherwise)."""

    imu_read_warn_us: float = 1000.0  # median 15 B read; > 1 ms suggests 100 kHz or the Pi 3 core clock
    pwm_write_warn_us: float = 1000.0  # median 16 B block write (0.41 ms at 400 kHz)
    tick_io_fail_frac: float = 0.5  # median read + write above this fraction of the period leaves no CPU time
    lateness_p99_warn_us: float = 1000.0  # 20 % of a 5 ms period
    lateness_max_warn_frac: float = 0.5  # worst wake-up later than half a period
    overrun_fail_frac: float = 0.01  # more than 1 % of ticks overran the period
    transfer_fail_frac: float = 0.01  # more than 1 % of reads or writes failed after the driver's retry
    data_ready_warn_frac: float = 0.5  # fewer new samples than this: the IMU is not sampling at the loop rate
    samples: int = 200  # back-to-back transfers timed in step 4


@dataclass
class DeviceCheck:
    name: str
    address: int
    present: bool
    value: int | None = None  # the identity register read (WHO_AM_I / MODE1)
    detail: str = ""


@dataclass
class SelftestReport:
    rate_hz: float
    seconds: float
    devices: list[DeviceCheck] = field(default_factory=list)
    who_am_i: int | None = None
    part: str | None = None
    pca_mode1: int | None = None
    imu_read_us: dict[str, float] | None = None
    pwm_write_us: dict[str, float] | None = None
    loop: dict[str, Any] | None = None
    problems: list[str] = field(default_factory=list)  # FAIL-level findings of the steps themselves
    notes: list[str] = field(default_factory=list)  # WARN-level findings of the steps themselves
    verdict: str = FAIL
    reasons: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def format(self) -> str:
        lines = [f"selftest: {self.verdict}"]
        for r in self.reasons:
            lines.append(f"  - {r}")
        for d in self.devices:
            value = f" = 0x{d.value:02X}" if d.value is not None else ""
            lines.append(f"  {d.name} at 0x{d.address:02X}: {'present' if d.present else 'MISSING'}{value}"
                         f"{' (' + d.detail + ')' if d.detail else ''}")
        if self.imu_read_us:
            r = self.imu_read_us
            lines.append(f"  IMU 15-byte read: median {r['p50_us']:.0f} us, p99 {r['p99_us']:.0f} us "
                         f"(wire time {IMU_BURST_WIRE_US_400K:.0f} us at 400 kHz)")
        if self.pwm_write_us:
            w = self.pwm_write_us
            lines.append(f"  PCA9685 block write: median {w['p50_us']:.0f} us, p99 {w['p99_us']:.0f} us")
        if self.loop:
            lp = self.loop
            lat = lp["lateness_us"]
            lines.append(f"  {self.rate_hz:g} Hz loop, {self.seconds:g} s: {lp['ticks']} ticks, overruns "
                         f"{lp['overruns']}, lateness p50 {lat['p50_us']:.0f} / p99 {lat['p99_us']:.0f} / max "
                         f"{lat['max_us']:.0f} us, I/O per tick p99 {lp['work_us']['p99_us']:.0f} us, new samples "
                         f"{lp['data_ready_frac']:.0%}")
        return "\n".join(lines)


def _errno_name(exc: OSError) -> str:
    code = exc.errno or 0
    return f"errno {code} {_errno.errorcode.get(code, '')}".strip()


def _probe(bus: Any, name: str, address: int, register: int) -> DeviceCheck:
    try:
        value = bus.read_byte_data(address, register)
    except OSError as exc:
        return DeviceCheck(name, address, False, None,
                           f"no answer ({_errno_name(exc)}): check wiring, power and the address (i2cdetect -y 1)")
    return DeviceCheck(name, address, True, value)


def _time_us(fn: Callable[[], Any], n: int) -> dict[str, float]:
    samples = [0] * n
    perf = time.perf_counter_ns
    for i in range(n):
        t0 = perf()
        fn()
        samples[i] = perf() - t0
    return percentiles_us(samples)


def judge(report: SelftestReport, limits: SelftestLimits = SelftestLimits()) -> tuple[str, list[str]]:
    """The verdict and its reasons from the measurements in `report` (pure: no bus, no clock)."""
    fails: list[str] = list(report.problems)
    warns: list[str] = list(report.notes)
    period_us = 1e6 / report.rate_hz
    for d in report.devices:
        if not d.present:
            fails.append(f"{d.name}: no device at I2C address 0x{d.address:02X} ({d.detail})")
    if report.who_am_i is not None and report.who_am_i not in KNOWN_PARTS:
        fails.append(f"MPU-9250 WHO_AM_I reads 0x{report.who_am_i:02X}, expected 0x71 (MPU-9250), 0x73 "
                     "(MPU-9255) or 0x70 (MPU-6500): wrong chip or address")
    r, w = report.imu_read_us, report.pwm_write_us
    if r is not None and r["p50_us"] > limits.imu_read_warn_us:
        warns.append(f"IMU read takes {r['p50_us']:.0f} us (median) > {limits.imu_read_warn_us:.0f} us: the 15-byte "
                     f"burst is {IMU_BURST_WIRE_US_400K:.0f} us of wire time at 400 kHz, "
                     f"{IMU_BURST_WIRE_US_100K:.0f} us at 100 kHz. Set dtparam=i2c_arm_baudrate=400000; on a Pi 3 "
                     "fix the core clock (core_freq=core_freq_min=, or enable_uart=1), which otherwise turns 400 "
                     "kHz into 250 kHz; check /sys/class/i2c-adapter/i2c-1/of_node/clock-frequency")
    if w is not None and w["p50_us"] > limits.pwm_write_warn_us:
        warns.append(f"PCA9685 block write takes {w['p50_us']:.0f} us (median) > {limits.pwm_write_warn_us:.0f} us: "
                     "I2C clock below 400 kHz? (see the IMU read)")
    if r is not None and w is not None and r["p50_us"] + w["p50_us"] > limits.tick_io_fail_frac * period_us:
        fails.append(f"I2C per tick {r['p50_us'] + w['p50_us']:.0f} us (median read + write) exceeds "
                     f"{limits.tick_io_fail_frac:.0%} of the {period_us:.0f} us period: no time left to compute")
    lp = report.loop
    if lp is not None and lp["ticks"] > 0:
        n = lp["ticks"]
        lat = lp["lateness_us"]
        if lp["overruns"] > limits.overrun_fail_frac * n:
            fails.append(f"{lp['overruns']} of {n} ticks overran the {period_us:.0f} us period")
        elif lp["overruns"]:
            warns.append(f"{lp['overruns']} of {n} ticks overran the {period_us:.0f} us period")
        bad = lp["read_failures"] + lp["write_failures"]
        if bad > limits.transfer_fail_frac * 2 * n:
            fails.append(f"{lp['read_failures']} IMU reads and {lp['write_failures']} PCA writes failed in {n} ticks "
                         f"(errno counts {lp['errors_by_errno']}): bus glitches, loose wiring or pull-ups")
        elif bad:
            warns.append(f"{lp['read_failures']} IMU reads and {lp['write_failures']} PCA writes failed in {n} ticks "
                         f"(errno counts {lp['errors_by_errno']})")
        if lat["p99_us"] > limits.lateness_p99_warn_us:
            warns.append(f"loop lateness p99 {lat['p99_us']:.0f} us > {limits.lateness_p99_warn_us:.0f} us: run "
                         "with SCHED_FIFO (the unit's LimitRTPRIO=), isolate a core (isolcpus=3), stop other load")
        if lat["max_us"] > limits.lateness_max_warn_frac * period_us:
            warns.append(f"worst loop lateness {lat['max_us']:.0f} us > {limits.lateness_max_warn_frac:.0%} of the "
                         "period")
        if lp["data_ready_frac"] < limits.data_ready_warn_frac:
            warns.append(f"only {lp['data_ready_frac']:.0%} of the reads had a new IMU sample: the chip is not "
                         f"sampling at {report.rate_hz:g} Hz (SMPLRT_DIV/DLPF configuration, or a frozen chip)")
    if fails:
        return FAIL, fails + warns
    if warns:
        return WARN, warns
    return PASS, []


def selftest(bus: Any, cfg: Any, clock: Any, seconds: float = 10.0, *,
             limits: SelftestLimits = SelftestLimits(), say: Callable[[str], None] | None = None) -> SelftestReport:
    """Run the checks on `bus` (smbus2 on the Pi, the emulated bus in tests) with `clock` (a RealClock).

    cfg: a Config (addresses, PWM rate, loop rate). seconds: length of the loop test (s).
    Never raises for a missing or failing device: the report's verdict is FAIL and the reasons say why.
    """
    log = say or (lambda text: None)
    rate = float(cfg.loops.attitude_hz)
    report = SelftestReport(rate_hz=rate, seconds=seconds)
    if cfg.pwm.bus != cfg.imu.bus:
        report.notes.append(f"pwm.bus ({cfg.pwm.bus}) differs from imu.bus ({cfg.imu.bus}): the runtime drives "
                            "both devices on imu.bus; this test did too")
    imu_check = _probe(bus, "MPU-9250", cfg.imu.address, R.WHO_AM_I)
    pca_check = _probe(bus, "PCA9685", cfg.pwm.address, P.MODE1)
    report.devices = [imu_check, pca_check]
    log(f"scan: MPU-9250 0x{cfg.imu.address:02X} {'ok' if imu_check.present else 'missing'}, "
        f"PCA9685 0x{cfg.pwm.address:02X} {'ok' if pca_check.present else 'missing'}")

    now_s = clock.now_s if hasattr(clock, "now_s") else (lambda: clock.now_ns() * 1e-9)
    imu: Mpu9250 | None = None
    if imu_check.present:
        report.who_am_i = imu_check.value
        part = KNOWN_PARTS.get(imu_check.value or 0)
        if part is not None:
            report.part = part[0]
            imu_check.detail = part[0]
            imu = Mpu9250(bus, cfg.imu.address, sleep_s=clock.sleep, now_s=now_s, dlpf_cfg=cfg.imu.dlpf_cfg,
                          accel_dlpf_cfg=cfg.imu.accel_dlpf_cfg, gyro_fs_dps=cfg.imu.gyro_fs_dps, accel_fs_g=cfg.imu.accel_fs_g,
                          sample_rate_hz=round(rate))
            try:
                imu.open()
            except ImuError as exc:
                report.problems.append(f"MPU-9250 configuration failed: {exc}")
                imu = None
    pwm: Pca9685 | None = None
    if pca_check.present:
        report.pca_mode1 = pca_check.value
        if pca_check.value is not None and pca_check.value & P.MODE1_SLEEP:
            pca_check.detail = "asleep: power-on state"
        pwm = Pca9685(bus, cfg.pwm.address, sleep_s=clock.sleep, channels=[m.channel for m in cfg.vehicle.motors],
                      pwm_rate_hz=cfg.output.pwm_rate_hz, oscillator_hz=cfg.pwm.oscillator_hz,
                      disarmed_pulse_us=cfg.output.disarmed_pulse_us)
        try:
            pwm.open()  # the disarmed pulse on every motor channel
        except (PwmError, OSError) as exc:
            report.problems.append(f"PCA9685 set-up failed: {exc}")
            pwm = None
    try:
        n = limits.samples
        if imu is not None:
            report.imu_read_us = _time_us(lambda: imu.read(0.0), n)
            log(f"IMU read: median {report.imu_read_us['p50_us']:.0f} us")
        if pwm is not None:
            disarmed = (cfg.output.disarmed_pulse_us,) * len(pwm.channels)
            report.pwm_write_us = _time_us(lambda: pwm.write_pulses(disarmed), n)
            log(f"PCA9685 write: median {report.pwm_write_us['p50_us']:.0f} us")
        if imu is not None and pwm is not None:
            report.loop = _loop_test(imu, pwm, clock, rate, seconds, cfg.output.disarmed_pulse_us)
    finally:
        if pwm is not None:
            pwm.safe()
    report.verdict, report.reasons = judge(report, limits)
    return report


def _loop_test(imu: Mpu9250, pwm: Pca9685, clock: Any, rate_hz: float, seconds: float,
               disarmed_us: float) -> dict[str, Any]:
    counts = {"reads": 0, "ready": 0}
    pulses = (disarmed_us,) * len(pwm.channels)
    imu_fail0, pwm_fail0 = imu.total_failures, pwm.total_failures

    def work(now_ns: int) -> None:
        sample = imu.read(now_ns * 1e-9)
        counts["reads"] += 1
        if sample is not None and imu.data_ready:
            counts["ready"] += 1
        pwm.write_pulses(pulses)

    out = deadline_loop(clock, rate_hz, seconds, work)
    out["read_failures"] = imu.total_failures - imu_fail0
    out["write_failures"] = pwm.total_failures - pwm_fail0
    out["data_ready_frac"] = counts["ready"] / counts["reads"] if counts["reads"] else 0.0
    merged: dict[int, int] = {}
    for table in (imu.errors_by_errno, pwm.errors_by_errno):
        for code, c in table.items():
            merged[code] = merged.get(code, 0) + c
    out["errors_by_errno"] = {_errno.errorcode.get(k, str(k)): v for k, v in merged.items() if v}
    return out
