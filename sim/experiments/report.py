"""The results as a user reads them: the plain-text table of our figures beside the paper's, the reproduction
targets (PASS / FAIL), the rows as JSON, one PNG per scenario."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sim.experiments.cases import Results
from sim.experiments.scenarios import Scenario

Row = dict[str, Any]
# (description, passed: True / False, None = not run, DEPARTS = a claim this plant does not reproduce, not checked;
# the numbers)
Check = tuple[str, "bool | None | str", str]
DEPARTS = "DEPARTS"


def _fmt(x: float | None, never: bool = False) -> str:
    if x is None:
        return "never" if never else "-"
    a = abs(x)
    if a != 0.0 and (a < 1e-2 or a >= 1e4):
        return f"{x:.2e}"
    return f"{x:.3f}" if a < 10 else f"{x:.1f}"


def format_table(rows: Sequence[Row]) -> str:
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
            lines.append("")  # a blank line between scenarios
        last = b[0]
        # text columns left-aligned, the two numbers right-aligned, the unit as is
        cells = (
            v.ljust(w) if i < 3 else v.rjust(w) if i < 5 else v for i, (v, w) in enumerate(zip(b, widths))
        )
        lines.append("  ".join(cells))
    return "\n".join(lines)


def value_of(rows: Sequence[Row], scenario: str, metric: str, controller: str) -> float | None:
    """The mean of that row (inf if it never happened for some seed), None if there is no such row."""
    for r in rows:
        if (r["scenario"], r["metric"], r["controller"]) == (scenario, metric, controller):
            return math.inf if r.get("never") else r["mean"]
    return None


# The reproduction targets: (description, the rows (scenario, metric, controller) they read, the test on their
# values, the detail shown with them, checked). `--check` fails on a checked target that is missed. Two of the
# paper's claims and the hover-noise target do not hold in this plant, for reasons the README's
# "Reproducing the paper" section measures (the random force's spectrum, which the paper does not give; the
# finite-time law's gain on rate and setpoint noise): they are shown, not checked.
TARGETS: tuple[tuple[str, tuple[tuple[str, str, str], ...], Callable[..., bool], str, bool], ...] = (
    (
        "high-CoM settling growth on the true roll: finite-time <= 20 %, PID >= 100 %",
        (("roll-com", "settling_growth_pct", "ftsmc"), ("roll-com", "settling_growth_pct", "pid")),
        lambda f, p: f <= 20.0 and p >= 100.0,
        "ftsmc {:+.1f} %, pid {:+.1f} %",
        True,
    ),
    (
        "estimator through the high-CoM roll recovery: tilt error <= 0.3 deg at every sample",
        (("roll-com", "est_tilt_error_max_deg", "ftsmc"),),
        lambda e: e <= 0.3,
        "{:.3f} deg",
        True,
    ),
    (
        "reach time under the bound (15) with the CoM delta (gains.com_reach_bound), high CoM, beta 0.9 / 0.5",
        (("roll-com", "reach_time_s", "ftsmc"), ("roll-com", "reach_time_bound_s", "ftsmc"),
         ("beta-sweep", "reach_time_s", "ftsmc beta=0.5"), ("beta-sweep", "reach_time_bound_s", "ftsmc beta=0.5")),
        lambda t9, b9, t5, b5: t9 <= b9 and t5 <= b5,
        "beta 0.9: {:.3f} s <= {:.3f} s, beta 0.5: {:.3f} s <= {:.3f} s",
        True,
    ),
    (
        "gust hold: finite-time mean error <= 0.086 m (paper 0.072 + 20 %), PID/finite-time >= 2",
        (("gust", "mean_error_m", "ftsmc"), ("gust", "mean_error_m", "pid")),
        lambda f, p: f <= 0.086 and p / f >= 2.0,
        "ftsmc {:.3f} m, pid {:.3f} m",
        True,
    ),
    (
        "circle: finite-time mean error <= 0.11 m and below PID's",
        (("circle", "mean_error_m", "ftsmc"), ("circle", "mean_error_m", "pid")),
        lambda f, p: f <= 0.11 and f < p,
        "ftsmc {:.3f} m, pid {:.3f} m",
        True,
    ),
    (
        "noise: the ASMC's k_hat grows without bound",
        (("noise", "k_hat_rate_rads2_per_s", "asmc"),),
        lambda k: k > 0.0,
        "k_hat rate {:.2f} rad/s^3",
        True,
    ),
    (
        "random-wind hold: finite-time mean error <= 0.05 m, PID/finite-time >= 2",
        (("wind", "mean_error_m", "ftsmc"), ("wind", "mean_error_m", "pid")),
        lambda f, p: f <= 0.05 and p / f >= 2.0,
        "ftsmc {:.3f} m, pid {:.3f} m",
        False,
    ),
    (
        "windless hover output noise: finite-time motor pulse std <= 5 us",
        (("output-noise", "pulse_std_us", "ftsmc"),),
        lambda f: f <= 5.0,
        "ftsmc {:.1f} us",
        False,
    ),
    (
        "noise: finite-time U2 RMS below PID's",
        (("noise", "u2_rms_nm", "ftsmc"), ("noise", "u2_rms_nm", "pid")),
        lambda f, p: f < p,
        "U2 RMS ftsmc {:.3f} N m, pid {:.3f} N m",
        False,
    ),
)


def check_targets(rows: Sequence[Row]) -> list[Check]:
    """The reproduction targets: (description, passed (None = not run, DEPARTS = an unchecked claim that does not
    hold here), the numbers)."""
    out: list[Check] = []
    for desc, keys, test, detail, checked in TARGETS:
        values = [value_of(rows, *k) for k in keys]
        if any(v is None for v in values):
            out.append((desc, None, "not run"))
            continue
        ok = bool(test(*values))
        text = detail.format(*values)
        if not ok and not checked:
            out.append((desc, DEPARTS, text + " (not checked: README, 'Reproducing the paper', says why)"))
        else:
            out.append((desc, ok, text))
    return out


def format_targets(checks: Sequence[Check]) -> str:
    mark = {True: "PASS", False: "FAIL", None: "----", DEPARTS: DEPARTS}
    return "\n".join(f"  {mark[ok]}  {desc}: {detail}" for desc, ok, detail in checks)


def write_json(rows: Sequence[Row], path: str | Path) -> Path:
    """The rows as a JSON list (no NaN or inf: those are null, see scenarios.make_row)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(list(rows), indent=2, allow_nan=False))
    return p


def write_plots(scenarios: Sequence[Scenario], results: Results, seeds: Sequence[int], directory: str | Path
                ) -> list[Path]:
    """One PNG per scenario: the response of each of its cases (first seed). Needs matplotlib (optional
    dependency); the Agg canvas, no pyplot, so nothing touches a display."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    return [_plot_scenario(sc, results, seeds[0], d / f"{sc.name}.png") for sc in scenarios]


def _plot_scenario(sc: Scenario, results: Results, seed: int, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    xkey, ykey, ylabel = sc.plot
    fig = Figure(figsize=(8, 4.5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    drew_ref = False
    for case in sc.plot_cases or tuple(c for c, _ in sc.uses):
        r = results.get((case, seed))
        if r is None or ykey not in r.trace:
            continue
        ax.plot(r.trace[xkey], r.trace[ykey], linewidth=1.2, label=case.label)
        ref = {"roll_deg": "sp_deg", "x_m": "sp_m", "y_m": "sp_y_m"}.get(ykey)
        if ref in r.trace and not drew_ref:  # the setpoint once (the same for every case)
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
    fig.savefig(path, format="png")
    return path
