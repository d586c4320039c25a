"""The campaign file: its schema, and its validation with every problem named (file, key, expected, found).

A campaign file (YAML) holds:

- ``name`` (str, optional; default the file's stem);
- ``base``: the configuration files (a path or a list, relative to the campaign file; default config/quad.yaml),
  layered as ``--config`` layers them (later files override keys);
- ``mission``: a built-in mission name or a mission YAML file (relative to the campaign file); default hover;
- ``duration_s`` (optional, s of simulated time from the start of the loops): the flight is landed then if the
  mission has not ended; ``timeout_s`` (default 120 s): the time-out of a mission that does not end;
- ``set``: fixed overrides of configuration keys, ``{dotted.key: value}`` (list items by index: ``key.0``);
- ``faults``: fixed faults as ``flightstack sitl --fault`` specs (``KIND@T[:DURATION[:ARG]]``);
- ``sweep``: the axes. ``grid: {key: [values]}`` (every combination), ``list: [{key: value, ...}]`` (these points),
  ``random: {n, seed, axes: {key: {uniform: [lo, hi]} | {normal: [mean, sd]} | {choice: [values]}}}`` (n points
  drawn from a generator seeded by ``seed``). The kinds multiply (grid x list x random). A key is any
  configuration key, or ``faults.N.t_s`` / ``faults.N.duration_s`` / ``faults.N.arg`` (the N-th fault of
  ``faults``);
- ``seeds``: a count (seeds 1..N), a list of seeds, or ``{start, count}``; every cell flies every seed;
- ``worst_by`` (a metric, default ``track_hold_mean_m``) and ``worst_n`` (default 3): the worst seeds reported;
- ``log`` (bool, default false): write each flight's log next to the results.

Validation collects every problem before refusing the file: unknown keys, wrong types, an axis key the
configuration does not have, and each axis value applied alone to the base configuration through the
configuration loader (so a value out of its range is named as the loader names it, with the campaign file and
the axis key in front).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightstack.config import ConfigError, config_to_dict, from_dict, merge_documents, read_yaml
from flightstack.config.errors import describe

TOP_KEYS = ("name", "base", "mission", "duration_s", "timeout_s", "set", "faults", "sweep", "seeds", "worst_by",
            "worst_n", "log")
SWEEP_KINDS = ("grid", "list", "random")
DISTRIBUTIONS = ("uniform", "normal", "choice")
FAULT_FIELDS = ("t_s", "duration_s", "arg")
MAX_RUNS = 1_000_000  # a campaign larger than this is a typo (a grid of 20 axes), not a plan
DEFAULT_WORST_BY = "track_hold_mean_m"


class CampaignError(Exception):
    """A campaign file that cannot be flown; `problems` holds one line per problem (FILE: KEY: expected, found)."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


@dataclass(frozen=True)
class Axis:
    """One swept key of a random sample: its distribution and that distribution's arguments."""

    key: str
    kind: str  # uniform | normal | choice
    args: tuple[Any, ...]


@dataclass(frozen=True)
class Campaign:
    """A validated campaign (the module docstring gives each field). `base_doc` is the merged configuration
    document (plain YAML data), so a worker on another machine needs no file of this one."""

    path: str
    name: str
    base_doc: dict[str, Any]
    base_sources: tuple[str, ...]
    mission: str  # a built-in name, or the absolute path of a mission file
    mission_doc: Any  # the mission file's parsed YAML (None for a built-in)
    duration_s: float | None
    timeout_s: float
    fixed: dict[str, Any]
    faults: tuple[str, ...]
    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    points: tuple[dict[str, Any], ...]
    random_n: int
    random_seed: int
    random_axes: tuple[Axis, ...]
    seeds: tuple[int, ...]
    worst_by: str = DEFAULT_WORST_BY
    worst_n: int = 3
    log: bool = False
    swept_keys: tuple[str, ...] = field(default=())

    @property
    def n_cells(self) -> int:
        n = 1
        for _, values in self.grid:
            n *= len(values)
        return n * max(1, len(self.points)) * max(1, self.random_n)


class _Problems:
    def __init__(self, file: str):
        self.file = file
        self.lines: list[str] = []

    def add(self, key: str, expected: str, found: Any) -> None:
        self.lines.append(f"{self.file}: {key}: expected {expected}, found {describe(found)}")


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file. Raises CampaignError with every problem found."""
    p = Path(path)
    file = str(path)
    try:
        doc = read_yaml(p)
    except ConfigError as exc:
        raise CampaignError(exc.problems) from None
    pr = _Problems(file)
    if not isinstance(doc, dict):
        pr.add("<top>", f"a mapping of {', '.join(TOP_KEYS)}", doc)
        raise CampaignError(pr.lines)
    for key in doc:
        if key not in TOP_KEYS:
            pr.add(str(key), f"one of {', '.join(TOP_KEYS)}", key)
    folder = p.resolve().parent
    base_doc, sources = _base(doc.get("base"), folder, pr)
    mission, mission_doc = _mission(doc.get("mission", "hover"), folder, pr)
    duration = _seconds(doc, "duration_s", None, pr)
    timeout = _seconds(doc, "timeout_s", 120.0, pr)
    faults = _faults(doc.get("faults", []), pr)
    fixed = _mapping(doc.get("set", {}), "set", pr)
    grid, points, rnd = _sweep(doc.get("sweep", {}), pr)
    seeds = _seeds(doc.get("seeds", 1), pr)
    worst_by = doc.get("worst_by", DEFAULT_WORST_BY)
    if not isinstance(worst_by, str) or not worst_by:
        pr.add("worst_by", "a metric name", worst_by)
        worst_by = DEFAULT_WORST_BY
    worst_n = doc.get("worst_n", 3)
    if isinstance(worst_n, bool) or not isinstance(worst_n, int) or not 0 <= worst_n <= 100:
        pr.add("worst_n", "an integer 0..100", worst_n)
        worst_n = 3
    log = doc.get("log", False)
    if not isinstance(log, bool):
        pr.add("log", "true or false", log)
        log = False
    name = doc.get("name", p.stem)
    if not isinstance(name, str) or not name:
        pr.add("name", "a non-empty string", name)
        name = p.stem
    n_random, rnd_seed, rnd_axes = rnd
    camp = Campaign(file, name, base_doc or {}, sources, mission, mission_doc, duration, timeout, fixed,
                    tuple(faults), grid, points, n_random, rnd_seed, rnd_axes, seeds, worst_by, worst_n, log)
    if base_doc is not None:
        _check_values(camp, pr)
    if not pr.lines and camp.n_cells * len(seeds) > MAX_RUNS:
        pr.add("sweep", f"at most {MAX_RUNS} runs (cells x seeds)", f"{camp.n_cells} x {len(seeds)}")
    if pr.lines:
        raise CampaignError(pr.lines)
    swept = tuple(dict.fromkeys([k for k, _ in grid] + [k for pt in points for k in pt]
                                + [a.key for a in rnd_axes]))
    return dataclasses.replace(camp, swept_keys=swept)


def _base(value: Any, folder: Path, pr: _Problems) -> tuple[dict[str, Any] | None, tuple[str, ...]]:
    if value is None:
        from flightstack.config import default_config_path

        names = [str(default_config_path())]
    elif isinstance(value, str):
        names = [value]
    elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
        names = list(value)
    else:
        pr.add("base", "a configuration file or a non-empty list of them", value)
        return None, ()
    paths = [str(Path(n) if Path(n).is_absolute() else folder / n) for n in names]
    try:
        docs = [(q, read_yaml(q)) for q in paths]
        merged, origin = merge_documents(docs)
        cfg = from_dict(merged, origin, tuple(paths))
    except ConfigError as exc:
        pr.lines += [f"{pr.file}: base: {line}" for line in exc.problems]
        return None, ()
    # The whole configuration (every key, defaults included), so any key can be swept.
    return config_to_dict(cfg), tuple(paths)


def _mission(value: Any, folder: Path, pr: _Problems) -> tuple[str, Any]:
    from flightstack.setpoints.missions import BUILTIN

    if not isinstance(value, str) or not value:
        pr.add("mission", f"one of {', '.join(BUILTIN)} or a mission YAML file", value)
        return "hover", None
    if value in BUILTIN:
        return value, None
    path = Path(value) if Path(value).is_absolute() else folder / value
    if not path.is_file():
        pr.add("mission", f"one of {', '.join(BUILTIN)} or an existing mission YAML file", value)
        return "hover", None
    from flightstack.setpoints.missions import MissionError, load_mission

    try:
        doc = read_yaml(path)
        load_mission(str(path))  # its phases are checked here, not in every worker
    except ConfigError as exc:
        pr.lines += [f"{pr.file}: mission: {line}" for line in exc.problems]
        return "hover", None
    except MissionError as exc:
        pr.lines.append(f"{pr.file}: mission: {exc}")
        return "hover", None
    return str(path), doc


def _seconds(doc: dict[str, Any], key: str, default: float | None, pr: _Problems) -> float | None:
    value = doc.get(key, default)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        pr.add(key, "a finite number of seconds > 0", value)
        return default
    return float(value)


def _faults(value: Any, pr: _Problems) -> list[str]:
    from sim.world.faults import FaultSpecError, parse_fault

    if not isinstance(value, list):
        pr.add("faults", "a list of KIND@T[:DURATION[:ARG]] specs", value)
        return []
    out = []
    for i, spec in enumerate(value):
        if not isinstance(spec, str):
            pr.add(f"faults.{i}", "a KIND@T[:DURATION[:ARG]] spec", spec)
            continue
        try:
            parse_fault(spec)
        except FaultSpecError as exc:
            pr.add(f"faults.{i}", str(exc).replace("--fault ", "", 1), spec)
            continue
        out.append(spec)
    return out


def _mapping(value: Any, key: str, pr: _Problems) -> dict[str, Any]:
    if not isinstance(value, dict) or not all(isinstance(k, str) and k for k in value):
        pr.add(key, "a mapping of dotted configuration keys to values", value)
        return {}
    return dict(value)


def _sweep(value: Any, pr: _Problems) -> tuple[tuple, tuple, tuple[int, int, tuple[Axis, ...]]]:
    none: tuple[int, int, tuple[Axis, ...]] = (0, 0, ())
    if not isinstance(value, dict):
        pr.add("sweep", f"a mapping of {', '.join(SWEEP_KINDS)}", value)
        return (), (), none
    for kind in value:
        if kind not in SWEEP_KINDS:
            pr.add(f"sweep.{kind}", f"one of {', '.join(SWEEP_KINDS)}", kind)
    grid = []
    for key, values in _mapping(value.get("grid", {}), "sweep.grid", pr).items():
        if not isinstance(values, list) or not values:
            pr.add(f"sweep.grid.{key}", "a non-empty list of values", values)
            continue
        grid.append((key, tuple(values)))
    points = []
    items = value.get("list", [])
    if not isinstance(items, list):
        pr.add("sweep.list", "a list of {key: value} points", items)
        items = []
    for i, pt in enumerate(items):
        if not isinstance(pt, dict) or not pt or not all(isinstance(k, str) and k for k in pt):
            pr.add(f"sweep.list.{i}", "a non-empty mapping of configuration keys to values", pt)
            continue
        points.append(dict(pt))
    return tuple(grid), tuple(points), _random(value.get("random"), pr)


def _random(value: Any, pr: _Problems) -> tuple[int, int, tuple[Axis, ...]]:
    if value is None:
        return 0, 0, ()
    if not isinstance(value, dict):
        pr.add("sweep.random", "a mapping of n, seed, axes", value)
        return 0, 0, ()
    for k in value:
        if k not in ("n", "seed", "axes"):
            pr.add(f"sweep.random.{k}", "one of n, seed, axes", k)
    n, seed = value.get("n"), value.get("seed", 0)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_RUNS:
        pr.add("sweep.random.n", f"an integer 1..{MAX_RUNS}", n)
        n = 0
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= 2**32 - 1:
        pr.add("sweep.random.seed", f"an integer 0..{2**32 - 1}", seed)
        seed = 0
    axes = []
    for key, dist in _mapping(value.get("axes", {}), "sweep.random.axes", pr).items():
        where = f"sweep.random.axes.{key}"
        if not (isinstance(dist, dict) and len(dist) == 1 and next(iter(dist)) in DISTRIBUTIONS):
            pr.add(where, "one of {uniform: [lo, hi]}, {normal: [mean, sd]}, {choice: [values]}", dist)
            continue
        (kind, args), = dist.items()
        if kind == "choice":
            ok = isinstance(args, list) and len(args) >= 1
        else:
            ok = (isinstance(args, list) and len(args) == 2
                  and all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in args)
                  and (args[0] <= args[1] if kind == "uniform" else args[1] >= 0))
        if not ok:
            want = {"uniform": "[lo, hi] with lo <= hi", "normal": "[mean, sd] with sd >= 0",
                    "choice": "a non-empty list of values"}[kind]
            pr.add(f"{where}.{kind}", want, args)
            continue
        axes.append(Axis(key, kind, tuple(args)))
    if not axes and n:
        pr.add("sweep.random.axes", "at least one axis", value.get("axes"))
    return n, seed, tuple(axes)


def _seeds(value: Any, pr: _Problems) -> tuple[int, ...]:
    def seed_ok(s: Any) -> bool:
        return isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= 2**32 - 1

    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= MAX_RUNS:
        return tuple(range(1, value + 1))
    if isinstance(value, list) and value and all(seed_ok(s) for s in value):
        if len(set(value)) != len(value):
            pr.add("seeds", "distinct seeds", value)
        return tuple(value)
    if isinstance(value, dict) and set(value) == {"start", "count"}:
        start, count = value["start"], value["count"]
        if seed_ok(start) and isinstance(count, int) and not isinstance(count, bool) and 1 <= count <= MAX_RUNS \
                and start + count - 1 <= 2**32 - 1:
            return tuple(range(start, start + count))
    pr.add("seeds", f"a count 1..{MAX_RUNS}, a list of distinct seeds 0..{2**32 - 1}, or {{start, count}}", value)
    return (1,)


# ------------------------------------------------------------------------------------- applying parameters


def fault_key(key: str) -> tuple[int, str] | None:
    """(index, field) of a `faults.N.FIELD` axis key, else None."""
    parts = key.split(".")
    if len(parts) == 3 and parts[0] == "faults" and parts[1].isdigit() and parts[2] in FAULT_FIELDS:
        return int(parts[1]), parts[2]
    return None


def set_key(doc: Any, key: str, value: Any) -> None:
    """Set the dotted configuration key in the plain document `doc` (list items by index). Raises KeyError with
    the part of the key that does not exist."""
    parts = key.split(".")
    node = doc
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, dict) and part in node:
            if last:
                node[part] = value
            else:
                node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            if last:
                node[int(part)] = value
            else:
                node = node[int(part)]
        else:
            raise KeyError(".".join(parts[: i + 1]))


def apply_params(base_doc: dict[str, Any], params: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of the configuration document with the configuration keys of `params` set (fault keys are
    not configuration keys: `flight.faults_for` applies them)."""
    import copy

    doc = copy.deepcopy(base_doc)
    for key, value in params.items():
        if fault_key(key) is None:
            set_key(doc, key, value)
    return doc


def apply_faults(specs: tuple[str, ...], params: dict[str, Any]) -> list[str]:
    """The fault specs with the `faults.N.FIELD` parameters substituted."""
    parts = [s.partition("@") for s in specs]
    fields = [dict(zip(FAULT_FIELDS, (rest.split(":") + ["", ""])[:3])) for _, _, rest in parts]
    for key, value in params.items():
        fk = fault_key(key)
        if fk is not None:
            fields[fk[0]][fk[1]] = "" if value is None else f"{value}"
    out = []
    for (kind, _, _), f in zip(parts, fields):
        tail = ":".join([f["t_s"], f["duration_s"], f["arg"]]).rstrip(":")
        out.append(f"{kind}@{tail}")
    return out


def _check_values(camp: Campaign, pr: _Problems) -> None:
    """Every axis key exists, and every value (alone, on top of the fixed overrides) loads."""
    from sim.world.faults import FaultSpecError, parse_fault

    try:
        fixed_doc = apply_params(camp.base_doc, camp.fixed)
    except KeyError as exc:
        pr.add(f"set.{exc.args[0]}", "a key of the base configuration", "no such key")
        return
    bad = _load_problems(fixed_doc)
    if bad:
        pr.lines += [f"{pr.file}: set: {line}" for line in bad]
        return
    trials: list[tuple[str, str, Any]] = [(f"sweep.grid.{k}", k, v) for k, vs in camp.grid for v in vs]
    points: list[tuple[str, dict[str, Any]]] = []  # a list point's configuration keys load together
    for i, pt in enumerate(camp.points):
        trials += [(f"sweep.list.{i}.{k}", k, v) for k, v in pt.items() if k.startswith("faults.")]
        config_keys = {k: v for k, v in pt.items() if not k.startswith("faults.")}
        if config_keys:
            points.append((f"sweep.list.{i}", config_keys))
    for a in camp.random_axes:
        values = a.args if a.kind == "choice" else a.args[:1] if a.kind == "normal" else a.args
        trials += [(f"sweep.random.axes.{a.key}", a.key, v) for v in values]
    checked: set[str] = set()
    for where, key, value in trials:
        fk = fault_key(key)
        if key.startswith("faults."):
            if fk is None or fk[0] >= len(camp.faults):
                pr.add(where, f"faults.N.{{{','.join(FAULT_FIELDS)}}} with N < {len(camp.faults)} "
                              "(the faults listed)", key)
                continue
            try:
                parse_fault(apply_faults(camp.faults, {key: value})[fk[0]])
            except FaultSpecError as exc:
                pr.add(where, str(exc).replace("--fault ", "", 1), value)
            continue
        _check_params(fixed_doc, where, {key: value}, describe(value), checked, pr)
    for where, params in points:
        _check_params(fixed_doc, where, params, describe(params), checked, pr)


def _check_params(fixed_doc: dict[str, Any], where: str, params: dict[str, Any], shown: str, checked: set[str],
                  pr: _Problems) -> None:
    """`params` on top of the fixed overrides load (a key that does not exist is said once per place)."""
    try:
        doc = apply_params(fixed_doc, params)
    except KeyError as exc:
        if where not in checked:
            checked.add(where)
            pr.add(where, "a key of the configuration", f"no key {exc.args[0]}")
        return
    bad = _load_problems(doc)
    if bad:
        pr.lines += [f"{pr.file}: {where} = {shown}: {line}" for line in bad]


def _load_problems(doc: dict[str, Any]) -> list[str]:
    try:
        from_dict(doc, {"": "<campaign base>"})
    except ConfigError as exc:
        return list(exc.problems)
    return []
