"""Build of the compiled SITL world (mypyc), beside the pyproject.toml metadata.

The flight code (flightstack/, drivers/) is never compiled: it is the plain Python the Raspberry Pi runs with no
compiler, and SITL flies exactly that code. Only the simulated world's hot modules (sim/world/: the plant, the
emulated I2C bus and chips, the mocap emitter, the lockstep clock) are compiled, from the same .py files, by mypyc.
Why mypyc and not Cython: mypyc turns the type-annotated classes the world already has into native classes (C
structs with typed fields, floats as unboxed C doubles, direct method calls), which is where the time goes on
Python 3.11; Cython without separate .pxd declarations keeps every attribute a dict lookup and measured no faster
than the 3.11 interpreter here. C doubles give the same IEEE results as Python floats; FMA contraction is switched
off so a compiler may not fuse a*b+c (one rounding instead of two) and change a flight.

If the compile is impossible (no C compiler, no mypy, FLIGHTSTACK_PURE_SIM=1 at install time) the install goes on
with the pure-Python world, which flies bit-identical flights, only slower. At run time FLIGHTSTACK_PURE_SIM=1
loads the pure-Python world even where the compiled one is installed (sim/world/__init__.py).
"""

from __future__ import annotations

import os
import sys

from setuptools import setup
from setuptools.command.build_ext import build_ext

#: The modules of the world compiled (the hot path of a lockstep flight); the rest of sim/ stays plain Python.
COMPILED = ("plant", "disturbances", "i2c", "mpu9250_sim", "pca9685_sim", "world", "lockstep", "mocap_emitter",
            "link_relay")


class OptionalBuildExt(build_ext):
    """A compile that fails leaves the pure-Python world in place (one warning line), never a failed install."""

    def run(self) -> None:
        try:
            super().run()
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - any build failure: the pure-Python world
            print(f"warning: compiled SITL world not built ({exc}); the pure-Python world is used", file=sys.stderr)


def _extensions() -> list:
    if os.environ.get("FLIGHTSTACK_PURE_SIM") == "1":
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        print("warning: mypyc not available; the pure-Python SITL world is used", file=sys.stderr)
        return []
    os.environ.setdefault("CFLAGS", "")
    os.environ["CFLAGS"] += " -ffp-contract=off"
    try:
        return mypycify(["--ignore-missing-imports", "--follow-imports=silent",
                         *(f"sim/world/{m}.py" for m in COMPILED)], opt_level="3",
                        group_name="flightstack_sim_world")  # -> sim.world.GROUP
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - mypyc refuses (a type error exits): pure-Python world
        print(f"warning: compiled SITL world not built ({exc}); the pure-Python world is used", file=sys.stderr)
        return []


setup(ext_modules=_extensions(), cmdclass={"build_ext": OptionalBuildExt})
