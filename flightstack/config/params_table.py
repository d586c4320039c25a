"""The configuration's parameter table: every tunable YAML value with its stable MAVLink name, its key path, how
it is encoded as a number, when a change applies, and its unit. The protocol side (`flightstack.mavlink.params`:
the store, PARAM_VALUE, persistence) reads this table; the loader reads it to refuse an overlay of tuned parameters
that holds a key MAVLink may not set (`check_overlay`).

Names: upper case, at most ``MAX_NAME_LEN`` = 15 characters. MAVLink's ``param_id`` is char[16], NUL-terminated
only when shorter, and pymavlink silently cuts a longer name to 16: with every name at most 15 characters, an id
that fills all 16 bytes is always a truncation, and the vehicle refuses it.

Encoding: every parameter travels as MAV_PARAM_TYPE_REAL32 (``REAL32``). Under MAV_AUTOPILOT_GENERIC the ground
stations disagree on how the integer types are packed into the float field (some send the integer's bytes, some
its value), so integers and enumerations are sent as float values, an enumeration as its index (`ParamSpec`).
Values are in YAML units (degrees where the YAML key says ``_deg``), as `config_to_dict` returns them.

How a change applies (`ParamSpec.apply`, `APPLY_KINDS`):
- "live": now (the gains through the controllers' bumpless `set_gains`; the MAVLink timeouts and budget).
- "restart": saved now, used at the next start.
- "locked": like "restart", and refused while armed (loop rates, motor geometry, sensor set-up, the geofence).
- "readonly": reported, never settable over MAVLink (the output pulses: the disarmed pulse is what every exit path
  writes, so a ground station must not be able to make it a throttle value). Change them in the YAML.

The table's order is the parameter index order; it is fixed for one configuration (a client that synchronised
the table keeps its index -> name mapping).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from flightstack.control.kinds import CONTROLLER_KINDS

#: MAV_PARAM_TYPE_REAL32 (MAVLink's MAV_PARAM_TYPE enumeration), the only parameter type this vehicle uses.
REAL32 = 9
#: param_id is char[16] on the wire; our names are one shorter so that a 16-byte id is always a truncation.
MAX_NAME_LEN = 15
#: ParamSpec.apply values (see the module docstring).
APPLY_KINDS = ("live", "restart", "locked", "readonly")

KeyPath = tuple[Any, ...]  # a key path into config_to_dict(cfg): str keys and int list indices

_ATT_AXES = (("roll", "R"), ("pitch", "P"), ("yaw", "Y"))
_POS_AXES = (("x", "X"), ("y", "Y"), ("z", "Z"))
_FTSMC = (("kp1", "KP1"), ("alpha", "ALPHA"), ("kp2", "KP2"), ("ki", "KI"), ("kd", "KD"), ("beta", "BETA"),
          ("band", "BAND"), ("reach_band", "RBAND"))
_PID = (("kp1", "KP1"), ("kp2", "KP2"), ("ki", "KI"), ("kd", "KD"))
_ASMC = (("lam", "LAM"), ("eta", "ETA"), ("k0", "K0"), ("gamma", "GAM"), ("phi", "PHI"))
_AXES_ENUM = ("ned", "nwu", "zup", "yup")
_SPIN = {1.0: "ccw", -1.0: "cw"}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its MAVLink name, where it lives in the YAML, how it is encoded and applied.

    kind: "float", "int" (the float must be integral) or "enum" (choices: param value -> YAML value).
    apply: "live", "restart", "locked" or "readonly" (see the module docstring). unit: for the README's table."""

    name: str
    path: KeyPath
    kind: str = "float"
    apply: str = "restart"
    choices: tuple[tuple[float, Any], ...] = ()
    unit: str = ""

    def encode(self, yaml_value: Any) -> float:
        """YAML value -> the float sent in PARAM_VALUE."""
        if self.kind == "enum":
            for number, choice in self.choices:
                if choice == yaml_value:
                    return number
            return math.nan
        return float(yaml_value)

    def decode(self, number: float) -> Any:
        """Wire float (already rounded to float32's shortest decimal) -> YAML value; ValueError names the rule."""
        if self.kind == "enum":
            for n, choice in self.choices:
                if n == number:
                    return choice
            allowed = ", ".join(f"{n:g}={c}" for n, c in self.choices)
            raise ValueError(f"expected one of {allowed}, found {number:g}")
        if self.kind == "int":
            if number != int(number):
                raise ValueError(f"expected an integer, found {number:g}")
            return int(number)
        return float(number)


def get_path(data: Any, path: KeyPath) -> Any:
    """The value at key path `path` of plain data; KeyError/IndexError/TypeError if there is none."""
    for key in path:
        data = data[key]
    return data


def set_path(data: Any, path: KeyPath, value: Any) -> None:
    """Set the value at key path `path` of plain data (every key but the last must exist)."""
    for key in path[:-1]:
        data = data[key]
    data[path[-1]] = value


def has_path(data: Any, path: KeyPath) -> bool:
    try:
        get_path(data, path)
    except (KeyError, IndexError, TypeError):
        return False
    return True


def loader_key(path: KeyPath) -> str:
    """A key path as the loader names it in its problems: vehicle.motors[0].position_m[1]."""
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else str(key))
    return out


# ------------------------------------------------------------------------------------------------ the table


def build_table(data: dict[str, Any]) -> tuple[ParamSpec, ...]:
    """The parameter table for a configuration (as `config_to_dict` returns it). Its order is the index order.

    Entries whose key is absent from `data` are skipped (a vehicle with fewer motors has fewer); the table for one configuration never changes while the vehicle runs."""
    t = [*_control_params(), *_estimator_and_output_params(), *_vehicle_params(len(data.get("vehicle", {})
                                                                                    .get("motors", ()))),
         *_sensor_params(), *_safety_params(), *_mavlink_params(), *_later_params()]
    table = tuple(p for p in t if has_path(data, p.path))
    names = [p.name for p in table]
    assert len(set(names)) == len(names), "duplicate parameter names"
    assert all(len(n) <= MAX_NAME_LEN and n == n.upper() for n in names), "parameter name too long or lower-case"
    assert all(p.apply in APPLY_KINDS for p in table), "unknown apply kind"
    return table


def _control_params() -> list[ParamSpec]:
    """Per loop: the controller kind, the gains of every kind (live), the derivative cut-off; then the limits.

    The finite-time gains keep their names of before they moved under ``ftsmc`` (ATT_R_KP1 is
    control.attitude.ftsmc.roll.kp1): a ground station's saved parameter files still apply."""
    t: list[ParamSpec] = []
    kinds = tuple((float(i), k) for i, k in enumerate(CONTROLLER_KINDS))
    for loop, short, axes in (("attitude", "ATT", _ATT_AXES), ("position", "POS", _POS_AXES)):
        base = ("control", loop)
        t.append(ParamSpec(f"{short}_CTRL", base + ("controller",), "enum", "restart", kinds))
        for axis, a in axes:
            t += [ParamSpec(f"{short}_{a}_{k}", base + ("ftsmc", axis, key), apply="live") for key, k in _FTSMC]
        for axis, a in axes:
            t += [ParamSpec(f"{short}_PID_{a}_{k}", base + ("pid", axis, key), apply="live") for key, k in _PID]
        for axis, a in axes:
            t += [ParamSpec(f"{short}_ASMC_{a}_{k}", base + ("asmc", axis, key), apply="live") for key, k in _ASMC]
        t.append(ParamSpec(f"{short}_DCUT_HZ", base + ("derivative_cutoff_hz",), unit="Hz"))
    att, pos = ("control", "attitude"), ("control", "position")
    return t + [
        ParamSpec("ATT_TRQ_MAX_NM", att + ("torque_limit_nm",), unit="N m"),
        ParamSpec("ATT_YTRQ_MAX_NM", att + ("yaw_torque_limit_nm",), unit="N m"),
        ParamSpec("POS_TILTMAX_DEG", pos + ("max_tilt_deg",), unit="deg"),
        ParamSpec("POS_ACC_MAX", pos + ("accel_limit_mps2",), unit="m/s^2"),
        ParamSpec("POS_U1_MIN", pos + ("u1_min_mps2",), unit="m/s^2"),
        ParamSpec("POS_U1_MAX", pos + ("u1_max_mps2",), unit="m/s^2"),
    ]


def _estimator_and_output_params() -> list[ParamSpec]:
    t = [ParamSpec(name, ("estimator", key)) for key, name in (
        ("kp", "EST_KP"), ("ki", "EST_KI"), ("accel_gate_frac", "EST_ACC_GATE"), ("mocap_yaw_gain", "EST_YAW_GAIN"),
        ("mocap_accel_cutoff_hz", "EST_ACC_CUT_HZ"), ("velocity_bandwidth_hz", "EST_VEL_BW_HZ"))]
    t += [ParamSpec("LOOP_ATT_HZ", ("loops", "attitude_hz"), apply="locked", unit="Hz"),
          ParamSpec("LOOP_POS_HZ", ("loops", "position_hz"), apply="locked", unit="Hz")]
    # the output pulses come from the YAML alone (module docstring)
    t += [ParamSpec(name, ("output", key), apply="readonly", unit="us") for key, name in (
        ("pulse_min_us", "PWM_MIN_US"), ("pulse_max_us", "PWM_MAX_US"), ("disarmed_pulse_us", "PWM_DISARM_US"))]
    return t + [ParamSpec("MOT_THST_EXPO", ("output", "thrust_expo"), apply="locked"),
                ParamSpec("PWM_RATE_HZ", ("output", "pwm_rate_hz"), apply="locked", unit="Hz"),
                ParamSpec("PWM_OSC_HZ", ("pwm", "oscillator_hz"), apply="locked", unit="Hz")]


def _vehicle_params(n_motors: int) -> list[ParamSpec]:
    v = ("vehicle",)
    t = [ParamSpec("VEH_MASS_KG", v + ("mass_kg",), unit="kg"),
         ParamSpec("VEH_GRAVITY", v + ("gravity_mps2",), unit="m/s^2")]
    t += [ParamSpec(f"VEH_I{a}{a}", v + ("inertia_kgm2", i), unit="kg m^2") for i, a in enumerate("XYZ")]
    t += [ParamSpec("VEH_YAW_MOM_M", v + ("yaw_moment_m",), apply="locked", unit="m"),
          ParamSpec("MOT_THR_MAX_N", v + ("thrust_max_n",), apply="locked", unit="N")]
    t += [ParamSpec(f"VEH_DRAG_{a}", v + ("drag_per_s", i), unit="1/s")
          for i, a in enumerate(("X", "Y", "Z", "R", "P", "YAW"))]
    for i in range(n_motors):
        m = v + ("motors", i)
        t += [ParamSpec(f"MOT{i + 1}_X", m + ("position_m", 0), apply="locked", unit="m"),
              ParamSpec(f"MOT{i + 1}_Y", m + ("position_m", 1), apply="locked", unit="m"),
              ParamSpec(f"MOT{i + 1}_SPIN", m + ("spin",), "enum", "locked", tuple(_SPIN.items())),
              ParamSpec(f"MOT{i + 1}_CH", m + ("channel",), "int", "locked")]
    return t


def _sensor_params() -> list[ParamSpec]:
    imu = ("imu",)
    t = [ParamSpec("IMU_DLPF", imu + ("dlpf_cfg",), "int", "locked"),
         ParamSpec("IMU_GYRO_FS_DPS", imu + ("gyro_fs_dps",), "int", "locked", unit="deg/s"),
         ParamSpec("IMU_ACC_FS_G", imu + ("accel_fs_g",), "int", "locked", unit="g")]
    t += [ParamSpec(f"IMU_ROT_{a}_DEG", imu + ("mounting_rpy_deg", i), apply="locked", unit="deg")
          for i, a in enumerate("RPY")]
    axes = tuple((float(i), a) for i, a in enumerate(_AXES_ENUM))
    return t + [ParamSpec("IMU_RECHECK_S", imu + ("recheck_period_s",), unit="s"),
                ParamSpec("IMU_CAL_N", imu + ("calibration_samples",), "int", "locked"),
                ParamSpec("MOC_AXES", ("mocap", "axes"), "enum", "locked", axes),
                ParamSpec("MOC_VEL_CUT_HZ", ("mocap", "velocity_cutoff_hz"), unit="Hz"),
                ParamSpec("MOC_TIMEOUT_S", ("mocap", "timeout_s"), unit="s")]


_PREARM = (("max_tilt_deg", "SAF_PA_TILT_DEG", "deg"), ("max_gyro_rads", "SAF_PA_GYRO", "rad/s"),
           ("max_estimator_error_deg", "SAF_PA_EST_DEG", "deg"), ("max_mocap_age_s", "SAF_PA_MOCAGE_S", "s"),
           ("min_mocap_rate_hz", "SAF_PA_MOC_HZ", "Hz"), ("max_mocap_tilt_error_deg", "SAF_PA_MTLT_DEG", "deg"),
           ("max_mocap_yaw_rate_error_rads", "SAF_PA_MYAWRATE", "rad/s"),
           ("max_lateness_p99_us", "SAF_PA_LATE_US", "us"))
_SAFETY = (("mocap_ride_through_s", "SAF_MOC_RIDE_S", "float", "s"),
           ("blind_descent_mps", "SAF_BLIND_MPS", "float", "m/s"),
           ("imu_max_consecutive_failures", "SAF_IMU_FAILS", "int", ""),
           ("imu_stuck_samples", "SAF_IMU_STUCK", "int", ""),
           ("tipover_tilt_deg", "SAF_TIP_DEG", "float", "deg"),
           ("tipover_time_s", "SAF_TIP_S", "float", "s"),
           ("overrun_window_s", "SAF_OVR_WIN_S", "float", "s"),
           ("overrun_max_per_window", "SAF_OVR_MAX", "int", ""),
           ("estimator_divergence_deg", "SAF_DIV_DEG", "float", "deg"),
           ("estimator_divergence_time_s", "SAF_DIV_S", "float", "s"),
           ("sliding_trigger", "SAF_SMC_TRIG", "float", "rad/s"),
           ("sliding_band", "SAF_SMC_BAND", "float", "rad/s"),
           ("sliding_slack_s", "SAF_SMC_SLACK_S", "float", "s"),
           ("link_hold_s", "SAF_LINK_HOLD_S", "float", "s"),
           ("mocap_innovation_m", "SAF_MOC_INNOV_M", "float", "m"),
           ("mocap_latency_max_s", "SAF_MOC_LAT_S", "float", "s"))


def _safety_params() -> list[ParamSpec]:
    sa = ("safety",)
    t = [ParamSpec(name, sa + ("prearm", key), unit=unit) for key, name, unit in _PREARM]
    t += [ParamSpec(name, sa + (key,), kind, unit=unit) for key, name, kind, unit in _SAFETY]
    return t + [ParamSpec(f"SAF_GF_{bound.upper()}_{a}", sa + (f"geofence_{bound}_m", i), apply="locked", unit="m")
                for bound in ("min", "max") for i, a in enumerate("XYZ")]


def _mavlink_params() -> list[ParamSpec]:
    return [ParamSpec("MAV_SYS_ID", ("mavlink", "system_id"), "int", "restart"),
            ParamSpec("MAV_HB_TMOUT_S", ("mavlink", "heartbeat_timeout_s"), apply="live", unit="s"),
            ParamSpec("MAV_OB_TMOUT_S", ("mavlink", "offboard_timeout_s"), apply="live", unit="s"),
            ParamSpec("MAV_MAX_MSGS", ("mavlink", "max_messages_per_tick"), "int", "live"),
            # what the ground-station setpoint source flies (GcsLimits): live, taken by apply_config
            ParamSpec("MIS_TKO_ALT_M", ("mavlink", "takeoff_altitude_m"), apply="live", unit="m"),
            ParamSpec("MIS_TKO_SPD_MPS", ("mavlink", "takeoff_speed_mps"), apply="live", unit="m/s"),
            ParamSpec("MIS_LND_SPD_MPS", ("mavlink", "land_speed_mps"), apply="live", unit="m/s"),
            ParamSpec("MIS_SPEED_MPS", ("mavlink", "cruise_speed_mps"), apply="live", unit="m/s"),
            ParamSpec("MIS_OB_LAND_S", ("mavlink", "offboard_loss_land_s"), apply="live", unit="s")]


def _later_params() -> list[ParamSpec]:
    """Keys named after the table above was published: appended, so that every earlier index stays the same."""
    e, sa = ("estimator",), ("safety",)
    t = [ParamSpec(name, e + (key,), unit=unit) for key, name, unit in (
        ("mocap_tilt_gain", "EST_TILT_GAIN", "1/s"), ("accel_rate_ref_rads", "EST_RATE_REF", "rad/s"),
        ("mocap_latency_s", "EST_MOC_DELAY_S", "s"), ("velocity_damping", "EST_VEL_ZETA", ""),
        ("velocity_bias_tau_s", "EST_VEL_BTAU_S", "s"), ("velocity_bias_max_mps2", "EST_VEL_BMAX", "m/s^2"),
        ("mocap_rate_cutoff_hz", "EST_MRATE_CUT", "Hz"), ("mocap_gyro_bias_tau_s", "EST_MGB_TAU_S", "s"))]
    t.append(ParamSpec("EST_DELAY_COMP", e + ("mocap_delay_compensation",), "enum", "restart",
                       ((0.0, False), (1.0, True))))
    t += [ParamSpec(f"{short}_DFILT_ORD", ("control", loop, "derivative_filter_order"), "int")
          for loop, short in (("attitude", "ATT"), ("position", "POS"))]
    t.append(ParamSpec("SAF_PA_MOCLAT_S", sa + ("prearm", "max_mocap_latency_s"), unit="s"))
    return t + [ParamSpec(name, sa + (key,), kind, unit=unit) for key, name, kind, unit in (
        ("output_max_consecutive_failures", "SAF_OUT_FAILS", "int", ""),
        ("mocap_innovation_time_s", "SAF_MOC_INNOV_S", "float", "s"),
        ("mocap_max_rate_rads", "SAF_MOC_RATE", "float", "rad/s"),
        ("degraded_max_tilt_deg", "SAF_DEGR_TILT", "float", "deg"),
        ("mocap_heading_error_deg", "SAF_MOC_HDG_DEG", "float", "deg"))] + [
        ParamSpec("IMU_GYR_STEP", ("imu", "max_gyro_step_rads"), unit="rad/s"),
        ParamSpec("IMU_ACC_STEP", ("imu", "max_accel_step_mps2"), unit="m/s^2"),
        ParamSpec("EST_ATT_GATE", ("estimator", "mocap_attitude_gate_deg"), unit="deg"),
        ParamSpec("IMU_ACC_DLPF", ("imu", "accel_dlpf_cfg"), "int", "locked"),
        ParamSpec("EST_VEL_ACCLAG", ("estimator", "velocity_accel_lag_compensation"), "enum", "restart",
                  ((0.0, False), (1.0, True)))]


# ----------------------------------------------------------------------------------------- the overlay rule


def cut_at_list(path: KeyPath) -> KeyPath:
    """A key path cut at its first list index: lists replace as a whole in an overlay merge, so an override of
    one element is stored (and checked) as the whole list."""
    for n, key in enumerate(path):
        if isinstance(key, int):
            return path[:n]
    return path


def check_overlay(source: Any, overrides: Any, table: Sequence[ParamSpec]) -> list[str]:
    """The problems of a parameter overlay: every key in it must be one that MAVLink may set (a parameter of
    `table` that is not read-only). One problem per offending key, in the loader's format
    "<file>: <key>: expected ..., found ..."; [] if the overlay is acceptable (an empty file is)."""
    if overrides is None:
        return []
    if not isinstance(overrides, dict):
        return [f"{source}: expected a mapping of parameter keys at the top level, found {type(overrides).__name__}"]
    roots = {cut_at_list(p.path) for p in table if p.apply != "readonly"}
    readonly = {cut_at_list(p.path): p.name for p in table if p.apply == "readonly"}
    problems: list[str] = []

    def walk(node: dict[Any, Any], prefix: KeyPath) -> None:
        for key, value in node.items():
            path = prefix + (key,)
            if path in roots:
                continue
            if isinstance(value, dict) and any(r[:len(path)] == path for r in roots):
                walk(value, path)
                continue
            if path in readonly:
                why = f"{readonly[path]} is read-only over MAVLink: set it in the base configuration"
            else:
                why = "not a MAVLink parameter: set it in the base configuration"
            problems.append(f"{source}: {loader_key(path)}: expected only keys that MAVLink may set ({why}, "
                            f"and delete it here), found {value!r}")

    walk(overrides, ())
    return problems
