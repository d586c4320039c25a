"""`flightstack tune` (sim/tune.py): the seeded compass search of the finite-time gains."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest
import yaml

from flightstack.tools import experiment_cli
from flightstack.tools.cli_common import run_command
from flightstack.config import load_config
from flightstack.control.gains import FtsmcGains
from sim import experiments as ex
from sim import tune

ROOT = Path(__file__).resolve().parents[1]
QUAD = ROOT / "config" / "quad.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_config([QUAD])


def fake_run(cfg, case, seed):
    """A stand-in for a SITL flight: settling time and overshoot as smooth functions of the roll gains, with
    the best settling (0.8 s) at kp1 = 6, kp2 = 10 and the overshoot growing as beta falls."""
    g = cfg.control.attitude.ftsmc.roll
    ts = 0.8 + abs(math.log(g.kp1 / 6.0)) + abs(math.log(g.kp2 / 10.0))
    if case.com:
        ts += 0.5 * g.beta  # the high-CoM case settles later the more linear the reaching law
    return ex.CaseResult(case, seed, {"settling_s": ts, "overshoot_pct": 3.0 * (1.0 - g.beta)})


def test_starting_point_is_the_pid_mapping_25(cfg):
    # (25): K_P1 = a, K_P2 = d, K_I = c, K_D = K_D, with alpha = beta = 1; Table 2 attitude PID 3, 9.5, 3.7, 0
    g = tune.starting_gains(cfg, "attitude")
    assert (g.kp1, g.kp2, g.ki, g.kd, g.alpha, g.beta) == (3.0, 9.5, 3.7, 0.0, 1.0, 1.0)
    p = tune.starting_gains(cfg, "position")  # Table 2 position PID 0.8, 4, 0.1, 0.4
    assert (p.kp1, p.kp2, p.ki, p.kd) == (0.8, 4.0, 0.1, 0.4)


def test_search_lowers_a_known_objective_within_the_budget_and_repeats():
    # GIVEN a synthetic objective WHEN searched with budget 25 THEN it goes down, uses at most 25 evaluations,
    # keeps the exponents in (0, 1], and the same seed gives the same path
    base = load_config([QUAD])
    a = tune.tune(base, "attitude", budget=25, seed=4, run=fake_run)
    b = tune.tune(base, "attitude", budget=25, seed=4, run=fake_run)
    assert len(a.history) <= 25 and a.history[0] is a.start
    assert a.best.objective < a.start.objective
    assert [e.gains for e in a.history] == [e.gains for e in b.history]
    for e in a.history:
        assert 0.0 < e.gains.alpha <= 1.0 and 0.0 < e.gains.beta <= 1.0
        assert e.gains.alpha >= 1.0 or e.gains.band > 0.0  # (4a) needs B > 0 when alpha < 1
    # the search moves kp1 from the PID's 3 towards the synthetic optimum 6
    assert abs(math.log(a.best.gains.kp1 / 6.0)) < abs(math.log(3.0 / 6.0))


def test_objective_penalises_overshoot_and_the_high_com():
    # J = |t_s - target| + 0.1 (OS - max)+ + 0.5 (t_s,com - t_s)+ + 0.1 (OS_com - max)+ (sim/tune.py)
    base = load_config([QUAD])
    g = FtsmcGains(kp1=6.0, alpha=1.0, kp2=10.0, ki=0.5, kd=0.2, beta=0.5)
    e = tune.evaluate(base, "attitude", g, target_s=0.8, max_os=1.0, seed=1, run=fake_run)
    # nominal: t_s 0.8, OS 1.5 %; high CoM: t_s 1.05, OS 1.5 %
    assert e.objective == pytest.approx(0.0 + 0.1 * 0.5 + 0.5 * 0.25 + 0.1 * 0.5)


def test_tune_in_sitl_improves_on_the_renamed_pid_gains(cfg, tmp_path):
    # GIVEN the renamed PID gains (25) as the start WHEN tune runs a tiny budget of SITL flights THEN the best
    # objective is below the start's, and the overlay it writes loads on top of quad.yaml (check-config
    # accepts it)
    r = tune.tune(cfg, "attitude", budget=5, seed=1)
    assert r.best.objective < r.start.objective
    path = tmp_path / "tuned.yaml"
    path.write_text(tune.overlay_yaml(r))
    tuned = load_config([QUAD, path])
    assert tuned.control.attitude.ftsmc.roll == r.best.gains and tuned.control.attitude.ftsmc.pitch == r.best.gains
    text = tune.format_result(r)
    assert "start (25)" in text and "objective" in text


def test_tune_command_writes_a_valid_overlay(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="flightstack")
    experiment_cli.register(parser.add_subparsers(dest="command"))
    out = tmp_path / "pos.yaml"
    args = parser.parse_args(
        [
            "tune",
            "--loop",
            "position",
            "--budget",
            "2",
            "--seed",
            "2",
            "--out",
            str(out),
            "--config",
            str(QUAD),
        ]
    )
    assert run_command(args) == 0
    doc = yaml.safe_load(out.read_text())
    assert set(doc["control"]["position"]["ftsmc"]) == {"x", "y"}
    load_config([QUAD, out])
    captured = capsys.readouterr()
    assert "objective" in captured.err  # the table on stderr: stdout is only ever the overlay


def test_tune_keeps_the_finite_time_guarantee_unless_asked():
    # beta < 1 is what makes (15) a finite bound: the search never proposes beta = 1 by default, even from the
    # renamed PID (beta = 1) and with an objective that rewards beta = 1 (fake_run: overshoot 3 (1 - beta) %)
    base = load_config([QUAD])
    r = tune.tune(base, "attitude", budget=25, seed=4, run=fake_run)
    assert max(e.gains.beta for e in r.history) <= tune.BETA_MAX < 1.0
    allowed = tune.tune(base, "attitude", budget=25, seed=4, run=fake_run, beta_max=1.0)
    assert allowed.start.gains.beta == 1.0


def test_tune_without_out_prints_only_the_overlay_on_stdout(tmp_path, capsys, monkeypatch):
    parser = argparse.ArgumentParser(prog="flightstack")
    experiment_cli.register(parser.add_subparsers(dest="command"))
    monkeypatch.setattr(tune, "run_case", fake_run)
    monkeypatch.setattr(tune.tune, "__defaults__", tune.tune.__defaults__[:-2] + (fake_run, tune.BETA_MAX))
    args = parser.parse_args(["tune", "--loop", "attitude", "--budget", "3", "--config", str(QUAD)])
    assert run_command(args) == 0
    captured = capsys.readouterr()
    doc = yaml.safe_load(captured.out)  # `tune > overlay.yaml` is valid YAML
    assert set(doc["control"]["attitude"]["ftsmc"]) == {"roll", "pitch"}
    assert "objective" in captured.err and "yaw keeps the configuration's gains" in captured.err
    assert "# Axes tuned: roll and pitch" in captured.out
