"""Building a `Config` from parsed YAML: every key checked against the schema, every problem collected.

Several files may be given: each later file overrides the keys of the earlier ones (mappings merge key by key;
lists and scalars replace), so a user tunes with a small overlay instead of a copy of the whole file. The loader
reports *all* problems at once, each naming the file that set the value, the key path (e.g.
``control.attitude.ftsmc.roll.beta``), what was expected and what was found; for a rule between keys, the file named
is the last one in the layering that set any of them (the overlay that made them disagree).

Checks, in order: the schema (`_Builder`: types, ranges, required and unknown keys; a key of an older layout is
named with its new place, `MOVED_KEYS`), then the rules between keys and the objects the runtime builds
(`flightstack.config.checks`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

from flightstack.config.checks import check_runtime_objects, check_semantics
from flightstack.config.errors import CONTROL_CHARS, ConfigError, describe, key_text
from flightstack.config.reading import MAX_LIST_ITEMS, MAX_STR_CHARS, read_yaml
from flightstack.config.schema import MOVED_KEYS, MOVED_WHY, Config, field_spec, schema_fields, yaml_key


class _Builder:
    """Builds schema objects from plain data and collects every problem (`problems`) instead of raising.

    origin: key path -> the file that set it last; order: the files in layering order."""

    def __init__(self, origin: dict[str, str], order: Sequence[str] = ()):
        self.problems: list[str] = []
        self.origin = origin
        self.order = {src: i for i, src in enumerate(order)}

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

    # ------------------------------------------------------------------------------------------- mappings

    def build(self, cls: type, data: Any, path: str) -> Any:
        """An instance of schema class `cls` from mapping `data` at key `path`, or None (problems recorded)."""
        if not isinstance(data, dict):
            self.problem(path or "<top>", f"a mapping of {', '.join(f.name for f in schema_fields(cls))}",
                         describe(data))
            return None
        known = {yaml_key(cls, f): (f, field_spec(cls, f)) for f in schema_fields(cls)}
        for key in data:
            if key not in known:
                self._unknown_key(path, key, sorted(known))
        hints = typing.get_type_hints(cls)
        values = {}
        for key, (f, md) in known.items():
            sub = join(path, key)
            if key in data:
                values[f.name] = self.value(hints[f.name], data[key], sub, md)
            elif f.default is not dataclasses.MISSING:
                values[f.name] = f.default
            elif not any(new.startswith(sub + ".") for old, new in MOVED_KEYS.items() if _has_key(data, old, path)):
                self.problem(sub, "this key (it is required)", "nothing")  # (unless an old key said where it went)
        if any(v is None for v in values.values()) or len(values) < len(known):
            return None
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            # a rule across the keys of this mapping: name the last file that set any of them (an overlay)
            self.problem(path or "<top>", "a consistent set of values", str(exc),
                         involves=[join(path, key_text(k)) for k in data])
            return None

    def _unknown_key(self, path: str, key: Any, known: list[str]) -> None:
        sub = join(path, key_text(key))
        moved = MOVED_KEYS.get(sub)
        if moved is not None:
            self.problem(sub, f"{moved} ({MOVED_WHY})", "the key of an earlier layout here")
        else:
            self.problem(sub, f"one of the keys {known}", "an unknown key")

    # -------------------------------------------------------------------------------------------- values

    def value(self, tp: Any, raw: Any, path: str, md: dict[str, Any]) -> Any:
        """`raw` checked as type `tp` with the declaration `md`, or None (the problem recorded)."""
        origin = get_origin(tp)
        if dataclasses.is_dataclass(tp):
            return self.build(tp, raw, path)
        if origin is Literal:
            return self._choice(get_args(tp), raw, path)
        if origin is tuple:
            return self._tuple(get_args(tp), raw, path, md)
        if origin in (Union, types.UnionType):
            raise TypeError(f"unions are not supported in the schema ({path})")
        scalar = {bool: self._bool, str: self._str, int: self._int, float: self._float}.get(tp)
        if scalar is None:
            raise TypeError(f"unsupported type {tp!r} at {path}")
        return scalar(raw, path, md)

    def _choice(self, choices: tuple[Any, ...], raw: Any, path: str) -> Any:
        # the type must match too: 250.0 is not the integer 250, true is not 1
        if not any(raw == c and type(raw) is type(c) for c in choices):
            self.problem(path, f"one of {list(choices)}", describe(raw))
            return None
        return raw

    def _tuple(self, args: tuple[Any, ...], raw: Any, path: str, md: dict[str, Any]) -> tuple[Any, ...] | None:
        if not isinstance(raw, (list, tuple)):
            self.problem(path, "a list", describe(raw))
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
        return None if any(v is None for v in out) else tuple(out)

    def _bool(self, raw: Any, path: str, md: dict[str, Any]) -> bool | None:
        if not isinstance(raw, bool):
            self.problem(path, "true or false", describe(raw))
            return None
        return raw

    def _str(self, raw: Any, path: str, md: dict[str, Any]) -> str | None:
        if not isinstance(raw, str):
            self.problem(path, "a string", describe(raw))
        elif len(raw) > MAX_STR_CHARS:
            self.problem(path, f"a string of at most {MAX_STR_CHARS} characters", f"{len(raw)} characters")
        elif CONTROL_CHARS.search(raw):
            self.problem(path, "a one-line string without control characters", describe(raw))
        else:
            return raw
        return None

    def _int(self, raw: Any, path: str, md: dict[str, Any]) -> int | None:
        if isinstance(raw, bool) or not isinstance(raw, int):
            self.problem(path, "an integer", describe(raw))
            return None
        return self._range(raw, path, md)

    def _float(self, raw: Any, path: str, md: dict[str, Any]) -> float | None:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            self.problem(path, "a number", describe(raw))
            return None
        try:
            value = float(raw)
        except OverflowError:  # an integer beyond float range (the reader caps their length, from_dict may not)
            value = math.inf
        if not math.isfinite(value):
            self.problem(path, "a finite number", describe(raw))
            return None
        checked = self._range(value, path, md)
        return None if checked is None else checked * md.get("scale", 1.0)

    def _range(self, value: float, path: str, md: dict[str, Any]) -> Any:
        """`value` (in YAML units) if it is inside the declared range, else None (the problem recorded)."""
        lo, hi = md.get("lo"), md.get("hi")
        scale = md.get("scale", 1.0) or 1.0
        if lo is not None:
            lo_y = lo / scale
            if value < lo_y or (md.get("lo_open") and value == lo_y):
                self.problem(path, f"{'>' if md.get('lo_open') else '>='} {lo_y:.6g}", describe(value))
                return None
        if hi is not None:
            hi_y = hi / scale
            if value > hi_y or (md.get("hi_open") and value == hi_y):
                self.problem(path, f"{'<' if md.get('hi_open') else '<='} {hi_y:.6g}", describe(value))
                return None
        return value


def _has_key(data: dict[Any, Any], full: str, path: str) -> bool:
    """Whether mapping `data`, at key path `path`, holds the key whose full path is `full`."""
    return full.startswith(path + ".") and full[len(path) + 1:] in data if path else full in data


def join(path: str, key: str) -> str:
    """The key path of `key` inside `path` ("" is the top)."""
    return f"{path}.{key}" if path else key


# ------------------------------------------------------------------------------------------------ merging


def _merge(base: Any, over: Any, src: str, path: str, origin: dict[str, str]) -> Any:
    """Overlay ``over`` onto ``base``: mappings merge key by key; everything else replaces."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for key, value in over.items():
            out[key] = _merge(base.get(key), value, src, join(path, key_text(key)), origin)
        return out
    _mark(over, src, path, origin)
    return over


def _mark(value: Any, src: str, path: str, origin: dict[str, str]) -> None:
    origin[path] = src
    if isinstance(value, dict):
        for key, sub in value.items():
            _mark(sub, src, join(path, key_text(key)), origin)


def merge_documents(docs: list[tuple[str, Any]]) -> tuple[Any, dict[str, str]]:
    """Merge parsed files in order (later keys override earlier ones) and record which file set each key."""
    origin: dict[str, str] = {}
    merged: Any = {}
    for src, data in docs:
        if not isinstance(data, dict):
            raise ConfigError([f"{src}: <top>: expected a mapping of "
                               f"{', '.join(f.name for f in schema_fields(Config))}, found {describe(data)}"])
        if not origin:
            origin[""] = src
            _mark(data, src, "", origin)
            merged = data
        else:
            merged = _merge(merged, data, src, "", origin)
    return merged, origin


# ------------------------------------------------------------------------------------------------ loading


def from_dict(data: dict[str, Any], origin: dict[str, str] | None = None, sources: tuple[str, ...] = ()) -> Config:
    """Build and validate a Config from already-parsed YAML data (used by the loader and by parameter sets)."""
    builder = _Builder(origin or {"": "<config>"}, sources)
    cfg = builder.build(Config, data, "")
    if cfg is not None:
        check_semantics(cfg, builder.problem)
        if not builder.problems:
            check_runtime_objects(cfg, builder.problem)
    if builder.problems or cfg is None:
        raise ConfigError(builder.problems or ["<config>: invalid configuration"])
    return dataclasses.replace(cfg, sources=sources)


def as_path_list(paths: str | Path | Sequence[str | Path]) -> list[str]:
    """One path or several, as a list of strings."""
    if isinstance(paths, (str, Path)):
        return [str(paths)]
    return [str(p) for p in paths]


def load_docs(docs: list[tuple[str, Any]]) -> Config:
    """The Config of parsed files (name, data), merged in order."""
    if all(isinstance(d, dict) and not d for _, d in docs):
        names = ", ".join(f.name for f in schema_fields(Config))
        raise ConfigError([f"{docs[0][0]}: <top>: expected a mapping of {names}, found an empty file"])
    merged, origin = merge_documents(docs)
    return from_dict(merged, origin, tuple(src for src, _ in docs))


def load_config(paths: str | Path | Sequence[str | Path]) -> Config:
    """Load exactly these files (a base file, then overlays: later files override earlier keys).

    The commands load with `load_layered` (which adds the optional and parameter overlays and checks the files
    the configuration names); this is the schema alone, for tools and tests."""
    names = as_path_list(paths)
    if not names:
        raise ConfigError(["no configuration file given"])
    return load_docs([(p, read_yaml(p)) for p in names])


def config_to_dict(cfg: Any) -> Any:
    """The inverse of the loader: a plain structure with YAML keys and YAML units (degrees where _deg)."""
    if dataclasses.is_dataclass(cfg):
        out: dict[str, Any] = {}
        for f in schema_fields(type(cfg)):
            md = field_spec(type(cfg), f)
            value = getattr(cfg, f.name)
            scale = md.get("scale", 1.0) or 1.0
            if scale != 1.0:
                value = _unscale(value, scale)
            out[md.get("yaml_key") or f.name] = config_to_dict(value)
        return out
    if isinstance(cfg, tuple):
        return [config_to_dict(v) for v in cfg]
    return cfg


def _unscale(value: Any, scale: float) -> Any:
    if isinstance(value, tuple):
        return tuple(_unscale(v, scale) for v in value)
    return value / scale
