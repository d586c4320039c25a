"""`flightstack experiment`: the paper's scenarios in SITL (sim/experiments/, experiment_cli.py).

The default tests fly a handful of short lockstep SITL flights (well under a second of wall time each); the
whole reproduction (`experiment all`) is marked slow."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.tools import experiment_cli
from flightstack.tools.cli_common import run_command
from flightstack.config import load_config
from sim import experiments as ex

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"
ROW_FIELDS = {"scenario", "metric", "controller", "value", "paper_value", "seeds", "mean", "std"}


@pytest.fixture(scope="module")
def cfg():
    return load_config([QUAD])


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flightstack")
    experiment_cli.register(parser.add_subparsers(dest="command"))
    return parser


def _cli(argv: list[str]) -> int:
    return run_command(_parser().parse_args(argv))


@pytest.fixture(scope="module")
def gust_run(tmp_path_factory):
    """`flightstack experiment gust --seeds 1 --jobs 2 --json ... --plots ...`, run once for the module."""
    d = tmp_path_factory.mktemp("gust")
    rc = _cli(
        [
            "experiment",
            "gust",
            "--seeds",
            "1",
            "--jobs",
            "2",
            "--json",
            str(d / "gust.json"),
            "--plots",
            str(d / "plots"),
            "--config",
            str(QUAD),
        ]
    )
    return rc, d


def test_one_scenario_one_seed_writes_every_field(gust_run, capsys):
    # GIVEN the gust scenario (Fig. 9) with one seed WHEN run from the command line THEN it exits 0 and every
    # JSON row has the documented fields, with the paper's figures (Fig. 9 / Table 4: 0.072 m F-time, 0.197 m
    # PID)
    rc, d = gust_run
    assert rc == 0
    rows = json.loads((d / "gust.json").read_text())
    assert rows, "no rows"
    for r in rows:
        assert ROW_FIELDS <= r.keys(), r
        assert r["scenario"] == "gust" and r["seeds"] == 1
        assert r["std"] == 0.0 and r["value"] == r["mean"]
    paper = {(r["metric"], r["controller"]): r["paper_value"] for r in rows}
    assert paper[("mean_error_m", "ftsmc")] == pytest.approx(0.072)
    assert paper[("mean_error_m", "pid")] == pytest.approx(0.197)
    assert {r["controller"] for r in rows} >= {"ftsmc", "pid", "asmc", "pid/ftsmc"}


def test_gust_finite_time_holds_position_better_than_pid(gust_run):
    # GIVEN a 5 m/s gust acting through drag on the high-CoM vehicle THEN the finite-time position loop's mean
    # error is below the PID's (the paper: 0.072 vs 0.197 m), and both stay within a few decimetres
    _, d = gust_run
    rows = {(r["metric"], r["controller"]): r["value"] for r in json.loads((d / "gust.json").read_text())}
    f, p = rows[("mean_error_m", "ftsmc")], rows[("mean_error_m", "pid")]
    assert 0.0 < f < p < 0.5
    assert rows[("mean_error_m_ratio", "pid/ftsmc")] == pytest.approx(p / f)


def test_plots_are_written_when_matplotlib_is_present(gust_run):
    pytest.importorskip("matplotlib")
    _, d = gust_run
    png = d / "plots" / "gust.png"
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_table_shows_ours_beside_the_papers():
    # GIVEN rows of two seeds WHEN formatted THEN each line carries our mean +- std and the paper's figure
    rows = [ex.make_row("roll-com", "settling_s", "pid", [1.5, 2.5], [1, 2])]
    table = ex.format_table(rows)
    line = next(li for li in table.splitlines() if li.startswith("roll-com"))
    assert "2.000 ± 0.707" in line  # mean 2, sample std sqrt(0.5)
    assert "1.930" in line  # Fig. 7a: PID 1.93 s


def test_rows_growth_ratio_and_never_settling():
    # GIVEN hand-made results of two seeds WHEN turned into rows THEN the growth is (b/a - 1) x 100 per seed,
    # averaged; the ratio a/b; a run that never settles is reported as 'never' (JSON null), not as a number
    sc = ex.SCENARIOS["roll-com"]
    seeds = [1, 2]
    results = {}
    for c in [ex.Case("roll-step", k, com=com) for k in ex.CONTROLLERS for com in (False, True)]:
        for s in seeds:
            nominal = not c.com
            ts = {
                ("ftsmc", True): [0.9, 1.1],
                ("ftsmc", False): [0.8, 1.0],
                ("pid", True): [2.0, math.inf],
                ("pid", False): [1.0, 1.0],
                ("asmc", True): [1.2, 1.2],
                ("asmc", False): [1.0, 1.0],
            }[(c.controller, not nominal)][s - 1]
            results[(c, s)] = ex.CaseResult(
                c, s, {"settling_s": ts, "overshoot_pct": 1.0, "settling_est_s": ts}
            )
    rows = {(r["metric"], r["controller"]): r for r in ex.scenario_rows(sc, results, seeds)}
    g = rows[("settling_growth_pct", "ftsmc")]
    assert g["mean"] == pytest.approx(((0.9 / 0.8 - 1) * 100 + (1.1 / 1.0 - 1) * 100) / 2)
    assert rows[("settling_growth_pct", "asmc")]["mean"] == pytest.approx(20.0)
    never = rows[("settling_s", "pid")]
    assert never["mean"] is None and never["never"] and never["values"] == [2.0, None]
    assert "never" in ex.format_table([never])
    json.dumps(list(rows.values()), allow_nan=False)  # no NaN/inf leaks into the JSON


def test_case_config_builds_the_worlds(cfg):
    # GIVEN the paper's quad (Table 1 high CoM by default)
    assert cfg.sim.plant.com_roll_z == pytest.approx(12.28)
    # WHEN the beta sweep asks for beta = 1.5 (which the loader refuses, 0 < beta <= 1) THEN the case config
    # has it
    c = ex.case_config(cfg, ex.Case("roll-step", "ftsmc", com=True, beta=1.5))
    assert c.control.attitude.ftsmc.roll.beta == 1.5 and c.control.attitude.ftsmc.pitch.beta == 1.5
    assert c.control.attitude.controller == "ftsmc" and c.sim.plant.com_roll_z == pytest.approx(12.28)
    # a nominal case has h = 0 (as config/nominal.yaml); the position cases vary the position loop only
    n = ex.case_config(cfg, ex.Case("pos-step", "pid"))
    assert (n.sim.plant.com_roll_z, n.sim.plant.com_pitch_z, n.sim.plant.com_roll_y) == (0.0, 0.0, 0.0)
    assert (
        n.control.position.controller == "pid"
        and n.control.attitude.controller == cfg.control.attitude.controller
    )
    # Fig. 6c: random horizontal force bounded by 12 N; Fig. 9: a 5 m/s gust
    w = ex.case_config(cfg, ex.Case("hold", "ftsmc", wind="random")).sim.disturbance
    assert w.random_force_max_n == 12.0 and w.random_force_axes == (True, True, False)
    # ... with the configuration's spectrum (sim.disturbance.random_force_period_s / _shape), which an overlay sweeps
    assert (w.random_force_period_s, w.random_force_shape) == (cfg.sim.disturbance.random_force_period_s, "ball")
    swept = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, disturbance=dataclasses.replace(
        cfg.sim.disturbance, random_force_period_s=0.05, random_force_shape="box")))
    ws = ex.case_config(swept, ex.Case("hold", "pid", wind="random")).sim.disturbance
    assert (ws.random_force_period_s, ws.random_force_shape, ws.random_force_max_n) == (0.05, "box", 12.0)
    from sim.world.world import disturbances_from_config
    assert disturbances_from_config(ex.case_config(swept, ex.Case("hold", "pid", wind="random"))).random_force_shape \
        == "box"
    g = ex.case_config(cfg, ex.Case("hold", "ftsmc", com=True, wind="gust")).sim.disturbance.gusts
    assert len(g) == 1 and g[0].wind_mps == (5.0, 0.0, 0.0)


def test_roll_step_starts_at_minus_30_and_settles(cfg):
    # GIVEN the nominal vehicle held at -30 deg roll WHEN the finite-time controller takes over at the level
    # command THEN the step starts within 1.5 deg of -30 (Fig. 5a's initial condition), settles (2 % band) in
    # well under 1.5 s (Table 3: 0.8 s) and the reach time of s stays below the bound (15) (section IV-B)
    r = ex.run_case(cfg, ex.Case("roll-step", "ftsmc"), seed=1)
    assert not r.note, r.note
    m = r.metrics
    assert -31.5 < m["initial_roll_deg"] < -28.5
    assert 0.3 < m["settling_s"] < 1.5
    assert m["reach_time_s"] < m["reach_time_bound_s"] == pytest.approx(1.35, abs=0.1)


def test_noise_makes_the_asmc_gain_grow(cfg):
    # GIVEN the Fig. 6b gyro noise (variance 0.22 (rad/s)^2) WHEN the ASMC regulates level attitude THEN its
    # adaptive gain grows much faster than without noise (k_hat_dot = gamma |s| has no leakage), and the
    # measured rate-noise variance is near the paper's 0.22
    noisy = ex.run_case(cfg, ex.Case("roll-hold", "asmc", noise=True), seed=1)
    quiet = ex.run_case(cfg, ex.Case("roll-hold", "asmc", noise=False), seed=1)
    assert not noisy.note and not quiet.note
    assert noisy.metrics["k_hat_rate_rads2_per_s"] > 10.0 * max(quiet.metrics["k_hat_rate_rads2_per_s"], 1e-3)
    assert 0.15 < noisy.metrics["rate_noise_var_rad2s2"] < 0.3
    # Fig. 6b: 5e-4 rad^2 (the paper's angle measurement); the estimate's is ~ the rate noise's density / (2 k), 0.396^2
    # * 5 ms / 10 = 7.8e-5 rad^2 (the package docstring)
    assert 5e-5 < noisy.metrics["roll_noise_var_rad2"] < 1.5e-3
    assert noisy.metrics["u2_rms_nm"] > 5.0 * quiet.metrics["u2_rms_nm"]


def test_parallel_runs_match_sequential_runs(cfg):
    # GIVEN two cases WHEN flown in two processes (each SITL on its own UDP port) and then in this process
    # THEN the metrics are identical: runs do not interfere and a seed fixes the result
    cases = [ex.Case("roll-sine", "ftsmc", com=True), ex.Case("roll-sine", "pid", com=True)]
    par = ex.run_cases(cfg, cases, [3], jobs=2)
    seq = ex.run_cases(cfg, cases, [3], jobs=1)
    assert par.keys() == seq.keys()
    for k in par:
        assert par[k].metrics == seq[k].metrics
        assert par[k].metrics["phase_delay_rad"] > 0.0


def test_unknown_scenario_is_refused(capsys):
    assert _cli(["experiment", "nope"]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    assert _cli(["experiment", "--list"]) == 0
    out = capsys.readouterr().out
    for name in ex.SCENARIOS:
        assert name in out


def test_every_paper_figure_has_a_scenario():
    # Every (scenario, metric, controller) with a paper value is produced by a case of that scenario.
    produced = set()
    for sc in ex.SCENARIOS.values():
        for case, mapping in sc.uses:
            produced |= {(sc.name, dst, case.label) for _, dst in mapping}
        produced |= {(sc.name, d.row_metric, d.controller) for d in sc.derived}
    assert set(ex.PAPER) <= produced, set(ex.PAPER) - produced


@pytest.mark.slow
def test_experiment_all_reproduces(tmp_path):
    # GIVEN every scenario with 3 seeds WHEN run with --check THEN no flight crashes, every checked claim passes
    # (exit 0: Fig. 7a's growth on the true roll, the estimator through the recovery, gust, circle, the ASMC's gain
    # growth), every paper figure has a row, and the claims hold on average.
    out = tmp_path / "all.json"
    rc = _cli(["experiment", "all", "--seeds", "3", "--check", "--json", str(out), "--config", str(QUAD)])
    assert rc == 0
    assert all(ok is not False for _, ok, _ in ex.check_targets(json.loads(out.read_text())))
    rows = json.loads(out.read_text())
    keyed = {(r["scenario"], r["metric"], r["controller"]): r for r in rows}
    assert set(ex.PAPER) <= set(keyed)
    v = {k: (math.inf if r["never"] else r["mean"]) for k, r in keyed.items()}
    assert v[("circle", "mean_error_m", "ftsmc")] <= 0.11 < v[("circle", "mean_error_m", "pid")]
    assert v[("gust", "mean_error_m_ratio", "pid/ftsmc")] >= 2.0
    assert v[("noise", "k_hat_rate_rads2_per_s", "asmc")] > 0.5
    assert v[("roll-com", "settling_growth_pct", "pid")] >= 100.0
    assert v[("roll-com", "settling_growth_pct", "ftsmc")] <= 20.0  # on the true roll
    assert np.isfinite(v[("roll-nominal", "settling_s", "ftsmc")])


def test_a_phase_the_flight_never_reached_is_a_note_not_a_traceback():
    # GIVEN a case's mission whose measured phase never began (the flight crashed before it: a 17 N box force held
    # 0.2 s did, and measure_hold raised AttributeError through `experiment wind`) THEN flown_phase raises LookupError,
    # which the runner turns into the case's note (phase_of itself serves the unflown mission: the takeover)
    from flightstack.setpoints.missions import Hold
    from sim.experiments.cases import Measure, flown_phase, phase_of

    mission = ex.case_mission(ex.Case("hold", "ftsmc", wind="random"))
    assert isinstance(phase_of(mission, Measure), Measure)
    with pytest.raises(LookupError, match="the flight ended before its"):
        flown_phase(mission, Measure)
    assert isinstance(Measure, type) and issubclass(Measure, Hold)
def test_output_noise_stands_beside_the_tracking_figures(cfg):
    # GIVEN the windless high-CoM hover with each controller in both loops WHEN the output-noise case flies
    # THEN it reports the motor pulse std and U2..U4 RMS (as torques) on the true state of the world; the PID of
    # Table 2 is the quiet one (seed 1: 1.8 us), the finite-time law stays within 7.5 us (6.3 us with the position
    # s_dot from the accelerometer, 9.2 us differenced, 14.8 us with the first-order filter) and above the issue's
    # 5 us target, which --check shows as DEPARTS, not as a pass
    res = {c: ex.run_case(cfg, ex.Case("hover", c, com=True), seed=1) for c in ("ftsmc", "pid")}
    for r in res.values():
        assert not r.note, r.note
        assert {"pulse_std_us", "u2_rms_nm", "u3_rms_nm", "u4_rms_nm", "roll_std_deg", "pitch_std_deg"} <= set(r.metrics)
    f, p = res["ftsmc"].metrics, res["pid"].metrics
    assert p["pulse_std_us"] < 3.0 and f["pulse_std_us"] <= 7.5
    assert p["u2_rms_nm"] < f["u2_rms_nm"]
    assert max(f["roll_std_deg"], f["pitch_std_deg"]) <= 0.2
    rows = [ex.make_row("output-noise", "pulse_std_us", "ftsmc", [f["pulse_std_us"]], [1])]
    (check,) = [c for c in ex.check_targets(rows) if "hover output noise" in c[0]]
    assert check[1] == "DEPARTS"


def test_circle_follows_the_shaping_of_its_setpoint(cfg):
    # GIVEN the Fig. 10 circle (high CoM) WHEN the finite-time position loop turns the setpoint's jerk and snap into
    # the attitude setpoint's rate and acceleration (fed as the x_dot_d and x_ddot_d of (18)) THEN the mean error
    # over turns 2-3 is <= 0.026 m (seed 1: 0.022 m; 0.029 m with the rate alone, 0.083 m with the tilt alone) and
    # over the whole phase <= 0.022 m (0.018; 0.025 with the rate alone, before 0.074)
    r = ex.run_case(cfg, ex.Case("circle", "ftsmc", com=True), seed=1)
    assert not r.note, r.note
    assert r.metrics["mean_error_m"] <= 0.026
    assert r.metrics["mean_error_all_turns_m"] <= 0.022
