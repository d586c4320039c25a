"""YAML configuration -> frozen, typed objects in SI units.

Every parameter is declared once, here, with its type, unit and range. The loader reports *all* problems of a file
at once, each naming the file, the key path (e.g. ``control.attitude.roll.beta``), what was expected and what was
found. Several files may be given: each later file overrides the keys of the earlier ones (mappings merge key by
key; lists and scalars replace), so a user tunes with a small overlay instead of a copy of the whole file.

Keys ending in ``_deg`` are converted to radians here, once; the objects carry the ``_rad`` name.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

import yaml

from flightstack.control.gains import AsmcGains, FtsmcGains, PidGains

DEG = math.pi / 180.0


class ConfigError(Exception):
    """One or more problems in the configuration; ``problems`` lists them all."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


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
    unit: str = "",
) -> Any:
    """Declare a parameter: range [lo, hi] (open ends with lo_open/hi_open), YAML key and unit scale."""
    md = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "yaml_key": yaml_key, "scale": scale,
          "length": length, "unit": unit}
    if default is dataclasses.MISSING:
        return field(metadata=md)
    if isinstance(default, (list, dict)):
        raise TypeError("mutable default")
    return field(default=default, metadata=md)


# Ranges of the gain dataclasses, which live with the controllers (flightstack/control/gains.py).
# Exponents: the finite-time proof needs 0 < e < 1 for (15); b = 1 is the linear surface. e = 1 is allowed
# (asymptotic, (15) gives infinity); anything outside (0, 1] is refused.
_EXTERNAL_SPECS: dict[type, dict[str, dict[str, Any]]] = {
    FtsmcGains: {
        "kp1": {"lo": 0.0, "hi": 1000.0, "lo_open": True}, "alpha": {"lo": 0.0, "hi": 1.0, "lo_open": True},
        "kp2": {"lo": 0.0, "hi": 1000.0, "lo_open": True}, "ki": {"lo": 0.0, "hi": 1000.0},
        "kd": {"lo": 0.0, "hi": 100.0}, "beta": {"lo": 0.0, "hi": 1.0, "lo_open": True},
        "band": {"lo": 0.0, "hi": 10.0},
    },
    PidGains: {"kp1": {"lo": 0.0, "hi": 1000.0}, "kp2": {"lo": 0.0, "hi": 1000.0}, "ki": {"lo": 0.0, "hi": 1000.0},
               "kd": {"lo": 0.0, "hi": 100.0}},
    AsmcGains: {"lam": {"lo": 0.0, "hi": 1000.0, "lo_open": True}, "eta": {"lo": 0.0, "hi": 1000.0},
                "k0": {"lo": 0.0, "hi": 1000.0}, "gamma": {"lo": 0.0, "hi": 1000.0},
                "phi": {"lo": 0.0, "hi": 100.0, "lo_open": True}},
}
# Gains are bounded above too: a value no vehicle could fly with (a typo, a hostile PARAM_SET) is refused.


def _external_spec(cls: type, name: str) -> dict[str, Any]:
    default = {"lo": 0.0}
    return {"lo": None, "hi": None, "lo_open": False, "hi_open": False, "yaml_key": None, "scale": 1.0,
            "length": None, "unit": "", **_EXTERNAL_SPECS.get(cls, {}).get(name, default)}


# --------------------------------------------------------------------------------------------------------------
# The schema
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MotorConfig:
    position_m: tuple[float, float] = spec(length=2, unit="m, body FLU")
    spin: Literal["ccw", "cw"] = spec()
    channel: int = spec(lo=0, hi=15)

    @property
    def spin_sign(self) -> int:
        return 1 if self.spin == "ccw" else -1


@dataclass(frozen=True)
class VehicleConfig:
    name: str = spec()
    mass_kg: float = spec(lo=0.0, lo_open=True)
    gravity_mps2: float = spec(lo=9.0, hi=10.5)
    inertia_kgm2: tuple[float, float, float] = spec(lo=0.0, lo_open=True, length=3)
    yaw_moment_m: float = spec(lo=0.0, lo_open=True)
    thrust_max_n: float = spec(lo=0.0, lo_open=True)
    drag_per_s: tuple[float, float, float, float, float, float] = spec(lo=0.0, length=6)
    motors: tuple[MotorConfig, ...] = spec()


@dataclass(frozen=True)
class OutputConfig:
    pulse_min_us: float = spec(lo=500.0, hi=2500.0)
    pulse_max_us: float = spec(lo=500.0, hi=2500.0)
    disarmed_pulse_us: float = spec(lo=0.0, hi=2500.0)
    thrust_expo: float = spec(lo=0.0, hi=1.0)
    pwm_rate_hz: float = spec(lo=24.0, hi=470.0)


@dataclass(frozen=True)
class LoopsConfig:
    attitude_hz: float = spec(lo=50.0, hi=1000.0)
    position_hz: float = spec(lo=10.0, hi=500.0)


@dataclass(frozen=True)
class AttitudeConfig:
    controller: Literal["ftsmc", "pid", "asmc"] = spec()
    derivative_cutoff_hz: float = spec(lo=0.0, lo_open=True)
    torque_limit_nm: float = spec(lo=0.0, lo_open=True)
    yaw_torque_limit_nm: float = spec(lo=0.0, lo_open=True)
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
    controller: Literal["ftsmc", "pid", "asmc"] = spec()
    derivative_cutoff_hz: float = spec(lo=0.0, lo_open=True)
    max_tilt_rad: float = spec(yaml_key="max_tilt_deg", scale=DEG, lo=0.0, hi=80.0 * DEG, lo_open=True)
    accel_limit_mps2: float = spec(lo=0.0, lo_open=True)
    u1_min_mps2: float = spec(lo=0.0)
    u1_max_mps2: float = spec(lo=0.0, lo_open=True)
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
    kp: float = spec(lo=0.0)
    ki: float = spec(lo=0.0)
    accel_gate_frac: float = spec(lo=0.0, hi=1.0, lo_open=True)
    mocap_yaw_gain: float = spec(lo=0.0)
    mocap_accel_cutoff_hz: float = spec(lo=0.0, lo_open=True)
    velocity_bandwidth_hz: float = spec(lo=0.0, hi=30.0, lo_open=True)
    mocap_rate_cutoff_hz: float = spec(default=15.0, lo=1.0, hi=60.0, unit="Hz")  # flightstack.mocap_attitude
    mocap_gyro_bias_tau_s: float = spec(default=0.3, lo=0.02, hi=10.0, unit="s")


@dataclass(frozen=True)
class ImuConfig:
    bus: int = spec(lo=0, hi=99)
    address: int = spec(lo=0x08, hi=0x77)
    dlpf_cfg: int = spec(lo=0, hi=7)
    gyro_fs_dps: Literal[250, 500, 1000, 2000] = spec()
    accel_fs_g: Literal[2, 4, 8, 16] = spec()
    mounting_rpy_rad: tuple[float, float, float] = spec(yaml_key="mounting_rpy_deg", scale=DEG, length=3,
                                                         lo=-math.pi, hi=math.pi)
    recheck_period_s: float = spec(lo=0.0, lo_open=True)
    calibration_samples: int = spec(lo=10, hi=100000)


@dataclass(frozen=True)
class PwmConfig:
    bus: int = spec(lo=0, hi=99)
    address: int = spec(lo=0x08, hi=0x77)
    oscillator_hz: float = spec(lo=20e6, hi=30e6)


@dataclass(frozen=True)
class MocapConfig:
    port: int = spec(lo=1, hi=65535)
    bind_address: str = spec()
    allowlist: tuple[str, ...] = spec()
    axes: Literal["ned", "nwu", "zup", "yup"] = spec()
    velocity_cutoff_hz: float = spec(lo=0.0, lo_open=True)
    timeout_s: float = spec(lo=0.0, lo_open=True)


@dataclass(frozen=True)
class PreArmConfig:
    max_tilt_rad: float = spec(yaml_key="max_tilt_deg", scale=DEG, lo=0.0, hi=45.0 * DEG, lo_open=True)
    max_gyro_rads: float = spec(lo=0.0, lo_open=True)
    max_estimator_error_rad: float = spec(yaml_key="max_estimator_error_deg", scale=DEG, lo=0.0, lo_open=True)
    max_mocap_age_s: float = spec(lo=0.0, lo_open=True)
    min_mocap_rate_hz: float = spec(lo=0.0)
    max_mocap_tilt_error_rad: float = spec(yaml_key="max_mocap_tilt_error_deg", scale=DEG, lo=0.0, lo_open=True)
    max_mocap_yaw_rate_error_rads: float = spec(lo=0.0, lo_open=True)
    max_lateness_p99_us: float = spec(lo=0.0, lo_open=True)


@dataclass(frozen=True)
class AuthorityConfig:
    """Loss-of-authority detector (flightstack.safety.AuthorityMonitor)."""

    residual_rads2: float = spec(default=9.0, lo=1.0, hi=200.0, unit="rad/s²")
    time_s: float = spec(default=0.1, lo=0.01, hi=2.0, unit="s")
    filter_hz: float = spec(default=5.0, lo=1.0, hi=50.0, unit="Hz")
    motor_time_constant_s: float = spec(default=0.03, lo=0.001, hi=0.5, unit="s")
    noise_factor: float = spec(default=3.0, lo=1.0, hi=20.0)
    noise_window_s: float = spec(default=2.0, lo=0.1, hi=60.0, unit="s")
    ground_band_m: float = spec(default=0.15, lo=0.0, hi=2.0, unit="m")


@dataclass(frozen=True)
class DescentConfig:
    """The blind descent (flightstack.descent.BlindDescent); the rate is `safety.blind_descent_mps`."""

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
    prearm: PreArmConfig = spec()
    mocap_ride_through_s: float = spec(lo=0.0, hi=5.0)
    blind_descent_mps: float = spec(lo=0.1, hi=3.0)
    imu_max_consecutive_failures: int = spec(lo=1, hi=1000)
    imu_stuck_samples: int = spec(lo=2, hi=10000)
    tipover_tilt_rad: float = spec(yaml_key="tipover_tilt_deg", scale=DEG, lo=10.0 * DEG, hi=180.0 * DEG)
    tipover_time_s: float = spec(lo=0.0, hi=5.0)
    geofence_min_m: tuple[float, float, float] = spec(length=3)
    geofence_max_m: tuple[float, float, float] = spec(length=3)
    overrun_window_s: float = spec(lo=0.0, lo_open=True)
    overrun_max_per_window: int = spec(lo=0)
    estimator_divergence_rad: float = spec(yaml_key="estimator_divergence_deg", scale=DEG, lo=0.0, lo_open=True)
    estimator_divergence_time_s: float = spec(lo=0.0)
    sliding_trigger: float = spec(lo=0.0, lo_open=True)
    sliding_band: float = spec(lo=0.0, lo_open=True)
    sliding_slack_s: float = spec(lo=0.0)
    link_hold_s: float = spec(lo=0.0)
    mocap_innovation_m: float = spec(lo=0.0, lo_open=True)
    mocap_max_rate_rads: float = spec(default=20.0, lo=5.0, hi=500.0, unit="rad/s")
    degraded_max_tilt_rad: float = spec(default=15.0 * DEG, yaml_key="degraded_max_tilt_deg", scale=DEG,
                                        lo=2.0 * DEG, hi=45.0 * DEG)
    authority: AuthorityConfig = spec(default=AuthorityConfig())
    descent: DescentConfig = spec(default=DescentConfig())


@dataclass(frozen=True)
class MavlinkConfig:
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
    com_roll_z: float = spec(unit="m·rad/s²")
    com_roll_y: float = spec(unit="m·rad/s²")
    com_pitch_z: float = spec(unit="m·rad/s²")
    com_pitch_x: float = spec(unit="m·rad/s²")
    drag_per_s: tuple[float, float, float, float, float, float] = spec(lo=0.0, length=6)
    motor_time_constant_s: float = spec(lo=0.0, hi=1.0, lo_open=True)
    rotor_inertia_kgm2: float = spec(lo=0.0)
    thrust_coeff: float = spec(lo=0.0, lo_open=True)
    thrust_error: float = spec(lo=-0.5, hi=0.5)


@dataclass(frozen=True)
class SimImuConfig:
    accel_noise_mps2: float = spec(lo=0.0)
    gyro_noise_rads: float = spec(lo=0.0)
    gyro_bias_rads: tuple[float, float, float] = spec(length=3, lo=-1.0, hi=1.0)
    accel_bias_mps2: tuple[float, float, float] = spec(length=3, lo=-5.0, hi=5.0)


@dataclass(frozen=True)
class SimPwmConfig:
    oscillator_error: float = spec(lo=-0.2, hi=0.2)


@dataclass(frozen=True)
class SimMocapConfig:
    rate_hz: float = spec(lo=1.0, hi=1000.0)
    latency_s: float = spec(lo=0.0, hi=1.0)
    position_noise_m: float = spec(lo=0.0)
    attitude_noise_rad: float = spec(lo=0.0)
    dropout_prob: float = spec(lo=0.0, hi=1.0, hi_open=True)
    axes: Literal["ned", "nwu", "zup", "yup"] = spec()


@dataclass(frozen=True)
class GustConfig:
    start_s: float = spec(lo=0.0)
    duration_s: float = spec(lo=0.0, lo_open=True)
    wind_mps: tuple[float, float, float] = spec(length=3)


@dataclass(frozen=True)
class SimDisturbanceConfig:
    wind_mps: tuple[float, float, float] = spec(length=3)
    gusts: tuple[GustConfig, ...] = spec()
    random_force_max_n: float = spec(lo=0.0)
    random_force_period_s: float = spec(lo=0.0, lo_open=True)
    random_force_axes: tuple[bool, bool, bool] = spec(length=3)
    torque_nm: tuple[float, float, float] = spec(length=3)


@dataclass(frozen=True)
class SimGroundConfig:
    crash_speed_mps: float = spec(lo=0.0, lo_open=True)
    crash_tilt_rad: float = spec(yaml_key="crash_tilt_deg", scale=DEG, lo=0.0, hi=math.pi, lo_open=True)


@dataclass(frozen=True)
class SimConfig:
    seed: int = spec(lo=0)
    initial_yaw_rad: float = spec(yaml_key="initial_yaw_deg", scale=DEG, lo=-math.pi, hi=math.pi)
    step_s: float = spec(lo=0.0, hi=0.002, lo_open=True)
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
# The loader
# --------------------------------------------------------------------------------------------------------------


def _describe(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


class _Builder:
    def __init__(self, origin: dict[str, str]):
        self.problems: list[str] = []
        self.origin = origin  # key path -> file that set it last

    def problem(self, path: str, expected: str, found: str) -> None:
        src = self.origin.get(path) or self._nearest_origin(path)
        self.problems.append(f"{src}: {path}: expected {expected}, found {found}")

    def _nearest_origin(self, path: str) -> str:
        while path:
            if path in self.origin:
                return self.origin[path]
            path = path.rpartition(".")[0]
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
                self.problem(_join(path, str(key)), f"one of the keys {sorted(known)}", "an unknown key")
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
            if raw not in choices or isinstance(raw, bool):
                self.problem(path, f"one of {list(choices)}", _describe(raw))
                return None
            return raw
        if origin is tuple:
            args = get_args(tp)
            if not isinstance(raw, (list, tuple)):
                self.problem(path, "a list", _describe(raw))
                return None
            if len(args) == 2 and args[1] is Ellipsis:
                item_types = [args[0]] * len(raw)
            else:
                item_types = list(args)
            length = md.get("length") or (None if (len(args) == 2 and args[1] is Ellipsis) else len(args))
            if length is not None and len(raw) != length:
                self.problem(path, f"a list of {length} items", f"{len(raw)} items")
                return None
            out = [self.value(t, item, f"{path}[{i}]", md) for i, (t, item) in enumerate(zip(item_types, raw))]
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
            value = float(raw)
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
            sub = _join(path, str(key))
            out[key] = _merge(base.get(key), value, src, sub, origin)
        return out
    _mark(over, src, path, origin)
    return over


def _mark(value: Any, src: str, path: str, origin: dict[str, str]) -> None:
    origin[path] = src
    if isinstance(value, dict):
        for key, sub in value.items():
            _mark(sub, src, _join(path, str(key)), origin)


def read_yaml(path: str | Path) -> Any:
    """Read one YAML file; a syntax error becomes a ConfigError that names the file and the line."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError([f"{p}: cannot read the file ({exc.strerror or exc})"]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError([f"{p}:{where}: not valid YAML ({problem})"]) from None
    return {} if data is None else data


def merge_documents(docs: list[tuple[str, Any]]) -> tuple[Any, dict[str, str]]:
    origin: dict[str, str] = {}
    merged: Any = {}
    for src, data in docs:
        if not isinstance(data, dict):
            raise ConfigError([f"{src}: expected a mapping at the top level, found {_describe(data)}"])
        if not origin:
            origin[""] = src
            _mark(data, src, "", origin)
            merged = data
        else:
            merged = _merge(merged, data, src, "", origin)
    return merged, origin


def from_dict(data: dict[str, Any], origin: dict[str, str] | None = None, sources: tuple[str, ...] = ()) -> Config:
    """Build and validate a Config from already-parsed YAML data (used by the loader and by parameter sets)."""
    builder = _Builder(origin or {"": "<config>"})
    cfg = builder.build(Config, data, "")
    if cfg is not None:
        _check_semantics(cfg, builder)
    if builder.problems or cfg is None:
        raise ConfigError(builder.problems or ["<config>: invalid configuration"])
    return dataclasses.replace(cfg, sources=sources)


def load_config(paths: str | Path | list[str | Path] | tuple[str | Path, ...]) -> Config:
    """Load one file or a base file plus overlays (later files override earlier keys)."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise ConfigError(["no configuration file given"])
    docs = [(str(p), read_yaml(p)) for p in paths]
    merged, origin = merge_documents(docs)
    return from_dict(merged, origin, tuple(str(p) for p in paths))


def _check_semantics(cfg: Config, b: _Builder) -> None:
    """Rules that involve more than one key."""
    v = cfg.vehicle
    out = cfg.output
    if not out.disarmed_pulse_us <= out.pulse_min_us < out.pulse_max_us:
        b.problem("output.pulse_min_us", "disarmed_pulse_us <= pulse_min_us < pulse_max_us",
                  f"{out.disarmed_pulse_us:g}, {out.pulse_min_us:g}, {out.pulse_max_us:g}")
    if out.pulse_max_us * 1e-6 * out.pwm_rate_hz >= 1.0:
        b.problem("output.pwm_rate_hz", f"a PWM period longer than pulse_max_us ({out.pulse_max_us:g} µs)",
                  f"{out.pwm_rate_hz:g} Hz (period {1e6 / out.pwm_rate_hz:.0f} µs)")
    if len(v.motors) < 4:
        b.problem("vehicle.motors", "at least 4 motors", f"{len(v.motors)}")
    else:
        channels = [m.channel for m in v.motors]
        if len(set(channels)) != len(channels):
            b.problem("vehicle.motors", "a distinct PCA9685 channel for each motor", f"channels {channels}")
        elif sorted(channels) != list(range(min(channels), min(channels) + len(channels))):
            b.problem("vehicle.motors", "contiguous PCA9685 channels (one block write per tick)",
                      f"channels {channels}")
        from flightstack.allocation import MotorGeometry, effectiveness_rank

        rank = effectiveness_rank([MotorGeometry(position_m=m.position_m, spin=m.spin_sign) for m in v.motors])
        if rank < 4:
            b.problem("vehicle.motors", "a motor geometry whose effectiveness matrix (3a) has rank 4",
                      f"rank {rank}")
    hover = v.mass_kg * v.gravity_mps2
    if len(v.motors) * v.thrust_max_n <= hover:
        b.problem("vehicle.thrust_max_n", f"total thrust above the weight ({hover:.2f} N)",
                  f"{len(v.motors)} x {v.thrust_max_n:g} N")
    att, pos = cfg.control.attitude, cfg.control.position
    for loop, axes in (("control.attitude", ("roll", "pitch", "yaw")), ("control.position", ("x", "y", "z"))):
        section = att if loop.endswith("attitude") else pos
        for axis in axes:
            g = getattr(section, axis)
            if g.alpha < 1.0 and g.band <= 0.0:
                b.problem(f"{loop}.{axis}.band", "band > 0 when alpha < 1 (p' of (4b) is singular at 0)",
                          f"{g.band:g} with alpha {g.alpha:g}")
    if pos.u1_min_mps2 >= pos.u1_max_mps2:
        b.problem("control.position.u1_min_mps2", f"< u1_max_mps2 ({pos.u1_max_mps2:g})",
                  f"{pos.u1_min_mps2:g}")
    u1_top = len(v.motors) * v.thrust_max_n / v.mass_kg
    if pos.u1_max_mps2 > u1_top:
        b.problem("control.position.u1_max_mps2", f"<= n·thrust_max/m = {u1_top:.3g}", f"{pos.u1_max_mps2:g}")
    if pos.u1_max_mps2 <= v.gravity_mps2:
        b.problem("control.position.u1_max_mps2", f"> g ({v.gravity_mps2:g}) so the vehicle can climb",
                  f"{pos.u1_max_mps2:g}")
    sf = cfg.safety
    if any(lo >= hi for lo, hi in zip(sf.geofence_min_m, sf.geofence_max_m)):
        b.problem("safety.geofence_min_m", f"below safety.geofence_max_m {list(sf.geofence_max_m)} on every axis",
                  f"{list(sf.geofence_min_m)}")
    if sf.sliding_band >= sf.sliding_trigger:
        b.problem("safety.sliding_band", f"< safety.sliding_trigger ({sf.sliding_trigger:g})", f"{sf.sliding_band:g}")
    if sf.mocap_ride_through_s < cfg.mocap.timeout_s:
        b.problem("safety.mocap_ride_through_s", f">= mocap.timeout_s ({cfg.mocap.timeout_s:g})",
                  f"{sf.mocap_ride_through_s:g}")
    if cfg.loops.position_hz > cfg.loops.attitude_hz:
        b.problem("loops.position_hz", f"<= loops.attitude_hz ({cfg.loops.attitude_hz:g})",
                  f"{cfg.loops.position_hz:g}")
    if 1000.0 % cfg.loops.attitude_hz and cfg.imu.dlpf_cfg not in (0, 7):
        div = 1000.0 / cfg.loops.attitude_hz - 1.0
        if abs(div - round(div)) > 1e-9:
            b.problem("loops.attitude_hz", "a rate 1 kHz/(1+SMPLRT_DIV) the MPU-9250 can sample at",
                      f"{cfg.loops.attitude_hz:g} Hz")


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
    here = Path(__file__).resolve().parent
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
