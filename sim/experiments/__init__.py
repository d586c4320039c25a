"""The paper's experiments (section IV) rerun in SITL: `flightstack experiment NAME|all`.

Each *scenario* is one of the results the paper reports (Tables 3 and 4, Figs. 5-10): the roll and position
steps without uncertainty, the high centre of mass, the beta sweep, sensor noise, random wind, the gust, the
2 Hz roll sine and the circle. It is made of *cases*: one SITL flight of the unmodified stack with one
controller in one world (nominal or high centre of mass, sensor noise, wind). The package, in the order of a
run:

- `cases.py`: a case (a small frozen dataclass, so a case shared by several scenarios flies once), its
  configuration, its mission, and the constants below;
- `scenarios.py`: which cases each scenario flies, which of their metrics it reports, the paper's figures;
- `runner.py`: one case in lockstep SITL, many over the cores (ProcessPoolExecutor; every Sitl binds its mocap
  receiver to port 0, so concurrent runs do not collide), `--seeds` times each, with a progress bar;
- `recording.py`: the only place that reads the stack's internals and swaps its attitude controller (the roll
  step's takeover);
- `measures.py`: what is measured on a flown case (on flightstack/tools/metrics.py's definitions), and the
  short, down-sampled trace for the plots;
- `report.py`: the table beside the paper's, the reproduction targets, JSON, plots;
- `velocity_sweep.py` (apart from `experiment all`): the velocity observer's bandwidth and damping swept over the
  manoeuvres and chosen by the observer's own true-state velocity error (`python -m sim.experiments.velocity_sweep`).

A scenario's rows are {scenario, metric, controller, value, paper_value, seeds, mean, std, unit, values}.

Choices the paper leaves open, stated once here (each is a constant of cases.py or measures.py):

- Loops. Attitude scenarios vary `control.attitude.controller`; the position loop then holds the altitude only
  (AttitudeStep / AttitudeSine phases). Position scenarios vary `control.position.controller` and keep the
  configuration's attitude controller (IV-D: "the same control and gain parameters are used for the attitude
  control to compare only the position-control performance").
- Worlds. The simulations of Table 3 / Fig. 5 / Fig. 6 ("without uncertainty", noise, random wind): centre of
  mass at the centre of rotation (sim.plant.com_* = 0, as config/nominal.yaml). Fig. 7 and the experiments of
  Table 4 / Figs. 8-10: the base configuration's offsets (config/quad.yaml: Table 1's high centre of mass).
- Roll step (Figs. 5a, 7a: "initial attitude [-30 0 0] deg, desired [0 0 0]"). The vehicle is held at -30 deg
  for ROLL_LEAD_S by a stiff P-PID fixture (HOLD_PID; its angle integral cancels the centre-of-mass torque),
  and the controller under test takes over, reset, when the level command reaches the attitude loop. So every
  controller starts from the same state with an empty memory, as in an initial-condition simulation. The
  geofence failsafe is moved out of the way for attitude cases (they drift sideways at several m/s). Settling
  (2 % band of the 30 deg step, 0.6 deg, from the takeover to the last exit from the band within ROLL_AFTER_S)
  and overshoot are measured on the *true* roll of the world; the same on the estimated roll (what the controller
  regulates) stands beside it as *_est_*, with the estimator's worst tilt error over the recovery
  (`est_tilt_error_max_deg`). With the mocap-attitude estimator (flightstack/estimate/stage.py) the two agree
  within ~0.01 s; on the accelerometer-only estimate they differed by up to 2.3 s (a ~0.5-1 deg error after
  the manoeuvre, at the edge of the 0.6 deg band).
- Sensor noise (Fig. 6b: variances 5e-4 rad^2 on the roll angle, 0.22 (rad/s)^2 on the rate). The SITL noise
  is white, per sample, on the emulated MPU-9250's gyro (before its DLPF), set when the stack arms (the gyro
  calibration on the ground would refuse such a noisy "still" sensor, and vibration comes with the spinning
  rotors). The roll noise is what the estimator makes of it: a complementary filter of gain k integrates
  white rate noise of standard deviation sg at 200 Hz into an angle error of variance ~ sg^2 dt / (2 k).
  NOISE_GYRO_RADS = sqrt(0.22 / 1.406) = 0.396 rad/s per output sample matches the paper's rate variance in the
  samples read (the chip draws it per 1 kHz internal sample with that density, and its 92 Hz DLPF passes 1.406
  times the variance; sqrt(0.22) = 0.469 when the emulation sampled at 200 Hz only); with the mocap tilt gain of 5 /s
  the angle variance is ~ the density 0.396^2 * 5 ms / (2 * 5) = 7.8e-5 rad^2 (1.1e-4 with 0.469 at 200 Hz), below the
  paper's 5e-4. The scenario reports both variances as measured
  (estimate - truth in the window).
- Random wind (Fig. 6c: "random disturbance bounded by the maximum of 12 N ... to simulate windy weather"): a
  horizontal force of bound WIND_FORCE_N with the base configuration's spectrum (sim.disturbance.
  random_force_period_s and random_force_shape; sim/world/disturbances.py gives the spectrum they make). The paper
  gives no spectrum. Shipped (config/quad.yaml): a draw every 1/120 s, the only sample period the paper gives for the
  position dynamics (its position loop), uniform in the disc |F| <= 12 N (the stated bound holds for the vector; a
  per-axis box reaches 17 N). Sweep (seeds 1-5, h = 0, mean error finite-time / PID, ratio PID / finite-time):
  disc 1 ms 0.036 / 0.053 m, 1.46 +- 0.12; 5 ms 0.057 / 0.093 m, 1.62 +- 0.11; 8.3 ms 0.083 / 0.126 m, 1.52 +- 0.13;
  20 ms 0.160 / 0.215 m, 1.36 +- 0.10; 50 ms 0.291 / 0.330 m, 1.13 +- 0.04; 200 ms 1.27 / 1.08 m, 0.86 +- 0.09
  (4 of 15 flights crash or do not finish). Box 1 ms 1.47; 5 ms 1.55; 8.3 ms 1.38; 20 ms 1.20; 50 ms 1.11; 200 ms
  0.85 (9 of 15). A held force of period T has its power below ~0.44 / T Hz; the ratio peaks near 5 ms and falls
  towards 1 as the power moves to low frequencies, where both loops have high gain. No spectrum gives the paper's
  2.75; only a ~1 ms (white) force gives its 0.04 m.
- Gust (Fig. 9): GUST_MPS along x for GUST_DURATION_S, through the plant's drag (sigma_i = K_i wind_i of (2));
  the error is averaged from the onset to GUST_AFTER_S after the gust.
- 2 Hz roll tracking (Fig. 8): a SINE_AMPLITUDE_DEG sinusoid with its rate and acceleration given analytically
  (the x_ddot_d of (18), fed by the finite-time law and the ASMC; the P-PID of (24) has no such term); the phase
  delay is the lag of the true roll behind the commanded roll (cross-correlation), after the first SINE_SKIP_S.
- Output noise (the `output-noise` rows): a windless hover at 1 m with the high CoM, each controller flying both
  loops, over HOVER_S after a 1 s settling hold: the motors' pulse std (mean over the motors), the RMS of U2..U4
  about their means as torques, the true roll and pitch std.
- Circle (Fig. 10): CIRCLE_TURNS turns at full speed, spun up and down at the missions' SHAPE_ACCEL_MPS2
  (flightstack/setpoints/missions.py); `mean_error_m` is over turns 2 and 3 (the first is the entry transient),
  `mean_error_all_turns_m` over the whole phase, spin-up and spin-down included.

Where this SITL departs from the paper's figures, and why (measured, see the rows):

- Fig. 6b (U2 RMS under noise: F-time below PID). With white rate noise in the feedback the finite-time law of
  Table 2 passes it with a larger gain: the eps_dot coefficient of (25) is a + d + a K_D = 17.2 against K_P1
  K_D + K_P2 = 9.5 for the PID of (24), and K_D s_dot adds the filtered derivative of the noise. Even with K_D
  = 0 the finite-time RMS is ~1.7x the PID's, so the ordering of Fig. 6b is not reproduced. A s_dot from the
  model (x_ddot from the previous output, no differencing) brings it to 0.44 N m (PID 0.24) but costs 14 % on
  the circle; the README's ablation has every variant.
- Fig. 7a (F-time settling +16 % with the high CoM) is reproduced on the true roll (+11 %); the PID's growth is
  larger than the paper's (+370 % against +147 %) with the same overshoot (7.4 % against 7.9 %). Measured (seed 1,
  true roll after the takeover): -0.61 deg at 1.0 s, +1.95 at 1.5 s, +2.11 at 2.0 s, +1.24 at 3.0 s, +0.60 at 4.0
  s; with h = 0: -0.28 at 1.0 s, -0.13 at 2.0 s. The overshoot returns with a ~2 s time constant (the integral
  built against the CoM torque during the recovery unwinds), and the 2 % band (0.6 deg) waits for that tail; a 5 %
  band would put the settling near 2.5 s. The paper does not say how its 1.93 s was measured.
"""

from __future__ import annotations

from sim.experiments.cases import (
    ALTITUDE_M,
    BETAS,
    CONTROLLERS,
    NOISE_GYRO_RADS,
    POS_AFTER_S,
    ROLL_AFTER_S,
    Case,
    CaseResult,
    Results,
    build_mission,
    case_config,
    case_mission,
)
from sim.experiments.report import check_targets, format_table, format_targets, write_json, write_plots
from sim.experiments.runner import Progress, run_case, run_cases, run_experiments
from sim.experiments.scenarios import PAPER, SCENARIOS, UNITS, Scenario, make_row, resolve, scenario_names
from sim.experiments.scenarios import scenario_rows

__all__ = [
    "ALTITUDE_M",
    "BETAS",
    "CONTROLLERS",
    "NOISE_GYRO_RADS",
    "PAPER",
    "POS_AFTER_S",
    "ROLL_AFTER_S",
    "SCENARIOS",
    "UNITS",
    "Case",
    "CaseResult",
    "Progress",
    "Results",
    "Scenario",
    "build_mission",
    "case_config",
    "case_mission",
    "check_targets",
    "format_table",
    "format_targets",
    "make_row",
    "resolve",
    "run_case",
    "run_cases",
    "run_experiments",
    "scenario_names",
    "scenario_rows",
    "write_json",
    "write_plots",
]
