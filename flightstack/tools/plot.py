"""`flightstack plot LOG`: one summary figure of a flight log in the style of the paper's Figs. 5-10, fit for a
report: PNG at 200 dpi (13 x 14 in), or vector PDF / SVG by the output's extension.

Panels: position vs setpoint and attitude vs setpoint (the stack's view solid: mocap position, estimated attitude;
the simulated truth dotted when the log has it; the 2 % settling band and the settling time of the largest
setpoint step, measured on the truth when logged), the sliding variables s of roll and x with the reach-time
bound (15) marked as a vertical line labelled 'c.time' (as in Figs. 5c, 5d and 7), U1-U4, motor pulses, loop
lateness (only where it was measured: a lockstep flight says so instead of a flat 0) and compute time. Disarmed
intervals are shaded grey. Every line, band and shading has a legend entry, beside its panel, never over the
data.

matplotlib is an optional dependency (the ``plot`` extra). It is imported only inside the functions that draw,
with the Agg canvas and no pyplot, so nothing here touches a display or global matplotlib state.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy and matplotlib load when a plot is drawn, not when the CLI parser is built
    import numpy as np

ATT_AXES = ("roll", "pitch", "yaw")
POS_AXES = ("x", "y", "z")


def step_index(t: np.ndarray, s: np.ndarray, armed: np.ndarray, step_time_s: float | None = None) -> int | None:
    """Index of the sample where the reach-time clock starts: the first sample at or after step_time_s if given,
    else the armed sample of largest |s| (the start of the largest transient). None if there is no such sample."""
    import numpy as np

    if t.size == 0:
        return None
    if step_time_s is not None:
        idx = np.flatnonzero(t >= step_time_s)
        return int(idx[0]) if idx.size else None
    mag = np.where(armed > 0.5, np.abs(s), -1.0)
    i = int(np.argmax(mag))
    return i if mag[i] >= 0.0 else None


def reach_times(cfg: Any, log: Mapping[str, np.ndarray], step_time_s: float | None = None,
                delta: float = 0.0) -> tuple[float | None, float | None]:
    """Reach-time bounds (14)/(15) [s] of the roll and x sliding variables for this flight, or None where the
    controller is not 'ftsmc' (the bound is the finite-time controller's) or there is no armed data.

    s0 is the logged s at the step (see `step_index`); gains are cfg.control.attitude.ftsmc.roll / position.ftsmc.x."""
    from flightstack.control.gains import reach_time_bound

    out: list[float | None] = []
    for stream, axis, section in (("attitude", "roll", cfg.control.attitude), ("position", "x", cfg.control.position)):
        rec = log.get(stream)
        if section.controller != "ftsmc" or rec is None or rec.size == 0:
            out.append(None)
            continue
        i = step_index(rec["t"], rec[f"s_{axis}"], rec["armed"], step_time_s)
        if i is None:
            out.append(None)
            continue
        out.append(reach_time_bound(getattr(section.ftsmc, axis), float(rec[f"s_{axis}"][i]), delta))
    return out[0], out[1]


#: vector or raster output, chosen by the file's extension
FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
#: print size: 2 columns of panels on an A4 page at 200 dpi (2600 x 2800 px for a PNG)
FIGSIZE_IN = (13.0, 14.0)
DEFAULT_DPI = 200
SETTLING_BAND = 0.02  # the 2 % band of the settling time (flightstack/tools/metrics.py)
MIN_HOLD_S = 0.5  # a setpoint step is one that then holds at least this long [s]


class PlotError(ValueError):
    """A plot that cannot be drawn as asked (an output format we do not write): one line."""


def output_format(out: str | Path) -> str:
    """The matplotlib format of `out` from its extension (.png, .pdf, .svg); PlotError otherwise."""
    fmt = FORMATS.get(Path(out).suffix.lower())
    if fmt is None:
        raise PlotError(f"{out}: expected a .png, .pdf or .svg file, found {Path(out).suffix or 'no extension'!r}")
    return fmt


def _shade_disarmed(ax: Any, t: np.ndarray, armed: np.ndarray) -> None:
    if t.size:
        ax.fill_between(t, 0.0, 1.0, where=armed < 0.5, transform=ax.get_xaxis_transform(), color="0.92",
                        step="post", linewidth=0.0, zorder=0)


def _reach_line(ax: Any, t: np.ndarray, s: np.ndarray, armed: np.ndarray, reach_s: float | None,
                step_time_s: float | None) -> None:
    if reach_s is None or not math.isfinite(reach_s):
        return
    i = step_index(t, s, armed, step_time_s)
    if i is None:
        return
    t0 = float(t[i])
    ax.axvline(t0, color="0.5", linestyle=":", linewidth=1.0, label=f"step ({t0:.2f} s)")
    ax.axvline(t0 + reach_s, color="k", linestyle="--", linewidth=1.2, label=f"c.time ({reach_s:.2f} s)")


def largest_step(t: np.ndarray, sp: np.ndarray, armed: np.ndarray) -> tuple[int, int] | None:
    """(first index of the largest armed setpoint step, the index where the next setpoint change or the disarm
    ends it), or None if the setpoint never jumps (a ramp moves by less than 10 % of its span per sample) or
    does not hold the new value for MIN_HOLD_S."""
    import numpy as np

    if sp.size < 3:
        return None
    d = np.abs(np.diff(np.nan_to_num(sp)))
    d[armed[1:] < 0.5] = 0.0
    i = int(np.argmax(d))
    span = float(np.nanmax(sp) - np.nanmin(sp))
    if not span > 0.0 or d[i] < 0.1 * span:
        return None
    after = np.flatnonzero((d[i + 1:] > 1e-9) | (armed[i + 2:] < 0.5))
    j = i + 1 + int(after[0]) if after.size else sp.size - 1
    if t[j] - t[i + 1] < MIN_HOLD_S:  # a setpoint that moves every tick (the position loop's attitude) has no step
        return None
    return i + 1, j


def _settling(ax: Any, t: np.ndarray, y: np.ndarray, sp: np.ndarray, armed: np.ndarray, scale: float) -> None:
    """The 2 % band around the new setpoint of the largest step of `sp` and the settling time, both labelled."""
    from flightstack.tools.metrics import settling_time

    found = largest_step(t, sp, armed)
    if found is None:
        return
    i, j = found
    target, initial = float(sp[i]), float(sp[i - 1])
    import numpy as np

    ok = slice(i, j + 1)
    tt, yy = t[ok], y[ok]
    keep = ~np.isnan(yy)
    if keep.sum() < 2:
        return
    band = SETTLING_BAND * abs(target - initial)
    ax.fill_between([t[i], t[j]], (target - band) * scale, (target + band) * scale, color="tab:olive", alpha=0.25,
                    linewidth=0.0, label=f"±{SETTLING_BAND * 100:g} % band")
    ts = settling_time(tt[keep], yy[keep], target, SETTLING_BAND, initial)
    if math.isfinite(ts):
        ax.axvline(t[i] + ts, color="tab:olive", linestyle="-.", linewidth=1.2,
                   label=f"settled ({ts:.2f} s after the step)")
    else:
        ax.plot([], [], " ", label="never settled in the band")


def _legend_outside(ax: Any) -> None:
    """The panel's legend beside it (never over the data), with the disarmed shading as an entry."""
    from matplotlib.patches import Patch

    handles, labels = ax.get_legend_handles_labels()
    handles.append(Patch(facecolor="0.92", edgecolor="0.7", label="disarmed"))
    labels.append("disarmed")
    ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
              fontsize="small", frameon=False)


def plot_log(log: Mapping[str, np.ndarray], out: str | Path, reach_time_s: float | None = None,
             title: str | None = None, reach_time_position_s: float | None = None,
             step_time_s: float | None = None, dpi: int = DEFAULT_DPI) -> Path:
    """Draw the summary figure of a log (as returned by flightstack.io.flightlog.load_log) to `out`: PNG at
    `dpi`, or vector PDF / SVG, by the extension (PlotError for another).

    reach_time_s / reach_time_position_s: reach-time bounds [s] of s_roll / s_x, drawn as 'c.time' that long
    after the step (step_time_s [stack clock, s], else the armed sample of largest |s|, see `step_index`)."""
    fmt = output_format(out)
    fig = build_figure(log, reach_time_s, title, reach_time_position_s, step_time_s)
    out = Path(out)
    fig.savefig(out, format=fmt, dpi=dpi)
    return out


def _truth_and_estimate(ax: Any, t: np.ndarray, rec: np.ndarray, names: tuple[str, ...], colors: tuple[str, ...],
                        scale: float, what: str) -> None:
    """Setpoint dashed, the stack's view (`what`: estimate or mocap) solid, the SITL truth dotted if logged."""
    for c, name in zip(colors, names):
        has_truth = f"true_{name}" in rec.dtype.names
        ax.plot(t, rec[name] * scale, color=c, linewidth=1.2, label=f"{name} ({what})")
        if has_truth:
            ax.plot(t, rec[f"true_{name}"] * scale, color=c, linestyle=":", linewidth=1.6,
                    label=f"{name} (truth, SITL)")
        ax.plot(t, rec[f"sp_{name}"] * scale, color=c, linestyle="--", linewidth=0.9, alpha=0.8,
                label=f"{name} setpoint")


def build_figure(log: Mapping[str, np.ndarray], reach_time_s: float | None = None, title: str | None = None,
                 reach_time_position_s: float | None = None, step_time_s: float | None = None) -> Any:
    """The matplotlib Figure (Agg canvas) that plot_log saves; panels axs[row, col] as in the module docstring."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    att, pos = log["attitude"], log["position"]
    ta, tp = att["t"], pos["t"]
    fig = Figure(figsize=FIGSIZE_IN, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(4, 2, sharex=True)
    colors = ("tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:gray")

    ax = axs[0, 0]
    _truth_and_estimate(ax, tp, pos, POS_AXES, colors, 1.0, "mocap")
    for name in POS_AXES:
        found = largest_step(tp, pos[f"sp_{name}"], pos["armed"])
        if found is not None:
            _settling(ax, tp, pos[f"true_{name}"] if f"true_{name}" in pos.dtype.names else pos[name],
                      pos[f"sp_{name}"], pos["armed"], 1.0)
            break
    ax.set_ylabel("position [m]")
    ax.set_title("(a) position (world NWU) vs setpoint")

    ax = axs[0, 1]
    _truth_and_estimate(ax, ta, att, ATT_AXES, colors, 180.0 / math.pi, "estimate")
    for name in ATT_AXES:
        found = largest_step(ta, att[f"sp_{name}"], att["armed"])
        if found is not None:
            _settling(ax, ta, att[f"true_{name}"] if f"true_{name}" in att.dtype.names else att[name],
                      att[f"sp_{name}"], att["armed"], 180.0 / math.pi)
            break
    ax.set_ylabel("angle [deg]")
    ax.set_title("(b) attitude (ZYX Euler) vs setpoint")

    ax = axs[1, 0]
    ax.plot(ta, att["s_roll"], color=colors[0], label=r"$s_\phi$")
    ax.axhline(0.0, color="0.3", linewidth=0.6)
    _reach_line(ax, ta, att["s_roll"], att["armed"], reach_time_s, step_time_s)
    ax.set_ylabel(r"$s_\phi$ [rad/s]")
    ax.set_title("(c) roll sliding variable (4)")

    ax = axs[1, 1]
    ax.plot(tp, pos["s_x"], color=colors[0], label=r"$s_x$")
    ax.axhline(0.0, color="0.3", linewidth=0.6)
    _reach_line(ax, tp, pos["s_x"], pos["armed"], reach_time_position_s, step_time_s)
    ax.set_ylabel(r"$s_x$ [m/s]")
    ax.set_title("(d) x sliding variable (4)")

    ax = axs[2, 0]
    for c, name in zip(colors[1:], ("u2", "u3", "u4")):
        ax.plot(ta, att[name], color=c, linewidth=1.0, label=f"{name.upper()} [rad/s²]")
    ax.set_ylabel(r"U2-U4 [rad/s$^2$]")
    ax.set_title("(e) controls achieved by the allocation (3b)")
    ax_u1 = ax.twinx()
    ax_u1.plot(ta, att["u1"], color="k", linewidth=1.0)
    ax_u1.set_ylabel(r"U1 [m/s$^2$]")
    ax.plot([], [], color="k", linewidth=1.0, label="U1 [m/s²] (right axis)")  # one legend for both axes

    ax = axs[2, 1]
    n_motors = sum(1 for name in att.dtype.names if name.startswith("pulse") and name.endswith("_us"))
    for i in range(n_motors):
        ax.plot(ta, att[f"pulse{i}_us"], color=colors[i % len(colors)], linewidth=0.8, label=f"motor {i}")
    ax.set_ylabel("pulse [µs]")
    ax.set_title("(f) motor pulses (PCA9685)")

    ax = axs[3, 0]
    measured = bool(np.any(att["lateness_us"] != 0.0) or np.any(pos["lateness_us"] != 0.0))
    if measured:
        ax.plot(ta, att["lateness_us"], color=colors[2], linewidth=0.8, label="attitude")
        ax.plot(tp, pos["lateness_us"], color=colors[3], linewidth=0.8, label="position")
        ax.set_ylabel("lateness [µs]")
    else:  # lockstep SITL: the simulated clock is never late, a flat 0 would be a fake figure
        ax.text(0.5, 0.5, "lateness not measured\n(lockstep: simulated clock)", transform=ax.transAxes,
                ha="center", va="center", color="0.4")
        ax.set_yticks([])
    ax.set_title("(g) loop start lateness (wall clock)")

    ax = axs[3, 1]
    ax.plot(ta, att["compute_us"], color=colors[2], linewidth=0.8, label="attitude")
    ax.plot(tp, pos["compute_us"], color=colors[3], linewidth=0.8, label="position")
    ax.set_ylabel("compute [µs]")
    ax.set_title("(h) loop compute time")

    position_panels = {id(axs[0, 0]), id(axs[1, 1])}
    for row in axs:
        for ax in row:
            t, armed = (tp, pos["armed"]) if id(ax) in position_panels else (ta, att["armed"])
            _shade_disarmed(ax, t, armed)
            ax.grid(True, linewidth=0.4, alpha=0.6)
            _legend_outside(ax)
    for ax in axs[-1]:
        ax.set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return fig


# ------------------------------------------------------------------------------------------------- command


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `plot` subcommand to the `flightstack` parser's subparsers."""
    p = subparsers.add_parser("plot", help="draw a flight log as PNG, PDF or SVG (needs matplotlib: the 'plot' extra)")
    p.add_argument("log", metavar="LOG", help="the log's header BASE.json (or BASE)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="output file: .png (raster, --dpi), .pdf or .svg (vector) by extension (default: BASE.png)")
    p.add_argument("--dpi", type=int, default=DEFAULT_DPI, help=f"PNG resolution (default {DEFAULT_DPI}: print)")
    p.add_argument("--config", action="append", metavar="FILE",
                   help="YAML (repeat to overlay) for the reach-time bound (15); default: the config in the log")
    p.add_argument("--step-time", type=float, default=None, metavar="S",
                   help="stack time [s] at which the reach-time clock starts (default: largest armed |s|)")
    p.add_argument("--reach-time", type=float, default=None, metavar="S",
                   help="draw this roll reach time [s] instead of computing it")
    p.add_argument("--title", default=None)
    p.set_defaults(func=cmd_plot)
    return p


def cmd_plot(args: argparse.Namespace) -> int:
    from flightstack.config import ConfigError, from_dict, load_config, load_layered
    from flightstack.io.flightlog import base_path, load_log, read_header

    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("error: `flightstack plot` needs matplotlib: pip install 'flightstack[plot]'", file=sys.stderr)
        return 1
    out = Path(args.out) if args.out else None
    if out is not None:
        try:
            output_format(out)
        except PlotError as exc:
            print(f"error: --out {exc}", file=sys.stderr)
            return 2
    if not 50 <= args.dpi <= 1200:
        print(f"error: --dpi: expected 50..1200, found {args.dpi}", file=sys.stderr)
        return 2
    base = base_path(args.log)
    header = read_header(base)
    log = load_log(base)
    cfg = None
    meta = header.get("meta", {})
    if args.config:  # layered as every command layers (the log's own configuration is the default)
        cfg = load_layered(list(args.config))
    else:
        # The config stored in the log, else its source files; a log older than the current schema may fit
        # neither, and is then drawn without the reach-time line.
        attempts = []
        if isinstance(meta.get("config"), dict):
            attempts.append(lambda: from_dict(meta["config"]))
        sources = [s for s in meta.get("config_sources", ()) if Path(s).exists()]
        if sources:
            attempts.append(lambda: load_config(sources))
        for attempt in attempts:
            try:
                cfg = attempt()
                break
            except ConfigError as exc:
                print(f"note: the log's configuration does not load ({exc.problems[0]})", file=sys.stderr)
        if cfg is None:
            print("note: no usable configuration: no reach-time line (pass --config)", file=sys.stderr)
    t_att = t_pos = None
    if cfg is not None:
        t_att, t_pos = reach_times(cfg, log, args.step_time)
    if args.reach_time is not None:
        t_att = args.reach_time
    out = out or base.with_name(base.name + ".png")
    title = args.title or base.name
    plot_log(log, out, reach_time_s=t_att, title=title, reach_time_position_s=t_pos, step_time_s=args.step_time,
             dpi=args.dpi)
    shown = ", ".join(f"{n} {v:.2f} s" for n, v in (("roll", t_att), ("x", t_pos)) if v is not None and
                      math.isfinite(v)) or "none"
    print(f"plot: {out} (reach-time bound (15): {shown})")
    return 0
