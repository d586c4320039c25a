"""The paper's experiments (section IV) rerun in SITL: `flightstack experiment NAME|all`.

Each *scenario* is one row of DESIGN.md's table "What the paper reports". It is made of *cases*: one SITL
flight of the unmodified stack with one controller in one world (nominal or high centre of mass, sensor noise,
wind). A case is a small frozen dataclass, so a case shared by several scenarios (the nominal roll steps of
`roll-nominal` and `roll-com`) flies once. Cases run in parallel over the cores (ProcessPoolExecutor; every
Sitl binds its mocap receiver to port 0, so concurrent runs do not collide), `--seeds` times each. A case
returns a few metrics (flightstack/tools/metrics.py) and a short, down-sampled trace for the plots; a scenario turns
the metrics of its cases into rows {scenario, metric, controller, value, paper_value, seeds, mean, std, unit,
values}.

Choices the paper leaves open, stated once here (each is a module constant below):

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

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.config import Config, GustConfig
from flightstack.control.gains import PidGains, reach_time_bound
from flightstack.tools.metrics import mean_tracking_error, overshoot_pct, phase_delay_rad, rms, settling_time
from flightstack.setpoints.missions import AttitudeSine, AttitudeStep, Circle, GoTo, Hold, Mission, Phase, Step, Takeoff
from flightstack.control.kinds import CONTROLLER_KINDS
from sim.sitl import Recorder, Sitl

# ---------------------------------------------------------------------------------------------- constants

CONTROLLERS = CONTROLLER_KINDS  # the experiments fly every kind the stack has
ALTITUDE_M = 1.0
TAKEOFF_MPS = 1.0
ROLL_STEP_DEG = -30.0  # Fig. 7: initial attitude [-30 0 0] deg, desired [0 0 0]
HOLD_KP1, HOLD_KP2, HOLD_KI = 5.0, 12.0, 20.0
ROLL_LEAD_S = 1.5  # held at -30 deg this long before the level command (the fixture PID settles in ~1 s)
ROLL_AFTER_S = 5.0  # observed after the level command
POS_STEP_M = 0.5  # Table 3 position step (x)
POS_AFTER_S = 10.0  # the PID creeps back into the 1 cm band late
NOISE_GYRO_RADS = 0.469  # sqrt(0.22): Fig. 6b rate-noise variance 0.22 (rad/s)^2; see the module docstring
NOISE_HOLD_S = 8.0
NOISE_SKIP_S = 1.0  # start of the measurement window after the level command
WIND_FORCE_N = 12.0  # Fig. 6c: random disturbance bounded by 12 N
WIND_PERIOD_S = 0.001  # ASSUMPTION: a new random force every plant step (1 ms); see the module docstring
WIND_HOLD_S = 20.0
GUST_MPS = 5.0  # Fig. 9
GUST_DURATION_S = 4.0
GUST_LEAD_S = 2.0  # calm hold before the gust
GUST_AFTER_S = 3.0
SINE_AMPLITUDE_DEG = 10.0  # ASSUMPTION: Fig. 8's amplitude is not legible in the text
SINE_HZ = 2.0
SINE_S = 4.0
SINE_SKIP_S = 1.0
CIRCLE_RADIUS_M = 0.5  # Fig. 10
CIRCLE_HZ = 0.33
CIRCLE_TURNS = 3.0
CIRCLE_SKIP_TURNS = 1.0  # the first turn is the entry transient (the setpoint starts at full speed)
SETTLE_BAND = 0.02  # Table 3: 2 % settling band
# The -30 deg hold before the roll step is flown by this stiff P-PID (a test fixture, not a controller under
# test): its integral on the angle (K_P1 K_I) removes the centre-of-mass torque's offset within ~1 s, so every
# controller starts the level command from -30 deg at rest.
HOLD_PID = PidGains(kp1=HOLD_KP1, kp2=HOLD_KP2, ki=HOLD_KI, kd=0.0)
ATTITUDE_GEOFENCE_M = 200.0  # geofence half-width for the attitude scenarios (they drift sideways)
# Fig. 7: beta sweep (1.5 is outside the loader's (0, 1]: built with dataclasses.replace)
BETAS = (0.5, 0.9, 1.5)


# ------------------------------------------------------------------------------------------------- phases


class Measure(Hold):
    """A hold whose samples are the measurement window (its own phase name in the recorder)."""

    def __init__(self, duration_s: float):
        super().__init__(duration_s)
        self.name = "measure"


class ExperimentRecorder(Recorder):
    """The SITL recorder plus what the experiments need and sim.sitl does not log: per attitude tick the roll
    axis's sliding variable s and adaptive gain k_hat (ASMC; NaN otherwise), the estimator's body roll rate
    and the true one; per position tick the x axis's sliding variable.

    armed_gyro_noise_rads: if given, the emulated gyro's white noise [rad/s, 1 sigma per sample] is set to it
    once the stack arms. The Fig. 6b level (0.47 rad/s) is the vibration of a flying vehicle; at rest on the
    ground the gyro-bias calibration would (rightly) refuse such a sensor as "not still".
    swap: (the AttitudeStep phase, an AttitudeController): that controller, reset, replaces the stack's at the
    first position tick of the level command (the roll step's initial-condition response, see run_case)."""

    def __init__(
        self, armed_gyro_noise_rads: float | None = None, swap: tuple[AttitudeStep, Any] | None = None
    ) -> None:
        super().__init__(max_rows=None)  # short flights, measured on whole arrays
        self.extra_att: list[tuple[float, float, float, float]] = []
        self.extra_pos: list[float] = []
        self.armed_gyro_noise_rads = armed_gyro_noise_rads
        self.swap = swap
        self.swap_t_s = math.nan

    def on_tick(self, task: Any, stack: Any, world: Any) -> None:
        super().on_tick(task, stack, world)
        if task is stack.attitude_task:
            ax = stack.att_ctrl.axes[0]
            self.extra_att.append(
                (
                    ax.s,
                    getattr(ax, "k_hat", math.nan),
                    stack.estimator.rates_rads[0],
                    world.plant.omega_rads[0],
                )
            )
            if self.armed_gyro_noise_rads is not None and stack.armed:
                world.mpu.gyro_noise_rads = self.armed_gyro_noise_rads
                self.armed_gyro_noise_rads = None
        else:
            self.extra_pos.append(stack.pos_ctrl.axes[0].s)
            if self.swap is not None:
                phase, controller = self.swap
                t = world.t_ns * 1e-9
                if stack.mission.phase == phase.name and t >= phase.step_time_s:
                    # This position tick has just posted the level command; from the next attitude tick on,
                    # the case's controller flies, fresh (integrals 0, filters empty, ASMC k_hat = k0).
                    # the public hook: the controller is reset, and the sliding-variable failsafe follows its gains
                    gains = [ax.gains for ax in controller.axes[:2]] if controller.kind == "ftsmc" else []
                    stack.swap_attitude_controller(controller, gains)
                    self.swap = None
                    self.swap_t_s = t

    def arrays(self) -> dict[str, np.ndarray]:
        out = super().arrays()
        extra = np.array(self.extra_att, dtype=float).reshape(-1, 4)
        for i, name in enumerate(("s_roll", "k_hat_roll", "est_p", "true_p")):
            out[f"att_{name}"] = extra[:, i]
        out["pos_s_x"] = np.array(self.extra_pos, dtype=float)
        return out


# -------------------------------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Case:
    """One SITL flight.

    mission: 'roll-step' | 'roll-hold' | 'roll-sine' (attitude loop varied) | 'pos-step' | 'hold' | 'circle'
             (position loop varied).
    controller: 'ftsmc' | 'pid' | 'asmc' for the varied loop.
    com: True = the base configuration's centre-of-mass offsets (Table 1), False = h = 0.
    beta: roll/pitch beta (e) of the attitude FTSMC, None = the configuration's.
    noise: the Fig. 6b gyro noise (NOISE_GYRO_RADS) instead of the configuration's, from arming on.
    wind: 'none' | 'random' (Fig. 6c) | 'gust' (Fig. 9).
    """

    mission: str
    controller: str
    com: bool = False
    beta: float | None = None
    noise: bool = False
    wind: str = "none"

    @property
    def loop(self) -> str:
        return "attitude" if self.mission.startswith("roll") else "position"

    @property
    def label(self) -> str:
        """The 'controller' column of the results."""
        return self.controller if self.beta is None else f"{self.controller} beta={self.beta:g}"

    def describe(self) -> str:
        bits = [self.mission, self.label, "high CoM" if self.com else "h=0"]
        if self.noise:
            bits.append("noise")
        if self.wind != "none":
            bits.append(self.wind)
        return " / ".join(bits)


def case_config(base: Config, case: Case) -> Config:
    """The configuration of one case: base with the controller, world and disturbances of the case.

    The beta sweep's beta = 1.5 is refused by the YAML loader (0 < beta <= 1, the finite-time condition of
    (15)); FtsmcGains itself accepts any beta > 0, so it is set here with dataclasses.replace."""
    att, pos = base.control.attitude, base.control.position
    if case.loop == "attitude":
        att = dataclasses.replace(att, controller=case.controller)
    else:
        pos = dataclasses.replace(pos, controller=case.controller)
    if case.beta is not None:
        ftsmc = att.ftsmc
        att = dataclasses.replace(
            att,
            ftsmc=dataclasses.replace(
                ftsmc,
                roll=dataclasses.replace(ftsmc.roll, beta=case.beta),
                pitch=dataclasses.replace(ftsmc.pitch, beta=case.beta),
            ),
        )
    sim = base.sim
    plant = sim.plant
    if not case.com:
        plant = dataclasses.replace(plant, com_roll_z=0.0, com_roll_y=0.0, com_pitch_z=0.0, com_pitch_x=0.0)
    dist = sim.disturbance
    if case.wind == "random":
        dist = dataclasses.replace(
            dist,
            random_force_max_n=WIND_FORCE_N,
            random_force_period_s=WIND_PERIOD_S,
            random_force_axes=(True, True, False),
        )
    elif case.wind == "gust":
        start = _gust_start_s(base)
        gust = GustConfig(start_s=start, duration_s=GUST_DURATION_S, wind_mps=(GUST_MPS, 0.0, 0.0))
        dist = dataclasses.replace(dist, gusts=(gust,))
    sim = dataclasses.replace(sim, plant=plant, disturbance=dist)
    cfg = dataclasses.replace(
        base, control=dataclasses.replace(base.control, attitude=att, position=pos), sim=sim
    )
    safety = getattr(cfg, "safety", None)
    if case.loop == "attitude" and safety is not None and hasattr(safety, "geofence_min_m"):
        # The attitude manoeuvres drift sideways (the position loop holds the altitude only): a -30 deg roll
        # held for a second leaves the vehicle at ~5 m/s. The paper's attitude tests are not bounded by a
        # room, so the geofence failsafe is moved out of the way; every other failsafe stays armed.
        far = ATTITUDE_GEOFENCE_M
        cfg = dataclasses.replace(
            cfg,
            safety=dataclasses.replace(
                safety, geofence_min_m=(-far, -far, -1.0), geofence_max_m=(far, far, 50.0)
            ),
        )
    return cfg


def _gust_start_s(cfg: Config) -> float:
    """Absolute simulated time of the gust onset: after preflight (gyro calibration + WaitReady), take-off and
    GUST_LEAD_S of calm hold. The measured window starts at the gust, whatever the exact phase times are."""
    calib_s = cfg.imu.calibration_samples / cfg.loops.attitude_hz
    return calib_s + 1.5 + ALTITUDE_M / TAKEOFF_MPS + 2.5 + GUST_LEAD_S


def case_mission(case: Case) -> Mission:
    """The mission of one case: take-off, a short settling hold, the manoeuvre. No landing (the run ends when
    the mission does; nothing is measured on the way down)."""
    up = [Takeoff(ALTITUDE_M, TAKEOFF_MPS), Hold(1.0)]
    m = case.mission
    if m == "roll-step":
        return Mission(m, up + [AttitudeStep(ROLL_STEP_DEG, 0.0, ROLL_LEAD_S, ROLL_AFTER_S)])
    if m == "roll-hold":
        return Mission(m, up + [AttitudeStep(0.0, 0.0, 0.0, NOISE_HOLD_S)])
    if m == "roll-sine":
        return Mission(m, up + [AttitudeSine(SINE_AMPLITUDE_DEG, SINE_HZ, SINE_S)])
    if m == "pos-step":
        return Mission(m, up + [Hold(1.0), Step((POS_STEP_M, 0.0, 0.0), POS_AFTER_S)])
    if m == "hold":
        if case.wind == "gust":
            # Hold until the gust (its onset is at an absolute time), then measure it and its aftermath.
            return Mission(m, up + [_HoldUntil(_GUST_PLACEHOLDER), Measure(GUST_DURATION_S + GUST_AFTER_S)])
        return Mission(m, up + [Hold(1.0), Measure(WIND_HOLD_S)])
    if m == "circle":
        return Mission(
            m,
            up
            + [
                GoTo((CIRCLE_RADIUS_M, 0.0, ALTITUDE_M), 0.5),
                Hold(1.0),
                Circle(CIRCLE_RADIUS_M, CIRCLE_HZ, CIRCLE_TURNS, center_m=(0.0, 0.0, ALTITUDE_M)),
            ],
        )
    raise ValueError(f"unknown case mission {m!r}")


_GUST_PLACEHOLDER = -1.0


class _HoldUntil(Hold):
    """Hold until the absolute simulated time `until_s`."""

    def __init__(self, until_s: float):
        super().__init__(0.0)
        self.until_s = until_s

    def done(self, t_s: float, view: Any) -> bool:
        return t_s >= self.until_s


def _build_mission(case: Case, cfg: Config) -> Mission:
    mission = case_mission(case)
    for phase in mission.phases:
        if isinstance(phase, _HoldUntil) and phase.until_s == _GUST_PLACEHOLDER:
            phase.until_s = cfg.sim.disturbance.gusts[0].start_s
    return mission


# ---------------------------------------------------------------------------------------------- one case


@dataclass
class CaseResult:
    """Metrics of one flight (SI units, keys as in the result rows) and a short trace for the plots."""

    case: Case
    seed: int
    metrics: dict[str, float]
    trace: dict[str, list[float]] = field(default_factory=dict)
    crashed: bool = False
    note: str = ""
    wall_s: float = 0.0


def _phase(mission: Mission, cls: type, name: str | None = None) -> Phase:
    for p in mission.phases:
        if isinstance(p, cls) and (name is None or p.name == name):
            return p
    raise LookupError(f"no {cls.__name__} phase")


def _window(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    return (t >= t0) & (t < t1)


def _thin(t: np.ndarray, *ys: np.ndarray, n: int = 400) -> list[list[float]]:
    step = max(1, len(t) // n)
    return [np.round(a[::step], 5).tolist() for a in (t, *ys)]


def run_case(base: Config, case: Case, seed: int, timeout_s: float = 120.0) -> CaseResult:
    """Fly one case in lockstep SITL and measure it."""
    wall0 = time.perf_counter()
    cfg = case_config(base, case)
    mission = _build_mission(case, cfg)
    swap = None
    fly_cfg = cfg
    if case.mission == "roll-step":
        # Every controller starts the level command from the same state: the -30 deg hold is flown by the
        # HOLD_PID fixture (its angle integral holds -30 deg against the centre-of-mass torque) and the case's
        # controller takes over, reset, at the level command: the paper's initial-condition response
        # (Figs. 5a / 7a: -30 deg at rest, controller memory empty).
        from flightstack.runtime.build import build_attitude_controller

        swap = (_phase(mission, AttitudeStep, "attitude"), build_attitude_controller(cfg))
        att = cfg.control.attitude
        fixture = dataclasses.replace(att.pid, roll=HOLD_PID, pitch=HOLD_PID)
        fly_cfg = dataclasses.replace(
            cfg,
            control=dataclasses.replace(
                cfg.control, attitude=dataclasses.replace(att, controller="pid", pid=fixture)
            ),
        )
    rec = ExperimentRecorder(NOISE_GYRO_RADS if case.noise else None, swap)
    try:
        sitl = Sitl(fly_cfg, mission, seed=seed, lockstep=True, mocap_port=0)
        sitl.recorder = rec
        summary = sitl.run(timeout_s=timeout_s)
    except Exception as exc:  # noqa: BLE001 -- reported in the result (a stack's exception need not pickle)
        return CaseResult(
            case, seed, {}, note=f"error: {type(exc).__name__}: {exc}", wall_s=time.perf_counter() - wall0
        )
    arr = sitl.recorder.arrays()
    # A case's mission ends in the air by design (nothing is measured on the way down), so the SITL's run-on shows
    # the drop after it; only a crash while the case was flying counts.
    crashed = bool(summary["crashed"]) and summary["stop"]["reason"] == "crash"
    res = CaseResult(case, seed, {}, crashed=crashed)
    if crashed:
        res.note = f"crashed: {summary['crash_reason']}"
    elif not mission.finished:
        res.note = "mission did not finish"
    try:
        if swap is not None and not math.isfinite(rec.swap_t_s):
            raise ValueError("the level command was never given")
        _MEASURE[case.mission](res, cfg, mission, arr, rec)
    except (LookupError, ValueError) as exc:  # the flight ended before the manoeuvre (a crash)
        res.note = (res.note + "; " if res.note else "") + f"not measured: {exc}"
    res.wall_s = time.perf_counter() - wall0
    return res


def _measure_roll_step(
    res: CaseResult, cfg: Config, mission: Mission, arr: dict[str, np.ndarray], rec: ExperimentRecorder
) -> None:
    t_step = rec.swap_t_s  # the level command reaches the attitude loop (see run_case)
    t = arr["att_t"]
    w = t >= t_step
    tt, roll, est = t[w], arr["att_roll"][w], arr["att_est_roll"][w]
    if tt.size < 2 or tt[-1] - t_step < ROLL_AFTER_S - 0.1:
        raise ValueError("flight ended before the end of the roll step")
    m = res.metrics
    # On the estimated roll: what the controller regulates and what the paper's IMU-based plots show; the true
    # roll differs from it by the estimator's transient error (see ROLL_METRIC_NOTE).
    m["settling_s"] = settling_time(tt, est, 0.0, SETTLE_BAND)
    m["overshoot_pct"] = overshoot_pct(tt, est, 0.0)
    m["settling_truth_s"] = settling_time(tt, roll, 0.0, SETTLE_BAND)
    m["overshoot_truth_pct"] = overshoot_pct(tt, roll, 0.0)
    m["initial_roll_deg"] = math.degrees(float(roll[0]))
    ixx = cfg.vehicle.inertia_kgm2[0]
    tail = w & (t >= t[w][-1] - 1.5)
    m["u2_rms_tail_nm"] = ixx * rms(arr["att_u2"][tail] - arr["att_u2"][tail].mean())
    m["roll_std_tail_deg"] = math.degrees(float(np.std(arr["att_roll"][tail])))
    if cfg.control.attitude.controller == "ftsmc":
        g = cfg.control.attitude.ftsmc.roll
        s = arr["att_s_roll"][w]
        s0 = float(s[0])
        m["reach_time_bound_s"] = reach_time_bound(g, s0)  # (15), delta = 0 as in the paper (IV-B)
        m["reach_time_s"] = _reach_time(tt, s, s0)
    res.trace = dict(
        zip(
            ("t", "roll_deg", "sp_deg", "true_roll_deg"),
            _thin(tt - t_step, np.degrees(est), np.degrees(arr["att_sp_roll"][w]), np.degrees(roll)),
        )
    )


def _reach_time(t: np.ndarray, s: np.ndarray, s0: float, frac: float = 0.05) -> float:
    """First time [s] after t[0] at which |s| falls below frac |s0| (the state reaches the manifold (4))."""
    idx = np.flatnonzero(np.abs(s) <= frac * abs(s0))
    return float(t[idx[0]] - t[0]) if idx.size else math.inf


def _measure_roll_hold(
    res: CaseResult, cfg: Config, mission: Mission, arr: dict[str, np.ndarray], rec: ExperimentRecorder
) -> None:
    phase = _phase(mission, AttitudeStep, "attitude")
    t0, t1 = phase.t0 + NOISE_SKIP_S, phase.t0 + NOISE_HOLD_S
    t = arr["att_t"]
    w = _window(t, t0, t1)
    if w.sum() < 100:
        raise ValueError("flight ended before the noise window")
    m = res.metrics
    ixx = cfg.vehicle.inertia_kgm2[0]
    m["u2_rms_nm"] = ixx * rms(arr["att_u2"][w])  # RMS of U2 as a torque, Ixx U2 [N m] (Fig. 6b)
    m["roll_noise_var_rad2"] = float(np.var(arr["att_est_roll"][w] - arr["att_roll"][w]))
    m["rate_noise_var_rad2s2"] = float(np.var(arr["att_est_p"][w] - arr["att_true_p"][w]))
    m["roll_rms_deg"] = math.degrees(rms(arr["att_roll"][w]))
    k = arr["att_k_hat_roll"]
    if np.isfinite(k[w]).all():
        kw, tw = k[w], t[w]
        m["k_hat_start_rads2"] = float(kw[0])
        m["k_hat_end_rads2"] = float(kw[-1])
        m["k_hat_rate_rads2_per_s"] = float((kw[-1] - kw[0]) / (tw[-1] - tw[0]))
    res.trace = dict(
        zip(
            ("t", "u2_nm", "roll_deg"),
            _thin(t[w] - phase.t0, ixx * arr["att_u2"][w], np.degrees(arr["att_roll"][w])),
        )
    )
    if np.isfinite(k[w]).all():
        res.trace["k_hat"] = _thin(t[w], k[w])[1]


def _measure_roll_sine(
    res: CaseResult, cfg: Config, mission: Mission, arr: dict[str, np.ndarray], rec: ExperimentRecorder
) -> None:
    phase = _phase(mission, AttitudeSine)
    t = arr["att_t"]
    w = _window(t, phase.t0 + SINE_SKIP_S, phase.t0 + SINE_S)
    if w.sum() < 100:
        raise ValueError("flight ended before the roll sine")
    ref, act = arr["att_sp_roll"][w], arr["att_roll"][w]
    m = res.metrics
    m["phase_delay_rad"] = phase_delay_rad(t[w], ref, act, SINE_HZ)
    m["amplitude_ratio"] = float(np.std(act) / np.std(ref))
    res.trace = dict(
        zip(("t", "roll_deg", "sp_deg"), _thin(t[w] - phase.t0, np.degrees(act), np.degrees(ref)))
    )


def _measure_pos_step(
    res: CaseResult, cfg: Config, mission: Mission, arr: dict[str, np.ndarray], rec: ExperimentRecorder
) -> None:
    phase = _phase(mission, Step)
    t = arr["pos_t"]
    w = _window(t, phase.t0, phase.t0 + POS_AFTER_S)
    if w.sum() < 100 or t[w][-1] - phase.t0 < POS_AFTER_S - 0.1:
        raise ValueError("flight ended before the end of the position step")
    tt, x = t[w], arr["pos_x"][w]
    target = float(phase.sp.position_m[0])
    m = res.metrics
    m["settling_s"] = settling_time(tt, x, target, SETTLE_BAND)
    m["overshoot_pct"] = overshoot_pct(tt, x, target)
    if cfg.control.position.controller == "ftsmc":
        g = cfg.control.position.ftsmc.x
        s = arr["pos_s_x"][w]
        m["reach_time_bound_s"] = reach_time_bound(g, float(s[0]))
        m["reach_time_s"] = _reach_time(tt, s, float(s[0]))
    res.trace = dict(zip(("t", "x_m", "sp_m"), _thin(tt - phase.t0, x, arr["pos_sp_x"][w])))


def _measure_hold(
    res: CaseResult, cfg: Config, mission: Mission, arr: dict[str, np.ndarray], rec: ExperimentRecorder
) -> None:
    phase = _phase(mission, Measure)
    if res.case.wind == "gust" and phase.t0 > cfg.sim.disturbance.gusts[0].start_s + 0.05:
        raise ValueError("the gust began before the measured hold (take-off took longer than planned)")
    t = arr["pos_t"]
    w = _window(t, phase.t0, phase.t0 + phase.duration_s)
    if w.sum() < 100:
        raise ValueError("flight ended before the measured hold")
    ref = np.column_stack([arr["pos_sp_x"][w], arr["pos_sp_y"][w], arr["pos_sp_z"][w]])
    act = np.column_stack([arr["pos_x"][w], arr["pos_y"][w], arr["pos_z"][w]])
    err = np.linalg.norm(act - ref, axis=1)
    m = res.metrics
    m["mean_error_m"] = mean_tracking_error(ref, act)
    m["max_error_m"] = float(err.max())
    res.trace = dict(
        zip(
            ("t", "error_m", "x_m", "y_m"),
            _thin(t[w] - phase.t0, err, act[:, 0] - ref[:, 0], act[:, 1] - ref[:, 1]),
        )
    )


def _measure_circle(
    res: CaseResult, cfg: Config, mission: Mission, arr: dict[str, np.ndarray], rec: ExperimentRecorder
) -> None:
    phase = _phase(mission, Circle)
    t = arr["pos_t"]
    t_end = phase.t0 + CIRCLE_TURNS / CIRCLE_HZ
    w = _window(t, phase.t0, t_end)
    steady = _window(t, phase.t0 + CIRCLE_SKIP_TURNS / CIRCLE_HZ, t_end)
    if steady.sum() < 100:
        raise ValueError("flight ended before the circle")
    xyz = ("x", "y", "z")
    ref = np.column_stack([arr[f"pos_sp_{k}"] for k in xyz])
    act = np.column_stack([arr[f"pos_{k}"] for k in xyz])
    m = res.metrics
    m["mean_error_m"] = mean_tracking_error(ref[steady], act[steady])
    m["mean_error_all_turns_m"] = mean_tracking_error(ref[w], act[w])
    radius = np.hypot(act[steady, 0] - phase.c[0], act[steady, 1] - phase.c[1])
    m["radius_error_m"] = float(np.mean(radius) - CIRCLE_RADIUS_M)
    ref, act = ref[w], act[w]
    res.trace = dict(
        zip(
            ("t", "x_m", "y_m", "sp_x_m", "sp_y_m"),
            _thin(t[w] - phase.t0, act[:, 0], act[:, 1], ref[:, 0], ref[:, 1]),
        )
    )


_MEASURE: dict[
    str, Callable[[CaseResult, Config, Mission, dict[str, np.ndarray], ExperimentRecorder], None]
] = {
    "roll-step": _measure_roll_step,
    "roll-hold": _measure_roll_hold,
    "roll-sine": _measure_roll_sine,
    "pos-step": _measure_pos_step,
    "hold": _measure_hold,
    "circle": _measure_circle,
}


# ---------------------------------------------------------------------------------------------- scenarios

MetricMap = tuple[tuple[str, str], ...]  # (metric of the case, metric of the row)


@dataclass(frozen=True)
class Derived:
    """A row computed per seed from two cases: 'growth' = (b / a - 1) x 100 %, 'ratio' = a / b."""

    kind: str
    metric: str  # the case metric compared
    a: Case
    b: Case
    row_metric: str
    controller: str


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    uses: tuple[tuple[Case, MetricMap], ...]
    derived: tuple[Derived, ...] = ()
    plot: tuple[str, str, str] = ("t", "", "")  # trace keys (x, y) and the y-axis label
    plot_cases: tuple[Case, ...] = ()

    @property
    def cases(self) -> tuple[Case, ...]:
        """Every case the scenario needs (rows and derived rows), in order, without duplicates."""
        out: dict[Case, None] = {}
        for c, _ in self.uses:
            out[c] = None
        for d in self.derived:
            out[d.a] = None
            out[d.b] = None
        return tuple(out)


def _same(*names: str) -> MetricMap:
    return tuple((n, n) for n in names)


def _by_controller(mission: str, **kw: Any) -> tuple[Case, ...]:
    return tuple(Case(mission, c, **kw) for c in CONTROLLERS)


def _ratio(metric: str, mission: str, **kw: Any) -> Derived:
    return Derived(
        "ratio",
        metric,
        Case(mission, "pid", **kw),
        Case(mission, "ftsmc", **kw),
        f"{metric}_ratio",
        "pid/ftsmc",
    )


def _scenarios() -> dict[str, Scenario]:
    step_metrics = _same("settling_s", "overshoot_pct", "reach_time_bound_s", "reach_time_s")
    roll_metrics = _same(
        "settling_s",
        "overshoot_pct",
        "settling_truth_s",
        "overshoot_truth_pct",
        "reach_time_bound_s",
        "reach_time_s",
    )
    nominal_roll = _by_controller("roll-step", com=False)
    com_roll = _by_controller("roll-step", com=True)
    clean_beta = tuple(Case("roll-step", "ftsmc", com=True, beta=b) for b in BETAS)
    noisy_beta = tuple(Case("roll-step", "ftsmc", com=True, beta=b, noise=True) for b in BETAS)
    noisy = _by_controller("roll-hold", noise=True)
    quiet = _by_controller("roll-hold", noise=False)
    wind = _by_controller("hold", wind="random")
    gust = _by_controller("hold", com=True, wind="gust")
    scen = [
        Scenario(
            "roll-nominal",
            "roll regulation -30 -> 0 deg, h = 0 (Table 3, Fig. 5a)",
            tuple((c, roll_metrics) for c in nominal_roll),
            plot=("t", "roll_deg", "roll [deg]"),
        ),
        Scenario(
            "roll-com",
            "roll regulation -30 -> 0 deg with the high centre of mass (Fig. 7a)",
            tuple((c, roll_metrics) for c in com_roll),
            tuple(
                Derived(
                    "growth", metric, Case("roll-step", c, com=False), Case("roll-step", c, com=True), row, c
                )
                for metric, row in (
                    ("settling_s", "settling_growth_pct"),
                    ("settling_truth_s", "settling_truth_growth_pct"),
                )
                for c in CONTROLLERS
            ),
            plot=("t", "roll_deg", "roll [deg]"),
        ),
        Scenario(
            "beta-sweep",
            "finite-time beta = 0.5 / 0.9 / 1.5, high CoM; then with the Fig. 6b noise (Fig. 7)",
            tuple((c, roll_metrics) for c in clean_beta)
            + tuple(
                (
                    c,
                    (
                        ("u2_rms_tail_nm", "u2_rms_tail_noise_nm"),
                        ("roll_std_tail_deg", "roll_std_tail_noise_deg"),
                    ),
                )
                for c in noisy_beta
            ),
            plot=("t", "roll_deg", "roll [deg]"),
            plot_cases=clean_beta,
        ),
        Scenario(
            "noise",
            "level-attitude regulation under sensor noise (Fig. 6a, 6b)",
            tuple(
                (
                    c,
                    _same(
                        "u2_rms_nm",
                        "roll_noise_var_rad2",
                        "rate_noise_var_rad2s2",
                        "roll_rms_deg",
                        "k_hat_start_rads2",
                        "k_hat_end_rads2",
                        "k_hat_rate_rads2_per_s",
                    ),
                )
                for c in noisy
            )
            + tuple(
                (
                    c,
                    (
                        ("u2_rms_nm", "u2_rms_no_noise_nm"),
                        ("k_hat_rate_rads2_per_s", "k_hat_rate_no_noise_rads2_per_s"),
                    ),
                )
                for c in quiet
            ),
            plot=("t", "u2_nm", "Ixx U2 [N m]"),
            plot_cases=noisy,
        ),
        Scenario(
            "pos-step",
            "position step 0.5 m in x, h = 0 (Table 3, Fig. 5b)",
            tuple((c, step_metrics) for c in _by_controller("pos-step")),
            plot=("t", "x_m", "x [m]"),
        ),
        Scenario(
            "wind",
            f"position hold in random horizontal wind <= {WIND_FORCE_N:g} N (Fig. 6c, 6d)",
            tuple((c, _same("mean_error_m", "max_error_m")) for c in wind),
            (_ratio("mean_error_m", "hold", wind="random"),),
            plot=("t", "error_m", "position error [m]"),
        ),
        Scenario(
            "gust",
            f"position hold in a {GUST_MPS:g} m/s gust, high CoM (Fig. 9, Table 4)",
            tuple((c, _same("mean_error_m", "max_error_m")) for c in gust),
            (_ratio("mean_error_m", "hold", com=True, wind="gust"),),
            plot=("t", "error_m", "position error [m]"),
        ),
        Scenario(
            "roll-sine",
            f"{SINE_HZ:g} Hz roll tracking, high CoM (Fig. 8, Table 4)",
            tuple(
                (c, _same("phase_delay_rad", "amplitude_ratio"))
                for c in _by_controller("roll-sine", com=True)
            ),
            plot=("t", "roll_deg", "roll [deg]"),
        ),
        Scenario(
            "circle",
            f"circle r = {CIRCLE_RADIUS_M:g} m at {CIRCLE_HZ:g} Hz, high CoM (Fig. 10, Table 4)",
            tuple(
                (c, _same("mean_error_m", "mean_error_all_turns_m", "radius_error_m"))
                for c in _by_controller("circle", com=True)
            ),
            (_ratio("mean_error_m", "circle", com=True),),
            plot=("x_m", "y_m", "y [m]"),
        ),
    ]
    return {s.name: s for s in scen}


SCENARIOS: dict[str, Scenario] = _scenarios()

# The paper's figures, keyed by (scenario, row metric, controller). Sources in DESIGN.md's table.
PAPER: dict[tuple[str, str, str], float] = {
    ("roll-nominal", "settling_s", "pid"): 0.78,
    ("roll-nominal", "settling_s", "ftsmc"): 0.8,
    ("roll-nominal", "settling_s", "asmc"): 0.78,  # IV-C: ASMC "0.78 s to 1.01 s"
    ("roll-nominal", "overshoot_pct", "pid"): 0.0,
    ("roll-nominal", "overshoot_pct", "ftsmc"): 0.37,
    ("roll-nominal", "reach_time_bound_s", "ftsmc"): 1.3,  # (15), IV-B
    ("roll-com", "settling_s", "pid"): 1.93,
    ("roll-com", "settling_s", "ftsmc"): 0.93,
    ("roll-com", "settling_s", "asmc"): 1.01,
    ("roll-com", "overshoot_pct", "pid"): 7.9,
    ("roll-com", "overshoot_pct", "ftsmc"): 1.67,
    ("roll-com", "overshoot_pct", "asmc"): 1.1,
    ("roll-com", "settling_growth_pct", "pid"): 147.0,
    ("roll-com", "settling_growth_pct", "ftsmc"): 16.0,
    ("roll-com", "settling_growth_pct", "asmc"): 29.0,
    ("roll-com", "reach_time_bound_s", "ftsmc"): 1.3,
    ("beta-sweep", "settling_s", "ftsmc beta=0.9"): 0.93,
    ("beta-sweep", "overshoot_pct", "ftsmc beta=0.9"): 1.67,
    ("beta-sweep", "reach_time_bound_s", "ftsmc beta=0.9"): 1.3,
    ("noise", "u2_rms_nm", "ftsmc"): 0.065,
    ("noise", "u2_rms_nm", "pid"): 0.096,
    ("noise", "u2_rms_nm", "asmc"): 1.17,
    **{("noise", "roll_noise_var_rad2", c): 5e-4 for c in CONTROLLERS},
    **{("noise", "rate_noise_var_rad2s2", c): 0.22 for c in CONTROLLERS},
    ("pos-step", "settling_s", "pid"): 3.8,
    ("pos-step", "settling_s", "ftsmc"): 3.6,
    ("pos-step", "overshoot_pct", "pid"): 0.0,
    ("pos-step", "overshoot_pct", "ftsmc"): 0.0,
    ("pos-step", "reach_time_bound_s", "ftsmc"): 0.9,
    ("wind", "mean_error_m", "ftsmc"): 0.04,
    ("wind", "mean_error_m", "pid"): 0.11,
    ("wind", "mean_error_m_ratio", "pid/ftsmc"): 0.11 / 0.04,
    ("gust", "mean_error_m", "ftsmc"): 0.072,
    ("gust", "mean_error_m", "pid"): 0.197,
    ("gust", "mean_error_m_ratio", "pid/ftsmc"): 0.197 / 0.072,
    ("roll-sine", "phase_delay_rad", "ftsmc"): 2.05,
    ("roll-sine", "phase_delay_rad", "pid"): 2.92,
    ("circle", "mean_error_m", "ftsmc"): 0.11,
    ("circle", "mean_error_m", "pid"): 0.24,
    ("circle", "mean_error_m_ratio", "pid/ftsmc"): 0.24 / 0.11,
}

UNITS = {
    "settling_s": "s",
    "settling_truth_s": "s",
    "overshoot_truth_pct": "%",
    "settling_truth_growth_pct": "%",
    "overshoot_pct": "%",
    "reach_time_bound_s": "s",
    "reach_time_s": "s",
    "settling_growth_pct": "%",
    "u2_rms_tail_noise_nm": "N m",
    "roll_std_tail_noise_deg": "deg",
    "u2_rms_nm": "N m",
    "u2_rms_no_noise_nm": "N m",
    "roll_noise_var_rad2": "rad^2",
    "rate_noise_var_rad2s2": "(rad/s)^2",
    "roll_rms_deg": "deg",
    "k_hat_start_rads2": "rad/s^2",
    "k_hat_end_rads2": "rad/s^2",
    "k_hat_rate_rads2_per_s": "rad/s^3",
    "k_hat_rate_no_noise_rads2_per_s": "rad/s^3",
    "mean_error_m": "m",
    "max_error_m": "m",
    "mean_error_all_turns_m": "m",
    "radius_error_m": "m",
    "mean_error_m_ratio": "-",
    "phase_delay_rad": "rad",
    "amplitude_ratio": "-",
}


def scenario_names() -> tuple[str, ...]:
    return tuple(SCENARIOS)


def resolve(names: Iterable[str]) -> list[Scenario]:
    """Scenarios by name; 'all' = every one. Raises KeyError naming the unknown one."""
    out: list[Scenario] = []
    for n in names:
        if n == "all":
            out.extend(s for s in SCENARIOS.values() if s not in out)
        elif n in SCENARIOS:
            if SCENARIOS[n] not in out:
                out.append(SCENARIOS[n])
        else:
            raise KeyError(f"unknown scenario {n!r}: expected one of {', '.join(SCENARIOS)} or all")
    return out


# --------------------------------------------------------------------------------------------------- runs

Results = dict[tuple[Case, int], CaseResult]


class Progress:
    """A plain-text progress bar on a stream (stderr): redrawn in place on a terminal, one line per run
    otherwise (CI logs)."""

    def __init__(self, total: int, stream: Any = None, width: int = 30):
        self.total, self.done, self.width = total, 0, width
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()

    def update(self, text: str) -> None:
        self.done += 1
        n = int(self.width * self.done / max(1, self.total))
        line = (
            f"[{'#' * n}{'.' * (self.width - n)}] {self.done}/{self.total} "
            f"{time.perf_counter() - self.t0:5.1f} s  {text}"
        )
        if self.tty:
            self.stream.write("\r\033[K" + line)
            if self.done >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _run_task(base: Config, case: Case, seed: int) -> CaseResult:
    return run_case(base, case, seed)


def run_cases(
    base: Config, cases: Sequence[Case], seeds: Sequence[int], jobs: int = 1, progress: Progress | None = None
) -> Results:
    """Fly every (case, seed); jobs > 1 runs them in that many processes. Returns {(case, seed): result}."""
    tasks = [(c, s) for c in cases for s in seeds]
    out: Results = {}

    def note(r: CaseResult) -> None:
        out[(r.case, r.seed)] = r
        if progress is not None:
            progress.update(f"{r.case.describe()} seed {r.seed}" + (f"  [{r.note}]" if r.note else ""))

    if jobs <= 1 or len(tasks) <= 1:
        for c, s in tasks:
            note(run_case(base, c, s))
        return out
    # Longest flights first: the pool then ends with short ones and the cores stay busy.
    order = sorted(tasks, key=lambda cs: -_duration_guess(cs[0]))
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(_run_task, base, c, s) for c, s in order]
        for fut in as_completed(futures):
            note(fut.result())
    return out


def _duration_guess(case: Case) -> float:
    return {
        "roll-step": ROLL_LEAD_S + ROLL_AFTER_S,
        "roll-hold": NOISE_HOLD_S,
        "roll-sine": SINE_S,
        "pos-step": 1.0 + POS_AFTER_S,
        "hold": WIND_HOLD_S if case.wind == "random" else 12.0,
        "circle": 2.0 + CIRCLE_TURNS / CIRCLE_HZ,
    }[case.mission]


# --------------------------------------------------------------------------------------------------- rows


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _row(
    scenario: str, metric: str, controller: str, values: list[float], seeds: Sequence[int]
) -> dict[str, Any]:
    arr = np.array(values, dtype=float)
    if arr.size and np.isfinite(arr).all():
        mean = float(arr.mean())
        std = float(arr.std(ddof=1)) if arr.size > 1 else 0.0
    elif arr.size:
        mean, std = (math.inf if np.isinf(arr).any() else math.nan), math.nan
    else:
        mean = std = math.nan
    paper = PAPER.get((scenario, metric, controller))
    return {
        "scenario": scenario,
        "metric": metric,
        "controller": controller,
        "value": _finite_or_none(mean),
        "paper_value": paper,
        "seeds": len(values),
        "mean": _finite_or_none(mean),
        "std": _finite_or_none(std),
        "unit": UNITS.get(metric, ""),
        "values": [_finite_or_none(v) for v in values],
        "seed_list": list(seeds),
        "never": bool(np.isinf(arr).any()) if arr.size else False,
    }


def scenario_rows(scenario: Scenario, results: Results, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """The result rows of one scenario (mean and spread over the seeds), paper values beside."""
    rows: list[dict[str, Any]] = []
    for case, mapping in scenario.uses:
        per_seed = [results[(case, s)] for s in seeds if (case, s) in results]
        for src, dst in mapping:
            vals = [r.metrics[src] for r in per_seed if src in r.metrics]
            if vals:
                rows.append(_row(scenario.name, dst, case.label, vals, seeds))
    for d in scenario.derived:
        vals = []
        for s in seeds:
            ra, rb = results.get((d.a, s)), results.get((d.b, s))
            if ra is None or rb is None or d.metric not in ra.metrics or d.metric not in rb.metrics:
                continue
            a, b = ra.metrics[d.metric], rb.metrics[d.metric]
            if d.kind == "growth":
                vals.append((b / a - 1.0) * 100.0 if a > 0 else math.nan)
            else:
                vals.append(a / b if b > 0 else math.nan)
        if vals:
            rows.append(_row(scenario.name, d.row_metric, d.controller, vals, seeds))
    return rows


def run_experiments(
    names: Iterable[str], base: Config, seeds: Sequence[int], jobs: int = 1, progress: bool | Progress = False
) -> tuple[list[dict[str, Any]], Results, list[Scenario]]:
    """Run the named scenarios ('all' for every one): (rows, per-run results, scenarios)."""
    scenarios = resolve(names)
    cases: dict[Case, None] = {}
    for sc in scenarios:
        for c in sc.cases:
            cases[c] = None
    bar = (
        progress
        if isinstance(progress, Progress)
        else (Progress(len(cases) * len(seeds)) if progress else None)
    )
    results = run_cases(base, list(cases), seeds, jobs, bar)
    rows = [r for sc in scenarios for r in scenario_rows(sc, results, seeds)]
    return rows, results, scenarios


# ------------------------------------------------------------------------------------------------ reports


def _fmt(x: float | None, never: bool = False) -> str:
    if x is None:
        return "never" if never else "-"
    a = abs(x)
    if a != 0.0 and (a < 1e-2 or a >= 1e4):
        return f"{x:.2e}"
    return f"{x:.3f}" if a < 10 else f"{x:.1f}"


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """A plain-text table: scenario, metric, controller, ours (mean +- std over the seeds), the paper's."""
    head = ("scenario", "metric", "controller", "ours", "paper", "unit")
    body = []
    for r in rows:
        ours = _fmt(r["mean"], r.get("never", False))
        if r["seeds"] > 1 and r["std"] is not None:
            ours += f" ± {_fmt(r['std'])}"
        body.append((r["scenario"], r["metric"], r["controller"], ours, _fmt(r["paper_value"]), r["unit"]))
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    last = None
    for b in body:
        if last is not None and b[0] != last:
            lines.append("")
        last = b[0]
        lines.append(
            "  ".join(
                v.ljust(w) if i < 3 else v.rjust(w) if i < 5 else v for i, (v, w) in enumerate(zip(b, widths))
            )
        )
    return "\n".join(lines)


def _get(rows: Sequence[dict[str, Any]], scenario: str, metric: str, controller: str) -> float | None:
    for r in rows:
        if (r["scenario"], r["metric"], r["controller"]) == (scenario, metric, controller):
            return math.inf if r.get("never") else r["mean"]
    return None


def check_targets(rows: Sequence[dict[str, Any]]) -> list[tuple[str, bool | None, str]]:
    """The reproduction targets: (description, passed (None = not run), the numbers)."""
    out: list[tuple[str, bool | None, str]] = []

    def add(desc: str, values: list[float | None], test: Callable[..., bool], detail: str) -> None:
        if any(v is None for v in values):
            out.append((desc, None, "not run"))
        else:
            out.append((desc, bool(test(*values)), detail.format(*values)))

    g = [_get(rows, "roll-com", "settling_growth_pct", c) for c in ("ftsmc", "pid")]
    add(
        "high-CoM settling growth: finite-time <= 20 %, PID >= 100 %",
        g,
        lambda f, p: f <= 20.0 and p >= 100.0,
        "ftsmc {:+.1f} %, pid {:+.1f} %",
    )
    w = [_get(rows, "wind", "mean_error_m", c) for c in ("ftsmc", "pid")]
    add(
        "random-wind hold: finite-time mean error <= 0.05 m, PID/finite-time >= 2",
        w,
        lambda f, p: f <= 0.05 and p / f >= 2.0,
        "ftsmc {:.3f} m, pid {:.3f} m",
    )
    c = [_get(rows, "circle", "mean_error_m", k) for k in ("ftsmc", "pid")]
    add(
        "circle: finite-time mean error <= 0.11 m and below PID's",
        c,
        lambda f, p: f <= 0.11 and f < p,
        "ftsmc {:.3f} m, pid {:.3f} m",
    )
    n = [
        _get(rows, "noise", "k_hat_rate_rads2_per_s", "asmc"),
        _get(rows, "noise", "u2_rms_nm", "ftsmc"),
        _get(rows, "noise", "u2_rms_nm", "pid"),
    ]
    add(
        "noise: ASMC k_hat grows; finite-time U2 RMS below PID's",
        n,
        lambda k, f, p: k > 0.0 and f < p,
        "asmc k_hat rate {:.2f} rad/s^3, U2 RMS ftsmc {:.3f} N m, pid {:.3f} N m",
    )
    return out


def format_targets(checks: Sequence[tuple[str, bool | None, str]]) -> str:
    mark = {True: "PASS", False: "FAIL", None: "----"}
    return "\n".join(f"  {mark[ok]}  {desc}: {detail}" for desc, ok, detail in checks)


def write_json(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(list(rows), indent=2, allow_nan=False))
    return p


def write_plots(
    scenarios: Sequence[Scenario], results: Results, seeds: Sequence[int], directory: str | Path
) -> list[Path]:
    """One PNG per scenario: the response of each of its cases (first seed). Needs matplotlib (optional
    dependency); the Agg canvas, no pyplot, so nothing touches a display."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for sc in scenarios:
        xkey, ykey, ylabel = sc.plot
        cases = sc.plot_cases or tuple(c for c, _ in sc.uses)
        fig = Figure(figsize=(8, 4.5), dpi=100, layout="constrained")
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        drew_ref = False
        for case in cases:
            r = results.get((case, seeds[0]))
            if r is None or ykey not in r.trace:
                continue
            ax.plot(r.trace[xkey], r.trace[ykey], linewidth=1.2, label=case.label)
            ref = {"roll_deg": "sp_deg", "x_m": "sp_m", "y_m": "sp_y_m"}.get(ykey)
            if ref in r.trace and not drew_ref:
                rx = r.trace["sp_x_m"] if xkey == "x_m" else r.trace[xkey]
                ax.plot(rx, r.trace[ref], "k--", linewidth=0.8, label="setpoint")
                drew_ref = True
        ax.set_xlabel("x [m]" if xkey == "x_m" else "time after the manoeuvre starts [s]")
        ax.set_ylabel(ylabel)
        if xkey == "x_m":
            ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(sc.title, fontsize="medium")
        ax.grid(True, linewidth=0.4, alpha=0.6)
        ax.legend(fontsize="small")
        p = d / f"{sc.name}.png"
        fig.savefig(p, format="png")
        written.append(p)
    return written
