"""The layering every command flies with (`load_layered`), and the files the configuration names.

Order: the ``--config`` files (the base, then overlays; each must exist), then the ``--optional-config`` files
that exist (e.g. the tuned parameters of an installed vehicle), then the parameter overlay a ground station saved
(``mavlink.params_overlay``, relative to the first file's folder; from a source checkout, where that would be
inside the tree, ``$XDG_STATE_HOME/flightstack/sitl-params.yaml`` instead) if it exists, or the file given with
``--params`` (none with ``--no-params``). Every start says which tuned files it loaded and what each changed
(`describe_tuned`). A file already loaded is not loaded twice; `Config.sources` lists every file read, in order. The optional files and the parameter overlay hold
tuned parameters, so only keys that MAVLink may set belong there (`params_table.check_overlay`). Then the files
the configuration names are checked: the signing key file must exist, be a regular file readable by its owner
only, and hold 64 hex characters. `flightstack check-config` reads exactly this and says which overlays it loaded.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flightstack.config.errors import CONTROL_CHARS, ConfigError
from flightstack.config.keyfile import KeyFileError, key_path_for, read_key
from flightstack.config.loader import as_path_list, config_to_dict, load_docs, merge_documents
from flightstack.config.params_table import build_table, check_overlay
from flightstack.config.reading import MAX_STR_CHARS, read_yaml
from flightstack.config.schema import Config


def load_layered(paths: str | Path | Sequence[str | Path], *, optional: Sequence[str | Path] = (),
                 params_overlay: bool | str | Path = True, notes: list[str] | None = None) -> Config:
    """The configuration every command flies with (the module docstring gives the order): `paths` (the --config
    files), then the `optional` files that exist, then the parameter overlay if it exists: `params_overlay` True
    the default one (`params_overlay_path`), a path that file (--params FILE), False none (--no-params). `notes`
    (if given) receives one line per tuned-parameter file loaded, saying what it changed (`describe_tuned`).
    Raises ConfigError with every problem."""
    names = as_path_list(paths)
    if not names:
        raise ConfigError(["no configuration file given"])
    docs = [(p, read_yaml(p)) for p in names]
    tuned: list[str] = []  # files of tuned parameters: only keys MAVLink may set belong there
    for p in optional:
        _add_if_present(docs, tuned, str(p), "an --optional-config file")
    if params_overlay is True:
        overlay = _params_overlay_name(docs)
        if overlay is not None:
            _add_if_present(docs, tuned, str(_redirected(relative_to_first(overlay, names[0]))),
                            "the parameter overlay named by mavlink.params_overlay")
    elif params_overlay:
        _add_if_present(docs, tuned, str(params_overlay), "the parameter file given with --params")
    cfg = load_docs(docs)
    _, origin = merge_documents(docs)
    problems = _check_files(cfg, origin) + _check_tuned(cfg, docs, tuned)
    if problems:
        raise ConfigError(problems)
    if notes is not None:
        notes += describe_tuned(cfg, docs, tuned)
    return cfg


def describe_tuned(cfg: Config, docs: list[tuple[str, Any]], tuned: list[str]) -> list[str]:
    """One line per tuned-parameter file loaded: how many parameters it changed and each change, by MAVLink name,
    in YAML units ("loaded 2 tuned parameters from F: ATT_R_KP1 6.0 → 6.946, ..."), so no start is tuned silently."""
    if not tuned:
        return []
    table = build_table(config_to_dict(cfg))
    lines = []
    for i, (p, _) in enumerate(docs):
        if not any(same_file(p, q) for q in tuned):
            continue
        before, _ = merge_documents(docs[:i])
        after, _ = merge_documents(docs[:i + 1])
        changes = [(spec.name, _at(before, spec.path), _at(after, spec.path)) for spec in table]
        changes = [(n, a, b) for n, a, b in changes if a != b]
        path = os.path.abspath(p)
        if not changes:
            lines.append(f"loaded {path}: no parameter changed")
            continue
        s = "" if len(changes) == 1 else "s"
        lines.append(f"loaded {len(changes)} tuned parameter{s} from {path}: "
                     + ", ".join(f"{n} {a} → {b}" for n, a, b in changes))
    return lines


def _at(data: Any, path: tuple) -> Any:
    """The value at a key path (str keys, int list indices) of merged YAML data; None where absent."""
    for key in path:
        if isinstance(key, int):
            if not isinstance(data, list) or not -len(data) <= key < len(data):
                return None
        elif not isinstance(data, dict) or key not in data:
            return None
        data = data[key]
    return data


def state_dir() -> Path:
    """Where a user's flightstack keeps state outside any source tree: $XDG_STATE_HOME/flightstack (default
    ~/.local/state/flightstack)."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "flightstack"


#: The parameter overlay of runs from a source checkout, in `state_dir()`.
SITL_PARAMS = "sitl-params.yaml"


def source_tree() -> Path | None:
    """The source checkout this flightstack runs from (the folder holding pyproject.toml next to the package), or
    None for an installed package."""
    root = Path(__file__).resolve().parents[2]
    return root if (root / "pyproject.toml").is_file() and (root / "flightstack").is_dir() else None


def _redirected(overlay: Path) -> Path:
    """A parameter overlay that would lie inside the source checkout (config/params.yaml next to config/quad.yaml)
    goes to the user's state directory instead: tuning persisted by a SITL session never lands in the source tree,
    where every later command of that checkout would pick it up unseen."""
    root = source_tree()
    if root is None:
        return overlay
    try:
        inside = Path(os.path.abspath(overlay)).resolve().is_relative_to(root)
    except (OSError, RuntimeError):
        inside = False
    return state_dir() / SITL_PARAMS if inside else overlay


def _add_if_present(docs: list[tuple[str, Any]], tuned: list[str], path: str, why: str) -> None:
    """Append the file at `path` to `docs` (and to `tuned`) if it exists and is not loaded yet; a problem reading
    it says why it was read (`why`)."""
    if not os.path.lexists(path):
        return
    tuned.append(path)
    if any(same_file(path, q) for q, _ in docs):
        return
    try:
        docs.append((path, read_yaml(path)))
    except ConfigError as exc:
        raise ConfigError([f"{line} ({why})" for line in exc.problems]) from None


def _params_overlay_name(docs: list[tuple[str, Any]]) -> str | None:
    """mavlink.params_overlay of the files merged so far, if it is a usable name (a bad value is left to the
    schema, which names it)."""
    merged, _ = merge_documents(docs)
    section = merged.get("mavlink") if isinstance(merged, dict) else None
    name = section.get("params_overlay") if isinstance(section, dict) else None
    if isinstance(name, str) and name and len(name) <= MAX_STR_CHARS and not CONTROL_CHARS.search(name):
        return name
    return None


def _check_tuned(cfg: Config, docs: list[tuple[str, Any]], tuned: list[str]) -> list[str]:
    """The --optional-config files and the saved parameter overlay hold tuned parameters: only keys that MAVLink
    may set belong there (an old or hand-edited overlay that sets the output pulses is refused, naming the key)."""
    if not tuned:
        return []
    table = build_table(config_to_dict(cfg))
    problems: list[str] = []
    for p, data in docs:
        if any(same_file(p, q) for q in tuned):
            problems += check_overlay(p, data, table)
    return problems


def _check_files(cfg: Config, origin: dict[str, str]) -> list[str]:
    """Problems with the files the configuration names (read at start-up by the runtime)."""
    path = key_path_for(cfg)
    if path is None:
        return []
    key = "mavlink.signing_key_file"
    try:
        read_key(path)
    except KeyFileError as exc:
        src = origin.get(key) or origin.get("mavlink") or origin.get("", "<config>")
        return [f"{src}: {key}: expected a key file of 64 hex characters readable by its owner only "
                f"(flightstack keygen FILE), found: {exc}"]
    return []


def relative_to_first(name: str, first: str) -> Path:
    """File `name` relative to the folder of the first configuration file `first` (unless it is absolute)."""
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
    parameter store writes it), moved to the user's state directory if that is inside the source checkout."""
    first = cfg.sources[0] if cfg.sources else ""
    if not first:
        return Path(cfg.mavlink.params_overlay)
    return _redirected(relative_to_first(cfg.mavlink.params_overlay, first))


def same_file(a: str | Path, b: str | Path) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def default_config_path() -> Path:
    """config/quad.yaml of a source checkout, else the copy packaged with flightstack (flightstack/data/)."""
    package = Path(__file__).resolve().parents[1]  # the flightstack package
    for candidate in (package.parent / "config" / "quad.yaml", package / "data" / "quad.yaml"):
        if candidate.exists():
            return candidate
    raise ConfigError(["no default configuration found: pass --config FILE"])
