"""Speed of the plant alone: cost of one RK4 step and the real-time factor while hovering.

Exposed by the CLI as `flightstack bench plant --json`. Wall time is read here (a benchmark), never in the
plant.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

from sim.world.plant import Plant, PlantParams, pulse_for_thrust


def _hover_plant(params: PlantParams) -> tuple[Plant, list[float]]:
    """A plant hovering at 10 m with the motors at the hover thrust, and the pulses that hold it."""
    f = params.mass_kg * params.gravity_mps2 / params.n_motors
    plant = Plant(params, np.random.default_rng(0), position_m=(0.0, 0.0, 10.0), motor_thrust_n=f)
    pulses = [pulse_for_thrust(params, i, f) for i in range(params.n_motors)]
    return plant, pulses


def bench_plant(seconds: float = 5.0, step_s: float | None = None, batch_s: float = 0.1) -> dict[str, float]:
    """Time the plant hovering for `seconds` of simulated time, commanded at 200 Hz like the attitude loop.

    Args:
      seconds: simulated time (s) of the run.
      step_s: RK4 step (s); default the PlantParams default (0.001 s).
      batch_s: simulated time (s) per timed batch; the step cost is the median over batches.

    Returns a dict:
      plant_step_us_median: median over batches of (batch wall time / RK4 steps in the batch), µs; includes
        the 200 Hz set_pulses calls, as in SITL.
      plant_realtime_factor: simulated seconds per wall second over the whole run.
      step_s, seconds, steps: what was run.
    """
    params = PlantParams() if step_s is None else PlantParams(step_s=step_s)
    plant, pulses = _hover_plant(params)
    tick_s = 0.005  # 200 Hz command updates
    ticks_per_batch = max(1, round(batch_s / tick_s))
    n_batches = max(1, round(seconds / (ticks_per_batch * tick_s)))
    # RK4 steps per tick, as the plant counts them (a remainder within 1e-9 of a step is not a new step).
    steps_per_tick = math.ceil(tick_s / params.step_s - 1e-9)
    per_step_us: list[float] = []
    k = 0
    clock = time.perf_counter_ns
    total_ns = 0
    for _ in range(n_batches):
        t0 = clock()
        for _ in range(ticks_per_batch):
            k += 1
            plant.set_pulses(pulses)
            plant.advance_to(k * tick_s)
        dt_ns = clock() - t0
        total_ns += dt_ns
        per_step_us.append(dt_ns / 1000.0 / (ticks_per_batch * steps_per_tick))
    sim_s = k * tick_s
    return {
        "plant_step_us_median": statistics.median(per_step_us),
        "plant_realtime_factor": sim_s / (total_ns * 1e-9),
        "step_s": params.step_s,
        "seconds": sim_s,
        "steps": int(n_batches * ticks_per_batch * steps_per_tick),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(bench_plant(), indent=2))
