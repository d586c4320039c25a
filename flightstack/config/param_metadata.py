"""Parameter metadata, generated from one source: the parameter table (`params_table.build_table`: name, YAML key,
how a change applies, unit) and the schema's declarations (`schema.spec`: the range, the unit scale), with the
configuration's value as the default. `flightstack params --json` prints it in QGroundControl's parameter-metadata
schema (version 1: a `parameters` array of {name, type, shortDesc, longDesc, units, min, max, default,
rebootRequired, group[, values]}; type "Float" because every parameter travels as REAL32), `--markdown` as the
README's parameter table (a test checks they agree).

Ranges are in YAML units (degrees where the key says `_deg`: the schema's radians divided by the unit scale). An
open end of a range (a gain exponent in (0, 1]) is given as its bound, with "(exclusive)" in the description: QGC
reads min/max as inclusive, and the vehicle still refuses the bound itself. `default` is the configuration's own
value (the base files without tuned overlays when the caller loads it so: `flightstack params` does).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from flightstack.config.loader import config_to_dict
from flightstack.config.params_table import ParamSpec, build_table, get_path, loader_key
from flightstack.config.schema import field_spec

#: Parameters renamed to fit MAVLink's 15-character names (new name -> old name): a ground station's saved file
#: of the old names needs them renamed; an overlay YAML holds keys, not names, and carries over.
RENAMED_FROM: dict[str, str] = {
    "ATT_ASMC_R_GAM": "ATT_ASMC_R_GAMMA", "ATT_ASMC_P_GAM": "ATT_ASMC_P_GAMMA", "ATT_ASMC_Y_GAM": "ATT_ASMC_Y_GAMMA",
    "POS_ASMC_X_GAM": "POS_ASMC_X_GAMMA", "POS_ASMC_Y_GAM": "POS_ASMC_Y_GAMMA", "POS_ASMC_Z_GAM": "POS_ASMC_Z_GAMMA",
    "POS_TILTMAX_DEG": "POS_TILT_MAX_DEG", "SAF_PA_MOCAGE_S": "SAF_PA_MOC_AGE_S", "SAF_PA_MTLT_DEG": "SAF_PA_MTILT_DEG",
    "SAF_PA_MYAWRATE": "SAF_PA_MYAW_RATE", "MAV_HB_TMOUT_S": "MAV_HB_TIMEOUT_S", "MAV_OB_TMOUT_S": "MAV_OB_TIMEOUT_S",
    "MIS_LND_SPD_MPS": "MIS_LAND_SPD_MPS",
}

#: What each apply kind means, for the descriptions.
APPLY_TEXT = {"live": "applied at the next tick", "restart": "applied at the next start",
              "locked": "applied at the next start; refused while armed",
              "readonly": "read-only over MAVLink: set it in the YAML"}


@dataclass(frozen=True)
class ParamMeta:
    """One parameter's metadata (YAML units). lo_open/hi_open: that end of the range is excluded."""

    name: str
    key: str
    apply: str
    units: str
    min: float | None
    max: float | None
    default: float
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[tuple[float, Any], ...] = ()
    renamed_from: str = ""

    @property
    def description(self) -> str:
        rng = ""
        if self.choices:
            rng = "; one of " + ", ".join(f"{n:g} = {c}" for n, c in self.choices)
        elif self.min is not None or self.max is not None:
            lo = "-inf" if self.min is None else f"{self.min:g}"
            hi = "inf" if self.max is None else f"{self.max:g}"
            rng = f"; range {'(' if self.lo_open else '['}{lo}, {hi}{')' if self.hi_open else ']'}"
            if self.lo_open or self.hi_open:
                rng += " (exclusive)"
        return f"{self.key}: {APPLY_TEXT[self.apply]}{rng}"


def _spec_at(cfg: Any, path: tuple) -> dict[str, Any] | None:
    """The schema declaration (`spec`) of the YAML key path in the Config object, or None."""
    obj, spec = cfg, None
    for i, key in enumerate(path):
        if isinstance(key, int):
            if spec is not None and spec.get("items"):
                lo, hi = spec["items"][key]
                spec = {**spec, "lo": lo, "hi": hi, "items": None}
            obj = obj[key]
            continue
        if not dataclasses.is_dataclass(obj):
            return None
        for f in dataclasses.fields(obj):
            s = field_spec(type(obj), f)
            if (s.get("yaml_key") or f.name) == key:
                obj, spec = getattr(obj, f.name), s
                break
        else:
            return None
    return spec


def _meta(cfg: Any, data: dict[str, Any], p: ParamSpec) -> ParamMeta:
    spec = _spec_at(cfg, p.path) or {}
    scale = spec.get("scale") or 1.0
    lo, hi = spec.get("lo"), spec.get("hi")
    if p.kind == "enum":
        lo, hi = min(n for n, _ in p.choices), max(n for n, _ in p.choices)
    else:
        lo = None if lo is None else lo / scale
        hi = None if hi is None else hi / scale
    return ParamMeta(p.name, loader_key(p.path), p.apply, p.unit, lo, hi, p.encode(get_path(data, p.path)),
                     bool(spec.get("lo_open")) and p.kind != "enum", bool(spec.get("hi_open")) and p.kind != "enum",
                     p.choices if p.kind == "enum" else (), RENAMED_FROM.get(p.name, ""))


def param_metadata(cfg: Any) -> list[ParamMeta]:
    """Every parameter of the configuration, in the table's (index) order."""
    data = config_to_dict(cfg)
    return [_meta(cfg, data, p) for p in build_table(data)]


def _number(v: float) -> float | int:
    """A JSON number QGC reads as a number (integral floats as integers, never NaN)."""
    if not math.isfinite(v):
        raise ValueError(f"not a finite number: {v}")
    v = float(f"{v:.7g}")  # what a REAL32 holds (30 deg, not the radians' round trip 29.999999999999996)
    return int(v) if v == int(v) and abs(v) < 2 ** 53 else v


def qgc_json(metas: list[ParamMeta]) -> dict[str, Any]:
    """QGroundControl's parameter-metadata document (version 1)."""
    out = []
    for m in metas:
        entry: dict[str, Any] = {"name": m.name, "type": "Float", "shortDesc": m.key, "longDesc": m.description,
                                 "default": _number(m.default), "rebootRequired": m.apply in ("restart", "locked"),
                                 "group": m.name.split("_", 1)[0], "category": "Standard"}
        if m.units:
            entry["units"] = m.units
        if m.min is not None:
            entry["min"] = _number(m.min)
        if m.max is not None:
            entry["max"] = _number(m.max)
        if m.choices:
            entry["values"] = [{"value": _number(n), "description": str(c)} for n, c in m.choices]
        out.append(entry)
    return {"version": 1, "parameters": out}


#: The header of the README's generated parameter table.
MARKDOWN_HEADER = "| MAVLink name | YAML key | applies | unit | min | max | default | renamed from |"


def markdown(metas: list[ParamMeta]) -> str:
    """The README's parameter table (one row per parameter, in index order)."""

    def num(v: float | None, open_end: bool) -> str:
        return "" if v is None else f"{v:g}" + (" (excl.)" if open_end else "")

    rows = [MARKDOWN_HEADER, "|---|---|---|---|---|---|---|---|"]
    for m in metas:
        default = f"{m.default:g}" + (f" ({dict(m.choices)[m.default]})" if m.choices else "")
        renamed = f"`{m.renamed_from}`" if m.renamed_from else ""
        rows.append(f"| `{m.name}` | `{m.key}` | {m.apply} | {m.units} | {num(m.min, m.lo_open)} | "
                    f"{num(m.max, m.hi_open)} | {default} | {renamed} |")
    return "\n".join(rows) + "\n"
