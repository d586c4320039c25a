"""The configuration's schema: frozen dataclasses in SI units, each parameter declared once with its range.

Each class docstring states the range of every key and why (a physical limit, a chip's limit, a bound that keeps
a failsafe acting). A parameter is declared with `spec` (range, YAML key, unit scale, default); the gain classes
live with the controllers (`flightstack.control.gains`) and get their ranges here (`GAIN_RANGES`). Keys ending in
``_deg`` are radians in the objects (``_rad``): the loader converts them once. A test checks that no numeric key
lacks a range.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

from drivers.pca9685 import DISARMED_PULSE_MAX_US
from flightstack.control.gains import AsmcGains, FtsmcGains, PidGains
from flightstack.control.kinds import ControllerKind

DEG = math.pi / 180.0

#: Output pulse limits (µs): see OutputConfig.
PULSE_MIN_RANGE_US = (900.0, 1400.0)
PULSE_MAX_RANGE_US = (1600.0, 2100.0)
PULSE_SPAN_MIN_US = 400.0

#: Geofence limits (m): see SafetyConfig.
GEOFENCE_XY_LIMIT_M = 100.0
GEOFENCE_Z_RANGE_M = (-5.0, 50.0)
TAKEOFF_BOX_MIN_M = (-0.5, -0.5, -0.1)
TAKEOFF_BOX_MAX_M = (0.5, 0.5, 0.5)

#: Motor count: the PCA9685 block write holds 8 channels (32 bytes), the allocation needs 4.
MAX_MOTORS = 8
MIN_ARM_M = 0.02  # a motor this close to the centre gives no roll/pitch authority (a typo)
#: The finite-time band B: 0 (pure power, alpha = 1 only) or at least this (rad or m); inside the band (4a)
#: evaluates B^(b-3), which overflows for a vanishing B.
MIN_BAND = 1e-4

#: MPU-9250 sample rates: 1 kHz / (1 + SMPLRT_DIV) and a whole number of Hz (the driver takes an integer rate).
IMU_RATES_HZ = (50.0, 100.0, 125.0, 200.0, 250.0, 500.0, 1000.0)

#: MAVLink link forms the endpoint opens without blocking: scheme -> (binds locally, needs a destination port).
LINK_SCHEMES = {"udpout": False, "udpbcast": False, "udpin": True, "udp": True, "tcpin": True}
MAX_LINKS = 16


def spec(
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    yaml_key: str | None = None,
    scale: float = 1.0,
    default: Any = dataclasses.MISSING,
    length: int | None = None,
    items: tuple[tuple[float, float], ...] | None = None,
    unit: str = "",
) -> Any:
    """Declare a parameter: range [lo, hi] (open ends with lo_open/hi_open), YAML key and unit scale.

    length: the exact length of a list; items: per-element (lo, hi) of a fixed-length list (overrides lo/hi)."""
    md = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "yaml_key": yaml_key, "scale": scale,
          "length": length, "items": items, "unit": unit}
    if default is dataclasses.MISSING:
        return field(metadata=md)
    if isinstance(default, (list, dict)):
        raise TypeError("mutable default")
    return field(default=default, metadata=md)


# Ranges of the gain dataclasses, which live with the controllers (flightstack/control/gains.py).
# Exponents: the finite-time proof needs 0 < e < 1 for (15); b = 1 is the linear surface. e = 1 is allowed
# (asymptotic, (15) gives infinity); anything outside (0, 1] is refused.
# Gains are bounded above too: a value no vehicle could fly with (a typo, a hostile PARAM_SET) is refused. The
# gains the code divides by are bounded away from 0: K_P2 (d) by the reach-time bound (15) that the sliding-health
# failsafe evaluates in flight (K_P2 = 5e-324 raised ZeroDivisionError in the attitude tick), ASMC's boundary layer
# phi by sat(s / phi) (phi = 5e-324 makes the output NaN); K_P1 and lambda with them (1e-3 is no gain at all). The
# finite-time band has its own rule (MIN_BAND, in flightstack.config.checks).
GAIN_RANGES: dict[type, dict[str, dict[str, Any]]] = {
    FtsmcGains: {
        "kp1": {"lo": 1e-3, "hi": 1000.0}, "alpha": {"lo": 0.0, "hi": 1.0, "lo_open": True},
        "kp2": {"lo": 1e-3, "hi": 1000.0}, "ki": {"lo": 0.0, "hi": 1000.0},
        "kd": {"lo": 0.0, "hi": 100.0}, "beta": {"lo": 0.0, "hi": 1.0, "lo_open": True},
        "band": {"lo": 0.0, "hi": 10.0}, "reach_band": {"lo": 0.0, "hi": 10.0},
    },
    PidGains: {"kp1": {"lo": 0.0, "hi": 1000.0}, "kp2": {"lo": 0.0, "hi": 1000.0}, "ki": {"lo": 0.0, "hi": 1000.0},
               "kd": {"lo": 0.0, "hi": 100.0}},
    AsmcGains: {"lam": {"lo": 1e-3, "hi": 1000.0}, "eta": {"lo": 0.0, "hi": 1000.0},
                "k0": {"lo": 0.0, "hi": 1000.0}, "gamma": {"lo": 0.0, "hi": 1000.0},
                "phi": {"lo": 1e-3, "hi": 100.0}},
}


_NO_SPEC = {"lo": None, "hi": None, "lo_open": False, "hi_open": False, "yaml_key": None, "scale": 1.0,
            "length": None, "items": None, "unit": ""}


def field_spec(cls: type, f: dataclasses.Field) -> dict[str, Any]:
    """The declaration of field `f` of `cls` (see `spec`): its own metadata, or for a gain class its entry in
    `GAIN_RANGES` (a gain without an entry is >= 0)."""
    if f.metadata:
        return dict(f.metadata)
    return {**_NO_SPEC, **GAIN_RANGES.get(cls, {}).get(f.name, {"lo": 0.0})}


def schema_fields(cls: type) -> tuple[dataclasses.Field, ...]:
    """The fields of a schema class that YAML sets (`Config.sources` is filled by the loader)."""
    return tuple(f for f in dataclasses.fields(cls) if f.init and f.name != "sources")


def yaml_key(cls: type, f: dataclasses.Field) -> str:
    """The YAML key of field `f` (``max_tilt_deg`` for ``max_tilt_rad``)."""
    return field_spec(cls, f).get("yaml_key") or f.name


# --------------------------------------------------------------------------------------------------------------
# The schema
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotorConfig:
    """One motor. position_m: (x, y) in body FLU, each within ±2 m and at least 2 cm from the centre (a 20 kg
    vehicle has ~1 m arms; a motor at the centre gives no roll/pitch authority). channel: PCA9685 output 0..15."""

    position_m: tuple[float, float] = spec(length=2, lo=-2.0, hi=2.0, unit="m, body FLU")
    spin: Literal["ccw", "cw"] = spec()
    channel: int = spec(lo=0, hi=15)

    @property
    def spin_sign(self) -> int:
        return 1 if self.spin == "ccw" else -1


@dataclass(frozen=True)
class VehicleConfig:
    """The vehicle model the controllers and the allocation use.

    mass_kg: 0.05–20 kg, a 50 g micro quad to a 20 kg heavy lifter (outside that the stack was never meant to fly).
    gravity_mps2: 9.76–9.84, Earth's surface (9.764 on Huascarán to 9.834 at the poles): the IMU calibration
        compares the accelerometer with standard gravity and refuses a vehicle whose g differs by 5 %.
    inertia_kgm2: principal moments, each 1e-5–10 kg·m² (a 30 g micro quad has Ixx ≈ 1.4e-5, a 20 kg octocopter
        ≈ 2), and each at most the sum of the other two (a rigid body's triangle inequality).
    yaw_moment_m: reaction torque per newton of thrust, 1e-4–1 m (propellers: 0.01–0.05 m; the paper's Table 1
        ratio gives 0.25 m).
    thrust_max_n: per motor, 0.05–500 N; the motors together must lift more than the weight.
    drag_per_s: K1..K6 of (2), each 0–10 1/s (10 1/s is a 0.1 s velocity time constant: a parachute).
    motors: 4–8 (the allocation needs 4; one PCA9685 block write holds 8), on contiguous channels.
    com_torque_rads2: the centre-of-mass offset h from the centre of rotation as the angular accelerations of (3c),
        m g h / I [rad/s^2], in the order (roll h_z, roll h_y, pitch h_z, pitch h_x) (Table 1: 12.28, -0.35, 12.56,
        -0.16), each within ±100. Only the reach-time bound (15) uses it (its delta and the reaching condition
        (21), flightstack/control/gains.py): the sliding-variable failsafe and `gains reach-time --delta auto`.
    """

    name: str = spec()
    mass_kg: float = spec(lo=0.05, hi=20.0)
    gravity_mps2: float = spec(lo=9.76, hi=9.84)
    inertia_kgm2: tuple[float, float, float] = spec(lo=1e-5, hi=10.0, length=3)
    yaw_moment_m: float = spec(lo=1e-4, hi=1.0)
    thrust_max_n: float = spec(lo=0.05, hi=500.0)
    drag_per_s: tuple[float, float, float, float, float, float] = spec(lo=0.0, hi=10.0, length=6)
    motors: tuple[MotorConfig, ...] = spec()
    com_torque_rads2: tuple[float, float, float, float] = spec(lo=-100.0, hi=100.0, length=4,
                                                               default=(0.0, 0.0, 0.0, 0.0))


@dataclass(frozen=True)
class OutputConfig:
    """ESC pulses (µs) and the thrust curve. SAFETY: these bound what the motors can be told.

    disarmed_pulse_us: written whenever the vehicle is not armed. It must be at most pulse_min_us AND below the
        hard limit DISARMED_PULSE_MAX_US = 1100 µs that no setting lifts (drivers/pca9685.py enforces it too):
        hobby ESCs are calibrated with a 1000 µs low end and arm only on a pulse they read as zero throttle, below
        about 1100 µs, so a longer "disarmed" pulse can spin an ESC that kept its factory calibration (1899 µs
        with pulse_min_us 1899 was accepted once: a "disarmed" vehicle that climbs). Range 500–1100 µs (exclusive
        at 1100); 0 = no pulse is not offered, the PCA9685 driver holds a valid minimum pulse (ESCs expect it as
        the stop command and do not arm without a signal).
    pulse_min_us: zero thrust, 900–1400 µs (the ESC calibration's low end; BLHeli_S and ArduPilot use 1000).
    pulse_max_us: full thrust, 1600–2100 µs (the calibration's high end, 2000 by default), at least
        PULSE_SPAN_MIN_US = 400 µs above pulse_min_us (a narrower span means a mistyped value, and makes every
        microsecond of pulse error a quarter per cent of thrust), and shorter than the PWM period.
    thrust_expo: ArduPilot's MOT_THST_EXPO, 0–1.
    pwm_rate_hz: 50–470 Hz (ESCs take 50–490 Hz frames; 470 Hz is the fastest PCA9685 rate whose period still holds
        a 2 ms pulse), and a PCA9685 PRE_SCALE in 3..255 at pwm.oscillator_hz.
    """

    pulse_min_us: float = spec(lo=PULSE_MIN_RANGE_US[0], hi=PULSE_MIN_RANGE_US[1])
    pulse_max_us: float = spec(lo=PULSE_MAX_RANGE_US[0], hi=PULSE_MAX_RANGE_US[1])
    disarmed_pulse_us: float = spec(lo=500.0, hi=DISARMED_PULSE_MAX_US, hi_open=True)
    thrust_expo: float = spec(lo=0.0, hi=1.0)
    pwm_rate_hz: float = spec(lo=50.0, hi=470.0)


@dataclass(frozen=True)
class LoopsConfig:
    """attitude_hz: 50–1000 Hz and an MPU-9250 rate (1 kHz / (1 + n), whole Hz: 50, 100, 125, 200, 250, 500,
    1000). position_hz: 10–500 Hz, at most attitude_hz."""

    attitude_hz: float = spec(lo=50.0, hi=1000.0)
    position_hz: float = spec(lo=10.0, hi=500.0)


@dataclass(frozen=True)
class AttitudeFtsmc:
    """The finite-time gains (the paper's Table 2) of the three attitude axes (rad)."""

    roll: FtsmcGains = spec()
    pitch: FtsmcGains = spec()
    yaw: FtsmcGains = spec()

    @property
    def axes(self) -> tuple[FtsmcGains, FtsmcGains, FtsmcGains]:
        return self.roll, self.pitch, self.yaw


@dataclass(frozen=True)
class AttitudePid:
    """The P-PID gains (Fig. 3 / (24)) of the three attitude axes (rad)."""

    roll: PidGains = spec()
    pitch: PidGains = spec()
    yaw: PidGains = spec()

    @property
    def axes(self) -> tuple[PidGains, PidGains, PidGains]:
        return self.roll, self.pitch, self.yaw


@dataclass(frozen=True)
class AttitudeAsmc:
    """The adaptive sliding-mode gains of the three attitude axes (rad)."""

    roll: AsmcGains = spec()
    pitch: AsmcGains = spec()
    yaw: AsmcGains = spec()

    @property
    def axes(self) -> tuple[AsmcGains, AsmcGains, AsmcGains]:
        return self.roll, self.pitch, self.yaw


@dataclass(frozen=True)
class AttitudeConfig:
    """derivative_cutoff_hz: 0.1 Hz up to half the attitude rate (Nyquist). torque_limit_nm,
    yaw_torque_limit_nm: 0.001–100 N·m (a 50 g quad makes ~0.02 N·m, a 20 kg octocopter a few tens).
    Each controller kind has its gains under its own key (ftsmc, pid, asmc); `controller` selects the one flown."""

    controller: ControllerKind = spec()
    derivative_cutoff_hz: float = spec(lo=0.1, hi=500.0)
    torque_limit_nm: float = spec(lo=1e-3, hi=100.0)
    yaw_torque_limit_nm: float = spec(lo=1e-3, hi=100.0)
    ftsmc: AttitudeFtsmc = spec()
    pid: AttitudePid = spec()
    asmc: AttitudeAsmc = spec()
    derivative_filter_order: int = spec(default=1, lo=1, hi=2)  # of the s_dot low-pass (control/filters.py)
    # where the finite-time axes take s_dot from (control/attitude.py ATTITUDE_SDOT_SOURCES)
    sdot_source: Literal["difference", "rate"] = spec(default="difference")


@dataclass(frozen=True)
class PositionFtsmc:
    """The finite-time gains (the paper's Table 2) of the three position axes (m)."""

    x: FtsmcGains = spec()
    y: FtsmcGains = spec()
    z: FtsmcGains = spec()

    @property
    def axes(self) -> tuple[FtsmcGains, FtsmcGains, FtsmcGains]:
        return self.x, self.y, self.z


@dataclass(frozen=True)
class PositionPid:
    """The P-PID gains (Fig. 3 / (24)) of the three position axes (m)."""

    x: PidGains = spec()
    y: PidGains = spec()
    z: PidGains = spec()

    @property
    def axes(self) -> tuple[PidGains, PidGains, PidGains]:
        return self.x, self.y, self.z


@dataclass(frozen=True)
class PositionAsmc:
    """The adaptive sliding-mode gains of the three position axes (m)."""

    x: AsmcGains = spec()
    y: AsmcGains = spec()
    z: AsmcGains = spec()

    @property
    def axes(self) -> tuple[AsmcGains, AsmcGains, AsmcGains]:
        return self.x, self.y, self.z


@dataclass(frozen=True)
class PositionConfig:
    """derivative_cutoff_hz: 0.1 Hz up to half the position rate. max_tilt_deg: 1–80. accel_limit_mps2:
    0.1–50 m/s² (5 g). u1_min_mps2 / u1_max_mps2: collective thrust per unit mass, 0–100 m/s², min < max, max above
    g and at most what the motors give (n·thrust_max/m). Each controller kind has its gains under its own key
    (ftsmc, pid, asmc); `controller` selects the one flown."""

    controller: ControllerKind = spec()
    derivative_cutoff_hz: float = spec(lo=0.1, hi=250.0)
    max_tilt_rad: float = spec(yaml_key="max_tilt_deg", scale=DEG, lo=1.0 * DEG, hi=80.0 * DEG)
    accel_limit_mps2: float = spec(lo=0.1, hi=50.0)
    u1_min_mps2: float = spec(lo=0.0, hi=100.0)
    u1_max_mps2: float = spec(lo=0.0, hi=100.0, lo_open=True)
    ftsmc: PositionFtsmc = spec()
    pid: PositionPid = spec()
    asmc: PositionAsmc = spec()
    derivative_filter_order: int = spec(default=1, lo=1, hi=2)  # of the s_dot low-pass (control/filters.py)
    # where the finite-time axes take s_dot from (control/position.py SDOT_SOURCES)
    sdot_source: Literal["difference", "accel"] = spec(default="accel")


#: Keys of an earlier layout -> where they are now (the loader names the new key instead of "an unknown key").
MOVED_KEYS: Mapping[str, str] = MappingProxyType({
    **{f"control.attitude.{a}": f"control.attitude.ftsmc.{a}" for a in ("roll", "pitch", "yaw")},
    **{f"control.position.{a}": f"control.position.ftsmc.{a}" for a in ("x", "y", "z")},
})
#: Why they moved, said with the new key.
MOVED_WHY = "each controller's gains sit under its own key, control.<loop>.{ftsmc,pid,asmc}.<axis>"


@dataclass(frozen=True)
class ControlConfig:
    attitude: AttitudeConfig = spec()
    position: PositionConfig = spec()


@dataclass(frozen=True)
class EstimatorConfig:
    """Mahony estimator and velocity observer (flightstack/estimate/attitude.py, flightstack/estimate/velocity.py).

    kp: proportional gain, 0.01–10 1/s (0.3–2 usual; kp·dt must stay far below 1 at 50 Hz, and 1e308 overflowed
        inside the attitude tick once). ki: gyro-bias integral gain, 0–5 1/s² (0.01–0.1 usual).
    accel_gate_frac: (0, 1]. mocap_yaw_gain: 0–10 1/s. mocap_tilt_gain: 0–50 1/s (0: tilt from the
    accelerometer only). mocap_latency_s: 0–0.1 s. accel_rate_ref_rads: 0.1–100 rad/s. mocap_accel_cutoff_hz: 0.1 Hz up to half the position rate
    (the filter runs in the position loop). velocity_bandwidth_hz: 0.1–30 Hz. velocity_damping: the observer's
    damping ratio zeta, 0.1–5 (gains alpha = 2 zeta w T, beta = w^2 T; an accelerometer bias b offsets v by 2 zeta b/w).
    """

    kp: float = spec(lo=0.01, hi=10.0)
    ki: float = spec(lo=0.0, hi=5.0)
    accel_gate_frac: float = spec(lo=0.0, hi=1.0, lo_open=True)
    mocap_yaw_gain: float = spec(lo=0.0, hi=10.0)
    mocap_accel_cutoff_hz: float = spec(lo=0.1, hi=250.0)
    velocity_bandwidth_hz: float = spec(lo=0.1, hi=30.0)
    velocity_damping: float = spec(default=0.8, lo=0.1, hi=5.0)
    # the observer's accelerometer-bias state (world frame): its time constant, 0 = none (the second-order
    # observer exactly), and its bound per axis, so that a glitch cannot wind it up
    velocity_bias_tau_s: float = spec(default=0.0, lo=0.0, hi=100.0, unit="s")
    velocity_bias_max_mps2: float = spec(default=1.0, lo=0.01, hi=5.0, unit="m/s^2")
    mocap_rate_cutoff_hz: float = spec(default=15.0, lo=1.0, hi=60.0, unit="Hz")  # flightstack.estimate.mocap_attitude
    mocap_gyro_bias_tau_s: float = spec(default=0.3, lo=0.02, hi=10.0, unit="s")
    # the mocap attitude fused while fresh (flightstack.estimate.stage); 0 = yaw only, tilt from the accelerometer
    mocap_tilt_gain: float = spec(default=5.0, lo=0.0, hi=50.0, unit="1/s")
    mocap_latency_s: float = spec(default=0.004, lo=0.0, hi=0.1, unit="s")  # capture to arrival, <= MAX_LATENCY_S
    accel_rate_ref_rads: float = spec(default=3.0, lo=0.1, hi=100.0, unit="rad/s")
    # Compare each pose with the observer's state at its capture time, the pose delay measured against the gyro
    # (flightstack/estimate/latency.py) earlier, instead of with the state now.
    mocap_delay_compensation: bool = spec(default=False)
    # A pose whose attitude is further than this from the estimate (carried to the capture time) is not fused: a lone
    # outlier frame (a marker swap) must not kick the estimate. 10-180 deg, and at least
    # safety.estimator_divergence_deg, so that an estimate that drifted past it is still caught (flightstack/estimate/stage.py).
    mocap_attitude_gate_rad: float = spec(default=10.0 * DEG, yaml_key="mocap_attitude_gate_deg", scale=DEG,
                                          lo=10.0 * DEG, hi=180.0 * DEG)
    # The velocity observer integrates the accelerometer as the output of a first-order low-pass at the configured
    # imu.accel_dlpf_cfg bandwidth (its time constant 1/(2 pi f) compensated: flightstack/estimate/velocity.py);
    # false: each sample taken as the acceleration over the step before it (the rectangle rule)
    velocity_accel_lag_compensation: bool = spec(default=False)


@dataclass(frozen=True)
class ImuConfig:
    """MPU-9250 on I2C. address: 0x68 (AD0 low) or 0x69 (AD0 high), the only two the chip answers on.
    dlpf_cfg: 1..6 (SMPLRT_DIV divides the rate only for 0 < DLPF_CFG < 7). accel_dlpf_cfg: the accelerometer's
    A_DLPF_CFG 0..7 (ACCEL_CONFIG2; 2 = 99 Hz, 3 = 44.8 Hz, 4 = 21.2 Hz, drivers/mpu9250_registers.py
    ACCEL_DLPF_BW_HZ), filtered at the chip's 1 kHz internal rate. recheck_period_s: 0.5–3600 s (each
    re-check costs bus time in a tick). calibration_samples: 10–10 000 (start-up waits for them: 50 s at 200 Hz)."""

    bus: int = spec(lo=0, hi=99)
    address: int = spec(lo=0x68, hi=0x69)
    dlpf_cfg: int = spec(lo=1, hi=6)
    gyro_fs_dps: Literal[250, 500, 1000, 2000] = spec()
    accel_fs_g: Literal[2, 4, 8, 16] = spec()
    mounting_rpy_rad: tuple[float, float, float] = spec(yaml_key="mounting_rpy_deg", scale=DEG, length=3,
                                                         lo=-math.pi, hi=math.pi)
    recheck_period_s: float = spec(lo=0.5, hi=3600.0)
    calibration_samples: int = spec(lo=10, hi=10000)
    # A sample further from the last one used than this (any axis; times one plus the failed reads between them) is
    # a glitch, not used (flightstack/sense/imu.py): 1-100 rad/s and 5-300 m/s^2 per sample.
    max_gyro_step_rads: float = spec(default=10.0, lo=1.0, hi=100.0, unit="rad/s")
    max_accel_step_mps2: float = spec(default=80.0, lo=5.0, hi=300.0, unit="m/s^2")
    accel_dlpf_cfg: int = spec(default=2, lo=0, hi=7)  # A_DLPF_CFG (2: 99 Hz, what DLPF_CFG 2 has beside it)


@dataclass(frozen=True)
class PwmConfig:
    """PCA9685. address: 0x40–0x77 (A5..A0 strapping), not the IMU's address on the same bus.
    oscillator_hz: 20–30 MHz (the internal oscillator is 25 MHz ± a few per cent)."""

    bus: int = spec(lo=0, hi=99)
    address: int = spec(lo=0x40, hi=0x77)
    oscillator_hz: float = spec(lo=20e6, hi=30e6)


@dataclass(frozen=True)
class NatNetConfig:
    """OptiTrack Motive's NatNet stream (flightstack.io.natnet), used with `mocap.source: natnet`.
    server_address: Motive's host, an IPv4 address (it must be in mocap.allowlist). command_port: 1–65535 (Motive:
    1510). multicast: receive frames on (multicast_group, data_port) too (a 224.0.0.0/4 address; Motive:
    239.255.42.99, 1511); off = unicast, the choice on Wi-Fi. rigid_body_id: Motive's Streaming ID, 1–2^31-1, or 0
    to pick by rigid_body_name from the model definitions. version: the NatNet version Motive streams, `auto`
    (what its SERVERINFO says) or pinned."""

    server_address: str = spec(default="127.0.0.1")
    command_port: int = spec(default=1510, lo=1, hi=65535)
    multicast: bool = spec(default=False)
    multicast_group: str = spec(default="239.255.42.99")
    data_port: int = spec(default=1511, lo=1, hi=65535)
    rigid_body_id: int = spec(default=1, lo=0, hi=2**31 - 1)
    rigid_body_name: str = spec(default="")
    version: Literal["auto", "3.0", "3.1", "4.0", "4.1", "4.2", "4.3"] = spec(default="auto")


@dataclass(frozen=True)
class MocapConfig:
    """port: 1–65535. bind_address: an IPv4 address of this host (127.0.0.1, or 0.0.0.0 for every interface).
    allowlist: at least one sender IPv4 address (an empty list would drop every pose). velocity_cutoff_hz:
    0.1–500 Hz. timeout_s: 0.01–1 s (a pose older than this is not fresh; a longer timeout would fly on a frozen
    pose). source: `mavlink` (ATT_POS_MOCAP / VISION_POSITION_ESTIMATE from a bridge) or `natnet` (Motive
    directly, `natnet` below; `port` is then the local port the NatNet client sends from and receives on)."""

    port: int = spec(lo=1, hi=65535)
    bind_address: str = spec()
    allowlist: tuple[str, ...] = spec()
    axes: Literal["ned", "nwu", "zup", "yup"] = spec()
    velocity_cutoff_hz: float = spec(lo=0.1, hi=500.0)
    timeout_s: float = spec(lo=0.01, hi=1.0)
    source: Literal["mavlink", "natnet"] = spec(default="mavlink")
    natnet: NatNetConfig = spec(default=NatNetConfig())


@dataclass(frozen=True)
class PreArmConfig:
    """Pre-arm gates; each bounded so that it still checks something: tilt (0, 45] deg, gyro (0, 1] rad/s,
    estimator error (0, 30] deg, mocap age (0, 1] s, mocap rate 0–1000 Hz, mocap tilt error (0, 45] deg, mocap yaw
    rate error (0, 2] rad/s, loop lateness p99 (0, 100 000] µs, measured mocap latency (0, 0.15] s."""

    max_tilt_rad: float = spec(yaml_key="max_tilt_deg", scale=DEG, lo=0.0, hi=45.0 * DEG, lo_open=True)
    max_gyro_rads: float = spec(lo=0.0, hi=1.0, lo_open=True)
    max_estimator_error_rad: float = spec(yaml_key="max_estimator_error_deg", scale=DEG, lo=0.0, hi=30.0 * DEG,
                                          lo_open=True)
    max_mocap_age_s: float = spec(lo=0.0, hi=1.0, lo_open=True)
    min_mocap_rate_hz: float = spec(lo=0.0, hi=1000.0)
    max_mocap_tilt_error_rad: float = spec(yaml_key="max_mocap_tilt_error_deg", scale=DEG, lo=0.0, hi=45.0 * DEG,
                                           lo_open=True)
    max_mocap_yaw_rate_error_rads: float = spec(lo=0.0, hi=2.0, lo_open=True)
    max_lateness_p99_us: float = spec(lo=0.0, hi=100_000.0, lo_open=True)
    # The measured pose delay behind the gyro (flightstack.estimate.latency) may not exceed this (s): (0, 0.15]
    # (0.15 s is the most the estimator searches). Default 0.05 s: in lockstep SITL (seed 1, shipped gains, the
    # fusion flying on the measured delay) a hover holds at 50 and 60 ms, and ESTIMATOR_DIVERGED lands it at 70 and
    # 80 ms (the demo crashes at 90 ms): the position loop's delay margin, not the estimator's history (100 ms).
    max_mocap_latency_s: float = spec(default=0.05, lo=0.0, hi=0.15, lo_open=True, unit="s")


@dataclass(frozen=True)
class AuthorityConfig:
    """Loss-of-authority detector (flightstack.supervise.failsafe.AuthorityMonitor)."""

    residual_rads2: float = spec(default=9.0, lo=1.0, hi=200.0, unit="rad/s²")
    time_s: float = spec(default=0.1, lo=0.01, hi=2.0, unit="s")
    filter_hz: float = spec(default=5.0, lo=1.0, hi=50.0, unit="Hz")
    motor_time_constant_s: float = spec(default=0.03, lo=0.001, hi=0.5, unit="s")
    noise_factor: float = spec(default=3.0, lo=1.0, hi=20.0)
    noise_window_s: float = spec(default=2.0, lo=0.1, hi=60.0, unit="s")
    ground_band_m: float = spec(default=0.15, lo=0.0, hi=2.0, unit="m")


@dataclass(frozen=True)
class DescentConfig:
    """The blind descent (flightstack.supervise.descent.BlindDescent); the rate is `safety.blind_descent_mps`."""

    vz_gain_per_s: float = spec(default=2.0, lo=0.1, hi=20.0, unit="1/s")
    velocity_gain_per_s: float = spec(default=2.0, lo=0.0, hi=10.0, unit="1/s")
    max_tilt_rad: float = spec(default=15.0 * DEG, yaml_key="max_tilt_deg", scale=DEG, lo=0.0, hi=30.0 * DEG)
    u1_min_frac: float = spec(default=0.5, lo=0.0, hi=1.0)
    u1_max_frac: float = spec(default=1.3, lo=1.0, hi=2.0)
    probe_frac: float = spec(default=0.85, lo=0.3, hi=0.99)
    still_frac: float = spec(default=0.03, lo=0.005, hi=0.2)
    airborne_frac: float = spec(default=0.92, lo=0.3, hi=0.995)
    quiet_s: float = spec(default=0.5, lo=0.05, hi=5.0, unit="s")
    probe_retry_s: float = spec(default=1.0, lo=0.1, hi=10.0, unit="s")
    eta_margin_s: float = spec(default=1.0, lo=0.0, hi=10.0, unit="s")


@dataclass(frozen=True)
class SafetyConfig:
    """Failsafe thresholds (flightstack/supervise/failsafe.py). Each is bounded so that the failsafe still acts:

    imu_max_consecutive_failures and output_max_consecutive_failures (failed PWM writes, one per attitude tick)
    1–100 (0.5 s at 200 Hz: a multirotor without attitude or outputs tips over within a second),
    imu_stuck_samples 2–1000, overrun_window_s 0.1–60 s, overrun_max_per_window 0–1000, estimator divergence
    (0, 90] deg for 0–5 s, sliding trigger/band (0, 100] (band < trigger), slack 0–30 s, link_hold_s 0–30 s (hold
    before landing on a lost link), mocap_innovation_m 0.01–5 m for mocap_innovation_time_s 0–5 s.

    Geofence: a box in the local frame (x forward, y left, z up), lab-sized: |x|, |y| <= 100 m, z in [-5, 50] m,
    min < max on every axis. It must contain the take-off box [-0.5, 0.5] x [-0.5, 0.5] x [-0.1, 0.5] m around
    the local origin: SITL starts there and a lab sets its mocap origin where the vehicle takes off, so a fence
    that leaves it out would refuse to arm (or land at once) — and below -0.1 m the vehicle on the ground (z = 0,
    plus mocap noise) would be outside. Wherever the vehicle really stands, the pre-arm check refuses to arm
    outside the fence.
    """

    prearm: PreArmConfig = spec()
    mocap_ride_through_s: float = spec(lo=0.0, hi=5.0)
    blind_descent_mps: float = spec(lo=0.1, hi=3.0)
    imu_max_consecutive_failures: int = spec(lo=1, hi=100)
    imu_stuck_samples: int = spec(lo=2, hi=1000)
    tipover_tilt_rad: float = spec(yaml_key="tipover_tilt_deg", scale=DEG, lo=10.0 * DEG, hi=180.0 * DEG)
    tipover_time_s: float = spec(lo=0.0, hi=5.0)
    geofence_min_m: tuple[float, float, float] = spec(length=3, items=(
        (-GEOFENCE_XY_LIMIT_M, GEOFENCE_XY_LIMIT_M), (-GEOFENCE_XY_LIMIT_M, GEOFENCE_XY_LIMIT_M), GEOFENCE_Z_RANGE_M))
    geofence_max_m: tuple[float, float, float] = spec(length=3, items=(
        (-GEOFENCE_XY_LIMIT_M, GEOFENCE_XY_LIMIT_M), (-GEOFENCE_XY_LIMIT_M, GEOFENCE_XY_LIMIT_M), GEOFENCE_Z_RANGE_M))
    overrun_window_s: float = spec(lo=0.1, hi=60.0)
    overrun_max_per_window: int = spec(lo=0, hi=1000)
    estimator_divergence_rad: float = spec(yaml_key="estimator_divergence_deg", scale=DEG, lo=0.0, hi=90.0 * DEG,
                                           lo_open=True)
    estimator_divergence_time_s: float = spec(lo=0.0, hi=5.0)
    sliding_trigger: float = spec(lo=0.0, hi=100.0, lo_open=True)
    sliding_band: float = spec(lo=0.0, hi=100.0, lo_open=True)
    sliding_slack_s: float = spec(lo=0.0, hi=30.0)
    link_hold_s: float = spec(lo=0.0, hi=30.0)
    mocap_innovation_m: float = spec(lo=0.01, hi=5.0)
    mocap_innovation_time_s: float = spec(default=0.3, lo=0.0, hi=5.0)
    # The pose delay in flight (flightstack.estimate.latency `flight_s`: followed by the poses' sender stamps,
    # anchored to the measurement against the gyro) above this for MOCAP_LATENCY_HOLD_S -> MOCAP_LATENCY (s):
    # (0, 1]. README "Failsafes" gives the flights behind the default.
    mocap_latency_max_s: float = spec(default=0.05, lo=0.0, hi=1.0, lo_open=True, unit="s")
    output_max_consecutive_failures: int = spec(default=10, lo=1, hi=100)
    mocap_max_rate_rads: float = spec(default=20.0, lo=5.0, hi=500.0, unit="rad/s")
    # the mocap heading against the gyro's, accumulated with a 10 s memory (flightstack/supervise/heading.py):
    # above this -> MOCAP_INCONSISTENT. 2-90 deg: the slowest spin caught is this / 10 s.
    mocap_heading_error_rad: float = spec(default=10.0 * DEG, yaml_key="mocap_heading_error_deg", scale=DEG,
                                          lo=2.0 * DEG, hi=90.0 * DEG)
    degraded_max_tilt_rad: float = spec(default=15.0 * DEG, yaml_key="degraded_max_tilt_deg", scale=DEG,
                                        lo=2.0 * DEG, hi=45.0 * DEG)
    authority: AuthorityConfig = spec(default=AuthorityConfig())
    descent: DescentConfig = spec(default=DescentConfig())


@dataclass(frozen=True)
class MavlinkConfig:
    """links: at most 16 pymavlink connection strings of the forms the endpoint opens without blocking:
    ``udpout:IP:PORT`` / ``udpbcast:IP:PORT`` (send to), ``udpin:IP:PORT`` / ``udp:IP:PORT`` / ``tcpin:IP:PORT``
    (listen on; port 0 = any free port), with IPv4 literals (a host name would need DNS in the control loop; a
    ``tcp:`` client connects, and may block, at start-up; serial devices may block when opened). A listening link
    must not take the mocap port. params_overlay: a file name (relative to the first --config file).
    signing_key_file: "" = signing off, else a key file readable by its owner only (checked at load)."""

    system_id: int = spec(lo=1, hi=255)
    component_id: int = spec(lo=1, hi=255)
    links: tuple[str, ...] = spec()
    gcs_system_ids: tuple[int, ...] = spec(lo=1, hi=255)
    heartbeat_timeout_s: float = spec(lo=0.5, hi=60.0)
    offboard_timeout_s: float = spec(lo=0.1, hi=10.0)
    params_overlay: str = spec()
    home_lat_deg: float = spec(lo=-90.0, hi=90.0)
    home_lon_deg: float = spec(lo=-180.0, hi=180.0)
    home_alt_m: float = spec(lo=-500.0, hi=9000.0)
    max_messages_per_tick: int = spec(lo=1, hi=1000)
    signing_key_file: str = spec(default="")  # MAVLink 2 signing key (64 hex chars, mode 0600); "" = off
    # What the ground-station setpoint source flies (flightstack.setpoints.ground_station.GcsLimits), like PX4's
    # MIS_TAKEOFF_ALT / MPC_TKO_SPEED / MPC_LAND_SPEED / MPC_XY_CRUISE / COM_OBL_ACT. Defaults: the values the source
    # used before they were keys, so an older file flies as before.
    takeoff_altitude_m: float = spec(lo=0.1, hi=20.0, default=1.0)  # when a command gives none (p7 NaN or <= 0)
    takeoff_speed_mps: float = spec(lo=0.05, hi=3.0, default=0.5)  # climb of the take-off ramp
    land_speed_mps: float = spec(lo=0.05, hi=2.0, default=0.4)  # descent of LAND / RTL / a mission's land
    cruise_speed_mps: float = spec(lo=0.05, hi=5.0, default=0.5)  # mission legs, return, reposition
    offboard_loss_land_s: float = spec(lo=0.0, hi=60.0, default=3.0)  # offboard lost: hold this long, then land


@dataclass(frozen=True)
class SimPlantConfig:
    """The simulated world's plant: centre-of-mass coefficients within ±100 m·rad/s² (the paper's 12.3), drag
    0–10 1/s, motor time constant 5 ms–1 s (an RK4 step of 2 ms stays stable), rotor inertia 0–0.01 kg·m², thrust
    coefficient 1e-9–0.01 N/(rad/s)², thrust error ±50 %."""

    com_roll_z: float = spec(lo=-100.0, hi=100.0, unit="m·rad/s²")
    com_roll_y: float = spec(lo=-100.0, hi=100.0, unit="m·rad/s²")
    com_pitch_z: float = spec(lo=-100.0, hi=100.0, unit="m·rad/s²")
    com_pitch_x: float = spec(lo=-100.0, hi=100.0, unit="m·rad/s²")
    drag_per_s: tuple[float, float, float, float, float, float] = spec(lo=0.0, hi=10.0, length=6)
    motor_time_constant_s: float = spec(lo=0.005, hi=1.0)
    rotor_inertia_kgm2: float = spec(lo=0.0, hi=0.01)
    thrust_coeff: float = spec(lo=1e-9, hi=0.01)
    thrust_error: float = spec(lo=-0.5, hi=0.5)


@dataclass(frozen=True)
class SimImuConfig:
    """Noise 0–10 m/s² and 0–1 rad/s per sample; biases within ±0.08 rad/s and ±0.25 m/s² (the MPU-9250's zero-rate
    offset is ±5 °/s = 0.087 rad/s and the driver's calibration at rest refuses more, or an accelerometer more than
    5 % from g with the noise on top). Noise large enough to fail that calibration makes `flightstack sitl` say so
    and exit 2."""

    accel_noise_mps2: float = spec(lo=0.0, hi=10.0)
    gyro_noise_rads: float = spec(lo=0.0, hi=1.0)
    gyro_bias_rads: tuple[float, float, float] = spec(length=3, lo=-0.08, hi=0.08)
    accel_bias_mps2: tuple[float, float, float] = spec(length=3, lo=-0.25, hi=0.25)


@dataclass(frozen=True)
class SimPwmConfig:
    oscillator_error: float = spec(lo=-0.2, hi=0.2)


@dataclass(frozen=True)
class SimMocapConfig:
    """rate 1–1000 Hz, latency 0–1 s, noise 0–1 m and 0–1 rad, dropout probability [0, 1). protocol: what the
    emulated mocap speaks, MAVLink (a bridge) or NatNet (Motive; the stack needs `mocap.source: natnet`), with
    natnet_version the NatNet version it streams."""

    rate_hz: float = spec(lo=1.0, hi=1000.0)
    latency_s: float = spec(lo=0.0, hi=1.0)
    position_noise_m: float = spec(lo=0.0, hi=1.0)
    attitude_noise_rad: float = spec(lo=0.0, hi=1.0)
    dropout_prob: float = spec(lo=0.0, hi=1.0, hi_open=True)
    axes: Literal["ned", "nwu", "zup", "yup"] = spec()
    protocol: Literal["mavlink", "natnet"] = spec(default="mavlink")  # natnet: sim/world/natnet_emitter.py
    natnet_version: Literal["3.0", "3.1", "4.0", "4.1", "4.2", "4.3"] = spec(default="4.1")


@dataclass(frozen=True)
class GustConfig:
    """start 0–86 400 s, duration (0, 86 400] s, wind within ±50 m/s per axis."""

    start_s: float = spec(lo=0.0, hi=86400.0)
    duration_s: float = spec(lo=0.0, hi=86400.0, lo_open=True)
    wind_mps: tuple[float, float, float] = spec(length=3, lo=-50.0, hi=50.0)


@dataclass(frozen=True)
class SimDisturbanceConfig:
    """wind within ±50 m/s, random force 0–100 N redrawn every 0.1 ms–60 s (each draw is an event of the simulated
    clock: a vanishing period would never let it advance), its amplitude distribution 'ball' (uniform in the
    ball |F| <= max) or 'box' (uniform per axis), torque within ±50 N·m. The spectrum the period and shape give is
    in sim/world/disturbances.py (DisturbanceParams)."""

    wind_mps: tuple[float, float, float] = spec(length=3, lo=-50.0, hi=50.0)
    gusts: tuple[GustConfig, ...] = spec()
    random_force_max_n: float = spec(lo=0.0, hi=100.0)
    random_force_period_s: float = spec(lo=1e-4, hi=60.0)
    random_force_axes: tuple[bool, bool, bool] = spec(length=3)
    torque_nm: tuple[float, float, float] = spec(length=3, lo=-50.0, hi=50.0)
    random_force_shape: Literal["ball", "box"] = spec(default="ball")


@dataclass(frozen=True)
class SimGroundConfig:
    crash_speed_mps: float = spec(lo=0.0, hi=100.0, lo_open=True)
    crash_tilt_rad: float = spec(yaml_key="crash_tilt_deg", scale=DEG, lo=0.0, hi=math.pi, lo_open=True)


@dataclass(frozen=True)
class SimConfig:
    """seed 0..2³²-1; step_s 0.1–2 ms (smaller steps make a flight take proportionally longer to simulate)."""

    seed: int = spec(lo=0, hi=2**32 - 1)
    initial_yaw_rad: float = spec(yaml_key="initial_yaw_deg", scale=DEG, lo=-math.pi, hi=math.pi)
    step_s: float = spec(lo=1e-4, hi=0.002)
    plant: SimPlantConfig = spec()
    imu: SimImuConfig = spec()
    pwm: SimPwmConfig = spec()
    mocap: SimMocapConfig = spec()
    disturbance: SimDisturbanceConfig = spec()
    ground: SimGroundConfig = spec()


@dataclass(frozen=True)
class Config:
    vehicle: VehicleConfig = spec()
    output: OutputConfig = spec()
    loops: LoopsConfig = spec()
    control: ControlConfig = spec()
    estimator: EstimatorConfig = spec()
    imu: ImuConfig = spec()
    pwm: PwmConfig = spec()
    mocap: MocapConfig = spec()
    safety: SafetyConfig = spec()
    mavlink: MavlinkConfig = spec()
    sim: SimConfig = spec()
    sources: tuple[str, ...] = field(default=(), compare=False)

    @property
    def n_motors(self) -> int:
        return len(self.vehicle.motors)

