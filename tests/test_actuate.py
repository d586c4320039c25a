"""The actuate stage's one-pass tick against the allocation and the thrust curve it inlines: the same floats.

`Actuator.update` runs `Allocator.allocate`'s fast path and `ThrustCurve.pulses_from_thrusts` written out in one
function, `QuadActuator.update` the same with its loops over the four motors written out
(flightstack/actuate/stage.py). The flight digests hold whole flights to them; these hold every input class to both
bit for bit (feasible, collective clamped up and down, saturated, out of range, NaN, a geometry with an unequal
collective range), and the output gate."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from flightstack.actuate.allocation import Allocator, MotorGeometry
from flightstack.actuate.stage import Actuator, QuadActuator, make_actuator
from flightstack.actuate.thrust_curve import ThrustCurve
from flightstack.config import load_layered
from flightstack.config.build import build_allocator, build_thrust_curve

ROOT = Path(__file__).resolve().parents[1]


def _reference(alloc: Allocator, curve: ThrustCurve, disarmed: tuple, u: tuple, armed: bool) -> tuple:
    r = alloc.allocate(*u)
    pulses = curve.pulses_from_thrusts(r.thrust_n) if armed else disarmed
    return r.achieved, r.thrust_n, pulses, r.saturated


def _inputs(seed: int, n: int) -> list[tuple[float, float, float, float]]:
    rng = random.Random(seed)
    out = [(9.81, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (-5.0, 0.0, 0.0, 0.0), (100.0, 0.0, 0.0, 0.0),
           (9.81, 30.0, 0.0, 0.0), (9.81, math.nan, 0.0, 0.0), (math.inf, 0.0, 0.0, 0.0), (9.81, 1e12, -1e12, 5.0)]
    for _ in range(n):
        scale = rng.choice((0.1, 1.0, 10.0, 100.0))
        out.append((rng.uniform(-5.0, 40.0), rng.gauss(0.0, scale), rng.gauss(0.0, scale), rng.gauss(0.0, scale)))
    return out


@pytest.mark.parametrize("cls", [Actuator, QuadActuator])
@pytest.mark.parametrize("armed", [True, False])
def test_update_matches_allocate_and_curve_bit_for_bit(armed: bool, cls: type) -> None:
    cfg = load_layered([str(ROOT / "config" / "quad.yaml")])
    alloc, curve = build_allocator(cfg), build_thrust_curve(cfg)
    act = cls(alloc, curve, cfg.output.disarmed_pulse_us, cfg.vehicle.gravity_mps2)
    kinds = {"feasible": 0, "clamped": 0, "saturated": 0}
    for u in _inputs(1, 3000):
        out = act.update(*u, armed)
        assert tuple(out) == _reference(alloc, curve, act.disarmed_pulses, u, armed), u
        if not out.saturated:
            kinds["feasible"] += 1
        elif max(out.thrust_n) < alloc.thrust_max_n and min(out.thrust_n) > 0.0:
            kinds["clamped"] += 1
        else:
            kinds["saturated"] += 1
    assert all(v > 50 for v in kinds.values()), kinds  # every path was exercised
    if not armed:  # SAFETY: the gate
        assert act.update(20.0, 1.0, 1.0, 1.0, False).pulses_us == act.disarmed_pulses


def test_unequal_collective_range_goes_through_allocate() -> None:
    motors = [MotorGeometry((0.2, -0.15), 1), MotorGeometry((-0.1, 0.2), 1), MotorGeometry((0.15, 0.2), -1),
              MotorGeometry((-0.2, -0.1), -1)]
    alloc = Allocator(motors, mass_kg=1.2, inertia_kgm2=(0.01, 0.012, 0.02), yaw_moment_m=0.016, thrust_max_n=5.4)
    assert alloc.fast_tables()[2] is None  # the offset geometry has no uniform range: the general path
    curve = ThrustCurve(5.4, 1100.0, 1900.0, 1000.0, 0.6)
    act = make_actuator(alloc, curve, 1000.0, 9.81)
    assert type(act) is Actuator
    with pytest.raises(ValueError, match="uniform collective range"):
        QuadActuator(alloc, curve, 1000.0, 9.81)
    for u in _inputs(2, 500):
        assert tuple(act.update(*u, True)) == _reference(alloc, curve, act.disarmed_pulses, u, True), u


@pytest.mark.parametrize("frame", ["quad", "hexa_x"])
def test_make_actuator_picks_the_written_out_quad_only_for_a_quad(frame: str) -> None:
    layers = [str(ROOT / "config" / "quad.yaml")]
    if frame != "quad":
        layers.append(str(ROOT / "flightstack" / "data" / f"{frame}.yaml"))
    cfg = load_layered(layers)
    alloc, curve = build_allocator(cfg), build_thrust_curve(cfg)
    act = make_actuator(alloc, curve, cfg.output.disarmed_pulse_us, cfg.vehicle.gravity_mps2)
    assert type(act) is (QuadActuator if alloc.n_motors == 4 else Actuator)
    ref = Actuator(alloc, curve, cfg.output.disarmed_pulse_us, cfg.vehicle.gravity_mps2)
    for u in _inputs(3, 300):
        assert tuple(act.update(*u, True)) == tuple(ref.update(*u, True)), u
