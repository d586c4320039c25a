"""Stored digests of reference lockstep flights: a refactor must leave every flight column bit-identical.

Each reference flight (mission, seed, faults, overlay) is flown in lockstep SITL with the flight log on; every column
of both streams except the wall-clock `compute_us` is hashed (SHA-256 of its float64 bytes). `tests/test_flight_digests.py`
compares the hashes with `tests/data/flight_digests.json`.

A change that alters a flight on purpose updates the stored file in the same commit, whose message says which
behaviour changed and why:

    PYTHONPATH=. python tests/flight_digests.py --update

Digests hold for one platform (CPython, NumPy and the float behaviour of this machine kind); the suite runs where
they were made.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STORE = ROOT / "tests" / "data" / "flight_digests.json"
WIDE_FENCE = {"safety": {"geofence_min_m": [-20.0, -20.0, -1.0], "geofence_max_m": [20.0, 20.0, 5.0]}}
#: name -> (mission, faults, overlay); each flown for every seed in SEEDS
FLIGHTS: dict[str, tuple[str, tuple[str, ...], dict]] = {
    "demo": ("demo", (), {}),
    "hover": ("hover", (), {}),
    "circle": ("circle", (), {}),
    "roll-step": ("roll-step", (), WIDE_FENCE),
    "mocap-loss": ("hover", ("mocap-loss@6",), {}),
}
SEEDS = (1, 2)
SKIP_COLUMNS = frozenset({"compute_us"})


def fly(name: str, seed: int, log_dir: Path) -> dict[str, str]:
    import yaml

    from flightstack.config import load_config
    from flightstack.io.flightlog import load_log
    from flightstack.setpoints.missions import builtin_mission
    from sim.world.faults import parse_fault
    from sim.sitl import Sitl

    mission, faults, overlay = FLIGHTS[name]
    paths = [ROOT / "config" / "quad.yaml"]
    if overlay:
        p = log_dir / f"{name}-overlay.yaml"
        p.write_text(yaml.safe_dump(overlay))
        paths.append(p)
    run_dir = log_dir / f"{name}-{seed}"
    sitl = Sitl(load_config(paths), builtin_mission(mission), seed=seed, faults=[parse_fault(f) for f in faults],
                log_dir=run_dir)
    sitl.run(timeout_s=120.0)
    log = load_log(sitl.flight_log.base)
    out = {}
    for stream, records in log.items():
        for column in records.dtype.names:
            if column not in SKIP_COLUMNS:
                out[f"{stream}.{column}"] = hashlib.sha256(records[column].tobytes()).hexdigest()[:16]
    out["rows"] = f"{len(log['attitude'])}/{len(log['position'])}"
    return out


def compute() -> dict[str, dict[str, str]]:
    with tempfile.TemporaryDirectory() as d:
        return {f"{name}/seed{seed}": fly(name, seed, Path(d)) for name in FLIGHTS for seed in SEEDS}


if __name__ == "__main__":
    digests = compute()
    if "--update" in sys.argv:
        STORE.parent.mkdir(parents=True, exist_ok=True)
        STORE.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
        print(f"wrote {STORE}")
    else:
        print(json.dumps(digests, indent=1, sort_keys=True))
