"""`flightstack plot LOG`: one PNG summary of a flight log in the style of the paper's Figs. 5-10.

Panels: position vs setpoint, attitude vs setpoint, the sliding variables s of roll and x with the reach-time
bound (15) marked as a vertical line labelled 'c.time' (as in Figs. 5c, 5d and 7), U1-U4, motor pulses, loop
lateness and compute time. Disarmed intervals are shaded grey.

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
    ax.axvline(t0, color="0.5", linestyle=":", linewidth=1.0)
    ax.axvline(t0 + reach_s, color="k", linestyle="--", linewidth=1.2, label=f"c.time ({reach_s:.2f} s)")


def plot_log(log: Mapping[str, np.ndarray], out: str | Path, reach_time_s: float | None = None,
             title: str | None = None, reach_time_position_s: float | None = None,
             step_time_s: float | None = None) -> Path:
    """Draw the summary figure of a log (as returned by flightstack.io.flightlog.load_log) to the PNG `out`.

    reach_time_s / reach_time_position_s: reach-time bounds [s] of s_roll / s_x, drawn as 'c.time' that long
    after the step (step_time_s [stack clock, s], else the armed sample of largest |s|, see `step_index`)."""
    fig = build_figure(log, reach_time_s, title, reach_time_position_s, step_time_s)
    out = Path(out)
    fig.savefig(out, format="png")
    return out


def build_figure(log: Mapping[str, np.ndarray], reach_time_s: float | None = None, title: str | None = None,
                 reach_time_position_s: float | None = None, step_time_s: float | None = None) -> Any:
    """The matplotlib Figure (Agg canvas) that plot_log saves; panels axs[row, col] as in the module docstring."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    att, pos = log["attitude"], log["position"]
    ta, tp = att["t"], pos["t"]
    fig = Figure(figsize=(13, 14), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(4, 2, sharex=True)
    colors = ("tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:gray")

    ax = axs[0, 0]
    for c, name in zip(colors, POS_AXES):
        ax.plot(tp, pos[name], color=c, label=name)
        ax.plot(tp, pos[f"sp_{name}"], color=c, linestyle="--", linewidth=1.0, label=f"{name} setpoint")
    ax.set_ylabel("position [m]")
    ax.set_title("(a) position (mocap, NWU) vs setpoint")

    ax = axs[0, 1]
    for c, name in zip(colors, ATT_AXES):
        ax.plot(ta, np.degrees(att[name]), color=c, label=name)
        ax.plot(ta, np.degrees(att[f"sp_{name}"]), color=c, linestyle="--", linewidth=1.0, label=f"{name} setpoint")
    ax.set_ylabel("angle [deg]")
    ax.set_title("(b) attitude (estimate, ZYX Euler) vs setpoint")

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
        ax.plot(ta, att[name], color=c, linewidth=1.0, label=name.upper())
    ax.set_ylabel(r"U2-U4 [rad/s$^2$]")
    ax.set_title("(e) controls achieved by the allocation (3b)")
    ax_u1 = ax.twinx()
    ax_u1.plot(ta, att["u1"], color="k", linewidth=1.0, label="U1")
    ax_u1.set_ylabel(r"U1 [m/s$^2$]")
    ax_u1.legend(loc="upper right", fontsize="small")

    ax = axs[2, 1]
    n_motors = sum(1 for name in att.dtype.names if name.startswith("pulse") and name.endswith("_us"))
    for i in range(n_motors):
        ax.plot(ta, att[f"pulse{i}_us"], color=colors[i % len(colors)], linewidth=0.8, label=f"motor {i}")
    ax.set_ylabel("pulse [µs]")
    ax.set_title("(f) motor pulses (PCA9685)")

    ax = axs[3, 0]
    ax.plot(ta, att["lateness_us"], color=colors[2], linewidth=0.8, label="attitude")
    ax.plot(tp, pos["lateness_us"], color=colors[3], linewidth=0.8, label="position")
    ax.set_ylabel("lateness [µs]")
    ax.set_title("(g) loop start lateness")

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
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="upper left", fontsize="small", ncol=2)
    for ax in axs[-1]:
        ax.set_xlabel("time [s]")
    if title:
        fig.suptitle(title)
    return fig


# ------------------------------------------------------------------------------------------------- command


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `plot` subcommand to the `flightstack` parser's subparsers."""
    p = subparsers.add_parser("plot", help="draw a flight log as a PNG (needs matplotlib: the 'plot' extra)")
    p.add_argument("log", metavar="LOG", help="the log's header BASE.json (or BASE)")
    p.add_argument("--out", metavar="FILE.png", default=None, help="output file (default: BASE.png)")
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
    out = Path(args.out) if args.out else base.with_name(base.name + ".png")
    title = args.title or base.name
    plot_log(log, out, reach_time_s=t_att, title=title, reach_time_position_s=t_pos, step_time_s=args.step_time)
    shown = ", ".join(f"{n} {v:.2f} s" for n, v in (("roll", t_att), ("x", t_pos)) if v is not None and
                      math.isfinite(v)) or "none"
    print(f"plot: {out} (reach-time bound (15): {shown})")
    return 0
