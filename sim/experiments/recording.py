"""What the experiments read from the vehicle beyond the SITL recorder, and the one thing they do to it.

This is the only place of sim/experiments/ that reads the vehicle (the rest works on the recorder's arrays):

- per tick, from the vehicle's snapshot: the roll axis's sliding variable s, the estimator's body rates, and
  the x axis's sliding variable of the position loop (the SITL recorder does not log them); the ASMC's adaptive
  gain k_hat from the control stage's attitude controller (`Vehicle.control.attitude_ctrl`);
- for the roll step, `Vehicle.swap_attitude_controller` at the level command: the -30 deg hold is flown by a
  fixture PID, and the controller under test takes over, reset, so every controller starts from the same state
  with an empty memory (the paper's initial-condition response, Figs. 5a / 7a). The sliding-variable failsafe
  follows the controller that flies (on for the finite-time controller, with its gains).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from flightstack.config import Config
from flightstack.setpoints.missions import AttitudeStep, Mission
from sim.experiments.cases import phase_of
from sim.sitl import Recorder


class ControllerSwap(NamedTuple):
    """The attitude controller that takes over at the level command of `phase` (an AttitudeStep)."""

    phase: AttitudeStep
    controller: Any


def takeover(cfg: Config, mission: Mission) -> ControllerSwap:
    """The roll step's swap: cfg's attitude controller (the case's) takes over at mission's level command."""
    from flightstack.config.build import build_attitude_controller

    return ControllerSwap(phase_of(mission, AttitudeStep, "attitude"), build_attitude_controller(cfg))


class ExperimentRecorder(Recorder):
    """The SITL recorder plus what the experiments need and sim.sitl does not log: per attitude tick the roll
    axis's sliding variable s and adaptive gain k_hat (ASMC; NaN otherwise), the estimator's body roll rate
    and the true one; per position tick the x axis's sliding variable and the velocity observer's estimate
    (world NWU, m/s: the truth beside it is the recorder's vx, vy, vz).

    armed_gyro_noise_rads: if given, the emulated gyro's white noise [rad/s, 1 sigma per sample] is set to it
    once the stack arms. The Fig. 6b level (0.47 rad/s) is the vibration of a flying vehicle; at rest on the
    ground the gyro-bias calibration would (rightly) refuse such a sensor as "not still".
    swap: that controller, reset, replaces the stack's at the first position tick of the level command; the
    simulated time [s] it did is `swap_t_s` (NaN until then)."""

    def __init__(
        self, armed_gyro_noise_rads: float | None = None, swap: ControllerSwap | None = None
    ) -> None:
        super().__init__(max_rows=None)  # short flights, measured on whole arrays
        self.extra_att: list[tuple[float, float, float, float]] = []
        self.extra_pos: list[tuple[float, float, float, float]] = []
        self.armed_gyro_noise_rads = armed_gyro_noise_rads
        self.swap = swap
        self.swap_t_s = math.nan

    def on_tick(self, task: Any, stack: Any, world: Any) -> None:
        super().on_tick(task, stack, world)
        snap = stack.snapshot
        if snap.loop == "attitude":
            att = snap.attitude
            k_hat = getattr(stack.control.attitude_ctrl.axes[0], "k_hat", math.nan)  # ASMC only
            self.extra_att.append((att.axes[0].s, k_hat, att.body_rates_rads[0], world.plant.omega_rads[0]))
            if self.armed_gyro_noise_rads is not None and snap.armed:
                world.mpu.gyro_noise_rads = self.armed_gyro_noise_rads
                self.armed_gyro_noise_rads = None
        else:
            ps = snap.position
            v = ps.velocity_mps
            self.extra_pos.append((ps.axes[0].s, v[0], v[1], v[2]))
            if self.swap is not None:
                self._maybe_swap(stack, snap.position.phase, world.t_ns * 1e-9)

    def _maybe_swap(self, stack: Any, phase_name: str, t: float) -> None:
        phase, controller = self.swap
        if phase_name == phase.name and t >= phase.step_time_s:
            # This position tick has just posted the level command; from the next attitude tick on, the case's
            # controller flies, fresh (integrals 0, filters empty, ASMC k_hat = k0), and the sliding-variable
            # check bounds its s by its gains (none for the PID and the ASMC).
            gains = [ax.gains for ax in controller.axes[:2]] if controller.kind == "ftsmc" else []
            stack.swap_attitude_controller(controller, gains)
            self.swap = None
            self.swap_t_s = t

    def arrays(self) -> dict[str, np.ndarray]:
        out = super().arrays()
        extra = np.array(self.extra_att, dtype=float).reshape(-1, 4)
        for i, name in enumerate(("s_roll", "k_hat_roll", "est_p", "true_p")):
            out[f"att_{name}"] = extra[:, i]
        extra = np.array(self.extra_pos, dtype=float).reshape(-1, 4)
        for i, name in enumerate(("s_x", "est_vx", "est_vy", "est_vz")):
            out[f"pos_{name}"] = extra[:, i]
        return out
