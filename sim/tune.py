"""`flightstack tune`: search the finite-time gains of one loop by SITL simulation.

Start: the Table 2 PID gains of the loop renamed by (25) (K_P1 = a, K_P2 = d, K_I = c, K_D = K_D) with alpha =
beta = 1 (the renaming assumes b = e = 1), i.e. the finite-time controller that is linearly equivalent to the
PID except for the extra K_P1 on eps_dot (25). Search: a seeded compass (coordinate) search, in plain Python:

    x = (log kp1, log kp2, log ki, log kd, alpha, beta)   gains > 0 on a log scale, exponents in [EXP_MIN, 1]
    repeat until `budget` objective evaluations are spent:
        for each coordinate i, in an order shuffled by the seed:
            try x + step_i e_i, then x - step_i e_i; keep the first that lowers the objective
        if no coordinate improved: halve every step (stop when the steps are tiny)

The search is deterministic for a given --seed (the coordinate order and the SITL world's noise both come from
it). A gain that was 0 (K_D of the attitude PID) enters the log scale at GAIN_FLOOR. Objective, for the
candidate finite-time gains on the roll and pitch axes (attitude) or on x and y (position):

    J = |t_s - target| + W_OVERSHOOT max(0, OS - max_overshoot)                         nominal step (h = 0)
        + robustness penalty:
            attitude: W_COM_TS max(0, t_s,com - t_s) + W_OVERSHOOT max(0, OS_com - max_overshoot)
                      (the -30 deg roll step with the high centre of mass: sim/experiments' roll-com)
            position: W_WIND x mean error in the 5 m/s gust (sim/experiments' gust)

with t_s the 2 % settling time [s] and OS the overshoot [%] (flightstack/tools/metrics.py, measured as in
sim/experiments/measures.py). A run that does not settle in its window counts as settling at the window's end
plus NEVER_PENALTY_S; a crash costs CRASH_PENALTY. The result is a YAML overlay (`flightstack check-config
config/quad.yaml overlay.yaml` accepts it: exponents stay in (0, 1], and a band B > 0 is written where
alpha < 1 needs one (4a)).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.config import Config
from flightstack.control.gains import FtsmcGains, ftsmc_from_pid
from sim.experiments.cases import POS_AFTER_S, ROLL_AFTER_S, Case, CaseResult
from sim.experiments.runner import run_case

EXP_MIN = 0.3  # lower bound of alpha and beta in the search (the loader allows (0, 1])
#: upper bound of beta by default: the finite-time guarantee of (14)/(15) needs beta < 1 (at beta = 1 the reaching
#: law is linear and the reach-time bound is infinite); `tune(beta_max=1.0)` (`--allow-beta-one`) lifts it
BETA_MAX = 0.95
GAIN_FLOOR = 0.02  # a PID gain of 0 (K_D) starts the log-scale search here
INITIAL_LOG_STEP = math.log(1.5)  # first step of the gains: x1.5 / ÷1.5
INITIAL_EXP_STEP = 0.15  # first step of the exponents
MIN_LOG_STEP = math.log(1.02)
DEFAULT_BAND = {
    "attitude": 0.02,
    "position": 0.05,
}  # B [rad or m] written when alpha < 1 and the config has 0
W_OVERSHOOT = 0.1  # s per % of overshoot above the maximum
W_COM_TS = 0.5  # s per s of settling time added by the high centre of mass
W_WIND = 5.0  # s per m of mean gust error
NEVER_PENALTY_S = 2.0
CRASH_PENALTY = 100.0
DEFAULTS = {
    "attitude": {"target_settling_s": 0.8, "max_overshoot_pct": 2.0},  # Table 3
    "position": {"target_settling_s": 3.6, "max_overshoot_pct": 1.0},
}
PARAMS = ("kp1", "kp2", "ki", "kd", "alpha", "beta")
AXES = {"attitude": ("roll", "pitch"), "position": ("x", "y")}
OTHER_AXIS = {"attitude": "yaw", "position": "z"}  # not tuned: no step of the objective excites them


@dataclass
class Evaluation:
    """One objective evaluation: the gains, the objective and the metrics it was made of."""

    gains: FtsmcGains
    objective: float
    metrics: dict[str, float] = field(default_factory=dict)


@dataclass
class TuneResult:
    loop: str
    start: Evaluation
    best: Evaluation
    history: list[Evaluation]
    target_settling_s: float
    max_overshoot_pct: float


def starting_gains(cfg: Config, loop: str) -> FtsmcGains:
    """The PID gains of the loop's first axis renamed by (25), alpha = beta = 1, the configuration's band."""
    if loop == "attitude":
        pid, band = cfg.control.attitude.pid.roll, cfg.control.attitude.ftsmc.roll.band
    else:
        pid, band = cfg.control.position.pid.x, cfg.control.position.ftsmc.x.band
    return ftsmc_from_pid(pid, alpha=1.0, beta=1.0, band=band)


def with_gains(cfg: Config, loop: str, g: FtsmcGains) -> Config:
    """cfg with the finite-time gains g on the tuned axes (roll and pitch, or x and y)."""
    a, b = AXES[loop]
    section = getattr(cfg.control, loop)
    section = dataclasses.replace(section, ftsmc=dataclasses.replace(section.ftsmc, **{a: g, b: g}))
    return dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, **{loop: section}))


def _settle(m: dict[str, float], key: str, window_s: float) -> float:
    t = m.get(key, math.inf)
    return t if math.isfinite(t) else window_s + NEVER_PENALTY_S


def evaluate(
    base: Config,
    loop: str,
    g: FtsmcGains,
    target_s: float,
    max_os: float,
    seed: int,
    run: Callable[[Config, Case, int], CaseResult] = run_case,
) -> Evaluation:
    """The objective J of the module docstring for gains g (2 SITL flights)."""
    cfg = with_gains(base, loop, g)
    m: dict[str, float] = {}
    if loop == "attitude":
        cases = (
            ("nominal", Case("roll-step", "ftsmc", com=False)),
            ("com", Case("roll-step", "ftsmc", com=True)),
        )
        window = ROLL_AFTER_S
    else:
        cases = (
            ("nominal", Case("pos-step", "ftsmc")),
            ("gust", Case("hold", "ftsmc", com=True, wind="gust")),
        )
        window = POS_AFTER_S
    results = {}
    for name, case in cases:
        r = run(cfg, case, seed)
        if r.crashed or not r.metrics:
            return Evaluation(g, CRASH_PENALTY, {f"{name}_failed": 1.0})
        results[name] = r.metrics
    nom = results["nominal"]
    ts = _settle(nom, "settling_s", window)
    m["settling_s"], m["overshoot_pct"] = ts, nom["overshoot_pct"]
    j = abs(ts - target_s) + W_OVERSHOOT * max(0.0, nom["overshoot_pct"] - max_os)
    if loop == "attitude":
        com = results["com"]
        ts_com = _settle(com, "settling_s", window)
        m["settling_com_s"], m["overshoot_com_pct"] = ts_com, com["overshoot_pct"]
        j += W_COM_TS * max(0.0, ts_com - ts) + W_OVERSHOOT * max(0.0, com["overshoot_pct"] - max_os)
    else:
        m["gust_error_m"] = results["gust"]["mean_error_m"]
        j += W_WIND * m["gust_error_m"]
    return Evaluation(g, j, m)


def _encode(g: FtsmcGains) -> np.ndarray:
    return np.array(
        [
            math.log(max(g.kp1, GAIN_FLOOR)),
            math.log(max(g.kp2, GAIN_FLOOR)),
            math.log(max(g.ki, GAIN_FLOOR)),
            math.log(max(g.kd, GAIN_FLOOR)),
            g.alpha,
            g.beta,
        ]
    )


def _decode(x: np.ndarray, template: FtsmcGains, loop: str, beta_max: float = 1.0) -> FtsmcGains:
    kp1, kp2, ki, kd = (float(math.exp(v)) for v in x[:4])
    alpha = float(min(1.0, max(EXP_MIN, x[4])))
    beta = float(min(beta_max, max(EXP_MIN, x[5])))
    alpha, beta = round(alpha, 4), round(beta, 4)
    band = template.band if (alpha >= 1.0 or template.band > 0.0) else DEFAULT_BAND[loop]
    return FtsmcGains(
        kp1=round(kp1, 4),
        alpha=alpha,
        kp2=round(kp2, 4),
        ki=round(ki, 4),
        kd=round(kd, 4),
        beta=beta,
        band=band,
    )


class _Search:
    """The compass search's state: every evaluation (cached by gains, in the order made), the best so far."""

    def __init__(self, objective: Callable[[FtsmcGains], Evaluation], budget: int, start: FtsmcGains,
                 progress: Callable[[int, int, Evaluation, Evaluation], None] | None) -> None:
        self.objective, self.budget, self.progress = objective, budget, progress
        self.cache: dict[FtsmcGains, Evaluation] = {}
        self.history: list[Evaluation] = []
        self.best = Evaluation(start, math.inf)
        self.beta_max = 1.0

    @property
    def spent(self) -> bool:
        return len(self.history) >= self.budget

    def f(self, g: FtsmcGains) -> Evaluation:
        """The objective at g, evaluated once (then cached); progress sees the best before this one."""
        if g not in self.cache:
            e = self.cache[g] = self.objective(g)
            self.history.append(e)
            if self.progress is not None:
                self.progress(len(self.history), self.budget, e, self.best)
        return self.cache[g]

    def sweep(self, x: np.ndarray, steps: np.ndarray, order: np.ndarray, template: FtsmcGains,
              loop: str) -> tuple[np.ndarray, bool]:
        """One pass over the coordinates in `order`: for each, try x + step, then x - step, and keep the first
        that lowers the objective. Returns the new x and whether any coordinate improved."""
        improved = False
        for i in order:
            for sign in (1.0, -1.0):
                if self.spent:
                    break
                y = x.copy()
                y[i] += sign * steps[i]
                if i >= 4:
                    y[i] = min(1.0 if i == 4 else self.beta_max, max(EXP_MIN, y[i]))
                g = _decode(y, template, loop, self.beta_max)
                if g in self.cache:  # seen (or clamped back onto a point seen): costs no evaluation
                    continue
                e = self.f(g)
                if e.objective < self.best.objective:
                    self.best, x, improved = e, y, True
                    break
        return x, improved


def tune(
    base: Config,
    loop: str,
    target_settling_s: float | None = None,
    max_overshoot_pct: float | None = None,
    budget: int = 30,
    seed: int = 1,
    start: FtsmcGains | None = None,
    progress: Callable[[int, int, Evaluation, Evaluation], None] | None = None,
    run: Callable[[Config, Case, int], CaseResult] = run_case,
    beta_max: float = BETA_MAX,
) -> TuneResult:
    """Compass search of the module docstring; `budget` counts objective evaluations (the start included).
    beta_max: the largest beta proposed (the start's beta is lowered to it): BETA_MAX keeps the finite-time
    guarantee; 1.0 allows the linear reaching law."""
    if loop not in AXES:
        raise ValueError(f"loop {loop!r}: expected 'attitude' or 'position'")
    if budget < 1:
        raise ValueError("budget must be >= 1")
    target = DEFAULTS[loop]["target_settling_s"] if target_settling_s is None else float(target_settling_s)
    max_os = DEFAULTS[loop]["max_overshoot_pct"] if max_overshoot_pct is None else float(max_overshoot_pct)
    rng = np.random.default_rng(seed)
    if not EXP_MIN <= beta_max <= 1.0:
        raise ValueError(f"beta_max = {beta_max}: expected {EXP_MIN}..1")
    g0 = start or starting_gains(base, loop)
    if g0.beta > beta_max:
        g0 = dataclasses.replace(g0, beta=beta_max)
    search = _Search(lambda g: evaluate(base, loop, g, target, max_os, seed, run), budget, g0, progress)
    search.beta_max = beta_max
    search.best = start_eval = search.f(g0)
    x = _encode(g0)
    steps = np.array([INITIAL_LOG_STEP] * 4 + [INITIAL_EXP_STEP] * 2)
    while not search.spent and steps[:4].max() > MIN_LOG_STEP:
        x, improved = search.sweep(x, steps, rng.permutation(len(PARAMS)), g0, loop)
        if not improved:
            steps *= 0.5
    return TuneResult(loop, start_eval, search.best, search.history, target, max_os)


def overlay_yaml(result: TuneResult, command: str = "flightstack tune") -> str:
    """The YAML overlay with the tuned gains, with a header saying how they were found."""
    import yaml

    g = result.best.gains
    gains = {
        "kp1": g.kp1,
        "alpha": g.alpha,
        "kp2": g.kp2,
        "ki": g.ki,
        "kd": g.kd,
        "beta": g.beta,
        "band": g.band,
    }
    doc = {"control": {result.loop: {"ftsmc": {axis: dict(gains) for axis in AXES[result.loop]}}}}
    start, best = result.start.objective, result.best.objective
    head = [
        f"# Finite-time gains of the {result.loop} loop tuned in SITL by `{command}` (sim/tune.py).",
        f"# Start: the Table 2 PID gains renamed by (25), alpha = 1, beta = {result.start.gains.beta:g}; objective "
        + f"{start:.4f}.",
        f"# Axes tuned: {' and '.join(AXES[result.loop])} (the objective flies steps on these only; "
        + f"{OTHER_AXIS[result.loop]} keeps the gains of the configuration).",
        f"# Best after {len(result.history)} evaluations: objective {best:.4f}; target settling "
        + f"{result.target_settling_s:g} s, max overshoot {result.max_overshoot_pct:g} %.",
        "# Use as an overlay: --config config/quad.yaml --config this.yaml",
    ]
    return "\n".join(head) + "\n" + yaml.safe_dump(doc, sort_keys=False)


def format_result(result: TuneResult) -> str:
    """Before/after table of the gains and of the metrics of the objective."""
    s, b = result.start, result.best
    rows = [("parameter", "start (25)", "tuned")]
    for p in PARAMS + ("band",):
        rows.append((p, f"{getattr(s.gains, p):.4g}", f"{getattr(b.gains, p):.4g}"))
    rows.append(("", "", ""))
    for k in dict.fromkeys(list(s.metrics) + list(b.metrics)):
        rows.append((k, _num(s.metrics.get(k)), _num(b.metrics.get(k))))
    rows.append(("objective", f"{s.objective:.4f}", f"{b.objective:.4f}"))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = [f"{r[0]:<{w[0]}}  {r[1]:>{w[1]}}  {r[2]:>{w[2]}}" for r in rows]
    lines.insert(1, "-" * (sum(w) + 4))
    return "\n".join(lines)


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def run_tune(args: Any, base: Config) -> int:
    """The `flightstack tune` command: search from `base` (the configuration the command line loaded), print the
    before/after table, write (and check) the overlay on top of the files `base` was loaded from."""
    import tempfile

    from flightstack.config import load_config

    paths = list(base.sources)
    tty = sys.stderr.isatty()

    def progress(n: int, total: int, e: Evaluation, best: Evaluation) -> None:
        bar = "#" * int(30 * n / total)
        best_j = min(best.objective, e.objective)
        print(
            f"{chr(13) if tty else ''}[{bar:<30}] {n}/{total}  J {e.objective:8.4f}  best {best_j:8.4f}",
            end="" if tty else "\n",
            file=sys.stderr,
            flush=True,
        )

    beta_max = 1.0 if getattr(args, "allow_beta_one", False) else BETA_MAX
    result = tune(
        base, args.loop, args.target_settling, args.max_overshoot, args.budget, args.seed, progress=progress,
        beta_max=beta_max,
    )
    if tty:
        print(file=sys.stderr)
    # The table goes to stderr, so that `flightstack tune ... > overlay.yaml` writes valid YAML.
    print(format_result(result), file=sys.stderr)
    print(f"axes tuned: {', '.join(AXES[args.loop])}; {OTHER_AXIS[args.loop]} keeps the configuration's gains",
          file=sys.stderr)
    if result.best.gains.beta >= 1.0:
        print("warning: the proposed beta = 1 gives no finite-time guarantee (the reach-time bound (15) is "
              "unbounded); asked for with --allow-beta-one", file=sys.stderr)
    text = overlay_yaml(
        result, f"flightstack tune --loop {args.loop} --budget {args.budget} --seed {args.seed}"
    )
    if args.out:
        out = Path(args.out)
        out.write_text(text)
        load_config(
            paths + [str(out)]
        )  # the overlay loads on top of the tuned configuration (as check-config)
        print(f"overlay written to {out} (check: flightstack check-config {' '.join(paths)} {out})",
              file=sys.stderr)
    else:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "tuned.yaml"
            p.write_text(text)
            load_config(paths + [str(p)])
        print(text, end="")
    return 0
