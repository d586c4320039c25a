"""YAML configuration -> frozen, typed objects in SI units.

Every parameter is declared once, here, with its type, unit and range. The loader reports *all* problems of a file
at once, each naming the file, the key path (e.g. ``control.attitude.roll.beta``), what was expected and what was
found. Several files may be given: each later file overrides the keys of the earlier ones (mappings merge key by
key; lists and scalars replace), so a user tunes with a small overlay instead of a copy of the whole file.

Keys ending in ``_deg`` are converted to radians here, once; the objects carry the ``_rad`` name.

Layering (`load_layered`, what every command reads): the ``--config`` files in order, then the
``--optional-config`` files that exist, then the parameter overlay a ground station saved (``mavlink.params_overlay``,
relative to the first file's folder) if it exists. `flightstack check-config` reads exactly that and says which
overlays it loaded.

Configuration can never crash, hang or endanger the stack: whatever a file holds, loading ends in a `Config` or in
a `ConfigError` whose every line is ``FILE: KEY: expected ..., found ...`` (or ``FILE: line N: ...``).

- Only regular files are read (a FIFO, device or directory is refused before it is opened), at most
  ``MAX_FILE_BYTES``, as UTF-8 (UTF-16/32 and undecodable bytes are refused with the offset).
- The YAML is bounded while it is composed, with PyYAML's loader hooks: nesting at most ``MAX_DEPTH`` levels, at
  most ``MAX_NODES`` nodes counting every use of an alias at its full size (an alias bomb stops at the first alias
  that crosses the cap; a recursive alias is refused), integer literals at most ``MAX_INT_CHARS`` characters, no
  duplicate key in a mapping (both line numbers are given), strings one line of at most ``MAX_STR_CHARS``.
- Every number has a physical range (each class below states them and why); NaN and infinities are refused in
  every form YAML allows (``.nan``, ``.inf``, ``1e999``; exponent floats without a dot, ``6e-6``, are numbers as
  in YAML 1.2, not strings as in PyYAML's YAML 1.1).
- Values that must agree are checked together (`_check_semantics`), and the flight-path objects the runtime builds
  from the configuration (allocator, thrust curve, controllers, estimator, drivers' constructors, mocap receiver)
  are built once here too: anything they refuse becomes a problem naming the key, never an exception at start-up.
- Files named by the configuration are checked by `load_layered`: the signing key file must exist, be a regular
  file readable by its owner only, and hold 64 hex characters.
"""

from __future__ import annotations

import dataclasses
import errno
import ipaddress
import math
import os
import re
import stat
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import yaml

from drivers.pca9685 import DISARMED_PULSE_MAX_US
from flightstack.control.gains import AsmcGains, FtsmcGains, PidGains

DEG = math.pi / 180.0

#: Bounds of what the loader reads (see the module docstring). quad.yaml is 12 kB, ~600 nodes, 5 levels deep.
MAX_FILE_BYTES = 128 * 1024  # ten times the largest shipped file; pure-Python PyYAML reads ~200 kB/s
MAX_DEPTH = 32
MAX_NODES = 20_000
MAX_INT_CHARS = 20  # a 64-bit integer has 20 characters with its sign
MAX_STR_CHARS = 4096
MAX_LIST_ITEMS = 256  # any list in the schema (links, allowlist, gusts, ...)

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


class ConfigError(Exception):
    """One or more problems in the configuration; ``problems`` lists them all (one line each)."""

    def __init__(self, problems: list[str]):
        self.problems = [_one_line(p) for p in problems]
        super().__init__("\n".join(self.problems))


class BindError(OSError):
    """A socket the configuration names could not be opened at start-up (the mocap port, a MAVLink link); the
    message (`strerror`) names the key. `exit_code`: 1 when the host is busy (the port is in use: an environment
    failure, the configuration is fine), else 2 (the address is not on this host, the port is not allowed: fix the
    configuration)."""

    @property
    def exit_code(self) -> int:
        return 1 if self.errno == errno.EADDRINUSE else 2


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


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
# finite-time band has its own rule (MIN_BAND, in _check_semantics).
_EXTERNAL_SPECS: dict[type, dict[str, dict[str, Any]]] = {
    FtsmcGains: {
        "kp1": {"lo": 1e-3, "hi": 1000.0}, "alpha": {"lo": 0.0, "hi": 1.0, "lo_open": True},
        "kp2": {"lo": 1e-3, "hi": 1000.0}, "ki": {"lo": 0.0, "hi": 1000.0},
        "kd": {"lo": 0.0, "hi": 100.0}, "beta": {"lo": 0.0, "hi": 1.0, "lo_open": True},
        "band": {"lo": 0.0, "hi": 10.0},
    },
    PidGains: {"kp1": {"lo": 0.0, "hi": 1000.0}, "kp2": {"lo": 0.0, "hi": 1000.0}, "ki": {"lo": 0.0, "hi": 1000.0},
               "kd": {"lo": 0.0, "hi": 100.0}},
    AsmcGains: {"lam": {"lo": 1e-3, "hi": 1000.0}, "eta": {"lo": 0.0, "hi": 1000.0},
                "k0": {"lo": 0.0, "hi": 1000.0}, "gamma": {"lo": 0.0, "hi": 1000.0},
                "phi": {"lo": 1e-3, "hi": 100.0}},
}


def _external_spec(cls: type, name: str) -> dict[str, Any]:
    default = {"lo": 0.0}
    return {"lo": None, "hi": None, "lo_open": False, "hi_open": False, "yaml_key": None, "scale": 1.0,
            "length": None, "items": None, "unit": "", **_EXTERNAL_SPECS.get(cls, {}).get(name, default)}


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
    """

    name: str = spec()
    mass_kg: float = spec(lo=0.05, hi=20.0)
    gravity_mps2: float = spec(lo=9.76, hi=9.84)
    inertia_kgm2: tuple[float, float, float] = spec(lo=1e-5, hi=10.0, length=3)
    yaw_moment_m: float = spec(lo=1e-4, hi=1.0)
    thrust_max_n: float = spec(lo=0.05, hi=500.0)
    drag_per_s: tuple[float, float, float, float, float, float] = spec(lo=0.0, hi=10.0, length=6)
    motors: tuple[MotorConfig, ...] = spec()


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
class AttitudeConfig:
    """derivative_cutoff_hz: 0.1 Hz up to half the attitude rate (Nyquist). torque_limit_nm,
    yaw_torque_limit_nm: 0.001–100 N·m (a 50 g quad makes ~0.02 N·m, a 20 kg octocopter a few tens)."""

    controller: Literal["ftsmc", "pid", "asmc"] = spec()
    derivative_cutoff_hz: float = spec(lo=0.1, hi=500.0)
    torque_limit_nm: float = spec(lo=1e-3, hi=100.0)
    yaw_torque_limit_nm: float = spec(lo=1e-3, hi=100.0)
    roll: FtsmcGains = spec()
    pitch: FtsmcGains = spec()
    yaw: FtsmcGains = spec()
    pid: "AttitudePid" = spec()
    asmc: "AttitudeAsmc" = spec()


@dataclass(frozen=True)
class AttitudePid:
    roll: PidGains = spec()
    pitch: PidGains = spec()
    yaw: PidGains = spec()


@dataclass(frozen=True)
class AttitudeAsmc:
    roll: AsmcGains = spec()
    pitch: AsmcGains = spec()
    yaw: AsmcGains = spec()


@dataclass(frozen=True)
class PositionPid:
    x: PidGains = spec()
    y: PidGains = spec()
    z: PidGains = spec()


@dataclass(frozen=True)
class PositionAsmc:
    x: AsmcGains = spec()
    y: AsmcGains = spec()
    z: AsmcGains = spec()


@dataclass(frozen=True)
class PositionConfig:
    """derivative_cutoff_hz: 0.1 Hz up to half the position rate. max_tilt_deg: 1–80. accel_limit_mps2:
    0.1–50 m/s² (5 g). u1_min_mps2 / u1_max_mps2: collective thrust per unit mass, 0–100 m/s², min < max, max above
    g and at most what the motors give (n·thrust_max/m)."""

    controller: Literal["ftsmc", "pid", "asmc"] = spec()
    derivative_cutoff_hz: float = spec(lo=0.1, hi=250.0)
    max_tilt_rad: float = spec(yaml_key="max_tilt_deg", scale=DEG, lo=1.0 * DEG, hi=80.0 * DEG)
    accel_limit_mps2: float = spec(lo=0.1, hi=50.0)
    u1_min_mps2: float = spec(lo=0.0, hi=100.0)
    u1_max_mps2: float = spec(lo=0.0, hi=100.0, lo_open=True)
    x: FtsmcGains = spec()
    y: FtsmcGains = spec()
    z: FtsmcGains = spec()
    pid: PositionPid = spec()
    asmc: PositionAsmc = spec()


@dataclass(frozen=True)
class ControlConfig:
    attitude: AttitudeConfig = spec()
    position: PositionConfig = spec()


@dataclass(frozen=True)
class EstimatorConfig:
    """Mahony estimator and velocity observer (flightstack/estimate/attitude.py, flightstack/estimate/velocity.py).

    kp: proportional gain, 0.01–10 1/s (0.3–2 usual; kp·dt must stay far below 1 at 50 Hz, and 1e308 overflowed
        inside the attitude tick once). ki: gyro-bias integral gain, 0–5 1/s² (0.01–0.1 usual).
    accel_gate_frac: (0, 1]. mocap_yaw_gain: 0–10 1/s. mocap_accel_cutoff_hz: 0.1 Hz up to half the position rate
    (the filter runs in the position loop). velocity_bandwidth_hz: 0.1–30 Hz.
    """

    kp: float = spec(lo=0.01, hi=10.0)
    ki: float = spec(lo=0.0, hi=5.0)
    accel_gate_frac: float = spec(lo=0.0, hi=1.0, lo_open=True)
    mocap_yaw_gain: float = spec(lo=0.0, hi=10.0)
    mocap_accel_cutoff_hz: float = spec(lo=0.1, hi=250.0)
    velocity_bandwidth_hz: float = spec(lo=0.1, hi=30.0)
    mocap_rate_cutoff_hz: float = spec(default=15.0, lo=1.0, hi=60.0, unit="Hz")  # flightstack.estimate.mocap_attitude
    mocap_gyro_bias_tau_s: float = spec(default=0.3, lo=0.02, hi=10.0, unit="s")


@dataclass(frozen=True)
class ImuConfig:
    """MPU-9250 on I2C. address: 0x68 (AD0 low) or 0x69 (AD0 high), the only two the chip answers on.
    dlpf_cfg: 1..6 (SMPLRT_DIV divides the rate only for 0 < DLPF_CFG < 7). recheck_period_s: 0.5–3600 s (each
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


@dataclass(frozen=True)
class PwmConfig:
    """PCA9685. address: 0x40–0x77 (A5..A0 strapping), not the IMU's address on the same bus.
    oscillator_hz: 20–30 MHz (the internal oscillator is 25 MHz ± a few per cent)."""

    bus: int = spec(lo=0, hi=99)
    address: int = spec(lo=0x40, hi=0x77)
    oscillator_hz: float = spec(lo=20e6, hi=30e6)


@dataclass(frozen=True)
class MocapConfig:
    """port: 1–65535. bind_address: an IPv4 address of this host (127.0.0.1, or 0.0.0.0 for every interface).
    allowlist: at least one sender IPv4 address (an empty list would drop every pose). velocity_cutoff_hz:
    0.1–500 Hz. timeout_s: 0.01–1 s (a pose older than this is not fresh; a longer timeout would fly on a frozen
    pose)."""

    port: int = spec(lo=1, hi=65535)
    bind_address: str = spec()
    allowlist: tuple[str, ...] = spec()
    axes: Literal["ned", "nwu", "zup", "yup"] = spec()
    velocity_cutoff_hz: float = spec(lo=0.1, hi=500.0)
    timeout_s: float = spec(lo=0.01, hi=1.0)


@dataclass(frozen=True)
class PreArmConfig:
    """Pre-arm gates; each bounded so that it still checks something: tilt (0, 45] deg, gyro (0, 1] rad/s,
    estimator error (0, 30] deg, mocap age (0, 1] s, mocap rate 0–1000 Hz, mocap tilt error (0, 45] deg, mocap yaw
    rate error (0, 2] rad/s, loop lateness p99 (0, 100 000] µs."""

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

    imu_max_consecutive_failures 1–100 (0.5 s at 200 Hz: a multirotor without attitude tips over within a second),
    imu_stuck_samples 2–1000, overrun_window_s 0.1–60 s, overrun_max_per_window 0–1000, estimator divergence
    (0, 90] deg for 0–5 s, sliding trigger/band (0, 100] (band < trigger), slack 0–30 s, link_hold_s 0–30 s (hold
    before landing on a lost link), mocap_innovation_m 0.01–5 m.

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
    mocap_max_rate_rads: float = spec(default=20.0, lo=5.0, hi=500.0, unit="rad/s")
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
    """rate 1–1000 Hz, latency 0–1 s, noise 0–1 m and 0–1 rad, dropout probability [0, 1)."""

    rate_hz: float = spec(lo=1.0, hi=1000.0)
    latency_s: float = spec(lo=0.0, hi=1.0)
    position_noise_m: float = spec(lo=0.0, hi=1.0)
    attitude_noise_rad: float = spec(lo=0.0, hi=1.0)
    dropout_prob: float = spec(lo=0.0, hi=1.0, hi_open=True)
    axes: Literal["ned", "nwu", "zup", "yup"] = spec()


@dataclass(frozen=True)
class GustConfig:
    """start 0–86 400 s, duration (0, 86 400] s, wind within ±50 m/s per axis."""

    start_s: float = spec(lo=0.0, hi=86400.0)
    duration_s: float = spec(lo=0.0, hi=86400.0, lo_open=True)
    wind_mps: tuple[float, float, float] = spec(length=3, lo=-50.0, hi=50.0)


@dataclass(frozen=True)
class SimDisturbanceConfig:
    """wind within ±50 m/s, random force 0–100 N redrawn every 0.01–60 s (each draw is an event of the simulated
    clock: a vanishing period would never let it advance), torque within ±50 N·m."""

    wind_mps: tuple[float, float, float] = spec(length=3, lo=-50.0, hi=50.0)
    gusts: tuple[GustConfig, ...] = spec()
    random_force_max_n: float = spec(lo=0.0, hi=100.0)
    random_force_period_s: float = spec(lo=0.01, hi=60.0)
    random_force_axes: tuple[bool, bool, bool] = spec(length=3)
    torque_nm: tuple[float, float, float] = spec(length=3, lo=-50.0, hi=50.0)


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


# --------------------------------------------------------------------------------------------------------------
# Reading YAML: regular files only, bounded size, UTF-8, bounded composition
# --------------------------------------------------------------------------------------------------------------


class _YamlRefused(yaml.MarkedYAMLError):
    """A bound of the loader was crossed (depth, nodes, integer length, duplicate key, recursive alias)."""


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader with the bounds of the module docstring, enforced while the document is composed, so a
    hostile file is refused before any expensive work: the composer counts every node, an alias at the full size
    of the node it names (PyYAML shares alias nodes, but everything downstream walks the expanded tree)."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0
        self._sizes: dict[int, int] = {}  # id(node) -> expanded size, set once the node is complete

    def _count(self, n: int, mark: Any) -> None:
        self._nodes += n
        if self._nodes > MAX_NODES:
            raise _YamlRefused(None, None, f"more than {MAX_NODES} nodes, counting every alias at the size of what "
                                           f"it names (an alias bomb?)", mark)

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            target = self.anchors.get(event.anchor)
            if target is not None:
                size = self._sizes.get(id(target))
                if size is None:  # the anchored node is still being composed: the alias is inside it
                    raise _YamlRefused(None, None, f"alias *{event.anchor} is inside the node it names (a recursive "
                                                   f"structure)", event.start_mark)
                self._count(size, event.start_mark)
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _YamlRefused(None, None, f"nested deeper than {MAX_DEPTH} levels", event.start_mark)
            self._count(1, event.start_mark)
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        sizes = self._sizes
        if isinstance(node, yaml.SequenceNode):
            size = 1 + sum(sizes.get(id(child), 1) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            size = 1 + sum(sizes.get(id(k), 1) + sizes.get(id(v), 1) for k, v in node.value)
        else:
            size = 1
        sizes[id(node)] = size
        return node

    def construct_yaml_int(self, node: Any) -> int:
        if len(node.value) > MAX_INT_CHARS:
            raise _YamlRefused(None, None, f"an integer of {len(node.value)} characters (at most {MAX_INT_CHARS})",
                               node.start_mark)
        return super().construct_yaml_int(node)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # merge keys (<<) may legitimately be overridden by the keys beside them
                key = self.construct_object(key_node, deep=True)
                try:
                    line = seen.get(key)
                except TypeError:
                    continue  # unhashable: PyYAML refuses it itself
                here = key_node.start_mark.line + 1
                if line is not None:
                    raise _YamlRefused(None, None, f"duplicate key {_key_text(key)} (lines {line} and {here})",
                                       key_node.start_mark)
                seen[key] = here
        return super().construct_mapping(node, deep)

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, KeyError, AttributeError, OverflowError, IndexError) as exc:
            # explicit tags reach PyYAML's constructors with values they do not check (!!int abc, 2001-13-45)
            raise _YamlRefused(None, None, f"cannot read {_short(str(node.value))} as {node.tag} ({exc})",
                               node.start_mark) from None


_BoundedLoader.add_constructor("tag:yaml.org,2002:int", _BoundedLoader.construct_yaml_int)
# YAML 1.2 floats with an exponent and no dot or no exponent sign (1e-6, 1e300, 2E5): PyYAML's YAML 1.1 rules read
# them as strings, which would refuse `thrust_coeff: 6e-6` as "not a number" and hide 1e999 (an infinity).
_BoundedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))

_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
               (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    for test, name in _FILE_KINDS:
        if test(mode):
            return name
    return "not a regular file"


def read_regular_file(path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file of at most `max_bytes`; OSError/ValueError become a one-line ConfigError.

    A FIFO, device, socket or directory is refused from its `stat` before it is opened (opening a FIFO for reading
    blocks until a writer comes), and the descriptor is opened non-blocking and checked again (the path may have
    been replaced in between)."""
    p = str(path)
    try:
        st = os.stat(p)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError([f"{p}: not a regular file (it is {_kind(st.st_mode)}): give a YAML file"])
        if st.st_size > max_bytes:
            raise ConfigError([f"{p}: file of {st.st_size} bytes, more than the {max_bytes} a configuration may have"])
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0))
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise ConfigError([f"{p}: not a regular file (it is {_kind(st.st_mode)}): give a YAML file"])
            chunks, total = [], 0
            while total <= max_bytes:
                chunk = os.read(fd, max_bytes + 1 - total)
                if not chunk:
                    break
                chunks.append(chunk)
                total += len(chunk)
        finally:
            os.close(fd)
    except OSError as exc:
        raise ConfigError([f"{p}: cannot read the file ({exc.strerror or exc})"]) from None
    except ValueError as exc:  # e.g. an embedded NUL character in the name
        raise ConfigError([f"{p!r}: not a usable file name ({exc})"]) from None
    data = b"".join(chunks)
    if len(data) > max_bytes:
        raise ConfigError([f"{p}: more than the {max_bytes} bytes a configuration may have"])
    return data


def _decode(p: str, data: bytes) -> str:
    """UTF-8 text (a UTF-8 byte-order mark is dropped); anything else is refused with where it fails."""
    for bom, name in ((b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe\x00\x00", "UTF-32"), (b"\xfe\xff", "UTF-16"),
                      (b"\xff\xfe", "UTF-16")):
        if data.startswith(bom):
            raise ConfigError([f"{p}: {name} text (byte-order mark {bom.hex(' ')}): save the file as UTF-8"])
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    nul = data.find(b"\x00")
    if nul >= 0:
        line = data.count(b"\n", 0, nul) + 1
        raise ConfigError([f"{p}: line {line}: NUL byte at offset {nul} (UTF-16 without a byte-order mark, or a "
                           f"binary file?): save the file as UTF-8 text"])
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError([f"{p}: line {line}: byte 0x{data[exc.start]:02X} at offset {exc.start} is not UTF-8 "
                           f"({exc.reason}): save the file as UTF-8 text"]) from None


def parse_yaml(text: str, name: str) -> Any:
    """Parse YAML text with the loader's bounds; any failure is a one-line ConfigError naming `name` and the line."""
    loader = None
    try:
        loader = _BoundedLoader(text)  # the reader checks the characters here already
        return loader.get_single_data()
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, max(0, exc.position)) + 1
        char = exc.character if isinstance(exc.character, str) else chr(exc.character)
        raise ConfigError([f"{name}: line {line}: not valid YAML (character U+{ord(char):04X} is not allowed in "
                           f"YAML text)"]) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" line {mark.line + 1}, column {mark.column + 1}:" if mark is not None else ""
        problem = exc.problem or exc.context or "syntax error"
        if isinstance(exc, _YamlRefused):
            raise ConfigError([f"{name}:{where} refused: {problem}"]) from None
        context = f", {exc.context}" if exc.context and exc.problem else ""
        raise ConfigError([f"{name}:{where} not valid YAML ({problem}{context})"]) from None
    except yaml.YAMLError as exc:
        raise ConfigError([f"{name}: not valid YAML ({exc})"]) from None
    except (ValueError, TypeError, KeyError, AttributeError, OverflowError, IndexError, RecursionError) as exc:
        raise ConfigError([f"{name}: not valid YAML ({type(exc).__name__}: {exc})"]) from None
    finally:
        if loader is not None:
            loader.dispose()


def read_yaml(path: str | Path) -> Any:
    """Read one YAML file (regular, bounded, UTF-8); every failure is a ConfigError naming the file and the line.
    An empty file (or one with comments only) reads as {}."""
    p = str(path)
    data = parse_yaml(_decode(p, read_regular_file(p)), p)
    return {} if data is None else data


# --------------------------------------------------------------------------------------------------------------
# The loader
# --------------------------------------------------------------------------------------------------------------

_CONTROL_CHARS = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def _short(text: str, n: int = 60) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _describe(value: Any) -> str:
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**30:
        text = f"an integer of {len(str(abs(value)))} digits"
    else:
        text = _short(repr(value))
    return f"{text} ({type(value).__name__})"


def _key_text(key: Any) -> str:
    """A mapping key as a problem line shows it: plain if it is a printable string, else its repr."""
    if isinstance(key, str) and key and key.isprintable() and len(key) <= 60 and not _CONTROL_CHARS.search(key):
        return key
    return _short(repr(key))


class _Builder:
    def __init__(self, origin: dict[str, str], order: Sequence[str] = ()):
        self.problems: list[str] = []
        self.origin = origin  # key path -> file that set it last
        self.order = {src: i for i, src in enumerate(order)}  # file -> its place in the layering

    def problem(self, path: str, expected: str, found: str, involves: Sequence[str] = ()) -> None:
        """Report `path`; for a rule that involves other keys too, the file named is the last in the layering among
        those that set any of them (the overlay that made the values disagree)."""
        sources = [self.origin.get(k) or self._nearest_origin(k) for k in (path, *involves)]
        src = max(sources, key=lambda s: self.order.get(s, -1))
        self.problems.append(f"{src}: {path}: expected {expected}, found {found}")

    def _nearest_origin(self, path: str) -> str:
        """The file that set `path` or the nearest enclosing key (a list item belongs to its list's file)."""
        while path:
            if path in self.origin:
                return self.origin[path]
            path = path[:max(path.rfind("."), path.rfind("["), 0)]
        return self.origin.get("", "<config>")

    def build(self, cls: type, data: Any, path: str) -> Any:
        if not isinstance(data, dict):
            self.problem(path or "<top>", f"a mapping of {', '.join(f.name for f in _fields(cls))}",
                         _describe(data))
            return None
        hints = typing.get_type_hints(cls)
        fields = _fields(cls)
        known = {}
        for f in fields:
            md = f.metadata if f.metadata else _external_spec(cls, f.name)
            known[md.get("yaml_key") or f.name] = (f, md)
        for key in data:
            if key not in known:
                self.problem(_join(path, _key_text(key)), f"one of the keys {sorted(known)}", "an unknown key")
        values = {}
        for key, (f, md) in known.items():
            sub = _join(path, key)
            if key not in data:
                if f.default is not dataclasses.MISSING:
                    values[f.name] = f.default
                else:
                    self.problem(sub, "this key (it is required)", "nothing")
                continue
            values[f.name] = self.value(hints[f.name], data[key], sub, md)
        if any(v is None for v in values.values()) or len(values) < len(known):
            return None
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            self.problem(path or "<top>", "a consistent set of values", str(exc))
            return None

    def value(self, tp: Any, raw: Any, path: str, md: dict[str, Any]) -> Any:
        origin = get_origin(tp)
        if dataclasses.is_dataclass(tp):
            return self.build(tp, raw, path)
        if origin is Literal:
            choices = get_args(tp)
            # the type must match too: 250.0 is not the integer 250, true is not 1
            if not any(raw == c and type(raw) is type(c) for c in choices):
                self.problem(path, f"one of {list(choices)}", _describe(raw))
                return None
            return raw
        if origin is tuple:
            args = get_args(tp)
            if not isinstance(raw, (list, tuple)):
                self.problem(path, "a list", _describe(raw))
                return None
            variable = len(args) == 2 and args[1] is Ellipsis
            item_types = [args[0]] * len(raw) if variable else list(args)
            length = md.get("length") or (None if variable else len(args))
            if length is not None and len(raw) != length:
                self.problem(path, f"a list of {length} items", f"{len(raw)} items")
                return None
            if len(raw) > MAX_LIST_ITEMS:
                self.problem(path, f"a list of at most {MAX_LIST_ITEMS} items", f"{len(raw)} items")
                return None
            items = md.get("items")
            out = []
            for i, (t, item) in enumerate(zip(item_types, raw)):
                item_md = md if items is None else {**md, "lo": items[i][0], "hi": items[i][1]}
                out.append(self.value(t, item, f"{path}[{i}]", item_md))
            if any(v is None for v in out):
                return None
            return tuple(out)
        if origin in (Union, types.UnionType):
            raise TypeError(f"unions are not supported in the schema ({path})")
        if tp is bool:
            if not isinstance(raw, bool):
                self.problem(path, "true or false", _describe(raw))
                return None
            return raw
        if tp is str:
            if not isinstance(raw, str):
                self.problem(path, "a string", _describe(raw))
                return None
            if len(raw) > MAX_STR_CHARS:
                self.problem(path, f"a string of at most {MAX_STR_CHARS} characters", f"{len(raw)} characters")
                return None
            if _CONTROL_CHARS.search(raw):
                self.problem(path, "a one-line string without control characters", _describe(raw))
                return None
            return raw
        if tp is int:
            if isinstance(raw, bool) or not isinstance(raw, int):
                self.problem(path, "an integer", _describe(raw))
                return None
            return self._range(raw, path, md)
        if tp is float:
            if isinstance(raw, bool) or not isinstance(raw, (int, float)):
                self.problem(path, "a number", _describe(raw))
                return None
            try:
                value = float(raw)
            except OverflowError:  # an integer beyond float range (the loader caps their length, from_dict may not)
                self.problem(path, "a finite number", _describe(raw))
                return None
            if not math.isfinite(value):
                self.problem(path, "a finite number", _describe(raw))
                return None
            checked = self._range(value, path, md)
            return None if checked is None else checked * md.get("scale", 1.0)
        raise TypeError(f"unsupported type {tp!r} at {path}")

    def _range(self, value: float, path: str, md: dict[str, Any]) -> float | None:
        lo, hi = md.get("lo"), md.get("hi")
        scale = md.get("scale", 1.0) or 1.0
        if lo is not None:
            lo_y = lo / scale
            if value < lo_y or (md.get("lo_open") and value == lo_y):
                self.problem(path, f"{'>' if md.get('lo_open') else '>='} {_num(lo_y)}", _describe(value))
                return None
        if hi is not None:
            hi_y = hi / scale
            if value > hi_y or (md.get("hi_open") and value == hi_y):
                self.problem(path, f"{'<' if md.get('hi_open') else '<='} {_num(hi_y)}", _describe(value))
                return None
        return value


def _num(x: float) -> str:
    return f"{x:.6g}"


def _fields(cls: type) -> tuple[dataclasses.Field, ...]:
    return tuple(f for f in dataclasses.fields(cls) if f.init and f.name != "sources")


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _merge(base: Any, over: Any, src: str, path: str, origin: dict[str, str]) -> Any:
    """Overlay ``over`` onto ``base``: mappings merge key by key; everything else replaces."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for key, value in over.items():
            sub = _join(path, _key_text(key))
            out[key] = _merge(base.get(key), value, src, sub, origin)
        return out
    _mark(over, src, path, origin)
    return over


def _mark(value: Any, src: str, path: str, origin: dict[str, str]) -> None:
    origin[path] = src
    if isinstance(value, dict):
        for key, sub in value.items():
            _mark(sub, src, _join(path, _key_text(key)), origin)


def merge_documents(docs: list[tuple[str, Any]]) -> tuple[Any, dict[str, str]]:
    """Merge parsed files in order (later keys override earlier ones) and record which file set each key."""
    origin: dict[str, str] = {}
    merged: Any = {}
    for src, data in docs:
        if not isinstance(data, dict):
            raise ConfigError([f"{src}: <top>: expected a mapping of {', '.join(f.name for f in _fields(Config))}, "
                               f"found {_describe(data)}"])
        if not origin:
            origin[""] = src
            _mark(data, src, "", origin)
            merged = data
        else:
            merged = _merge(merged, data, src, "", origin)
    return merged, origin


def from_dict(data: dict[str, Any], origin: dict[str, str] | None = None, sources: tuple[str, ...] = ()) -> Config:
    """Build and validate a Config from already-parsed YAML data (used by the loader and by parameter sets)."""
    builder = _Builder(origin or {"": "<config>"}, sources)
    cfg = builder.build(Config, data, "")
    if cfg is not None:
        _check_semantics(cfg, builder)
        if not builder.problems:
            _check_runtime_objects(cfg, builder)
    if builder.problems or cfg is None:
        raise ConfigError(builder.problems or ["<config>: invalid configuration"])
    return dataclasses.replace(cfg, sources=sources)


def _as_list(paths: str | Path | Sequence[str | Path]) -> list[str]:
    if isinstance(paths, (str, Path)):
        return [str(paths)]
    return [str(p) for p in paths]


def _load_docs(docs: list[tuple[str, Any]]) -> Config:
    if all(isinstance(d, dict) and not d for _, d in docs):
        names = ", ".join(f.name for f in _fields(Config))
        raise ConfigError([f"{docs[0][0]}: <top>: expected a mapping of {names}, found an empty file"])
    merged, origin = merge_documents(docs)
    return from_dict(merged, origin, tuple(src for src, _ in docs))


def load_config(paths: str | Path | list[str | Path] | tuple[str | Path, ...]) -> Config:
    """Load exactly these files (a base file, then overlays: later files override earlier keys).

    The commands load with `load_layered` (which adds the optional and parameter overlays and checks the files
    the configuration names); this is the schema alone, for tools and tests."""
    paths = _as_list(paths)
    if not paths:
        raise ConfigError(["no configuration file given"])
    return _load_docs([(p, read_yaml(p)) for p in paths])


def _relative_to_first(name: str, first: str) -> Path:
    p = Path(name)
    if p.is_absolute():
        return p
    try:
        folder = Path(first).resolve().parent
    except (OSError, RuntimeError):  # a symlink loop: resolve what can be resolved
        folder = Path(os.path.abspath(first)).parent
    return folder / p


def params_overlay_path(cfg: Config) -> Path:
    """mavlink.params_overlay resolved against the folder of the first configuration file (as the MAVLink
    parameter store writes it)."""
    first = cfg.sources[0] if cfg.sources else ""
    if not first:
        return Path(cfg.mavlink.params_overlay)
    return _relative_to_first(cfg.mavlink.params_overlay, first)


def _same_file(a: str | Path, b: str | Path) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def load_layered(paths: str | Path | Sequence[str | Path], *, optional: Sequence[str | Path] = (),
                 params_overlay: bool = True) -> Config:
    """The configuration every command flies with, layered in this order:

    1. `paths` (the --config files): the base, then overlays; each must exist.
    2. `optional` (the --optional-config files): applied if they exist (e.g. the tuned parameters of an
       installed vehicle).
    3. with `params_overlay`, the parameter overlay a ground station saved: ``mavlink.params_overlay`` of the
       configuration merged so far, relative to the first file's folder, if that file exists.

    A file already loaded is not loaded twice. `Config.sources` lists every file read, in order. Then the files the
    configuration names are checked (the signing key file). Raises ConfigError with every problem."""
    paths = _as_list(paths)
    if not paths:
        raise ConfigError(["no configuration file given"])
    docs = [(p, read_yaml(p)) for p in paths]

    tuned: list[str] = []  # files of tuned parameters: only keys MAVLink may set belong there

    def add(p: str, why: str) -> None:
        if os.path.lexists(p):
            tuned.append(p)
            if not any(_same_file(p, q) for q, _ in docs):
                try:
                    docs.append((p, read_yaml(p)))
                except ConfigError as exc:
                    raise ConfigError([f"{line} ({why})" for line in exc.problems]) from None

    for p in optional:
        add(str(p), "an --optional-config file")
    if params_overlay:
        merged, _ = merge_documents(docs)
        section = merged.get("mavlink") if isinstance(merged, dict) else None
        name = section.get("params_overlay") if isinstance(section, dict) else None
        # a bad value is left to the schema, which names it
        if isinstance(name, str) and name and len(name) <= MAX_STR_CHARS and not _CONTROL_CHARS.search(name):
            add(str(_relative_to_first(name, paths[0])), "the parameter overlay named by mavlink.params_overlay")
    cfg = _load_docs(docs)
    _, origin = merge_documents(docs)
    problems = _check_files(cfg, origin)
    # The --optional-config files and the saved parameter overlay hold tuned parameters: only keys that MAVLink
    # may set belong there (an old or hand-edited overlay that sets the output pulses is refused, naming the key).
    if tuned:
        from flightstack.mavlink.params import build_table, check_overlay

        table = build_table(config_to_dict(cfg))
        for p, data in docs:
            if any(_same_file(p, q) for q in tuned):
                problems += check_overlay(p, data, table)
    if problems:
        raise ConfigError(problems)
    return cfg


def _check_files(cfg: Config, origin: dict[str, str]) -> list[str]:
    """Problems with the files the configuration names (read at start-up by the runtime)."""
    problems = []
    if cfg.mavlink.signing_key_file:
        from flightstack.mavlink.signing import KeyFileError, key_path_for, load_key

        key = "mavlink.signing_key_file"
        try:
            load_key(key_path_for(cfg))
        except KeyFileError as exc:
            src = origin.get(key) or origin.get("mavlink") or origin.get("", "<config>")
            problems.append(f"{src}: {key}: expected a key file of 64 hex characters readable by its owner only "
                            f"(flightstack keygen FILE), found: {exc}")
    return problems


def link_url_problem(url: str) -> str | None:
    """What a MAVLink link string should look like, if `url` is not a form the endpoint opens without blocking
    (see MavlinkConfig); None if it is."""
    forms = "udpout:IP:PORT, udpbcast:IP:PORT, udpin:IP:PORT, udp:IP:PORT or tcpin:IP:PORT with an IPv4 address"
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in LINK_SCHEMES:
        if scheme == "tcp":
            return f"{forms} (a tcp: client connects, and may block, at start-up: listen with tcpin: instead)"
        if url.startswith("/") or scheme.lower().startswith("com"):
            return f"{forms} (serial devices are not supported: opening one may block)"
        return forms
    host, sep, port = rest.rpartition(":")
    if not sep:
        return f"{scheme}:IP:PORT"
    try:
        address = ipaddress.IPv4Address(host)
    except ValueError:
        return (f"{scheme}:IP:PORT with an IPv4 address such as 127.0.0.1 (a host name would need DNS in the "
                f"control loop), not {_short(host, 30)!r}")
    binds = LINK_SCHEMES[scheme]
    lo = 0 if binds else 1
    if not re.fullmatch(r"[0-9]{1,5}", port) or not lo <= int(port) <= 65535:
        return f"{scheme}:IP:PORT with a port in {lo}..65535{' (0: any free port)' if binds else ''}"
    if not binds and address.is_unspecified:
        return f"{scheme}:IP:PORT with a destination address (0.0.0.0 is not one)"
    return None


def _ipv4_problem(text: str) -> str | None:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        return "an IPv4 address such as 127.0.0.1 (a host name is not resolved)"
    return None


def _check_semantics(cfg: Config, b: _Builder) -> None:
    """Rules that involve more than one key, or more than a range."""
    v = cfg.vehicle
    out = cfg.output
    # ---- outputs (SAFETY: what the motors can be told)
    if out.disarmed_pulse_us > out.pulse_min_us:
        b.problem("output.disarmed_pulse_us", f"<= output.pulse_min_us ({out.pulse_min_us:g}): the disarmed pulse "
                  f"must be below zero throttle", f"{out.disarmed_pulse_us:g}", involves=("output.pulse_min_us",))
    span = out.pulse_max_us - out.pulse_min_us
    if span < PULSE_SPAN_MIN_US:
        b.problem("output.pulse_max_us", f"at least {PULSE_SPAN_MIN_US:g} µs above output.pulse_min_us "
                  f"({out.pulse_min_us:g})", f"{out.pulse_max_us:g} (a span of {span:g} µs)",
                  involves=("output.pulse_min_us",))
    from drivers import pca9685_registers as pca

    prescale = pca.prescale_for(out.pwm_rate_hz, cfg.pwm.oscillator_hz)
    if not pca.PRE_SCALE_MIN <= prescale <= pca.PRE_SCALE_MAX:
        b.problem("output.pwm_rate_hz", f"a rate the PCA9685 makes at pwm.oscillator_hz {cfg.pwm.oscillator_hz:g} "
                  f"(PRE_SCALE {pca.PRE_SCALE_MIN}..{pca.PRE_SCALE_MAX})",
                  f"{out.pwm_rate_hz:g} Hz (PRE_SCALE {prescale})", involves=("pwm.oscillator_hz",))
    else:
        period_us = 1e6 / pca.frequency_for(prescale, cfg.pwm.oscillator_hz)
        if out.pulse_max_us >= period_us:
            b.problem("output.pwm_rate_hz", f"a PWM period longer than pulse_max_us ({out.pulse_max_us:g} µs)",
                      f"{out.pwm_rate_hz:g} Hz (period {period_us:.0f} µs)", involves=("output.pulse_max_us",))
    # ---- vehicle
    if not v.name or len(v.name) > 64:
        b.problem("vehicle.name", "a name of 1 to 64 characters", _describe(v.name))
    ixx, iyy, izz = v.inertia_kgm2
    for i, (mine, a, c) in enumerate(((ixx, iyy, izz), (iyy, ixx, izz), (izz, ixx, iyy))):
        if mine > (a + c) * (1.0 + 1e-3):
            b.problem(f"vehicle.inertia_kgm2[{i}]", f"at most the sum of the other two principal moments "
                      f"({a + c:.6g}: no rigid body has more)", f"{mine:g}")
    n = len(v.motors)
    if not 4 <= n <= MAX_MOTORS:
        b.problem("vehicle.motors", f"4 to {MAX_MOTORS} motors (the allocation needs 4; one PCA9685 block write "
                  f"holds {MAX_MOTORS})", f"{n}")
    else:
        channels = [m.channel for m in v.motors]
        if len(set(channels)) != len(channels):
            b.problem("vehicle.motors", "a distinct PCA9685 channel for each motor", f"channels {channels}")
        elif sorted(channels) != list(range(min(channels), min(channels) + len(channels))):
            b.problem("vehicle.motors", "contiguous PCA9685 channels (one block write per tick)",
                      f"channels {channels}")
        for i, m in enumerate(v.motors):
            if math.hypot(*m.position_m) < MIN_ARM_M:
                b.problem(f"vehicle.motors[{i}].position_m", f"a motor at least {MIN_ARM_M:g} m from the centre",
                          f"{list(m.position_m)}")
        from flightstack.actuate.allocation import MotorGeometry, effectiveness_rank

        rank = effectiveness_rank([MotorGeometry(position_m=m.position_m, spin=m.spin_sign) for m in v.motors])
        if rank < 4:
            b.problem("vehicle.motors", "a motor geometry whose effectiveness matrix (3a) has rank 4",
                      f"rank {rank}")
    hover = v.mass_kg * v.gravity_mps2
    if n * v.thrust_max_n <= hover:
        b.problem("vehicle.thrust_max_n", f"total thrust above the weight ({hover:.2f} N)",
                  f"{n} x {v.thrust_max_n:g} N", involves=("vehicle.mass_kg", "vehicle.motors"))
    # ---- loops and controllers
    loops = cfg.loops
    if loops.attitude_hz not in IMU_RATES_HZ:
        b.problem("loops.attitude_hz", f"a rate the MPU-9250 samples at, 1 kHz/(1 + SMPLRT_DIV) in whole Hz: one "
                  f"of {[int(r) for r in IMU_RATES_HZ]}", f"{loops.attitude_hz:g} Hz")
    if loops.position_hz > loops.attitude_hz:
        b.problem("loops.position_hz", f"<= loops.attitude_hz ({loops.attitude_hz:g})", f"{loops.position_hz:g}",
                  involves=("loops.attitude_hz",))
    att, pos = cfg.control.attitude, cfg.control.position
    for key, cutoff, rate, rate_key in (
            ("control.attitude.derivative_cutoff_hz", att.derivative_cutoff_hz, loops.attitude_hz,
             "loops.attitude_hz"),
            ("control.position.derivative_cutoff_hz", pos.derivative_cutoff_hz, loops.position_hz,
             "loops.position_hz"),
            ("estimator.mocap_accel_cutoff_hz", cfg.estimator.mocap_accel_cutoff_hz, loops.position_hz,
             "loops.position_hz")):
        if cutoff > rate / 2.0:
            b.problem(key, f"<= half of {rate_key} ({rate / 2.0:g} Hz, the Nyquist rate of the loop it runs in)",
                      f"{cutoff:g} Hz", involves=(rate_key,))
    for loop, section, axes in (("control.attitude", att, ("roll", "pitch", "yaw")),
                                ("control.position", pos, ("x", "y", "z"))):
        for axis in axes:
            g = getattr(section, axis)
            if g.alpha < 1.0 and g.band <= 0.0:
                b.problem(f"{loop}.{axis}.band", "band > 0 when alpha < 1 (p' of (4b) is singular at 0)",
                          f"{g.band:g} with alpha {g.alpha:g}", involves=(f"{loop}.{axis}.alpha",))
            elif 0.0 < g.band < MIN_BAND:
                b.problem(f"{loop}.{axis}.band", f"0 or at least {MIN_BAND:g} ((4a) evaluates B^(b-3) inside the "
                          f"band)", f"{g.band:g}")
    if pos.u1_min_mps2 >= pos.u1_max_mps2:
        b.problem("control.position.u1_min_mps2", f"< u1_max_mps2 ({pos.u1_max_mps2:g})",
                  f"{pos.u1_min_mps2:g}", involves=("control.position.u1_max_mps2",))
    u1_top = n * v.thrust_max_n / v.mass_kg
    if pos.u1_max_mps2 > u1_top:
        b.problem("control.position.u1_max_mps2", f"<= n·thrust_max/m = {u1_top:.3g}", f"{pos.u1_max_mps2:g}",
                  involves=("vehicle.thrust_max_n", "vehicle.mass_kg", "vehicle.motors"))
    if pos.u1_max_mps2 <= v.gravity_mps2:
        b.problem("control.position.u1_max_mps2", f"> g ({v.gravity_mps2:g}) so the vehicle can climb",
                  f"{pos.u1_max_mps2:g}", involves=("vehicle.gravity_mps2",))
    # ---- sensors and buses
    if cfg.pwm.bus != cfg.imu.bus:
        b.problem("pwm.bus", f"imu.bus ({cfg.imu.bus}): the runtime opens one I2C bus for both chips",
                  f"{cfg.pwm.bus}", involves=("imu.bus",))
    elif cfg.imu.address == cfg.pwm.address:
        b.problem("pwm.address", f"an address other than the IMU's on I2C bus {cfg.imu.bus} "
                  f"(0x{cfg.imu.address:02X})", f"0x{cfg.pwm.address:02X}", involves=("imu.address", "imu.bus",
                                                                                   "pwm.bus"))
    m = cfg.mocap
    reason = _ipv4_problem(m.bind_address)
    if reason:
        b.problem("mocap.bind_address", reason, _describe(m.bind_address))
    if not m.allowlist:
        b.problem("mocap.allowlist", "at least one sender address (an empty allowlist drops every pose)", "[]")
    for i, sender in enumerate(m.allowlist):
        reason = _ipv4_problem(sender)
        if reason is None and ipaddress.IPv4Address(sender).is_unspecified:
            reason = "a sender address (0.0.0.0 never sends)"
        if reason:
            b.problem(f"mocap.allowlist[{i}]", reason, _describe(sender))
    # ---- safety
    sf = cfg.safety
    for i, axis in enumerate("xyz"):
        lo, hi = sf.geofence_min_m[i], sf.geofence_max_m[i]
        if lo >= hi:
            b.problem(f"safety.geofence_min_m[{i}]", f"below safety.geofence_max_m[{i}] ({hi:g}): the fence is a box",
                      f"{lo:g}", involves=(f"safety.geofence_max_m",))
            continue
        if lo > TAKEOFF_BOX_MIN_M[i]:
            b.problem(f"safety.geofence_min_m[{i}]", f"<= {TAKEOFF_BOX_MIN_M[i]:g} so the fence contains the "
                      f"take-off box around the origin", f"{lo:g}")
        if hi < TAKEOFF_BOX_MAX_M[i]:
            b.problem(f"safety.geofence_max_m[{i}]", f">= {TAKEOFF_BOX_MAX_M[i]:g} so the fence contains the "
                      f"take-off box around the origin", f"{hi:g}")
    if sf.sliding_band >= sf.sliding_trigger:
        b.problem("safety.sliding_band", f"< safety.sliding_trigger ({sf.sliding_trigger:g})", f"{sf.sliding_band:g}",
                  involves=("safety.sliding_trigger",))
    if sf.mocap_ride_through_s < m.timeout_s:
        b.problem("safety.mocap_ride_through_s", f">= mocap.timeout_s ({m.timeout_s:g})",
                  f"{sf.mocap_ride_through_s:g}", involves=("mocap.timeout_s",))
    # ---- MAVLink
    mv = cfg.mavlink
    if not mv.params_overlay:
        b.problem("mavlink.params_overlay", "a file name", "''")
    if len(mv.links) > MAX_LINKS:
        b.problem("mavlink.links", f"at most {MAX_LINKS} links", f"{len(mv.links)}")
    for i, url in enumerate(mv.links):
        reason = link_url_problem(url)
        if reason:
            b.problem(f"mavlink.links[{i}]", reason, _describe(url))
            continue
        if url in mv.links[:i]:
            b.problem(f"mavlink.links[{i}]", "each link once", f"{url!r} twice")
            continue
        scheme, _, rest = url.partition(":")
        host, _, port = rest.rpartition(":")
        if (LINK_SCHEMES[scheme] and scheme != "tcpin" and int(port) == m.port
                and (host == m.bind_address or "0.0.0.0" in (host, m.bind_address))):
            b.problem(f"mavlink.links[{i}]", f"a port other than mocap.port ({m.port}) on {m.bind_address}",
                      f"{url!r}", involves=("mocap.port", "mocap.bind_address"))


def _no_sleep(seconds: float) -> None:
    """sleep_s of the drivers built by `_check_runtime_objects`: their constructors never wait."""


def _zero_time() -> float:
    return 0.0


def _check_runtime_objects(cfg: Config, b: _Builder) -> None:
    """Build, once, what the runtime builds from the configuration at start-up (flightstack/runtime/vehicle.py
    `FlightStack.__init__`), without a bus or a socket: a constructor that refuses a value the ranges let through
    becomes a problem that names the section, instead of an exception when the vehicle starts."""
    from drivers.mpu9250 import Mpu9250
    from drivers.pca9685 import Pca9685
    from flightstack.runtime import build as rt
    from flightstack.control.filters import FilteredDerivative
    from flightstack.estimate.attitude import MahonyEstimator
    from flightstack.io.mocap import MocapReceiver
    from flightstack.estimate.velocity import VelocityObserver

    import numpy as np

    e, m, g = cfg.estimator, cfg.mocap, cfg.vehicle.gravity_mps2
    builds: tuple[tuple[str, str, Any], ...] = (
        ("vehicle", "the allocation (3b)", lambda: rt.build_allocator(cfg)),
        ("output", "the thrust curve", lambda: rt.build_thrust_curve(cfg)),
        ("control.attitude", "the attitude controller", lambda: rt.build_attitude_controller(cfg)),
        ("control.position", "the position controller", lambda: rt.build_position_controller(cfg)),
        ("estimator", "the attitude estimator", lambda: MahonyEstimator(
            kp=e.kp, ki=e.ki, accel_gate_frac=e.accel_gate_frac, mocap_yaw_gain=e.mocap_yaw_gain, gravity_mps2=g)),
        ("estimator", "the velocity observer", lambda: (
            VelocityObserver(e.velocity_bandwidth_hz, g, gate_m=cfg.safety.mocap_innovation_m),
            FilteredDerivative(e.mocap_accel_cutoff_hz))),
        ("output", "the PCA9685 driver", lambda: Pca9685(
            None, cfg.pwm.address, sleep_s=_no_sleep, channels=[mo.channel for mo in cfg.vehicle.motors],
            pwm_rate_hz=cfg.output.pwm_rate_hz, oscillator_hz=cfg.pwm.oscillator_hz,
            disarmed_pulse_us=cfg.output.disarmed_pulse_us)),
        ("imu", "the MPU-9250 driver", lambda: Mpu9250(
            None, cfg.imu.address, sleep_s=_no_sleep, now_s=_zero_time, dlpf_cfg=cfg.imu.dlpf_cfg,
            gyro_fs_dps=cfg.imu.gyro_fs_dps, accel_fs_g=cfg.imu.accel_fs_g,
            sample_rate_hz=int(round(cfg.loops.attitude_hz)), mounting=rt.mounting_matrix(cfg.imu.mounting_rpy_rad))),
        ("mocap", "the mocap receiver", lambda: MocapReceiver(
            m.port, bind_address=m.bind_address, allowlist=m.allowlist, axes=m.axes,
            velocity_cutoff_hz=m.velocity_cutoff_hz)),
    )
    for key, what, build in builds:
        try:
            build()
        except (ValueError, TypeError, ZeroDivisionError, OverflowError, np.linalg.LinAlgError) as exc:
            b.problem(key, f"values {what} accepts", str(exc))


def config_to_dict(cfg: Any) -> Any:
    """The inverse of the loader: a plain structure with YAML keys and YAML units (degrees where _deg)."""
    if dataclasses.is_dataclass(cfg):
        out: dict[str, Any] = {}
        for f in _fields(type(cfg)):
            md = f.metadata if f.metadata else _external_spec(type(cfg), f.name)
            key = md.get("yaml_key") or f.name
            value = getattr(cfg, f.name)
            scale = md.get("scale", 1.0) or 1.0
            if scale != 1.0:
                value = _unscale(value, scale)
            out[key] = config_to_dict(value)
        return out
    if isinstance(cfg, tuple):
        return [config_to_dict(v) for v in cfg]
    return cfg


def _unscale(value: Any, scale: float) -> Any:
    if isinstance(value, tuple):
        return tuple(_unscale(v, scale) for v in value)
    return value / scale


def default_config_path() -> Path:
    """config/quad.yaml of a source checkout, else the copy packaged with flightstack."""
    here = Path(__file__).resolve().parents[1]  # the flightstack package
    for candidate in (here.parent / "config" / "quad.yaml", here / "data" / "quad.yaml"):
        if candidate.exists():
            return candidate
    raise ConfigError(["no default configuration found: pass --config FILE"])


def summary(cfg: Config) -> str:
    v = cfg.vehicle
    att, pos = cfg.control.attitude, cfg.control.position
    return (
        f"{v.name}: {len(v.motors)} motors, {v.mass_kg:g} kg, thrust 0–{v.thrust_max_n:g} N per motor; "
        f"attitude {att.controller} at {cfg.loops.attitude_hz:g} Hz, position {pos.controller} at "
        f"{cfg.loops.position_hz:g} Hz; mocap UDP {cfg.mocap.port} ({cfg.mocap.axes})"
    )
