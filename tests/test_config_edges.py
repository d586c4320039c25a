"""Every number of the configuration has a physical range, and every value inside the ranges flies.

The schema bounds each numeric key on both sides; the edge sweep sets each key, alone, to each end of its range
(just inside an open end) and either the loader refuses the result (a rule that involves other keys) or the stack
starts and flies a hover in the lockstep SITL without an exception. The full sweep (~460 flights) is `slow`; the
edges that once crashed or hung the stack are flown in the default run.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import typing
from pathlib import Path
from typing import Any, get_args, get_origin

import pytest
import yaml

from drivers.mpu9250 import ImuNotStillError
from flightstack import config as C
from flightstack.config.schema import field_spec, schema_fields
from flightstack.setpoints.missions import load_mission
from sim.sitl import Sitl

ROOT = Path(__file__).resolve().parents[1]
BASE = yaml.safe_load((ROOT / "config" / "quad.yaml").read_text())
BASE["sim"]["disturbance"]["gusts"] = [{"start_s": 0.5, "duration_s": 1.0, "wind_mps": [1.0, 0.0, 0.0]}]

Path_ = tuple[Any, ...]


def numeric_leaves(cls: type = C.Config, path: Path_ = ()) -> list[tuple[Path_, type, dict[str, Any]]]:
    """(YAML key path, int or float, the spec) of every number in the schema; lists of mappings at index 0."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in schema_fields(cls):
        md = field_spec(cls, f)
        tp, p = hints[f.name], path + (md.get("yaml_key") or f.name,)
        if dataclasses.is_dataclass(tp):
            out += numeric_leaves(tp, p)
        elif get_origin(tp) is tuple:
            args = get_args(tp)
            if len(args) == 2 and args[1] is Ellipsis:
                if dataclasses.is_dataclass(args[0]):
                    out += numeric_leaves(args[0], p + (0,))
                elif args[0] in (int, float):
                    out.append((p + (0,), args[0], md))
            else:
                items = md.get("items")
                for i, t in enumerate(args):
                    if t in (int, float):
                        out.append((p + (i,), t, md if items is None else {**md, "lo": items[i][0],
                                                                            "hi": items[i][1]}))
        elif tp in (int, float):
            out.append((p, tp, md))
    return out


def edges(tp: type, md: dict[str, Any]) -> list[float]:
    """Both ends of the range in YAML units; an open end is approached by one float ulp (one for integers)."""
    scale = md.get("scale") or 1.0
    out = []
    for end, open_, direction in ((md["lo"], md.get("lo_open"), math.inf), (md["hi"], md.get("hi_open"), -math.inf)):
        v = end / scale
        if open_:
            v = math.nextafter(v, direction) if tp is float else v + (1 if direction > 0 else -1)
        out.append(int(v) if tp is int else v)
    return out


def with_value(path: Path_, value: float) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    node = data
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    if path[0] == "control" and path[2] in ("pid", "asmc"):
        data["control"][path[1]]["controller"] = path[2]  # fly the gains that were changed
    return data


LEAVES = numeric_leaves()
NAMES = {".".join(map(str, p)): (p, tp, md) for p, tp, md in LEAVES}
# The world itself may be too violent for the IMU calibration at rest; `flightstack sitl` says so (exit 2).
WORLD_MOVES_THE_VEHICLE = ("sim.imu.accel_noise_mps2", "sim.imu.gyro_noise_rads", "sim.disturbance.wind_mps.2",
                           "sim.disturbance.gusts.0.wind_mps.2")


def test_every_number_in_the_schema_is_bounded_on_both_sides():
    """GIVEN the schema THEN no numeric key (there are ~230) lacks a lower or an upper bound: a value no vehicle
    could fly with cannot reach the flight path (estimator.kp 1e308 once raised inside the attitude tick)."""
    assert len(LEAVES) > 200
    unbounded = [".".join(map(str, p)) for p, _, md in LEAVES if md.get("lo") is None or md.get("hi") is None]
    assert unbounded == []


def fly_edge(name: str, value: float) -> str:
    """'refused' or 'flew'; raises whatever the stack raised."""
    path, _, _ = NAMES[name]
    try:
        cfg = C.from_dict(with_value(path, value), sources=("edge.yaml",))
    except C.ConfigError:
        return "refused"
    sitl = Sitl(cfg, load_mission("hover"), lockstep=True, mocap_port=0)
    try:
        sitl.run(duration_s=3.0)
    except ImuNotStillError:
        if name in WORLD_MOVES_THE_VEHICLE:
            return "refused"
        raise
    return "flew"


# Edges that crashed or hung the stack before they were bounded, flown in the default run.
ONCE_BROKEN = [
    "control.attitude.ftsmc.roll.kp2",               # 5e-324: ZeroDivisionError in the reach-time bound (15), in flight
    "estimator.kp",                            # 1e308 overflowed in the attitude tick: now <= 10
    "output.pwm_rate_hz",                      # 24 Hz hung the lockstep world (PWM latch rounded to the ns)
    "control.attitude.asmc.roll.phi",          # 5e-324: s / phi infinite
    "control.position.ftsmc.x.band",                 # B^(b-3) of (4a) overflows for a vanishing band
    "sim.disturbance.random_force_period_s",   # 1e-9 s: an event per ns
    "sim.step_s",
]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ONCE_BROKEN)
def test_the_edges_that_once_broke_the_stack_now_fly_or_are_refused(name):
    _, tp, md = NAMES[name]
    for value in edges(tp, md):
        assert fly_edge(name, value) in ("flew", "refused")


@pytest.mark.timeout(60)
def test_the_world_latches_pwm_at_any_rate_without_hanging():
    """GIVEN the PCA9685 at 24 Hz (below the schema's range, but a rate the chip makes; its period boundaries land
    a float ulp above a whole ns) WHEN flown THEN the world advances (it repeated one instant forever)."""
    cfg = C.from_dict(copy.deepcopy(BASE), sources=("edge.yaml",))
    cfg = dataclasses.replace(cfg, output=dataclasses.replace(cfg.output, pwm_rate_hz=24.0))
    s = Sitl(cfg, load_mission("hover"), lockstep=True, mocap_port=0).run(duration_s=3.0)
    assert s["sim_time_s"] > 3.0 and not s["crashed"]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(NAMES))
def test_every_range_edge_is_refused_or_flies(name):
    _, tp, md = NAMES[name]
    for value in edges(tp, md):
        assert fly_edge(name, value) in ("flew", "refused")
