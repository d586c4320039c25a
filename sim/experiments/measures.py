"""What is measured on one flown case: settling and overshoot of the roll and position steps, the reach time
of the sliding variable, control effort and noise at level attitude, tracking errors in wind and on the
circle, phase delay of the roll sine. Each `measure_*` fills a CaseResult's metrics and its short plot trace
from the recorder's arrays (simulated truth beside what the stack saw); the metric definitions themselves
(settling, overshoot, RMS, tracking error, phase delay) are flightstack/tools/metrics.py's, the same as for
any flight log.

A measurement that cannot be made (the flight ended before its window) raises ValueError or LookupError; the
runner notes it on the result.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from flightstack.config import Config
from flightstack.control.gains import com_reach_bound, reach_time_bound
from flightstack.setpoints.missions import AttitudeSine, AttitudeStep, Circle, Mission, Step
from flightstack.tools.metrics import mean_tracking_error, overshoot_pct, phase_delay_rad, rms, settling_time
from sim.experiments.cases import (
    CIRCLE_HZ,
    CIRCLE_RADIUS_M,
    CIRCLE_TURNS,
    NOISE_HOLD_S,
    POS_AFTER_S,
    ROLL_AFTER_S,
    ROLL_STEP_DEG,
    SINE_HZ,
    SINE_S,
    CaseResult,
    Measure,
    flown_phase,
)

SETTLE_BAND = 0.02  # Table 3: 2 % settling band
NOISE_SKIP_S = 1.0  # start of the noise window after the level command
SINE_SKIP_S = 1.0  # the roll sine's phase delay is measured after its first second
CIRCLE_SKIP_TURNS = 1.0  # the first turn is the entry transient (the setpoint starts at full speed)
THIN_POINTS = 400  # about this many points per plot trace


class Flown(NamedTuple):
    """One flown case as the measures see it: its configuration (the case's, not the roll step's fixture), its
    mission (phase start times filled in by the flight), the recorder's arrays and the simulated time [s] the
    case's controller took over (NaN if there was no takeover)."""

    cfg: Config
    mission: Mission
    arr: dict[str, np.ndarray]
    takeover_t_s: float


def measure(res: CaseResult, run: Flown) -> None:
    """Fill res.metrics and res.trace for res.case's manoeuvre."""
    MEASURES[res.case.mission](res, run)


def window(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """The samples with t0 <= t < t1 (a boolean mask)."""
    return (t >= t0) & (t < t1)


def thin(t: np.ndarray, *ys: np.ndarray, n: int = THIN_POINTS) -> list[list[float]]:
    """t and ys down-sampled to about n points (every k-th sample), rounded for a small JSON/plot trace."""
    step = max(1, len(t) // n)
    return [np.round(a[::step], 5).tolist() for a in (t, *ys)]


def reach_time(t: np.ndarray, s: np.ndarray, s0: float, frac: float = 0.05) -> float:
    """First time [s] after t[0] at which |s| falls below frac |s0| (the state reaches the manifold (4))."""
    idx = np.flatnonzero(np.abs(s) <= frac * abs(s0))
    return float(t[idx[0]] - t[0]) if idx.size else math.inf


def measure_roll_step(res: CaseResult, run: Flown) -> None:
    """Figs. 5a / 7a: the -30 deg -> 0 roll step from the takeover on (settling, overshoot, reach time)."""
    cfg, arr, t_step = run.cfg, run.arr, run.takeover_t_s
    t = arr["att_t"]
    w = t >= t_step
    tt, roll, est = t[w], arr["att_roll"][w], arr["att_est_roll"][w]
    if tt.size < 2 or tt[-1] - t_step < ROLL_AFTER_S - 0.1:
        raise ValueError("flight ended before the end of the roll step")
    m = res.metrics
    # On the true roll (the world's); the same on the estimated roll (what the controller regulates) beside it.
    m["settling_s"] = settling_time(tt, roll, 0.0, SETTLE_BAND)
    m["overshoot_pct"] = overshoot_pct(tt, roll, 0.0)
    m["settling_est_s"] = settling_time(tt, est, 0.0, SETTLE_BAND)
    m["overshoot_est_pct"] = overshoot_pct(tt, est, 0.0)
    m["initial_roll_deg"] = math.degrees(float(roll[0]))
    # the estimator's tilt error (roll and pitch, estimate - truth) over the recovery, at its worst sample
    pitch_err = arr["att_est_pitch"][w] - arr["att_pitch"][w]
    m["est_tilt_error_max_deg"] = math.degrees(float(np.max(np.hypot(est - roll, pitch_err))))
    ixx = cfg.vehicle.inertia_kgm2[0]
    tail = w & (t >= t[w][-1] - 1.5)
    m["u2_rms_tail_nm"] = ixx * rms(arr["att_u2"][tail] - arr["att_u2"][tail].mean())
    m["roll_std_tail_deg"] = math.degrees(float(np.std(arr["att_roll"][tail])))
    if cfg.control.attitude.controller == "ftsmc":
        s = arr["att_s_roll"][w]
        s0 = float(s[0])
        # (15) with the delta of the vehicle's CoM torque (19) over the step's tilt (gains.com_reach_bound: what the
        # sliding-variable failsafe and `gains reach-time --delta auto` use); delta = 0 (IV-B) beside it
        c = cfg.vehicle.com_torque_rads2
        bound = com_reach_bound(cfg.control.attitude.ftsmc.roll, s0, c[0], c[1], abs(math.radians(ROLL_STEP_DEG)))
        m["reach_time_bound_s"] = bound.time_s
        m["reach_time_bound_delta0_s"] = reach_time_bound(cfg.control.attitude.ftsmc.roll, s0)
        m["reach_time_s"] = reach_time(tt, s, s0)
    traces = thin(tt - t_step, np.degrees(est), np.degrees(arr["att_sp_roll"][w]), np.degrees(roll))
    res.trace = dict(zip(("t", "roll_deg", "sp_deg", "true_roll_deg"), traces))


def measure_roll_hold(res: CaseResult, run: Flown) -> None:
    """Figs. 6a / 6b: level attitude under sensor noise (effort, estimator noise, ASMC gain growth)."""
    cfg, arr = run.cfg, run.arr
    phase = flown_phase(run.mission, AttitudeStep, "attitude")
    t = arr["att_t"]
    w = window(t, phase.t0 + NOISE_SKIP_S, phase.t0 + NOISE_HOLD_S)
    if w.sum() < 100:
        raise ValueError("flight ended before the noise window")
    m = res.metrics
    ixx = cfg.vehicle.inertia_kgm2[0]
    m["u2_rms_nm"] = ixx * rms(arr["att_u2"][w])  # RMS of U2 as a torque, Ixx U2 [N m] (Fig. 6b)
    m["roll_noise_var_rad2"] = float(np.var(arr["att_est_roll"][w] - arr["att_roll"][w]))
    m["rate_noise_var_rad2s2"] = float(np.var(arr["att_est_p"][w] - arr["att_true_p"][w]))
    m["roll_rms_deg"] = math.degrees(rms(arr["att_roll"][w]))
    k = arr["att_k_hat_roll"]
    adaptive = bool(np.isfinite(k[w]).all())  # ASMC: k_hat is NaN for the other controllers
    if adaptive:
        kw, tw = k[w], t[w]
        m["k_hat_start_rads2"] = float(kw[0])
        m["k_hat_end_rads2"] = float(kw[-1])
        m["k_hat_rate_rads2_per_s"] = float((kw[-1] - kw[0]) / (tw[-1] - tw[0]))
    traces = thin(t[w] - phase.t0, ixx * arr["att_u2"][w], np.degrees(arr["att_roll"][w]))
    res.trace = dict(zip(("t", "u2_nm", "roll_deg"), traces))
    if adaptive:
        res.trace["k_hat"] = thin(t[w], k[w])[1]


def measure_roll_sine(res: CaseResult, run: Flown) -> None:
    """Fig. 8: phase delay of the true roll behind the commanded 2 Hz sine, and the amplitude ratio."""
    arr = run.arr
    phase = flown_phase(run.mission, AttitudeSine)
    t = arr["att_t"]
    w = window(t, phase.t0 + SINE_SKIP_S, phase.t0 + SINE_S)
    if w.sum() < 100:
        raise ValueError("flight ended before the roll sine")
    ref, act = arr["att_sp_roll"][w], arr["att_roll"][w]
    m = res.metrics
    m["phase_delay_rad"] = phase_delay_rad(t[w], ref, act, SINE_HZ)
    m["amplitude_ratio"] = float(np.std(act) / np.std(ref))
    traces = thin(t[w] - phase.t0, np.degrees(act), np.degrees(ref))
    res.trace = dict(zip(("t", "roll_deg", "sp_deg"), traces))


def measure_pos_step(res: CaseResult, run: Flown) -> None:
    """Table 3 / Fig. 5b: the 0.5 m step in x (settling, overshoot, reach time of the position loop)."""
    cfg, arr = run.cfg, run.arr
    phase = flown_phase(run.mission, Step)
    t = arr["pos_t"]
    w = window(t, phase.t0, phase.t0 + POS_AFTER_S)
    if w.sum() < 100 or t[w][-1] - phase.t0 < POS_AFTER_S - 0.1:
        raise ValueError("flight ended before the end of the position step")
    tt, x = t[w], arr["pos_x"][w]
    target = float(phase.sp.position_m[0])
    m = res.metrics
    m["settling_s"] = settling_time(tt, x, target, SETTLE_BAND)
    m["overshoot_pct"] = overshoot_pct(tt, x, target)
    if cfg.control.position.controller == "ftsmc":
        s = arr["pos_s_x"][w]
        m["reach_time_bound_s"] = reach_time_bound(cfg.control.position.ftsmc.x, float(s[0]))
        m["reach_time_s"] = reach_time(tt, s, float(s[0]))
    res.trace = dict(zip(("t", "x_m", "sp_m"), thin(tt - phase.t0, x, arr["pos_sp_x"][w])))


def measure_hold(res: CaseResult, run: Flown) -> None:
    """Figs. 6c / 9: the position error of a hold in random wind or through the gust and its aftermath."""
    cfg, arr = run.cfg, run.arr
    phase = flown_phase(run.mission, Measure)
    if res.case.wind == "gust" and phase.t0 > cfg.sim.disturbance.gusts[0].start_s + 0.05:
        raise ValueError("the gust began before the measured hold (take-off took longer than planned)")
    t = arr["pos_t"]
    w = window(t, phase.t0, phase.t0 + phase.duration_s)
    if w.sum() < 100:
        raise ValueError("flight ended before the measured hold")
    ref = np.column_stack([arr["pos_sp_x"][w], arr["pos_sp_y"][w], arr["pos_sp_z"][w]])
    act = np.column_stack([arr["pos_x"][w], arr["pos_y"][w], arr["pos_z"][w]])
    err = np.linalg.norm(act - ref, axis=1)
    m = res.metrics
    m["mean_error_m"] = mean_tracking_error(ref, act)
    m["max_error_m"] = float(err.max())
    traces = thin(t[w] - phase.t0, err, act[:, 0] - ref[:, 0], act[:, 1] - ref[:, 1])
    res.trace = dict(zip(("t", "error_m", "x_m", "y_m"), traces))


def measure_hover(res: CaseResult, run: Flown) -> None:
    """Output noise of a windless hover, each controller in both loops: the motors' pulse std (mean over the
    motors) [us], the RMS of U2..U4 about their means as torques (I U) [N m], the true roll and pitch std [deg]."""
    cfg, arr = run.cfg, run.arr
    phase = flown_phase(run.mission, Measure)
    t = arr["att_t"]
    w = window(t, phase.t0, phase.t0 + phase.duration_s)
    if w.sum() < 100:
        raise ValueError("flight ended before the hover window")
    m = res.metrics
    m["pulse_std_us"] = float(arr["att_pulses_us"][w].std(axis=0).mean())
    for name, inertia in zip(("u2", "u3", "u4"), cfg.vehicle.inertia_kgm2):
        u = arr[f"att_{name}"][w]
        m[f"{name}_rms_nm"] = inertia * rms(u - u.mean())
    m["roll_std_deg"] = math.degrees(float(np.std(arr["att_roll"][w])))
    m["pitch_std_deg"] = math.degrees(float(np.std(arr["att_pitch"][w])))
    traces = thin(t[w] - phase.t0, arr["att_pulses_us"][w][:, 0], cfg.vehicle.inertia_kgm2[0] * arr["att_u2"][w])
    res.trace = dict(zip(("t", "pulse_us", "u2_nm"), traces))


def measure_circle(res: CaseResult, run: Flown) -> None:
    """Fig. 10: tracking error on the circle after the entry turn (and over all turns), radius error."""
    arr = run.arr
    phase = flown_phase(run.mission, Circle)
    t = arr["pos_t"]
    # The setpoint spins up to full speed and down again at the missions' SHAPE_ACCEL_MPS2 (r w / a = 1.04 s each);
    # the turns at full speed are CIRCLE_TURNS / CIRCLE_HZ long. "All turns": the whole phase, spin-up and
    # spin-down included; the steady figure skips the first turn (the entry transient) and ends when the
    # spin-down begins.
    t_end = phase.t0 + CIRCLE_TURNS / CIRCLE_HZ
    w = window(t, phase.t0, phase.t0 + phase.duration_s)
    steady = window(t, phase.t0 + CIRCLE_SKIP_TURNS / CIRCLE_HZ, t_end)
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
    traces = thin(t[w] - phase.t0, act[:, 0], act[:, 1], ref[:, 0], ref[:, 1])
    res.trace = dict(zip(("t", "x_m", "y_m", "sp_x_m", "sp_y_m"), traces))


MEASURES: dict[str, Callable[[CaseResult, Flown], None]] = {
    "roll-step": measure_roll_step,
    "roll-hold": measure_roll_hold,
    "roll-sine": measure_roll_sine,
    "pos-step": measure_pos_step,
    "hold": measure_hold,
    "circle": measure_circle,
    "hover": measure_hover,
}
