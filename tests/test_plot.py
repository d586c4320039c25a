"""`flightstack plot`: a synthetic roll regulation (-30 deg -> 0, Table 3) logged, plotted, c.time placed by (15)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.config import default_config_path, load_config
from flightstack.control.gains import reach_time_bound
from flightstack.io.flightlog import FlightLogWriter, load_log, run_metadata
from flightstack.tools.plot import build_figure, plot_log, reach_times, register, step_index

pytest.importorskip("matplotlib")

STEP_T = 1.0  # s: the roll step (and the x step) start here
ARM_T = 0.5


def roll_response(t: np.ndarray) -> np.ndarray:
    """Roll from -30 deg to 0 after STEP_T (a damped second-order curve), -30 deg before."""
    tau = np.clip(t - STEP_T, 0.0, None)
    zeta, wn = 0.8, 6.0
    wd = wn * math.sqrt(1 - zeta**2)
    unit = 1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * tau))
    return math.radians(-30.0) * (1 - unit)


def write_synthetic_log(base: Path, cfg) -> None:
    """Attitude at 200 Hz and position at 120 Hz for 4 s; s_roll = eps_dot + a eps with a = K_P1 = 6 (4), b = 1."""
    n = cfg.n_motors
    w = FlightLogWriter(base, n, metadata=run_metadata(cfg, seed=0, mission="synthetic"))
    att_names = [c for c, _ in w.columns["attitude"]]
    pos_names = [c for c, _ in w.columns["position"]]
    rng = np.random.default_rng(0)
    with w:
        ta = np.arange(0.0, 4.0, 1 / 200)
        roll = roll_response(ta)
        roll_dot = np.gradient(roll, ta)
        tp = np.arange(0.0, 4.0, 1 / 120)
        x = np.where(tp < STEP_T, 0.0, 1 - np.exp(-(tp - STEP_T) / 0.6))
        x_dot = np.gradient(x, tp)
        rows_a, rows_p = [], []
        for k, t in enumerate(ta):
            armed = float(t >= ARM_T)
            v = dict.fromkeys(att_names, 0.0)
            # the setpoint holds the initial -30 deg until the step, then is 0
            eps, eps_dot = (-roll[k], -roll_dot[k]) if t >= STEP_T else (0.0, 0.0)
            v.update(t=t, armed=armed, roll=roll[k], p=roll_dot[k], eps_roll=eps, sp_roll=roll[k] + eps,
                     s_roll=(eps_dot + 6.0 * eps) * armed, u1=9.81, u2=-6.0 * eps + rng.normal(0, 0.1),
                     lateness_us=abs(rng.normal(30, 10)), compute_us=abs(rng.normal(400, 50)))
            for i in range(n):
                v[f"pulse{i}_us"] = 1000.0 + 400.0 * armed + 20.0 * i
                v[f"thrust{i}"] = 2.9 * armed
            rows_a.append((t, [v[c] for c in att_names]))
        for k, t in enumerate(tp):
            armed = float(t >= ARM_T)
            v = dict.fromkeys(pos_names, 0.0)
            sp = 1.0 if t >= STEP_T else 0.0
            v.update(t=t, armed=armed, x=x[k], z=1.0, sp_x=sp, sp_z=1.0, eps_x=sp - x[k],
                     s_x=(-x_dot[k] + 0.8 * (sp - x[k])) * armed, lateness_us=abs(rng.normal(40, 10)),
                     compute_us=abs(rng.normal(300, 40)))
            rows_p.append((t, [v[c] for c in pos_names]))
        for t, which, row in sorted([(t, "attitude", r) for t, r in rows_a] + [(t, "position", r) for t, r in rows_p],
                                    key=lambda e: (e[0], e[1] == "attitude")):
            w.write(which, row)


@pytest.fixture(scope="module")
def cfg():
    return load_config([default_config_path()])


def test_plot_writes_a_png(tmp_path: Path, cfg) -> None:
    """GIVEN a synthetic log written through FlightLogWriter
    WHEN plot_log draws it
    THEN the output is a PNG (signature) larger than 10 kB."""
    write_synthetic_log(tmp_path / "run", cfg)
    out = plot_log(load_log(tmp_path / "run.json"), tmp_path / "run.png", reach_time_s=1.3, title="synthetic",
                   reach_time_position_s=0.9)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 10_000


def test_c_time_line_is_the_reach_time_bound_after_the_step(tmp_path: Path, cfg) -> None:
    """GIVEN the roll regulation from -30 deg, s_roll jumps to its largest |s| at the step (t = 1 s)
    WHEN the reach times are computed from the config (F-time gains of Table 2, delta = 0 as in section IV-B)
    THEN c.time is T(15) for s0 = s at the step, drawn T after the step in panel (c); the paper's 1.3 s for
    attitude (Fig. 5c) is matched within 0.1 s for s0 = a eps0 = 6 x 30 deg."""
    write_synthetic_log(tmp_path / "run", cfg)
    log = load_log(tmp_path / "run")
    att = log["attitude"]
    i = step_index(att["t"], att["s_roll"], att["armed"])
    assert att["t"][i] == pytest.approx(STEP_T, abs=0.006)
    s0 = float(att["s_roll"][i])
    assert s0 == pytest.approx(6.0 * math.radians(30.0), rel=0.02)
    t_att, t_pos = reach_times(cfg, log)
    assert t_att == pytest.approx(reach_time_bound(cfg.control.attitude.ftsmc.roll, s0, 0.0))
    assert t_att == pytest.approx(1.3, abs=0.1)  # section IV-B: 1.3 s for the attitude loop
    assert t_pos is not None and t_pos > 0.0
    fig = build_figure(log, reach_time_s=t_att, reach_time_position_s=t_pos)
    lines = [ln for ln in fig.axes[2].get_lines() if ln.get_label().startswith("c.time")]
    assert len(lines) == 1
    assert lines[0].get_xdata()[0] == pytest.approx(float(att["t"][i]) + t_att)


def test_no_reach_time_for_the_pid_baseline(tmp_path: Path, cfg) -> None:
    """GIVEN a PID attitude controller THEN no bound is drawn: (15) is the finite-time controller's."""
    import dataclasses

    write_synthetic_log(tmp_path / "run", cfg)
    pid_cfg = dataclasses.replace(cfg, control=dataclasses.replace(
        cfg.control, attitude=dataclasses.replace(cfg.control.attitude, controller="pid")))
    t_att, _ = reach_times(pid_cfg, load_log(tmp_path / "run"))
    assert t_att is None


def test_plot_command(tmp_path: Path, cfg, capsys) -> None:
    """GIVEN the `plot` subcommand registered on a parser and a log whose header carries the config
    WHEN `plot LOG --out FILE` runs
    THEN it writes the PNG and reports the reach-time bound computed from the config in the log."""
    write_synthetic_log(tmp_path / "run", cfg)
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["plot", str(tmp_path / "run.json"), "--out", str(tmp_path / "p.png")])
    assert args.func(args) == 0
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
    t_att, _ = reach_times(cfg, load_log(tmp_path / "run"))
    assert f"roll {t_att:.2f} s" in capsys.readouterr().out


def _legend_labels(ax) -> list[str]:
    leg = ax.get_legend()
    return [] if leg is None else [t.get_text() for t in leg.get_texts()]


def test_report_figure_legends_beside_the_data_with_every_shading_and_marker(tmp_path: Path, cfg) -> None:
    """Legends never cover data (each sits outside its panel), the disarmed shading and the settling band are in
    the legends, the settling time of the step is marked, and the lateness panel draws what was measured."""
    write_synthetic_log(tmp_path / "run", cfg)
    log = load_log(tmp_path / "run")
    fig = build_figure(log, reach_time_s=1.3, reach_time_position_s=0.9)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    panels = [ax for ax in fig.axes if ax.get_legend() is not None]
    assert len(panels) == 8
    for ax in panels:
        box, leg = ax.get_window_extent(renderer), ax.get_legend().get_window_extent(renderer)
        assert leg.x0 >= box.x1 - 1.0, ax.get_title()  # to the right of its panel
        assert "disarmed" in _legend_labels(ax)
    pos_labels = _legend_labels(fig.axes[0])
    assert "±2 % band" in pos_labels
    settled = [label for label in pos_labels if label.startswith("settled (")]
    assert len(settled) == 1
    from flightstack.tools.metrics import settling_time

    pos = log["position"]
    after = pos["t"] >= STEP_T
    expected = settling_time(pos["t"][after], pos["x"][after], 1.0, 0.02, 0.0)
    assert settled[0] == f"settled ({expected:.2f} s after the step)"
    assert "roll (estimate)" in _legend_labels(fig.axes[1])
    assert any(line.get_label() == "attitude" for line in fig.axes[6].get_lines())  # lateness measured: drawn


def test_truth_is_drawn_beside_the_estimate_and_lockstep_lateness_is_not_a_flat_zero(tmp_path: Path, cfg) -> None:
    """A SITL log with truth columns and no measured lateness (lockstep)."""
    from numpy.lib import recfunctions as rfn

    write_synthetic_log(tmp_path / "run", cfg)
    log = load_log(tmp_path / "run")
    att = rfn.append_fields(log["attitude"], "true_roll", log["attitude"]["roll"] + 0.01, usemask=False)
    att["lateness_us"] = 0.0
    pos = log["position"].copy()
    pos["lateness_us"] = 0.0
    fig = build_figure({"attitude": att, "position": pos})
    labels = _legend_labels(fig.axes[1])
    assert "roll (estimate)" in labels and "roll (truth, SITL)" in labels
    lateness = fig.axes[6]
    assert lateness.get_lines() == []
    assert any("not measured" in t.get_text() for t in lateness.texts)


@pytest.mark.parametrize("suffix, magic", [(".pdf", b"%PDF"), (".svg", b"<?xml")])
def test_vector_output_by_extension(tmp_path: Path, cfg, suffix: str, magic: bytes) -> None:
    write_synthetic_log(tmp_path / "run", cfg)
    out = plot_log(load_log(tmp_path / "run"), tmp_path / f"run{suffix}")
    assert out.read_bytes()[:len(magic)] == magic


def test_png_is_print_sized_and_a_bad_extension_is_refused(tmp_path: Path, cfg, capsys) -> None:
    import struct

    from flightstack.tools.plot import DEFAULT_DPI, FIGSIZE_IN

    write_synthetic_log(tmp_path / "run", cfg)
    out = plot_log(load_log(tmp_path / "run"), tmp_path / "run.png")
    width, height = struct.unpack(">II", out.read_bytes()[16:24])  # the PNG IHDR
    assert (width, height) == (int(FIGSIZE_IN[0] * DEFAULT_DPI), int(FIGSIZE_IN[1] * DEFAULT_DPI))
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["plot", str(tmp_path / "run.json"), "--out", str(tmp_path / "p.jpg")])
    assert args.func(args) == 2
    assert "expected a .png, .pdf or .svg" in capsys.readouterr().err
    assert not (tmp_path / "p.jpg").exists()
