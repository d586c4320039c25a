"""The composition root: one function builds a vehicle from a `Config`, a bus and a clock.

`build_vehicle` is what every command that flies calls — `flightstack run` on the Pi (smbus2 bus, real clock),
`flightstack sitl` and the experiments (the emulated bus and the simulated clock), the benchmarks. It builds the
drivers (constructors touch no bus), the mocap receiver (no socket until `start`), the stages of a tick in their
order — sense (sense/imu.py), estimate (estimate/stage.py), supervise (supervise/supervisor.py), control
(control/stage.py), actuate (actuate/stage.py) — and the loops, and hands them to the `Vehicle` shell
(runtime/vehicle.py). Nothing here opens a device: `Vehicle.start` does.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any, Callable

from drivers.mpu9250 import Mpu9250
from drivers.mpu9250_registers import ACCEL_DLPF_BW_HZ, GYRO_DLPF_BW_HZ
from drivers.pca9685 import Pca9685
from flightstack.actuate.allocation import Allocator
from flightstack.actuate.stage import make_actuator
from flightstack.config import Config
from flightstack.config.build import (build_ahrs, build_allocator,  # noqa: F401 (re-exported)
                                      build_attitude_controller, build_position_controller, build_thrust_curve)
from flightstack.control.stage import Control
from flightstack.estimate.latency import PoseLatencyEstimator
from flightstack.estimate.mocap_attitude import MocapAttitude
from flightstack.estimate.stage import StateEstimator
from flightstack.estimate.velocity import VelocityObserver
from flightstack.io.mocap import MocapReceiver
from flightstack.rotation import mounting_matrix
from flightstack.runtime.scheduler import Clock
from flightstack.runtime.vehicle import EventLog, Hardware, Vehicle
from flightstack.sense.imu import ImuSense
from flightstack.setpoints.selector import SetpointSelector
from flightstack.setpoints.source import SetpointSource
from flightstack.supervise.descent import BlindDescent, DescentParams
from flightstack.supervise.failsafe import (AuthorityMonitor, AuthorityParams, FailsafeMonitor, PreArmLimits,
                                            SafetyParams, sliding_checks)
from flightstack.supervise.supervisor import Supervisor


def sliding_gains(cfg: Config) -> list:
    """The finite-time roll and pitch gains the sliding-variable check bounds by (15); [] for the other kinds."""
    att = cfg.control.attitude
    return [att.ftsmc.roll, att.ftsmc.pitch] if att.controller == "ftsmc" else []


def build_estimator(cfg: Config) -> StateEstimator:
    e, g = cfg.estimator, cfg.vehicle.gravity_mps2
    ahrs = build_ahrs(cfg)
    observer = VelocityObserver(e.velocity_bandwidth_hz, g, damping=e.velocity_damping,
                                gate_m=cfg.safety.mocap_innovation_m, bias_tau_s=e.velocity_bias_tau_s,
                                bias_max_mps2=e.velocity_bias_max_mps2,
                                accel_lag_s=accel_lag_s(cfg) if e.velocity_accel_lag_compensation else 0.0)
    est = StateEstimator(ahrs, observer, MocapAttitude(e.mocap_rate_cutoff_hz, e.mocap_gyro_bias_tau_s),
                         e.mocap_accel_cutoff_hz, cfg.mocap.timeout_s, g, e.mocap_latency_s, cfg.loops.attitude_hz,
                         gyro_delay_s(cfg))
    est.attitude_gate_rad = e.mocap_attitude_gate_rad
    return est


def gyro_delay_s(cfg: Config) -> float:
    """The gyro's own low-pass delay (s) as the first-order delay 1/(2 pi f) of the configured DLPF bandwidth
    (imu.dlpf_cfg): what the pose latency measured against the gyro lacks (flightstack/estimate/stage.py)."""
    return 1.0 / (2.0 * math.pi * GYRO_DLPF_BW_HZ[cfg.imu.dlpf_cfg])


def accel_lag_s(cfg: Config) -> float:
    """The accelerometer's low-pass time constant (s), 1/(2 pi f) of the configured A_DLPF_CFG bandwidth
    (imu.accel_dlpf_cfg; 3.55 ms at 44.8 Hz): what the velocity observer compensates when
    estimator.velocity_accel_lag_compensation is on. The emulated chip's filter is this first-order one; the real
    chip's delay is longer by ~1.3 ms (datasheet: 4.88 ms at 44.8 Hz), which the compensation does not include."""
    return 1.0 / (2.0 * math.pi * ACCEL_DLPF_BW_HZ[cfg.imu.accel_dlpf_cfg])


#: SafetyParams fields that are not keys of `safety:` (set from elsewhere in the configuration)
_NOT_SAFETY = frozenset({"mocap_fresh_s", "sliding_com_rads2", "sliding_tilt_max_rad"})


def safety_params(cfg: Config, **overrides: Any) -> SafetyParams:
    """The failsafe thresholds of `cfg.safety` (each field by its name; `mocap_fresh_s` is `mocap.timeout_s`),
    with `overrides` (tests) on top."""
    sf = cfg.safety
    values = {f.name: getattr(sf, f.name) for f in dataclasses.fields(SafetyParams) if f.name not in _NOT_SAFETY}
    values["mocap_fresh_s"] = cfg.mocap.timeout_s
    c = cfg.vehicle.com_torque_rads2
    values["sliding_com_rads2"] = ((c[0], c[1]), (c[2], c[3]))
    values["sliding_tilt_max_rad"] = cfg.control.position.max_tilt_rad
    values.update(overrides)
    return SafetyParams(**values)


def build_supervisor(cfg: Config, allocator: Allocator, say: Callable[[str], None]) -> Supervisor:
    sf, g = cfg.safety, cfg.vehicle.gravity_mps2
    params = safety_params(cfg)
    monitor = FailsafeMonitor(
        params,
        sliding=sliding_checks(sliding_gains(cfg), params),
        on_event=say)
    au = sf.authority
    lam = allocator.effectiveness
    authority = AuthorityMonitor(
        AuthorityParams(residual_rads2=au.residual_rads2, time_s=au.time_s, filter_hz=au.filter_hz,
                        motor_time_constant_s=au.motor_time_constant_s, noise_factor=au.noise_factor,
                        noise_window_s=au.noise_window_s),
        motor_columns=[(lam[1][i], lam[2][i]) for i in range(len(cfg.vehicle.motors))])
    de = sf.descent
    descent = BlindDescent(DescentParams(
        rate_mps=sf.blind_descent_mps, vz_gain_per_s=de.vz_gain_per_s, velocity_gain_per_s=de.velocity_gain_per_s,
        max_tilt_rad=de.max_tilt_rad, u1_min_frac=de.u1_min_frac, u1_max_frac=de.u1_max_frac,
        probe_frac=de.probe_frac, still_frac=de.still_frac, airborne_frac=de.airborne_frac, quiet_s=de.quiet_s,
        probe_retry_s=de.probe_retry_s, eta_margin_s=de.eta_margin_s), g)
    pa = sf.prearm
    prearm = PreArmLimits(
        max_tilt_rad=pa.max_tilt_rad, max_gyro_rads=pa.max_gyro_rads,
        max_estimator_error_rad=pa.max_estimator_error_rad, max_mocap_age_s=pa.max_mocap_age_s,
        min_mocap_rate_hz=pa.min_mocap_rate_hz, max_mocap_tilt_error_rad=pa.max_mocap_tilt_error_rad,
        max_mocap_yaw_rate_error_rads=pa.max_mocap_yaw_rate_error_rads, max_lateness_p99_us=pa.max_lateness_p99_us,
        max_mocap_latency_s=pa.max_mocap_latency_s)
    att, ixx, iyy = cfg.control.attitude, cfg.vehicle.inertia_kgm2[0], cfg.vehicle.inertia_kgm2[1]
    return Supervisor(monitor, authority, descent, prearm, normal_max_tilt_rad=cfg.control.position.max_tilt_rad,
                      degraded_max_tilt_rad=sf.degraded_max_tilt_rad,
                      u_limits_rads2=(att.torque_limit_nm / ixx, att.torque_limit_nm / iyy),
                      ground_band_m=au.ground_band_m, output_max_failures=sf.output_max_consecutive_failures,
                      heading_gap_s=cfg.mocap.timeout_s)


def build_hardware(cfg: Config, bus: Any, clock: Clock, now_s: Callable[[], float]) -> Hardware:
    """The chips behind the bus (constructors write nothing) and the mocap receiver (no socket yet)."""
    imu = Mpu9250(bus, cfg.imu.address, sleep_s=clock.sleep, now_s=now_s, dlpf_cfg=cfg.imu.dlpf_cfg,
                  accel_dlpf_cfg=cfg.imu.accel_dlpf_cfg, gyro_fs_dps=cfg.imu.gyro_fs_dps, accel_fs_g=cfg.imu.accel_fs_g,
                  sample_rate_hz=int(round(cfg.loops.attitude_hz)), mounting=mounting_matrix(cfg.imu.mounting_rpy_rad))
    pwm = Pca9685(bus, cfg.pwm.address, sleep_s=clock.sleep, channels=[m.channel for m in cfg.vehicle.motors],
                  pwm_rate_hz=cfg.output.pwm_rate_hz, oscillator_hz=cfg.pwm.oscillator_hz,
                  disarmed_pulse_us=cfg.output.disarmed_pulse_us)
    return Hardware(imu, pwm)


def build_mocap(cfg: Config, port: int | None) -> tuple[MocapReceiver, bytes | None]:
    """The mocap receiver, and the MAVLink 2 signing key it checks poses with (None: unsigned poses accepted)."""
    from flightstack.mavlink.signing import key_path_for, load_key

    m = cfg.mocap
    key_path = key_path_for(cfg)
    key = load_key(key_path) if key_path is not None else None
    if m.source == "natnet":  # Motive directly (flightstack/io/natnet.py); NatNet is not signed
        from flightstack.io.natnet import NatNetReceiver, parse_version

        n = m.natnet
        return NatNetReceiver(
            m.port if port is None else port, server=(n.server_address, n.command_port), bind_address=m.bind_address,
            allowlist=m.allowlist, axes=m.axes, velocity_cutoff_hz=m.velocity_cutoff_hz,
            rigid_body_id=n.rigid_body_id, rigid_body_name=n.rigid_body_name,
            version=None if n.version == "auto" else parse_version(n.version), multicast=n.multicast,
            multicast_group=n.multicast_group, data_port=n.data_port), None
    receiver = MocapReceiver(m.port if port is None else port, bind_address=m.bind_address, allowlist=m.allowlist,
                             axes=m.axes, velocity_cutoff_hz=m.velocity_cutoff_hz, signing_key=key)
    return receiver, key


def build_vehicle(cfg: Config, bus: Any, clock: Clock, setpoints: SetpointSource, *, mocap_port: int | None = None,
                  log: Callable[[str], None] | None = None, auto_arm: bool = True) -> Vehicle:
    """A vehicle ready to `start()`: the stack that flies on the Pi and in SITL (only `bus` and `clock` differ).

    setpoints: the setpoint source (a mission, the ground station). mocap_port: None = cfg.mocap.port (0: any free
    port, SITL). log: where events are said (default stderr). auto_arm: the setpoint source may arm the vehicle
    (SITL, `flightstack run --auto-arm`); without it only a ground station arms."""
    say = log or (lambda text: print(text, file=sys.stderr))
    events = EventLog(clock, say)
    allocator = build_allocator(cfg)
    mocap, key = build_mocap(cfg, mocap_port)
    return Vehicle(
        cfg, clock, events, auto_arm,
        hardware=build_hardware(cfg, bus, clock, lambda: clock.now_ns() * 1e-9), mocap=mocap, signing_key=key,
        sense=ImuSense(cfg.imu.max_gyro_step_rads, cfg.imu.max_accel_step_mps2), estimate=build_estimator(cfg), supervisor=build_supervisor(cfg, allocator, events),
        control=Control(build_attitude_controller(cfg), build_position_controller(cfg), cfg.vehicle.gravity_mps2),
        actuate=make_actuator(allocator, build_thrust_curve(cfg), cfg.output.disarmed_pulse_us,
                              cfg.vehicle.gravity_mps2),
        setpoints=SetpointSelector(setpoints, cfg.safety.blind_descent_mps),
        # the stamped delay starts from the configured one (behind the gyro, as the measurement is)
        latency=PoseLatencyEstimator(assumed_s=cfg.estimator.mocap_latency_s - gyro_delay_s(cfg)))
