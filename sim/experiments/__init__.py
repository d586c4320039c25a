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
- `report.py`: the table beside the paper's, the reproduction targets, JSON, plots.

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
  (2 % band) and overshoot are measured on the *estimated* roll (what the controller regulates, and what the
  paper's IMU-based experiment plots show); the same on the true roll is reported as *_truth_*. The two differ
  by the attitude estimator's transient error after a 30 deg manoeuvre (~1-1.5 deg, decaying at the Mahony
  gain kp): the linear-acceleration compensation from mocap lags the fast change of the lateral acceleration.
  A 2 % band is 0.6 deg, so this error decides the truth-based settling of every controller.
- Sensor noise (Fig. 6b: variances 5e-4 rad^2 on the roll angle, 0.22 (rad/s)^2 on the rate). The SITL noise
  is white, per sample, on the emulated MPU-9250's gyro (before its DLPF), set when the stack arms (the gyro
  calibration on the ground would refuse such a noisy "still" sensor, and vibration comes with the spinning
  rotors). The roll noise is what the estimator makes of it: a complementary filter of gain kp integrates
  white rate noise of standard deviation sg at 200 Hz into an angle error of variance ~ sg^2 dt / (2 kp).
  NOISE_GYRO_RADS = sqrt(0.22) = 0.469 rad/s matches the paper's rate variance; with the default kp = 0.3 /s
  the angle variance is then ~1.8e-3 rad^2, above the paper's 5e-4 (the paper's two figures agree with each
  other only for kp ~ 1 /s). The scenario reports both variances as measured (estimate - truth in the window).
- Random wind (Fig. 6c: "random disturbance bounded by the maximum of 12 N"): a horizontal force uniform in
  the disc of radius 12 N, redrawn every WIND_PERIOD_S = 1 ms (every plant step, as a random source in a
  fixed-step simulation). The paper gives no spectrum, and the result depends on it strongly: redrawn every 50
  ms the same bound gives mean errors of ~0.3 m for every controller (the force's low-frequency content grows
  with the period).
- Gust (Fig. 9): GUST_MPS along x for GUST_DURATION_S, through the plant's drag (sigma_i = K_i wind_i of (2));
  the error is averaged from the onset to GUST_AFTER_S after the gust.
- 2 Hz roll tracking (Fig. 8): a SINE_AMPLITUDE_DEG sinusoid; the phase delay is the lag of the true roll
  behind the commanded roll (cross-correlation), after the first SINE_SKIP_S.
- Circle (Fig. 10): CIRCLE_TURNS turns; the setpoint starts at full speed, so the first turn is an entry
  transient: `mean_error_m` is over the later turns, `mean_error_all_turns_m` over all.

Where this SITL departs from the paper's figures, and why (measured, see the rows):

- Fig. 6b (U2 RMS under noise: F-time below PID). With white rate noise in the feedback the finite-time law of
  Table 2 passes it with a larger gain: the eps_dot coefficient of (25) is a + d + a K_D = 17.2 against K_P1
  K_D + K_P2 = 9.5 for the PID of (24), and K_D s_dot adds the filtered derivative of the noise. Even with K_D
  = 0 the finite-time RMS is ~1.7x the PID's, so the ordering of Fig. 6b is not reproduced.
- Fig. 7a (F-time settling +16 % with the high CoM). After the step the finite-time loop's roll rests ~0.5-0.7
  deg off level for seconds (its integral c = 0.5 is slow against the h_y torque and the CoM torque acting on
  the estimator's transient error), at the edge of the 0.6 deg band: the settling time jumps from ~0.9 s to ~3
  s with small changes of the estimator (estimator.kp = 0.3 gives +12 %).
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
