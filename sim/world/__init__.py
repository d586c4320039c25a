"""The simulated world: plant, emulated I2C bus and chips, mocap emitter, disturbances, faults, lockstep clock.

Two builds of the same source fly bit-identical flights: the compiled world (Cython extension modules built from
these .py files by `pip install`, see setup.py) and the pure-Python world (these .py files as they are). Python
imports an extension module ahead of the .py beside it, so the compiled world is used wherever it is built;
``FLIGHTSTACK_PURE_SIM=1`` in the environment loads the .py files instead (the fallback, and the reference the
equivalence test compares the compiled world to). `build()` says which one this process runs.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent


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


if os.environ.get("FLIGHTSTACK_PURE_SIM") == "1" and not any(isinstance(f, _PureSourceFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _PureSourceFinder())


def build() -> str:
    """'compiled' if the world's plant is an extension module in this process, else 'python'."""
    from sim.world import plant

    return "python" if plant.__file__.endswith(".py") else "compiled"
