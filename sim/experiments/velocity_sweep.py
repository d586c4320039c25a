"""The velocity observer's bandwidth, chosen by its own accuracy on the true state:
`python -m sim.experiments.velocity_sweep [--bandwidths 1,1.5,2,2.5,3] [--dampings 0.8] [--bias-taus 0,2,5]
[--seeds 5] [--jobs 2] [--json FILE]`.

The criterion, fixed before any output-noise figure of the sweep was looked at (the observer's job is the
velocity, so it is judged on the velocity; the pulse std, the roll std and the tracking figures are printed beside
it and play no part in the choice):

- per flight, the observer's error e = v_hat - v_true (world NWU, 3 axes) at every position tick (120 Hz) while
  the vehicle is airborne (true height > AIRBORNE_M), as an RMS of |e| (m/s);
- per manoeuvre and point of the sweep (bandwidth, damping, accelerometer-bias time constant), the mean of that RMS over the seeds;
- per manoeuvre, each point's ratio to the manoeuvre's best point (1 = the best the sweep has for it);
- the point chosen is the one whose *worst* ratio over the manoeuvres is smallest (minimax: no manoeuvre is
  flown on a velocity much worse than the sweep could have given it); ties within 1 % go to the smaller zeta / w
  (the shorter memory of the accelerometer: an accelerometer bias b offsets v_hat by 2 zeta b / w). The mean ratio
  stands beside it.

The manoeuvres are the experiments' and the demo's, flown by the shipped configuration (finite-time in both
loops) with only `estimator.velocity_bandwidth_hz` (and `velocity_damping`) changed: the windless high-CoM hover, the 0.5 m position step
(h = 0), the circle (high CoM), the 5 m/s gust (high CoM), the random wind (h = 0), the demo mission, the demo with
a MOCAP_LOSS_S mocap loss in the middle of its circle (ridden through on the observer), and the high-CoM hover
with an ACCEL_BIAS_MPS2 accelerometer bias on every axis of the emulated MPU-9250 (what the observer's 2 zeta b / w
offset costs). Beside the criterion, from the same flights: hover pulse std and true roll / pitch std, step
settling, gust and wind mean error, circle error (turns 2-3 and all turns), the failsafes of the demo flights (the
mocap-loss flights show the ride-through's one MOCAP_GAP hold), the worst horizontal tracking error (true position
against the setpoint) from the loss to 0.5 s after it, and the hover offset under the bias.

`kalman_bandwidth` cross-checks the choice with a design from the configured noise levels: the steady-state
Kalman filter of the observer's own model (a double integrator driven by the accelerometer's white noise,
measured by the mocap position's white noise).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from dataclasses import dataclass
from typing import Any

import numpy as np

from flightstack.config import Config, ConfigError, load_config
from flightstack.setpoints.missions import Mission, builtin_mission
from sim.experiments.cases import Case, CaseResult, build_mission, case_config
from sim.experiments.measures import Flown, measure, window
from sim.experiments.recording import ExperimentRecorder
from sim.world.faults import parse_fault

BANDWIDTHS_HZ = (1.0, 1.5, 2.0, 2.5, 3.0)
AIRBORNE_M = 0.05  # true height above which a position tick counts as airborne [m]
ACCEL_BIAS_MPS2 = 0.2  # the bias case: on every axis of the accelerometer (sensor frame) [m/s^2]
# The demo's circle runs from ~10.1 s to ~18.2 s after the loops start (seed 1): the loss is at full speed.
MOCAP_LOSS_AT_S = 13.0  # [s after the loops start]
MOCAP_LOSS_S = 0.4
TIE_FRAC = 0.01  # worst ratios within 1 % are a tie (the higher bandwidth wins)

# The experiments' cases each manoeuvre flies (None: the demo mission in the shipped configuration).
CASES: dict[str, Case | None] = {
    "hover": Case("hover", "ftsmc", com=True),
    "pos-step": Case("pos-step", "ftsmc"),
    "circle": Case("circle", "ftsmc", com=True),
    "gust": Case("hold", "ftsmc", com=True, wind="gust"),
    "wind": Case("hold", "ftsmc", wind="random"),
    "demo": None,
    "mocap-loss": None,
    "accel-bias": Case("hover", "ftsmc", com=True),
}
MANOEUVRES = tuple(CASES)


Point = tuple[float, float, float]  # (bandwidth [Hz], damping ratio, bias time constant [s], 0 = no bias state)


@dataclass(frozen=True)
class Flight:
    """One flight of the sweep: a manoeuvre at one observer bandwidth [Hz], damping ratio and accelerometer-bias
    time constant [s], with one seed (damping / bias_tau_s None: the configuration's)."""

    manoeuvre: str
    bandwidth_hz: float
    seed: int
    damping: float | None = None
    bias_tau_s: float | None = None


def with_observer(cfg: Config, bandwidth_hz: float, damping: float | None = None,
                  bias_tau_s: float | None = None) -> Config:
    """cfg with `estimator.velocity_bandwidth_hz` (and, if given, `velocity_damping`, `velocity_bias_tau_s`) set,
    nothing else changed."""
    zeta = cfg.estimator.velocity_damping if damping is None else damping
    tau = cfg.estimator.velocity_bias_tau_s if bias_tau_s is None else bias_tau_s
    est = dataclasses.replace(cfg.estimator, velocity_bandwidth_hz=bandwidth_hz, velocity_damping=zeta,
                              velocity_bias_tau_s=tau)
    return dataclasses.replace(cfg, estimator=est)


def flight_setup(base: Config, flight: Flight) -> tuple[Config, Mission, list[Any]]:
    """The configuration, mission and faults of one flight."""
    cfg = with_observer(base, flight.bandwidth_hz, flight.damping, flight.bias_tau_s)
    case = CASES[flight.manoeuvre]
    faults: list[Any] = []
    if case is None:
        mission = builtin_mission("demo")
        if flight.manoeuvre == "mocap-loss":
            faults.append(parse_fault(f"mocap-loss@{MOCAP_LOSS_AT_S:g}:{MOCAP_LOSS_S:g}"))
        return cfg, mission, faults
    cfg = case_config(cfg, case)
    if flight.manoeuvre == "accel-bias":
        imu = dataclasses.replace(cfg.sim.imu, accel_bias_mps2=(ACCEL_BIAS_MPS2,) * 3)
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, imu=imu))
    return cfg, build_mission(case, cfg), faults


def velocity_error_rms(arr: dict[str, np.ndarray]) -> float:
    """RMS of |v_hat - v_true| [m/s] (3 axes) over the airborne position ticks of a recorded flight."""
    air = arr["pos_z"] > AIRBORNE_M
    if not air.any():
        raise ValueError("never airborne")
    e = np.column_stack([arr[f"pos_est_v{k}"][air] - arr[f"pos_v{k}"][air] for k in "xyz"])
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def fly(task: tuple[Config, Flight]) -> dict[str, Any]:
    """Fly one flight in lockstep SITL and measure it: {'flight', 'metrics', 'note'} (the executor's argument)."""
    from sim.sitl import Sitl

    base, flight = task
    cfg, mission, faults = flight_setup(base, flight)
    rec = ExperimentRecorder()
    out: dict[str, Any] = {"flight": dataclasses.asdict(flight), "metrics": {}, "note": ""}
    try:
        sitl = Sitl(cfg, mission, seed=flight.seed, lockstep=True, mocap_port=0, faults=faults)
        sitl.recorder = rec
        summary = sitl.run(timeout_s=120.0)
        arr = rec.arrays()
        m = out["metrics"]
        m["vel_err_rms_mps"] = velocity_error_rms(arr)
        m["failsafes"] = len(summary["failsafes"])
        # a case ends in the air (the run-on after it shows the drop): only a crash while flying counts (runner.py)
        m["crashed"] = bool(summary["crashed"]) and summary["stop"]["reason"] == "crash"
        _side_figures(m, flight, cfg, mission, arr, summary, sitl.loops_start_t_s)
    except Exception as exc:  # noqa: BLE001 -- one flight's failure is its note; the sweep goes on
        out["note"] = f"{type(exc).__name__}: {exc}"
    return out


def _side_figures(m: dict[str, Any], flight: Flight, cfg: Config, mission: Mission, arr: dict[str, np.ndarray],
                  summary: dict[str, Any], loops_t0: float) -> None:
    """The figures printed beside the criterion (not used for the choice)."""
    case = CASES[flight.manoeuvre]
    if case is not None:
        res = CaseResult(case, flight.seed, {})
        measure(res, Flown(cfg, mission, arr, float("nan")))
        m.update(res.metrics)
    if flight.manoeuvre == "accel-bias":
        measured = [p for p in mission.phases if p.name == "measure"][0]
        w = window(arr["pos_t"], measured.t0, measured.t0 + measured.duration_s)
        m["offset_x_m"] = float(np.mean(arr["pos_x"][w] - arr["pos_sp_x"][w]))
        m["offset_z_m"] = float(np.mean(arr["pos_z"][w] - arr["pos_sp_z"][w]))
    if case is None:
        m["circle_error_m"] = summary["tracking_error"]["circle"]["mean_m"]
    if flight.manoeuvre == "mocap-loss":
        t0 = loops_t0 + MOCAP_LOSS_AT_S
        w = window(arr["pos_t"], t0, t0 + MOCAP_LOSS_S + 0.5)
        dx = arr["pos_x"][w] - arr["pos_sp_x"][w]
        dy = arr["pos_y"][w] - arr["pos_sp_y"][w]
        m["loss_tracking_error_max_m"] = float(np.max(np.hypot(dx, dy)))


def run_sweep(base: Config, points: Sequence[tuple[float, ...]], seeds: Sequence[int], jobs: int = 1,
              manoeuvres: Sequence[str] = MANOEUVRES, stream: Any = None) -> list[dict[str, Any]]:
    """Fly every (manoeuvre, (bandwidth, damping[, bias tau]), seed); one result dict per flight (see `fly`).
    A damping or bias tau of None is the configuration's."""
    from sim.campaign.executors import Failure, LocalExecutor

    est = base.estimator
    flights = []
    for m in manoeuvres:
        for pt in points:
            bw, zeta = pt[0], pt[1]
            tau = pt[2] if len(pt) > 2 else None
            for s in seeds:
                flights.append(Flight(m, bw, s, est.velocity_damping if zeta is None else zeta,
                                      est.velocity_bias_tau_s if tau is None else tau))
    out = []
    for i, r in LocalExecutor(jobs).imap_unordered(fly, [(base, f) for f in flights]):
        if isinstance(r, Failure):
            r = {"flight": dataclasses.asdict(flights[i]), "metrics": {}, "note": f"error: {r}"}
        out.append(r)
        if stream is not None:
            f = r["flight"]
            err = r["metrics"].get("vel_err_rms_mps", math.nan)
            print(f"[{len(out)}/{len(flights)}] {f['manoeuvre']} {f['bandwidth_hz']:g} Hz zeta {f['damping']:g} "
                  f"bias tau {f.get('bias_tau_s') or 0:g} s seed {f['seed']}: "
                  f"{err * 1e3:.2f} mm/s {r['note']}", file=stream, flush=True)
    return out


# ------------------------------------------------------------------------------------------------ the choice


def point_of(flight: dict[str, Any]) -> Point:
    """The (bandwidth, damping, bias tau) of a flight record (an earlier file without bias_tau_s: 0, no bias
    state, the only observer it could have flown)."""
    return (float(flight["bandwidth_hz"]), float(flight["damping"]), float(flight.get("bias_tau_s") or 0.0))


def per_point(results: Sequence[dict[str, Any]], metric: str) -> dict[tuple[str, Point], list[float]]:
    """{(manoeuvre, point): the metric's values over the seeds} (flights without it are left out)."""
    out: dict[tuple[str, Point], list[float]] = {}
    for r in results:
        f = r["flight"]
        if metric in r["metrics"]:
            out.setdefault((f["manoeuvre"], point_of(f)), []).append(float(r["metrics"][metric]))
    return out


def choose(results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The criterion (module docstring): per manoeuvre the seed-mean RMS velocity error of each point (bandwidth,
    damping), its ratio to the manoeuvre's best, and the point with the smallest worst ratio.

    Returns {'error': {manoeuvre: {point: mean}}, 'ratio': {manoeuvre: {point: ratio}}, 'worst': {point: worst
    ratio}, 'mean_ratio': {point: ...}, 'chosen': point}. Raises ValueError if a point misses a manoeuvre."""
    vals = per_point(results, "vel_err_rms_mps")
    manoeuvres = sorted({m for m, _ in vals}, key=lambda m: MANOEUVRES.index(m) if m in MANOEUVRES else 99)
    pts = sorted({pt for _, pt in vals})
    error: dict[str, dict[Point, float]] = {}
    ratio: dict[str, dict[Point, float]] = {}
    for man in manoeuvres:
        if any((man, pt) not in vals for pt in pts):
            raise ValueError(f"manoeuvre {man!r} was not measured at every point of the sweep")
        error[man] = {pt: float(np.mean(vals[(man, pt)])) for pt in pts}
        best = min(error[man].values())
        ratio[man] = {pt: e / best for pt, e in error[man].items()}
    worst = {pt: max(ratio[m][pt] for m in manoeuvres) for pt in pts}
    mean_ratio = {pt: float(np.mean([ratio[m][pt] for m in manoeuvres])) for pt in pts}
    lowest = min(worst.values())
    tied = [pt for pt in pts if worst[pt] <= lowest * (1.0 + TIE_FRAC)]
    # the smallest zeta / w: the shortest accelerometer memory; then the simpler observer (no bias state first,
    # then the slowest one: the smallest 1 / tau)
    chosen = min(tied, key=lambda pt: (pt[1] / pt[0], 1.0 / pt[2] if pt[2] else 0.0))
    return {"error": error, "ratio": ratio, "worst": worst, "mean_ratio": mean_ratio, "chosen": chosen}


def kalman_bandwidth(position_noise_m: float, pose_hz: float, accel_noise_mps2: float,
                     imu_hz: float) -> dict[str, float]:
    """The bandwidth [Hz] and damping of the steady-state Kalman filter of the observer's model, per axis.

    Model: p'' = a_meas - w_a (the accelerometer's white noise, sigma accel_noise_mps2 per sample at imu_hz: a
    power spectral density q = sigma^2 / imu_hz), measured by p + w_p (sigma position_noise_m per pose at pose_hz:
    r = sigma^2 / pose_hz). Continuous filter: w = (q / r)^(1/4), zeta = 1/sqrt(2). Discrete, per pose interval
    T = 1/pose_hz (the observer's form, alpha = 2 zeta w T, beta = w^2 T): the Riccati equation iterated to its
    fixed point, and w, zeta read back from its gains."""
    q = accel_noise_mps2 ** 2 / imu_hz
    r_psd = position_noise_m ** 2 / pose_hz
    w_c = (q / r_psd) ** 0.25
    t = 1.0 / pose_hz
    f = np.array([[1.0, t], [0.0, 1.0]])
    qd = q * np.array([[t ** 3 / 3.0, t ** 2 / 2.0], [t ** 2 / 2.0, t]])
    h = np.array([[1.0, 0.0]])
    p = np.eye(2)
    k = np.zeros((2, 1))
    for _ in range(100_000):
        prior = f @ p @ f.T + qd
        k_new = prior @ h.T / ((h @ prior @ h.T).item() + position_noise_m ** 2)
        p = (np.eye(2) - k_new @ h) @ prior
        if np.allclose(k_new, k, rtol=1e-12, atol=0.0):
            break
        k = k_new
    w_d = math.sqrt(float(k[1, 0]) / t)
    return {"continuous_hz": w_c / (2.0 * math.pi), "continuous_damping": 1.0 / math.sqrt(2.0),
            "discrete_hz": w_d / (2.0 * math.pi), "discrete_damping": float(k[0, 0]) / (2.0 * w_d * t)}


def config_kalman(cfg: Config) -> dict[str, float]:
    """`kalman_bandwidth` from cfg's noise levels: the world's mocap position noise and rate, its accelerometer's
    white noise per sample at the attitude loop's rate (one IMU sample per attitude tick)."""
    return kalman_bandwidth(cfg.sim.mocap.position_noise_m, cfg.sim.mocap.rate_hz, cfg.sim.imu.accel_noise_mps2,
                            cfg.loops.attitude_hz)


# ------------------------------------------------------------------------------------------------- the table

# Figures beside the criterion: (manoeuvre, metric, label, scale, format)
SIDE = (
    ("hover", "pulse_std_us", "hover pulse std [us]", 1.0, "{:.2f}"),
    ("hover", "roll_std_deg", "hover roll std [deg]", 1.0, "{:.3f}"),
    ("hover", "pitch_std_deg", "hover pitch std [deg]", 1.0, "{:.3f}"),
    ("pos-step", "settling_s", "step settling [s]", 1.0, "{:.2f}"),
    ("gust", "mean_error_m", "gust mean error [m]", 1.0, "{:.4f}"),
    ("circle", "mean_error_m", "circle turns 2-3 [m]", 1.0, "{:.4f}"),
    ("circle", "mean_error_all_turns_m", "circle all turns [m]", 1.0, "{:.4f}"),
    ("wind", "mean_error_m", "wind mean error [m]", 1.0, "{:.4f}"),
    ("demo", "circle_error_m", "demo circle error [m]", 1.0, "{:.4f}"),
    ("mocap-loss", "loss_tracking_error_max_m", "mocap loss: worst horiz. tracking error [mm]", 1e3, "{:.1f}"),
    ("accel-bias", "offset_x_m", "bias: hover offset x [mm]", 1e3, "{:.1f}"),
    ("accel-bias", "offset_z_m", "bias: hover offset z [mm]", 1e3, "{:.1f}"),
    ("accel-bias", "pulse_std_us", "bias: hover pulse std [us]", 1.0, "{:.2f}"),
)
COUNTS = (("demo", "failsafes"), ("mocap-loss", "failsafes"), ("demo", "crashed"), ("mocap-loss", "crashed"))


def _cell(values: list[float], scale: float, fmt: str) -> str:
    if not values:
        return "–"
    a = np.array(values) * scale
    spread = f" ± {fmt.format(float(a.std(ddof=1)))}" if a.size > 1 else ""
    return fmt.format(float(a.mean())) + spread


def _label(pt: Point, dampings: int) -> str:
    return f"{pt[0]:g} Hz" + (f", ζ {pt[1]:g}" if dampings > 1 else "") + (f", τ_b {pt[2]:g} s" if pt[2] else "")


def format_table(results: Sequence[dict[str, Any]], choice: dict[str, Any]) -> str:
    """Markdown: the criterion per manoeuvre (mm/s, ratio to the best), its worst and mean ratio, then the
    figures beside it (mean ± std over the seeds) and the failsafe / crash counts (summed over the seeds)."""
    pts = sorted(choice["worst"])
    nz = len({pt[1] for pt in pts})
    lines = ["| | " + " | ".join(_label(pt, nz) for pt in pts) + " |", "|---" * (len(pts) + 1) + "|"]
    for man, errs in choice["error"].items():
        cells = [f"{errs[pt] * 1e3:.2f} ({choice['ratio'][man][pt]:.2f})" for pt in pts]
        lines.append(f"| v error RMS, {man} [mm/s] (ratio) | " + " | ".join(cells) + " |")
    bold = {pt: "**" if pt == choice["chosen"] else "" for pt in pts}
    lines.append("| **worst ratio (the criterion)** | "
                 + " | ".join(f"{bold[pt]}{choice['worst'][pt]:.2f}{bold[pt]}" for pt in pts) + " |")
    lines.append("| mean ratio | " + " | ".join(f"{choice['mean_ratio'][pt]:.2f}" for pt in pts) + " |")
    for man, metric, label, scale, fmt in SIDE:
        vals = per_point(results, metric)
        if any((man, pt) in vals for pt in pts):
            lines.append(f"| {label} | " + " | ".join(_cell(vals.get((man, pt), []), scale, fmt) for pt in pts)
                         + " |")
    for man, metric in COUNTS:
        vals = per_point(results, metric)
        if any((man, pt) in vals for pt in pts):
            lines.append(f"| {man}: {metric} (sum over seeds) | "
                         + " | ".join(f"{int(sum(vals.get((man, pt), [])))}" for pt in pts) + " |")
    return "\n".join(lines)


def _json_choice(choice: dict[str, Any]) -> dict[str, Any]:
    """The choice with its point keys as "BW/ZETA" (or "BW/ZETA/TAU" with a bias state) strings (JSON keys are
    strings)."""
    def key(pt: Point) -> str:
        return f"{pt[0]:g}/{pt[1]:g}" + (f"/{pt[2]:g}" if pt[2] else "")

    out: dict[str, Any] = {"chosen": key(choice["chosen"])}
    for name in ("worst", "mean_ratio"):
        out[name] = {key(pt): v for pt, v in choice[name].items()}
    for name in ("error", "ratio"):
        out[name] = {man: {key(pt): v for pt, v in d.items()} for man, d in choice[name].items()}
    return out


def _numbers(option: str, text: str) -> list[float]:
    """Comma-separated positive numbers; ValueError naming the option otherwise."""
    try:
        out = [float(x) for x in text.split(",")]
    except ValueError:
        out = []
    if not out or not all(math.isfinite(x) and x > 0.0 for x in out):
        raise ValueError(f"{option} {text!r}: expected comma-separated numbers > 0")
    return out


def _taus(text: str) -> list[float]:
    """Comma-separated bias time constants >= 0 [s] (0: no bias state); ValueError naming the option otherwise."""
    try:
        out = [float(x) for x in text.split(",")]
    except ValueError:
        out = []
    if not out or not all(math.isfinite(x) and x >= 0.0 for x in out):
        raise ValueError(f"--bias-taus {text!r}: expected comma-separated numbers >= 0")
    return out


def _load_results(path: str) -> list[dict[str, Any]]:
    """The flights of an earlier --json file; ValueError naming the file if it is not one."""
    try:
        results = json.loads(Path(path).read_text())["results"]
        for r in results:
            point_of(r["flight"])
            if "manoeuvre" not in r["flight"] or not isinstance(r["metrics"], dict):
                raise KeyError("manoeuvre")
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a velocity_sweep --json file ({type(exc).__name__}: {exc})") from None
    return results


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.experiments.velocity_sweep", description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="config/quad.yaml")
    ap.add_argument("--bandwidths", default=",".join(f"{b:g}" for b in BANDWIDTHS_HZ), help="Hz, comma-separated")
    ap.add_argument("--dampings", default="", help="damping ratios, comma-separated (default: the configuration's)")
    ap.add_argument("--bias-taus", default="",
                    help="accelerometer-bias time constants [s], comma-separated, 0 = no bias state (default: the "
                         "configuration's estimator.velocity_bias_tau_s)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 1..N")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--manoeuvres", default=",".join(MANOEUVRES))
    ap.add_argument("--json", default=None, help="write every flight's metrics and the choice here")
    ap.add_argument("--results", nargs="+", default=None, metavar="JSON",
                    help="tabulate the flights of earlier --json files (merged) instead of flying")
    args = ap.parse_args(argv)
    try:
        base = load_config(args.config)
        bws = _numbers("--bandwidths", args.bandwidths)
        zetas = _numbers("--dampings", args.dampings) if args.dampings else [base.estimator.velocity_damping]
        taus = _taus(args.bias_taus) if args.bias_taus else [base.estimator.velocity_bias_tau_s]
        mans = args.manoeuvres.split(",")
        unknown = [m for m in mans if m not in CASES]
        if unknown:
            raise ValueError(f"unknown manoeuvre {unknown[0]!r}: expected some of {', '.join(MANOEUVRES)}")
        results = [r for path in args.results or () for r in _load_results(path)]
    except ConfigError as exc:
        print(f"error: {'; '.join(exc.problems)}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not args.results:
        points = [(bw, z, tau) for bw in bws for z in zetas for tau in taus]
        results = run_sweep(base, points, range(1, args.seeds + 1), args.jobs, mans, stream=sys.stderr)
    failed = [r for r in results if r["note"]]
    for r in failed:
        print(f"warning: {r['flight']}: {r['note']}", file=sys.stderr)
    choice = choose(results)
    print(format_table(results, choice))
    kal = config_kalman(base)
    bw, zeta, tau = choice["chosen"]
    print(f"\nchosen: {bw:g} Hz, damping {zeta:g}, bias tau {tau:g} s (smallest worst ratio). Kalman design from the configured noise: "
          f"{kal['discrete_hz']:.2f} Hz, damping {kal['discrete_damping']:.2f} (discrete; continuous "
          f"{kal['continuous_hz']:.2f} Hz, {kal['continuous_damping']:.2f})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"results": results, "choice": _json_choice(choice), "kalman": kal}, fh, indent=1)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
