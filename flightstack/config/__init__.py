"""YAML configuration -> frozen, typed objects in SI units.

Every parameter is declared once, with its type, unit and range; loading ends in a `Config` or in a `ConfigError`
whose every line is ``FILE: KEY: expected ..., found ...`` (or ``FILE: line N: ...``). Configuration can never
crash, hang or endanger the stack: whatever a file holds, a command ends in a clear problem list.

The package, in the order a file travels through it:

- `reading`: bounded YAML reading (regular files only, size, UTF-8, nesting depth, node count with aliases at
  their full size, integer length, duplicate keys).
- `schema`: the frozen dataclasses, each class's ranges and why; ``_deg`` keys become ``_rad`` fields.
- `loader`: merging files (later keys override), building and range-checking every key (`from_dict`,
  `load_config`), and the inverse (`config_to_dict`).
- `checks`: the rules between keys, and the objects the runtime builds from the configuration built once
  (anything they refuse is a problem naming the key, never an exception at start-up).
- `build`: the allocation, thrust curve and controllers built from a configuration (the runtime's and the
  check's one definition).
- `layers`: `load_layered`, the one way every command layers its files (base, overlays, the optional files, the
  persisted parameter overlay) and checks the files the configuration names.
- `params_table`: the MAVLink parameter names, YAML paths, apply kinds and units of the configuration.
- `keyfile`: the signing key file, read by the configuration check and by the MAVLink signing.
- `summary`: the one-line summary of a configuration.
- `errors`: `ConfigError`, `BindError`, and how a problem line shows a value.
"""

from flightstack.config.checks import ipv4_problem, link_url_problem
from flightstack.config.errors import BindError, ConfigError
from flightstack.config.layers import default_config_path, load_layered, params_overlay_path
from flightstack.config.loader import config_to_dict, from_dict, load_config, merge_documents
from flightstack.config.reading import (MAX_DEPTH, MAX_FILE_BYTES, MAX_INT_CHARS, MAX_LIST_ITEMS, MAX_NODES,
                                        MAX_STR_CHARS, parse_yaml, read_regular_file, read_yaml)
from flightstack.config.schema import (
    DEG, GEOFENCE_XY_LIMIT_M, GEOFENCE_Z_RANGE_M, IMU_RATES_HZ, LINK_SCHEMES, MAX_LINKS, MAX_MOTORS, MIN_ARM_M, MIN_BAND,
    MOVED_KEYS, PULSE_MAX_RANGE_US, PULSE_MIN_RANGE_US, PULSE_SPAN_MIN_US, TAKEOFF_BOX_MAX_M, TAKEOFF_BOX_MIN_M,
    AttitudeAsmc, AttitudeConfig, AttitudeFtsmc, AttitudePid, AuthorityConfig, Config, ControlConfig, DescentConfig,
    EstimatorConfig, GustConfig, ImuConfig, LoopsConfig, MavlinkConfig, MocapConfig, MotorConfig, OutputConfig,
    PositionAsmc, PositionConfig, PositionFtsmc, PositionPid, PreArmConfig, PwmConfig, SafetyConfig, SimConfig,
    SimDisturbanceConfig, SimGroundConfig, SimImuConfig, SimMocapConfig, SimPlantConfig, SimPwmConfig, VehicleConfig,
    spec)
from flightstack.config.summary import summary

__all__ = [
    "DEG", "GEOFENCE_XY_LIMIT_M", "GEOFENCE_Z_RANGE_M", "IMU_RATES_HZ", "LINK_SCHEMES", "MAX_DEPTH", "MAX_FILE_BYTES",
    "MAX_INT_CHARS", "MAX_LINKS", "MAX_LIST_ITEMS", "MAX_MOTORS", "MAX_NODES", "MAX_STR_CHARS", "MIN_ARM_M",
    "MIN_BAND", "MOVED_KEYS", "PULSE_MAX_RANGE_US", "PULSE_MIN_RANGE_US", "PULSE_SPAN_MIN_US", "TAKEOFF_BOX_MAX_M",
    "TAKEOFF_BOX_MIN_M",
    "AttitudeAsmc", "AttitudeConfig", "AttitudeFtsmc", "AttitudePid", "AuthorityConfig", "BindError", "Config",
    "ConfigError", "ControlConfig", "DescentConfig", "EstimatorConfig", "GustConfig", "ImuConfig", "LoopsConfig",
    "MavlinkConfig", "MocapConfig", "MotorConfig", "OutputConfig", "PositionAsmc", "PositionConfig", "PositionFtsmc",
    "PositionPid", "PreArmConfig", "PwmConfig", "SafetyConfig", "SimConfig", "SimDisturbanceConfig",
    "SimGroundConfig", "SimImuConfig", "SimMocapConfig", "SimPlantConfig", "SimPwmConfig", "VehicleConfig",
    "config_to_dict", "default_config_path", "from_dict", "ipv4_problem", "link_url_problem", "load_config",
    "load_layered", "merge_documents", "params_overlay_path", "parse_yaml", "read_regular_file", "read_yaml",
    "spec", "summary",
]
