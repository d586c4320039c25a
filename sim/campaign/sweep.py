"""The sweep expansion: a campaign's cells (one point of its axes each) times its seeds, as runs.

A run is keyed by its parameters and its seed (`run_id`, a hash of both in canonical JSON), so the results
store recognises a run already done whatever order, executor or number of workers flew it. The cells are the
grid's combinations (in the file's order, the last axis fastest) times the list's points times the random
sample's points (drawn from a generator seeded by the file's ``sweep.random.seed``: the same file gives the same
points on any machine).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.campaign.spec import Axis, Campaign


@dataclass(frozen=True)
class Run:
    """One flight of a campaign: the cell's parameters ({key: value}, in the campaign's order) and a seed."""

    cell_id: str
    run_id: str
    params: tuple[tuple[str, Any], ...]
    seed: int

    @property
    def param_dict(self) -> dict[str, Any]:
        return dict(self.params)


def canonical(value: Any) -> str:
    """Canonical JSON (sorted keys, no spaces): the text the ids hash."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=True)


def digest(value: Any, n: int = 12) -> str:
    return hashlib.sha256(canonical(value).encode()).hexdigest()[:n]


def fingerprint(c: Campaign) -> str:
    """What every run of the campaign shares (base configuration, fixed overrides, mission, faults, times): a
    results store written under another fingerprint is not resumed (its records would be of other flights)."""
    return digest({"base": c.base_doc, "set": c.fixed, "mission": c.mission, "mission_doc": c.mission_doc,
                   "faults": list(c.faults), "duration_s": c.duration_s, "timeout_s": c.timeout_s}, 16)


def _draw(rng: np.random.Generator, axis: Axis) -> Any:
    if axis.kind == "uniform":
        return float(rng.uniform(axis.args[0], axis.args[1]))
    if axis.kind == "normal":
        return float(rng.normal(axis.args[0], axis.args[1]))
    return axis.args[int(rng.integers(len(axis.args)))]


def cells(c: Campaign) -> list[dict[str, Any]]:
    """Every cell's parameters, in a fixed order."""
    keys = [k for k, _ in c.grid]
    grid = [dict(zip(keys, combo)) for combo in itertools.product(*(vs for _, vs in c.grid))] or [{}]
    points = list(c.points) or [{}]
    rng = np.random.default_rng(c.random_seed)
    sample = [{a.key: _draw(rng, a) for a in c.random_axes} for _ in range(c.random_n)] or [{}]
    return [{**g, **p, **r} for g in grid for p in points for r in sample]


def expand(c: Campaign) -> list[Run]:
    """Every run of the campaign: each cell with each seed (cells outer, seeds inner)."""
    runs = []
    for params in cells(c):
        cell = digest(params)
        items = tuple(params.items())
        for seed in c.seeds:
            runs.append(Run(cell, digest({"params": params, "seed": seed}), items, seed))
    return runs
