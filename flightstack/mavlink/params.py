"""The YAML configuration seen as MAVLink parameters, and their persistence to the overlay YAML.

Every tunable value of the configuration gets a stable, upper-case name of at most 15 characters (pymavlink's
`mavparm` and MAVProxy upper-case names). `param_id` is char[16], NUL-terminated only when shorter: pymavlink
silently cuts a 17-character name to 16, so a vehicle with 16-character names could not tell a truncated name from
an exact one. With every name at most 15 characters, an id that fills all 16 bytes is always a truncation and is
refused ("name too long: truncated?"). All parameters travel as
MAV_PARAM_TYPE_REAL32: under MAV_AUTOPILOT_GENERIC the clients disagree on the integer encodings (QGC, MAVProxy and
MAVSDK each assume another one), so integers and enumerations are sent as floats (an enumeration as its index).
Values are in YAML units (degrees where the YAML key says `_deg`), i.e. what `config_to_dict` returns.

The table is fixed when the store is built (the count and the index -> name mapping must not change after a
client has synchronised). A set is checked cheaply first (name, type, finite, integer, armed lock), then validated
by `flightstack.config.from_dict` on a modified copy of the whole configuration, so every cross-key rule of the
loader applies and a refusal names the key. Accepted values are persisted to the overlay YAML (only the keys that
were set, merged into whatever the file held), written atomically: temp file, fsync, rename, fsync of the folder.

How a value takes effect (`ParamSpec.apply`):
- "live": now. The gains of the running controller kind go through the controllers' bumpless `set_gains`; the
  MAVLink timeouts and budget are read by the endpoint. Gains of a controller kind that is not running are saved
  and used when that kind is selected.
- "restart": saved now, used at the next start (the runtime builds those objects once).
- "locked": like "restart", and refused while armed (loop rates, motor geometry and outputs, sensor set-up, the
  geofence: a fence widened in the air would remove the containment the flight was armed with).
- "readonly": reported, never settable over MAVLink (the output pulses PWM_MIN_US, PWM_MAX_US, PWM_DISARM_US: the
  disarmed pulse is what every exit path and ExecStopPost write, from the first PWM open of the next start, so a
  ground station must not be able to make it a throttle value). Change them in the YAML.

The overlay holds only keys MAVLink may set. An overlay that holds any other key (an old overlay from before a
parameter became read-only, a hand edit) is refused when the configuration is loaded (`check_overlay`), naming
the file and the key, instead of being applied or silently re-persisted.
"""

from __future__ import annotations

import copy
import math
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from flightstack.config import Config, ConfigError, config_to_dict, from_dict, load_config, read_yaml

#: MAV_PARAM_TYPE_REAL32, the only parameter type this vehicle uses.
REAL32 = 9
#: param_id is char[16] on the wire; our names are one shorter so that a 16-byte id is always a truncation.
MAX_NAME_LEN = 15
PARAM_ID_BYTES = 16
#: ParamSpec.apply values (see the module docstring).
APPLY_KINDS = ("live", "restart", "locked", "readonly")

Path_ = tuple[Any, ...]  # a key path into config_to_dict(cfg): str keys and int list indices

_ATT_AXES = (("roll", "R"), ("pitch", "P"), ("yaw", "Y"))
_POS_AXES = (("x", "X"), ("y", "Y"), ("z", "Z"))
_FTSMC = (("kp1", "KP1"), ("alpha", "ALPHA"), ("kp2", "KP2"), ("ki", "KI"), ("kd", "KD"), ("beta", "BETA"),
          ("band", "BAND"))
_PID = (("kp1", "KP1"), ("kp2", "KP2"), ("ki", "KI"), ("kd", "KD"))
_ASMC = (("lam", "LAM"), ("eta", "ETA"), ("k0", "K0"), ("gamma", "GAM"), ("phi", "PHI"))
_KINDS = ("ftsmc", "pid", "asmc")
_AXES_ENUM = ("ned", "nwu", "zup", "yup")
_SPIN = {1.0: "ccw", -1.0: "cw"}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its MAVLink name, where it lives in the YAML, how it is encoded and applied.

    kind: "float", "int" (the float must be integral) or "enum" (choices: param value -> YAML value).
    apply: "live", "restart", "locked" or "readonly" (see the module docstring)."""

    name: str
    path: Path_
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


@dataclass(frozen=True)
class Rejection:
    """A refused set: the reason to show (STATUSTEXT), naming the parameter."""

    name: str
    index: int
    reason: str


@dataclass(frozen=True)
class PendingSet:
    """A set that passed the cheap checks; `data` is the modified copy of the whole configuration."""

    index: int
    spec: ParamSpec
    yaml_value: Any
    data: dict[str, Any]


@dataclass(frozen=True)
class ValidatedSet:
    """A set that `from_dict` accepted: the new configuration object and the data it was built from."""

    pending: PendingSet
    cfg: Config


def name_too_long(name: str) -> str:
    """The refusal of a param_id that fills all 16 bytes: pymavlink cuts longer names to 16, and no name of this
    vehicle is longer than 15, so such an id is a truncation (SAF_PA_MOC_AGE_S1 would otherwise set another one)."""
    return f"{name}: name too long: truncated? (names are at most {MAX_NAME_LEN} characters)"


def float32_shortest(value: float) -> float:
    """The shortest decimal that the float32 `value` rounds to: 0.699999988 (float32 of 0.7) -> 0.7.

    PARAM_SET carries a float32; storing its shortest decimal keeps the YAML readable and re-encodes to the same
    float32 (so the echo a client compares with is identical)."""
    f32 = struct.unpack("<f", struct.pack("<f", value))[0]
    if not math.isfinite(f32):
        return f32
    for digits in range(1, 10):
        candidate = float(f"{f32:.{digits}g}")
        if struct.unpack("<f", struct.pack("<f", candidate))[0] == f32:
            return candidate
    return f32


def _get(data: Any, path: Path_) -> Any:
    for key in path:
        data = data[key]
    return data


def _set(data: Any, path: Path_, value: Any) -> None:
    for key in path[:-1]:
        data = data[key]
    data[path[-1]] = value


def _has(data: Any, path: Path_) -> bool:
    try:
        _get(data, path)
    except (KeyError, IndexError, TypeError):
        return False
    return True


def build_table(data: dict[str, Any]) -> tuple[ParamSpec, ...]:
    """The parameter table for a configuration (as `config_to_dict` returns it). Its order is the index order.

    Entries whose key is absent from `data` are skipped, so a key the loader adds later (see OPTIONAL) appears
    without a code change; the table for one configuration never changes while the vehicle runs."""
    t: list[ParamSpec] = []
    add = t.append
    kinds = tuple((float(i), k) for i, k in enumerate(_KINDS))
    for loop, short, axes in (("attitude", "ATT", _ATT_AXES), ("position", "POS", _POS_AXES)):
        base = ("control", loop)
        add(ParamSpec(f"{short}_CTRL", base + ("controller",), "enum", "restart", kinds))
        for axis, a in axes:
            for key, k in _FTSMC:
                add(ParamSpec(f"{short}_{a}_{k}", base + (axis, key), apply="live"))
        for axis, a in axes:
            for key, k in _PID:
                add(ParamSpec(f"{short}_PID_{a}_{k}", base + ("pid", axis, key), apply="live"))
        for axis, a in axes:
            for key, k in _ASMC:
                add(ParamSpec(f"{short}_ASMC_{a}_{k}", base + ("asmc", axis, key), apply="live"))
        add(ParamSpec(f"{short}_DCUT_HZ", base + ("derivative_cutoff_hz",), unit="Hz"))
    c = ("control", "attitude")
    add(ParamSpec("ATT_TRQ_MAX_NM", c + ("torque_limit_nm",), unit="N m"))
    add(ParamSpec("ATT_YTRQ_MAX_NM", c + ("yaw_torque_limit_nm",), unit="N m"))
    c = ("control", "position")
    add(ParamSpec("POS_TILTMAX_DEG", c + ("max_tilt_deg",), unit="deg"))
    add(ParamSpec("POS_ACC_MAX", c + ("accel_limit_mps2",), unit="m/s^2"))
    add(ParamSpec("POS_U1_MIN", c + ("u1_min_mps2",), unit="m/s^2"))
    add(ParamSpec("POS_U1_MAX", c + ("u1_max_mps2",), unit="m/s^2"))
    for key, name in (("kp", "EST_KP"), ("ki", "EST_KI"), ("accel_gate_frac", "EST_ACC_GATE"),
                      ("mocap_yaw_gain", "EST_YAW_GAIN"), ("mocap_accel_cutoff_hz", "EST_ACC_CUT_HZ"),
                      ("velocity_bandwidth_hz", "EST_VEL_BW_HZ")):
        add(ParamSpec(name, ("estimator", key)))
    add(ParamSpec("LOOP_ATT_HZ", ("loops", "attitude_hz"), apply="locked", unit="Hz"))
    add(ParamSpec("LOOP_POS_HZ", ("loops", "position_hz"), apply="locked", unit="Hz"))
    for key, name, unit in (("pulse_min_us", "PWM_MIN_US", "us"), ("pulse_max_us", "PWM_MAX_US", "us"),
                            ("disarmed_pulse_us", "PWM_DISARM_US", "us")):
        add(ParamSpec(name, ("output", key), apply="readonly", unit=unit))  # YAML only (module docstring)
    add(ParamSpec("MOT_THST_EXPO", ("output", "thrust_expo"), apply="locked"))
    add(ParamSpec("PWM_RATE_HZ", ("output", "pwm_rate_hz"), apply="locked", unit="Hz"))
    add(ParamSpec("PWM_OSC_HZ", ("pwm", "oscillator_hz"), apply="locked", unit="Hz"))
    v = ("vehicle",)
    add(ParamSpec("VEH_MASS_KG", v + ("mass_kg",), unit="kg"))
    add(ParamSpec("VEH_GRAVITY", v + ("gravity_mps2",), unit="m/s^2"))
    for i, axis in enumerate("XYZ"):
        add(ParamSpec(f"VEH_I{axis}{axis}", v + ("inertia_kgm2", i), unit="kg m^2"))
    add(ParamSpec("VEH_YAW_MOM_M", v + ("yaw_moment_m",), apply="locked", unit="m"))
    add(ParamSpec("MOT_THR_MAX_N", v + ("thrust_max_n",), apply="locked", unit="N"))
    for i, axis in enumerate(("X", "Y", "Z", "R", "P", "YAW")):
        add(ParamSpec(f"VEH_DRAG_{axis}", v + ("drag_per_s", i), unit="1/s"))
    for i in range(len(data.get("vehicle", {}).get("motors", ()))):
        m = v + ("motors", i)
        add(ParamSpec(f"MOT{i + 1}_X", m + ("position_m", 0), apply="locked", unit="m"))
        add(ParamSpec(f"MOT{i + 1}_Y", m + ("position_m", 1), apply="locked", unit="m"))
        add(ParamSpec(f"MOT{i + 1}_SPIN", m + ("spin",), "enum", "locked", tuple(_SPIN.items())))
        add(ParamSpec(f"MOT{i + 1}_CH", m + ("channel",), "int", "locked"))
    i_ = ("imu",)
    add(ParamSpec("IMU_DLPF", i_ + ("dlpf_cfg",), "int", "locked"))
    add(ParamSpec("IMU_GYRO_FS_DPS", i_ + ("gyro_fs_dps",), "int", "locked", unit="deg/s"))
    add(ParamSpec("IMU_ACC_FS_G", i_ + ("accel_fs_g",), "int", "locked", unit="g"))
    for i, axis in enumerate("RPY"):
        add(ParamSpec(f"IMU_ROT_{axis}_DEG", i_ + ("mounting_rpy_deg", i), apply="locked", unit="deg"))
    add(ParamSpec("IMU_RECHECK_S", i_ + ("recheck_period_s",), unit="s"))
    add(ParamSpec("IMU_CAL_N", i_ + ("calibration_samples",), "int", "locked"))
    add(ParamSpec("MOC_AXES", ("mocap", "axes"), "enum", "locked", tuple((float(i), a) for i, a in
                                                                       enumerate(_AXES_ENUM))))
    add(ParamSpec("MOC_VEL_CUT_HZ", ("mocap", "velocity_cutoff_hz"), unit="Hz"))
    add(ParamSpec("MOC_TIMEOUT_S", ("mocap", "timeout_s"), unit="s"))
    sa = ("safety",)
    pa = sa + ("prearm",)
    for key, name, unit in (("max_tilt_deg", "SAF_PA_TILT_DEG", "deg"), ("max_gyro_rads", "SAF_PA_GYRO", "rad/s"),
                            ("max_estimator_error_deg", "SAF_PA_EST_DEG", "deg"),
                            ("max_mocap_age_s", "SAF_PA_MOCAGE_S", "s"), ("min_mocap_rate_hz", "SAF_PA_MOC_HZ", "Hz"),
                            ("max_mocap_tilt_error_deg", "SAF_PA_MTLT_DEG", "deg"),
                            ("max_mocap_yaw_rate_error_rads", "SAF_PA_MYAWRATE", "rad/s"),
                            ("max_lateness_p99_us", "SAF_PA_LATE_US", "us")):
        add(ParamSpec(name, pa + (key,), unit=unit))
    for key, name, kind, unit in (("mocap_ride_through_s", "SAF_MOC_RIDE_S", "float", "s"),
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
                                  ("mocap_innovation_m", "SAF_MOC_INNOV_M", "float", "m")):
        add(ParamSpec(name, sa + (key,), kind, unit=unit))
    for bound in ("min", "max"):
        for i, axis in enumerate("XYZ"):
            add(ParamSpec(f"SAF_GF_{bound.upper()}_{axis}", sa + (f"geofence_{bound}_m", i), apply="locked", unit="m"))
    add(ParamSpec("MAV_SYS_ID", ("mavlink", "system_id"), "int", "restart"))
    add(ParamSpec("MAV_HB_TMOUT_S", ("mavlink", "heartbeat_timeout_s"), apply="live", unit="s"))
    add(ParamSpec("MAV_OB_TMOUT_S", ("mavlink", "offboard_timeout_s"), apply="live", unit="s"))
    add(ParamSpec("MAV_MAX_MSGS", ("mavlink", "max_messages_per_tick"), "int", "live"))
    t.extend(OPTIONAL)
    table = tuple(p for p in t if _has(data, p.path))
    names = [p.name for p in table]
    assert len(set(names)) == len(names), "duplicate parameter names"
    assert all(len(n) <= MAX_NAME_LEN and n == n.upper() for n in names), "parameter name too long or lower-case"
    assert all(p.apply in APPLY_KINDS for p in table), "unknown apply kind"
    return table


#: Keys the GCS setpoint source uses if the configuration has them (proposed `mavlink:` keys; skipped otherwise).
OPTIONAL: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TKO_ALT_M", ("mavlink", "takeoff_altitude_m"), apply="live", unit="m"),
    ParamSpec("MIS_TKO_SPD_MPS", ("mavlink", "takeoff_speed_mps"), apply="live", unit="m/s"),
    ParamSpec("MIS_LND_SPD_MPS", ("mavlink", "land_speed_mps"), apply="live", unit="m/s"),
    ParamSpec("MIS_SPEED_MPS", ("mavlink", "cruise_speed_mps"), apply="live", unit="m/s"),
    ParamSpec("MIS_OB_LAND_S", ("mavlink", "offboard_loss_land_s"), apply="live", unit="s"),
)


def overlay_path_for(cfg: Config) -> Path:
    """mavlink.params_overlay resolved against the folder of the first configuration file (config/quad.yaml)."""
    p = Path(cfg.mavlink.params_overlay)
    if p.is_absolute() or not cfg.sources:
        return p
    return Path(cfg.sources[0]).resolve().parent / p


def load_config_with_overlay(paths: Sequence[str | Path]) -> Config:
    """The configuration files with the parameter overlay appended if that file exists: the layering of every
    command, `flightstack.config.load_layered` (kept here for existing callers; the overlay's keys are checked
    there with `check_overlay`)."""
    from flightstack.config import load_layered

    return load_layered(paths)


def _cut(path: Path_) -> Path_:
    """A key path cut at its first list index: lists replace as a whole in an overlay merge, so an override of
    one element is stored (and checked) as the whole list."""
    for n, key in enumerate(path):
        if isinstance(key, int):
            return path[:n]
    return path


def check_overlay(source: str | Path, overrides: Any, table: Sequence[ParamSpec]) -> list[str]:
    """The problems of a parameter overlay: every key in it must be one that MAVLink may set (a parameter of
    `table` that is not read-only). One problem per offending key, in the loader's format
    "<file>: <key>: expected ..., found ..."; [] if the overlay is acceptable (an empty file is)."""
    if overrides is None:
        return []
    if not isinstance(overrides, dict):
        return [f"{source}: expected a mapping of parameter keys at the top level, found {type(overrides).__name__}"]
    roots = {_cut(p.path) for p in table if p.apply != "readonly"}
    readonly = {_cut(p.path): p.name for p in table if p.apply == "readonly"}
    problems: list[str] = []

    def walk(node: dict[Any, Any], prefix: Path_) -> None:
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


def write_atomic(path: Path, text: str) -> None:
    """Replace `path` by `text` so that a reader (or a power cut) sees the old file or the new one, never a mix:
    write a temp file in the same folder, fsync it, rename it over the target, fsync the folder."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    tmp = folder / f".{path.name}.tmp-{os.getpid()}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        data = text.encode("utf-8")
        view = memoryview(data)
        while view:
            n = os.write(fd, view)
            view = view[n:]
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    try:
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


_HEADER = ("# Parameter overlay written by flightstack (MAVLink PARAM_SET). Loaded after the base configuration;\n"
           "# only the keys set through MAVLink (or by hand) are here. Edit with care: it is rewritten on a set.\n")


class ParamStore:
    """The parameter table of one configuration, the current values, and the overlay to persist.

    Parameters
    ----------
    cfg: the running configuration (loaded with its overlay, see `load_config_with_overlay`).
    overlay_path: the overlay YAML to write (None: values change in memory only, nothing is persisted).

    Thread use: `check`, `commit`, `conclude` and `snapshot` run on the control thread; `validate_data` and
    `save_overlay` (module functions) touch only their arguments and may run in a worker thread or process."""

    def __init__(self, cfg: Config, overlay_path: str | Path | None = None):
        self.cfg = cfg
        self.overlay_path = Path(overlay_path) if overlay_path is not None else None
        self._data: dict[str, Any] = config_to_dict(cfg)
        self.table: tuple[ParamSpec, ...] = build_table(self._data)
        self.count = len(self.table)
        self._index = {p.name: i for i, p in enumerate(self.table)}
        self._overrides: dict[str, Any] = {}
        if self.overlay_path is not None and self.overlay_path.exists():
            loaded = read_yaml(self.overlay_path)
            problems = check_overlay(self.overlay_path, loaded, self.table)
            if problems:  # never re-persist (or apply at the next start) a key MAVLink may not set
                raise ConfigError(problems)
            if isinstance(loaded, dict):
                self._overrides = loaded
        self.revision = 0  # commits so far (a debounced writer saves the newest)

    # ------------------------------------------------------------------------------------------- lookup

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def spec(self, index: int) -> ParamSpec:
        return self.table[index]

    def value(self, index: int) -> float:
        """The current value of parameter `index` as the float sent on the wire."""
        spec = self.table[index]
        return spec.encode(_get(self._data, spec.path))

    def value_by_name(self, name: str) -> float:
        i = self._index[name]
        return self.value(i)

    # -------------------------------------------------------------------------------------------- a set

    def check(self, name: str, value: float, param_type: int, armed: bool) -> PendingSet | Rejection:
        """The cheap checks of a PARAM_SET (name, read-only, type, finite, integer/enum, armed lock)."""
        if len(name) >= PARAM_ID_BYTES:
            return Rejection(name, -1, name_too_long(name))
        index = self._index.get(name)
        if index is None:
            return Rejection(name, -1, f"unknown parameter {name}")
        spec = self.table[index]
        if spec.apply == "readonly":
            return Rejection(name, index, f"{name}: read-only over MAVLink (set {loader_key(spec.path)} in the YAML)")
        if param_type != REAL32:
            return Rejection(name, index, f"{name}: type must be REAL32 (9), got {param_type}")
        if not math.isfinite(value):
            return Rejection(name, index, f"{name}: value must be finite, got {value}")
        if armed and spec.apply == "locked":
            return Rejection(name, index, f"{name}: cannot change while armed")
        number = float32_shortest(float(value))
        try:
            yaml_value = spec.decode(number)
        except ValueError as exc:
            return Rejection(name, index, f"{name}: {exc}")
        data = copy.deepcopy(self._data)
        _set(data, spec.path, yaml_value)
        return PendingSet(index, spec, yaml_value, data)

    def validate(self, pending: PendingSet) -> ValidatedSet | Rejection:
        """The loader's full validation of the modified configuration (every range and cross-key rule)."""
        return self.conclude(pending, validate_data(pending.data, self.cfg.sources))

    def conclude(self, pending: PendingSet, outcome: Config | list[str]) -> ValidatedSet | Rejection:
        """Turn what `validate_data` returned (maybe in another process) into the set's result."""
        if isinstance(outcome, Config):
            return ValidatedSet(pending, outcome)
        return Rejection(pending.spec.name, pending.index, self._reason(pending.spec, outcome))

    def commit(self, validated: ValidatedSet) -> Config:
        """Make a validated set current (control thread); returns the previous configuration."""
        p = validated.pending
        old = self.cfg
        self._data = p.data
        self.cfg = validated.cfg
        cut = _cut(p.spec.path)  # lists replace as a whole in an overlay merge
        node = self._overrides
        for key in cut[:-1]:
            nxt = node.get(key)
            if not isinstance(nxt, dict):
                nxt = node[key] = {}
            node = nxt
        node[cut[-1]] = copy.deepcopy(_get(p.data, cut))
        self.revision += 1
        return old

    def set(self, name: str, value: float, armed: bool = False, param_type: int = REAL32) -> ValidatedSet | Rejection:
        """check + validate + commit in one call (tests and tools; the endpoint splits them across threads)."""
        pending = self.check(name, value, param_type, armed)
        if isinstance(pending, Rejection):
            return pending
        result = self.validate(pending)
        if isinstance(result, ValidatedSet):
            self.commit(result)
        return result

    # ------------------------------------------------------------------------------------------ persist

    def snapshot(self) -> tuple[int, dict[str, Any]]:
        """(revision, a copy of the overlay's content) to persist with `save` / `save_overlay`."""
        return self.revision, copy.deepcopy(self._overrides)

    def overlay_text(self) -> str:
        return overlay_text(self._overrides)

    def save(self, overrides: dict[str, Any]) -> None:
        """Write the overlay atomically (any thread). No-op without an overlay path."""
        if self.overlay_path is not None:
            save_overlay(self.overlay_path, overrides)

    def _reason(self, spec: ParamSpec, problems: list[str]) -> str:
        """The loader's problem about this key (or the first one), with the parameter name in front:
        "<config>: control.attitude.roll.beta: expected <= 1, found 1.5" -> "ATT_R_BETA: expected <= 1, ..."."""
        key = loader_key(spec.path)
        mine = [p for p in problems if f": {key}: " in p] or list(problems)
        parts = mine[0].split(": ", 2)
        if len(parts) == 3:
            _, where, rest = parts
            return f"{spec.name}: {rest}" if where == key else f"{spec.name}: {where}: {rest}"
        return f"{spec.name}: {mine[0]}"


def validate_data(data: dict[str, Any], sources: Sequence[str] = ()) -> Config | list[str]:
    """`from_dict` as a plain function (picklable, so it can run in a worker process): the new Config, or the
    loader's list of problems."""
    try:
        return from_dict(data, sources=tuple(sources))
    except ConfigError as exc:
        return list(exc.problems)


def overlay_text(overrides: dict[str, Any]) -> str:
    return _HEADER + yaml.safe_dump(overrides, sort_keys=False, default_flow_style=False)


def save_overlay(path: str | Path, overrides: dict[str, Any]) -> None:
    """Serialise and write the overlay atomically (a plain function: may run in a worker process)."""
    write_atomic(Path(path), overlay_text(overrides))


def loader_key(path: Path_) -> str:
    """A key path as the loader names it in its problems: vehicle.motors[0].position_m[1]."""
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else str(key))
    return out
