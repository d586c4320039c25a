"""The compiled SITL world (mypyc, built by `pip install`, see setup.py) and the pure-Python world fly
bit-identical flights: the same reference flights, flown by both builds, give the same flight-log columns (every
column but the wall-clock compute_us), record for record.

The pure-Python world is forced in a subprocess with FLIGHTSTACK_PURE_SIM=1 (sim/world/__init__.py). Where no
compiled world is built the comparison has nothing to compare and is skipped, unless FLIGHTSTACK_EXPECT_COMPILED=1
(set by .ci/run, whose fresh install must build it): then a missing compiled world is a failure."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from flight_digests import fly

ROOT = Path(__file__).resolve().parents[1]
FLIGHTS = (("demo", 1), ("mocap-loss", 2))

_PURE_FLIGHTS = """
import json, sys, tempfile
from pathlib import Path
sys.path.insert(0, {tests!r})
import sim.world
from flight_digests import fly
import sim.world.plant, sim.world.world, sim.world.i2c, sim.world.mpu9250_sim, sim.world.pca9685_sim
mods = [sim.world.plant, sim.world.world, sim.world.i2c, sim.world.mpu9250_sim, sim.world.pca9685_sim]
with tempfile.TemporaryDirectory() as d:
    out = {{f"{{n}}/{{s}}": fly(n, s, Path(d)) for n, s in {flights!r}}}
print(json.dumps({{"build": sim.world.build(), "files": [m.__file__ for m in mods], "digests": out}}))
"""


def _expect_compiled() -> bool:
    return os.environ.get("FLIGHTSTACK_EXPECT_COMPILED") == "1"


def test_the_compiled_world_is_built_where_the_install_must_build_it():
    import sim.world

    if not _expect_compiled():
        pytest.skip("FLIGHTSTACK_EXPECT_COMPILED is not set (only .ci/run's fresh install must build it)")
    assert os.environ.get("FLIGHTSTACK_PURE_SIM") != "1", "the pure-Python world was forced"
    assert sim.world.build() == "compiled", "pip install -e . did not build the compiled SITL world"


def test_the_pure_python_world_flies_bit_identical_flight_logs(tmp_path):
    # GIVEN this process's world (compiled where built) and a subprocess forced to the pure-Python world
    import sim.world

    if sim.world.build() != "compiled" and not _expect_compiled():
        pytest.skip("no compiled SITL world built here: nothing to compare the pure-Python world with")
    env = dict(os.environ, FLIGHTSTACK_PURE_SIM="1")
    code = _PURE_FLIGHTS.format(tests=str(ROOT / "tests"), flights=FLIGHTS)
    # WHEN both fly the same reference flights with the flight log on
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    pure = json.loads(proc.stdout.splitlines()[-1])
    here = {f"{n}/{s}": fly(n, s, tmp_path) for n, s in FLIGHTS}
    # THEN the subprocess really ran the .py world, this one the compiled world, and every column is identical
    assert pure["build"] == "python" and all(f.endswith(".py") for f in pure["files"]), pure["files"]
    assert sim.world.build() == "compiled"
    for flight, digests in here.items():
        changed = sorted(k for k in digests.keys() | pure["digests"][flight].keys()
                         if digests.get(k) != pure["digests"][flight].get(k))
        assert not changed, f"{flight}: the builds differ in {changed[:12]}"


def test_a_build_older_than_its_source_is_found_stale(tmp_path):
    # GIVEN a module with its extension built after it, and one whose .py was edited after its build
    import importlib.machinery

    import sim.world

    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    for name, py_t, so_t in (("fresh", 100.0, 200.0), ("edited", 300.0, 200.0), ("shim_only", 300.0, 100.0)):
        (tmp_path / f"{name}.py").write_text("")
        (tmp_path / f"{name}{suffix}").write_bytes(b"")
        os.utime(tmp_path / f"{name}.py", (py_t, py_t))
        os.utime(tmp_path / f"{name}{suffix}", (so_t, so_t))
    (tmp_path / "plain.py").write_text("")  # never compiled: not a build at all
    # WHEN the builds are checked against the shared library's build time
    # THEN only the modules edited after both their shim and the shared library are stale
    assert sim.world.stale_extensions(tmp_path, group_mtime=250.0) == ["edited", "shim_only"]
    assert sim.world.stale_extensions(tmp_path, group_mtime=400.0) == []

