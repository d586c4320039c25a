"""The paper's scenarios (section IV): which cases each flies, which of their metrics it reports, what is
derived across cases (growth with the high centre of mass, PID / finite-time ratios), and the paper's own
figure beside each row.

A scenario turns the metrics of its cases into rows {scenario, metric, controller, value, paper_value, seeds,
mean, std, unit, values, seed_list, never}: the mean and sample standard deviation over the seeds; `never`
marks a metric that is infinite for some seed (a settling time that never came), reported as null in the
JSON.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.experiments.cases import (
    BETAS,
    CIRCLE_HZ,
    CIRCLE_RADIUS_M,
    CONTROLLERS,
    GUST_MPS,
    SINE_HZ,
    WIND_FORCE_N,
    Case,
    Results,
)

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
    """One row of the paper's results: its cases (with the metrics each reports), derived rows, the plot."""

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


# ------------------------------------------------------------------------------------------- the scenarios


def _same(*names: str) -> MetricMap:
    return tuple((n, n) for n in names)


def _by_controller(mission: str, **kw: Any) -> tuple[Case, ...]:
    return tuple(Case(mission, c, **kw) for c in CONTROLLERS)


def _ratio(metric: str, mission: str, **kw: Any) -> Derived:
    pid, ftsmc = Case(mission, "pid", **kw), Case(mission, "ftsmc", **kw)
    return Derived("ratio", metric, pid, ftsmc, f"{metric}_ratio", "pid/ftsmc")


ROLL_METRICS = _same(
    "settling_s",
    "overshoot_pct",
    "settling_est_s",
    "overshoot_est_pct",
    "est_tilt_error_max_deg",
    "reach_time_bound_s",
    "reach_time_bound_delta0_s",
    "reach_time_s",
)
STEP_METRICS = _same("settling_s", "overshoot_pct", "reach_time_bound_s", "reach_time_s")
ROLL_PLOT = ("t", "roll_deg", "roll [deg]")


def _roll_step_scenarios() -> list[Scenario]:
    """Table 3 / Fig. 5a (h = 0), Fig. 7a (high centre of mass, settling-time growth), Fig. 7 (beta)."""
    growth = tuple(
        Derived("growth", metric, Case("roll-step", c, com=False), Case("roll-step", c, com=True), row, c)
        for metric, row in (
            ("settling_s", "settling_growth_pct"),
            ("settling_est_s", "settling_est_growth_pct"),
        )
        for c in CONTROLLERS
    )
    clean_beta = tuple(Case("roll-step", "ftsmc", com=True, beta=b) for b in BETAS)
    noisy_beta = tuple(Case("roll-step", "ftsmc", com=True, beta=b, noise=True) for b in BETAS)
    tail_noise = (
        ("u2_rms_tail_nm", "u2_rms_tail_noise_nm"),
        ("roll_std_tail_deg", "roll_std_tail_noise_deg"),
    )
    return [
        Scenario(
            "roll-nominal",
            "roll regulation -30 -> 0 deg, h = 0 (Table 3, Fig. 5a)",
            tuple((c, ROLL_METRICS) for c in _by_controller("roll-step", com=False)),
            plot=ROLL_PLOT,
        ),
        Scenario(
            "roll-com",
            "roll regulation -30 -> 0 deg with the high centre of mass (Fig. 7a)",
            tuple((c, ROLL_METRICS) for c in _by_controller("roll-step", com=True)),
            growth,
            plot=ROLL_PLOT,
        ),
        Scenario(
            "beta-sweep",
            "finite-time beta = 0.5 / 0.9 / 1.5, high CoM; then with the Fig. 6b noise (Fig. 7)",
            tuple((c, ROLL_METRICS) for c in clean_beta) + tuple((c, tail_noise) for c in noisy_beta),
            plot=ROLL_PLOT,
            plot_cases=clean_beta,
        ),
    ]


def _noise_scenario() -> Scenario:
    """Figs. 6a / 6b: level attitude with the Fig. 6b gyro noise, and the same without it for reference."""
    noisy = _by_controller("roll-hold", noise=True)
    quiet = _by_controller("roll-hold", noise=False)
    measured = _same(
        "u2_rms_nm",
        "roll_noise_var_rad2",
        "rate_noise_var_rad2s2",
        "roll_rms_deg",
        "k_hat_start_rads2",
        "k_hat_end_rads2",
        "k_hat_rate_rads2_per_s",
    )
    reference = (
        ("u2_rms_nm", "u2_rms_no_noise_nm"),
        ("k_hat_rate_rads2_per_s", "k_hat_rate_no_noise_rads2_per_s"),
    )
    return Scenario(
        "noise",
        "level-attitude regulation under sensor noise (Fig. 6a, 6b)",
        tuple((c, measured) for c in noisy) + tuple((c, reference) for c in quiet),
        plot=("t", "u2_nm", "Ixx U2 [N m]"),
        plot_cases=noisy,
    )


def _position_scenarios() -> list[Scenario]:
    """Table 3 / Fig. 5b (step), Fig. 6c (random wind), Fig. 9 (gust)."""
    errors = _same("mean_error_m", "max_error_m")
    error_plot = ("t", "error_m", "position error [m]")
    return [
        Scenario(
            "pos-step",
            "position step 0.5 m in x, h = 0 (Table 3, Fig. 5b)",
            tuple((c, STEP_METRICS) for c in _by_controller("pos-step")),
            plot=("t", "x_m", "x [m]"),
        ),
        Scenario(
            "wind",
            f"position hold in random horizontal wind <= {WIND_FORCE_N:g} N (Fig. 6c, 6d)",
            tuple((c, errors) for c in _by_controller("hold", wind="random")),
            (_ratio("mean_error_m", "hold", wind="random"),),
            plot=error_plot,
        ),
        Scenario(
            "gust",
            f"position hold in a {GUST_MPS:g} m/s gust, high CoM (Fig. 9, Table 4)",
            tuple((c, errors) for c in _by_controller("hold", com=True, wind="gust")),
            (_ratio("mean_error_m", "hold", com=True, wind="gust"),),
            plot=error_plot,
        ),
    ]


def _tracking_scenarios() -> list[Scenario]:
    """Fig. 8 (2 Hz roll sine) and Fig. 10 (circle), both with the high centre of mass (Table 4)."""
    sine_metrics = _same("phase_delay_rad", "amplitude_ratio")
    circle_metrics = _same("mean_error_m", "mean_error_all_turns_m", "radius_error_m")
    return [
        Scenario(
            "roll-sine",
            f"{SINE_HZ:g} Hz roll tracking, high CoM (Fig. 8, Table 4)",
            tuple((c, sine_metrics) for c in _by_controller("roll-sine", com=True)),
            plot=ROLL_PLOT,
        ),
        Scenario(
            "circle",
            f"circle r = {CIRCLE_RADIUS_M:g} m at {CIRCLE_HZ:g} Hz, high CoM (Fig. 10, Table 4)",
            tuple((c, circle_metrics) for c in _by_controller("circle", com=True)),
            (_ratio("mean_error_m", "circle", com=True),),
            plot=("x_m", "y_m", "y [m]"),
        ),
    ]


def _output_noise_scenario() -> Scenario:
    """Output noise beside the tracking figures: a windless hover with the high CoM, each controller flying both
    loops (the issue's target: motor pulse std <= 5 us with the finite-time controller)."""
    return Scenario(
        "output-noise",
        "windless hover at 1 m, high CoM, each controller in both loops: output noise",
        tuple((c, _same("pulse_std_us", "u2_rms_nm", "u3_rms_nm", "u4_rms_nm", "roll_std_deg", "pitch_std_deg"))
              for c in _by_controller("hover", com=True)),
        plot=("t", "pulse_us", "motor 1 pulse [us]"),
    )


def _scenarios() -> dict[str, Scenario]:
    scen = [*_roll_step_scenarios(), _noise_scenario(), *_position_scenarios(), *_tracking_scenarios(),
            _output_noise_scenario()]
    return {s.name: s for s in scen}


SCENARIOS: dict[str, Scenario] = _scenarios()

# The paper's figures, keyed by (scenario, row metric, controller): Table 3 (simulation without uncertainty),
# Figs. 6b / 6c / 7a (simulations with noise, random wind, the high centre of mass), Table 4 and Figs. 8-10
# (experiments), the reach-time bound (15) of section IV-B and the ASMC settling range of IV-C.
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
    ("roll-nominal", "reach_time_bound_delta0_s", "ftsmc"): 1.3,
    ("roll-com", "reach_time_bound_delta0_s", "ftsmc"): 1.3,  # the paper's delta = 0; ours takes the CoM's
    ("beta-sweep", "settling_s", "ftsmc beta=0.9"): 0.93,
    ("beta-sweep", "overshoot_pct", "ftsmc beta=0.9"): 1.67,
    ("beta-sweep", "reach_time_bound_delta0_s", "ftsmc beta=0.9"): 1.3,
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
    "settling_est_s": "s",
    "overshoot_est_pct": "%",
    "settling_est_growth_pct": "%",
    "est_tilt_error_max_deg": "deg",
    "overshoot_pct": "%",
    "reach_time_bound_s": "s",
    "reach_time_bound_delta0_s": "s",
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
    "pulse_std_us": "us",
    "u3_rms_nm": "N m",
    "u4_rms_nm": "N m",
    "roll_std_deg": "deg",
    "pitch_std_deg": "deg",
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


# ------------------------------------------------------------------------------------------------- rows


def _finite_or_none(x: float | None) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def make_row(
    scenario: str, metric: str, controller: str, values: list[float], seeds: Sequence[int]
) -> dict[str, Any]:
    """One result row: the mean and sample std of values over the seeds, the paper's figure, the unit."""
    arr = np.array(values, dtype=float)
    if arr.size and np.isfinite(arr).all():
        mean = float(arr.mean())
        std = float(arr.std(ddof=1)) if arr.size > 1 else 0.0
    elif arr.size:
        mean, std = (math.inf if np.isinf(arr).any() else math.nan), math.nan
    else:
        mean = std = math.nan
    return {
        "scenario": scenario,
        "metric": metric,
        "controller": controller,
        "value": _finite_or_none(mean),
        "paper_value": PAPER.get((scenario, metric, controller)),
        "seeds": len(values),
        "mean": _finite_or_none(mean),
        "std": _finite_or_none(std),
        "unit": UNITS.get(metric, ""),
        "values": [_finite_or_none(v) for v in values],
        "seed_list": list(seeds),
        "never": bool(np.isinf(arr).any()) if arr.size else False,
    }


def _derived_values(d: Derived, results: Results, seeds: Sequence[int]) -> list[float]:
    """d's growth or ratio for every seed both of its cases have the metric for."""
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
    return vals


def scenario_rows(scenario: Scenario, results: Results, seeds: Sequence[int]) -> list[dict[str, Any]]:
    """The result rows of one scenario (mean and spread over the seeds), paper values beside."""
    rows: list[dict[str, Any]] = []
    for case, mapping in scenario.uses:
        per_seed = [results[(case, s)] for s in seeds if (case, s) in results]
        for src, dst in mapping:
            vals = [r.metrics[src] for r in per_seed if src in r.metrics]
            if vals:
                rows.append(make_row(scenario.name, dst, case.label, vals, seeds))
    for d in scenario.derived:
        vals = _derived_values(d, results, seeds)
        if vals:
            rows.append(make_row(scenario.name, d.row_metric, d.controller, vals, seeds))
    return rows
