"""The configuration's parameters over MAVLink: the store, the PARAM_VALUE encoding, persistence to the overlay.

The table itself (names, YAML key paths, live/restart/locked/readonly, units, the overlay rule) describes the
configuration and lives in `flightstack.config.params_table`; its names are re-exported here for callers. Every
parameter travels as MAV_PARAM_TYPE_REAL32 (see that module for why integers and enumerations are floats).

The table is fixed when the store is built (the count and the index -> name mapping must not change after a
client has synchronised). A set is checked cheaply first (name, type, finite, integer, armed lock), then validated
by `flightstack.config.from_dict` on a modified copy of the whole configuration, so every cross-key rule of the
loader applies and a refusal names the key. Accepted values are persisted to the overlay YAML (only the keys that
were set, merged into whatever the file held), written atomically: temp file, fsync, rename, fsync of the folder.

How a value takes effect (`ParamSpec.apply`): "live" now (the gains of the running controller kind go through the
controllers' bumpless `set_gains`; gains of a kind that is not running are saved and used when that kind is
selected), "restart" at the next start, "locked" at the next start and refused while armed, "readonly" never
settable over MAVLink (the output pulses: change them in the YAML).

The overlay holds only keys MAVLink may set. An overlay that holds any other key (an old overlay from before a
parameter became read-only, a hand edit) is refused when the configuration is loaded (`check_overlay`), naming
the file and the key, instead of being applied or silently re-persisted.
"""

from __future__ import annotations

import copy
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from flightstack.config import (Config, ConfigError, config_to_dict, from_dict, load_layered, params_overlay_path,
                                read_yaml)
# The table describes the configuration; its names stay importable from here for existing callers.
from flightstack.config.params_table import (APPLY_KINDS, MAX_NAME_LEN, REAL32, KeyPath,  # noqa: F401
                                             ParamSpec, build_table, check_overlay, cut_at_list, get_path,
                                             loader_key, set_path)
from flightstack.io.atomic import write_atomic  # the overlay's writer (also importable from here)

#: param_id is char[16] on the wire (MAX_NAME_LEN is one shorter, so that a 16-byte id is always a truncation).
PARAM_ID_BYTES = 16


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


def overlay_path_for(cfg: Config) -> Path:
    """mavlink.params_overlay resolved against the folder of the first configuration file (config/quad.yaml):
    `flightstack.config.params_overlay_path`."""
    return params_overlay_path(cfg)


def load_config_with_overlay(paths: Sequence[str | Path]) -> Config:
    """The configuration files with the parameter overlay appended if that file exists: the layering of every
    command, `flightstack.config.load_layered` (kept here for existing callers; the overlay's keys are checked
    there with `check_overlay`)."""
    return load_layered(paths)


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
        return spec.encode(get_path(self._data, spec.path))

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
        set_path(data, spec.path, yaml_value)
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
        cut = cut_at_list(p.spec.path)  # lists replace as a whole in an overlay merge
        node = self._overrides
        for key in cut[:-1]:
            nxt = node.get(key)
            if not isinstance(nxt, dict):
                nxt = node[key] = {}
            node = nxt
        node[cut[-1]] = copy.deepcopy(get_path(p.data, cut))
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
        "<config>: control.attitude.ftsmc.roll.beta: expected <= 1, found 1.5" -> "ATT_R_BETA: expected <= 1, ..."."""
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
