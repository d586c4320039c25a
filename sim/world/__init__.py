"""The simulated world: plant, emulated I2C bus and chips, mocap emitter, disturbances, faults, lockstep clock.

Two builds of the same source fly bit-identical flights: the compiled world (Cython extension modules built from
these .py files by `pip install`, see setup.py) and the pure-Python world (these .py files as they are). Python
imports an extension module ahead of the .py beside it, so the compiled world is used wherever it is built;
``FLIGHTSTACK_PURE_SIM=1`` in the environment loads the .py files instead (the fallback, and the reference the
equivalence test compares the compiled world to), and so does a build older than any of its .py files (edited or
merged since: it would fly other code than the source), with a one-line warning. `build()` says which one this
process runs.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
#: The shared library of the compiled world (setup.py's mypycify group_name).
GROUP = "flightstack_sim_world__mypyc"


class _PureSourceFinder(importlib.abc.MetaPathFinder):
    """Finds `sim.world.<name>` as its .py source, so an extension module built beside it is not loaded."""

    def find_spec(self, fullname: str, path=None, target=None):  # noqa: ANN001 - the importlib protocol
        prefix, _, name = fullname.rpartition(".")
        if prefix != __name__:
            return None
        source = _HERE / f"{name}.py"
        if not source.is_file():
            return None
        return importlib.util.spec_from_file_location(
            fullname, source, loader=importlib.machinery.SourceFileLoader(fullname, str(source)))


def _group_mtime() -> float:
    """When mypyc's shared library was built (0 if there is none): it holds the compiled code of every module
    (GROUP, beside the packages); the per-module extensions here are shims that load it, rebuilt only when their
    own tiny source changes."""
    group = importlib.util.find_spec(GROUP)
    return Path(group.origin).stat().st_mtime if group is not None and group.origin else 0.0


def stale_extensions(here: Path = _HERE, group_mtime: float | None = None) -> list[str]:
    """The modules in `here` whose .py is newer than the extension module built from it (edited, checked out or
    merged since the last build): that extension would fly other code than the source says."""
    if group_mtime is None:
        group_mtime = _group_mtime()
    stale = []
    for so in here.iterdir():
        name, dot, suffix = so.name.partition(".")
        if not dot or not any(so.name.endswith(s) for s in importlib.machinery.EXTENSION_SUFFIXES):
            continue
        source = here / f"{name}.py"
        if source.is_file() and source.stat().st_mtime > max(so.stat().st_mtime, group_mtime):
            stale.append(name)
    return sorted(stale)


def _choose_build() -> None:
    if any(isinstance(f, _PureSourceFinder) for f in sys.meta_path):
        return
    if os.environ.get("FLIGHTSTACK_PURE_SIM") == "1":
        sys.meta_path.insert(0, _PureSourceFinder())
        return
    stale = stale_extensions()
    if stale:  # never fly a stale build: the whole world from source (one warning line)
        print(f"warning: the compiled SITL world is older than sim/world/{stale[0]}.py"
              f"{f' and {len(stale) - 1} more' if len(stale) > 1 else ''}: using the pure-Python world "
              "(rebuild with: pip install -e .)", file=sys.stderr)
        sys.meta_path.insert(0, _PureSourceFinder())


_choose_build()


def build() -> str:
    """'compiled' if the world's plant is an extension module in this process, else 'python'."""
    from sim.world import plant

    return "python" if plant.__file__.endswith(".py") else "compiled"
