"""The reach-time bound (15) with the centre-of-mass delta (flightstack/control/gains.py com_reach_bound): one bound
for `gains reach-time --delta auto`, the sliding-variable failsafe and the experiments; and a lockstep flight whose
measured reach time stays under it with the high centre of mass (the beta = 0.5 case exceeded the delta = 0 bound:
0.455 s measured, 0.426 s bound)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.control.gains import (FtsmcGains, com_delta, com_reach_bound, com_torque_max,
                                       initial_sliding_variable, reach_time_bound)
from flightstack.runtime.build import safety_params
from flightstack.supervise.failsafe import Failsafe, FailsafeMonitor, SlidingHealth, sliding_checks
from flightstack.tools.cli import main

ROOT = Path(__file__).resolve().parents[1]
QUAD = str(ROOT / "config" / "quad.yaml")
TABLE2 = FtsmcGains(kp1=6.0, alpha=1.0, kp2=10.0, ki=0.5, kd=0.2, beta=0.9)
ROLL_COM = (12.28, -0.35)  # Table 1: m g h_z / Ixx, m g h_y / Ixx [rad/s^2]
S0_30 = initial_sliding_variable(TABLE2, math.radians(30.0))


def test_com_torque_max_is_the_largest_torque_over_the_tilt_envelope():
    # GIVEN G(phi) = z sin(phi) - y cos(phi) WHEN maximised over |phi| <= tilt THEN it matches a dense grid,
    # including the interior maximum (at 90 deg for y -> 0) and a level-only torque
    for z, y, tilt in ((12.28, -0.35, math.radians(30)), (12.28, -0.35, math.pi), (0.0, -0.35, 0.1),
                       (3.0, 4.0, 1.2), (-2.0, 0.5, 2.5)):
        grid = max(abs(z * math.sin(p) - y * math.cos(p))
                   for p in (tilt * (2 * k / 20000 - 1) for k in range(20001)))
        assert com_torque_max(z, y, tilt) == pytest.approx(grid, rel=1e-6)
    assert com_torque_max(12.28, -0.35, math.pi) == pytest.approx(math.hypot(12.28, 0.35))


def test_delta_is_the_level_torque_over_ki_and_the_bound_grows_with_it():
    # GIVEN Table 2's roll gains and Table 1's CoM WHEN the bound is derived THEN delta = |m g h_y / I| / c
    # (19) = 0.35 / 0.5 rad, the bound is (15) with it, longer than delta = 0's 1.35 s, and (21)'s floor is
    # (G_max / d)^(1/e) with G_max over the 30 deg of the step plus the level torque
    b = com_reach_bound(TABLE2, S0_30, *ROLL_COM, math.radians(30.0))
    assert b.holds and b.delta == pytest.approx(0.7)
    assert b.time_s == pytest.approx(reach_time_bound(TABLE2, S0_30, 0.7))
    assert b.time_s > reach_time_bound(TABLE2, S0_30) == pytest.approx(1.35, abs=0.01)
    g_max = 12.28 * 0.5 + 0.35 * math.cos(math.radians(30)) + 0.35
    assert b.torque_max_rads2 == pytest.approx(g_max)
    assert b.floor_rads == pytest.approx((g_max / 10.0) ** (1 / 0.9))
    # no CoM: the paper's bound of section IV-B, unchanged
    flat = com_reach_bound(TABLE2, S0_30, 0.0, 0.0, math.radians(30.0))
    assert flat.holds and flat.delta == 0.0 and flat.time_s == reach_time_bound(TABLE2, S0_30)


def test_the_bound_says_when_it_cannot_hold():
    # (21): a reaching gain that cannot beat the CoM torque at s0; (19): no integral to cancel it; (14): a
    # transient too small for (15), where (13)'s inequality is false; beta >= 1: no finite time
    weak = dataclasses.replace(TABLE2, kp2=2.0)
    b = com_reach_bound(weak, S0_30, *ROLL_COM, math.radians(30.0))
    assert not b.holds and math.isinf(b.time_s) and "(21)" in b.reason
    no_i = dataclasses.replace(TABLE2, ki=0.0)
    assert com_delta(no_i, -0.35) == math.inf and com_delta(no_i, 0.0) == 0.0
    assert "K_I" in com_reach_bound(no_i, S0_30, *ROLL_COM, 0.5).reason
    small = com_reach_bound(TABLE2, 0.3, *ROLL_COM, math.radians(3.0))
    assert not small.holds and "(14)" in small.reason
    assert not com_reach_bound(dataclasses.replace(TABLE2, beta=1.0), S0_30, *ROLL_COM, 0.5).holds


def test_cli_delta_auto_derives_delta_from_the_configured_com(capsys):
    args = ["gains", "reach-time", "--config", QUAD, "--loop", "attitude", "--axis", "roll", "--error-deg", "30"]
    assert main(args + ["--delta", "auto", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["delta"] == pytest.approx(0.7) and doc["holds"] and doc["delta_source"] == "com"
    assert doc["reach_time_s"] == pytest.approx(com_reach_bound(TABLE2, S0_30, *ROLL_COM, math.radians(30)).time_s)
    assert main(args + ["--delta", "auto"]) == 0
    out = capsys.readouterr().out
    assert "2.45 s" in out and "delta = 0.7 rad" in out and "(21)" in out
    assert main(args + ["--delta", "0.7", "--json"]) == 0  # by hand: the same (15)
    assert json.loads(capsys.readouterr().out)["reach_time_s"] == pytest.approx(doc["reach_time_s"])


def test_cli_says_when_the_bound_cannot_hold(tmp_path, capsys):
    weak = tmp_path / "weak.yaml"
    weak.write_text("control:\n  attitude:\n    ftsmc:\n      roll: {kp2: 2.0}\n")
    assert main(["gains", "reach-time", "--config", QUAD, "--config", str(weak), "--loop", "attitude", "--axis",
                 "roll", "--error-deg", "30", "--delta", "auto"]) == 0
    out = capsys.readouterr().out
    assert "cannot hold: (21)" in out


def test_sliding_failsafe_uses_the_com_bound_and_sets_no_deadline_it_cannot_justify():
    cfg = load_config([QUAD])
    p = safety_params(cfg)
    assert p.sliding_com_rads2 == ((12.28, -0.35), (12.56, -0.16))
    roll, _ = sliding_checks([TABLE2, TABLE2], p)
    bound = com_reach_bound(TABLE2, S0_30, *ROLL_COM, p.sliding_tilt_max_rad).time_s
    assert bound > reach_time_bound(TABLE2, S0_30)  # delta > 0: later than the delta = 0 deadline
    assert not roll.update(S0_30, 10.0)
    assert roll.deadline_s == pytest.approx(10.0 + bound + p.sliding_slack_s)
    assert not roll.update(2.0, 10.0 + bound + p.sliding_slack_s - 0.05)
    assert roll.update(2.0, 10.0 + bound + p.sliding_slack_s + 0.05)
    # a reaching gain too weak for the CoM torque: the onset is counted and told once, no SLIDING_FAULT
    said: list[str] = []
    weak = dataclasses.replace(TABLE2, kp2=2.0)
    mon = FailsafeMonitor(p, sliding=sliding_checks([weak], p), on_event=said.append)
    for k in range(400):  # 2 s at 200 Hz with |s| stuck at 3 rad/s
        mon.check_sliding(k * 0.005, (3.0 + 0.001 * k,))
    assert mon.state != Failsafe.SLIDING_FAULT
    assert mon.sliding[0].unbounded >= 1
    assert sum("no reach-time bound" in text for text in said) == 1 and "(21)" in said[0]


def test_sliding_health_without_com_keeps_the_papers_bound():
    det = SlidingHealth(TABLE2, trigger=1.0, band=0.2, slack_s=1.0)
    assert not det.update(S0_30, 0.0)
    assert det.bound_s == pytest.approx(reach_time_bound(TABLE2, S0_30))


def test_measured_reach_time_is_under_the_com_bound_with_the_high_com():
    # GIVEN the high-CoM vehicle held at -30 deg WHEN the finite-time controller with beta = 0.5 (the case that
    # exceeded the delta = 0 bound) takes over THEN |s| reaches 5 % of s0 before the CoM bound, and after the
    # delta = 0 bound (the reason delta is needed)
    from sim import experiments as ex

    cfg = load_config([QUAD])
    r = ex.run_case(cfg, ex.Case("roll-step", "ftsmc", com=True, beta=0.5), seed=1)
    assert not r.note, r.note
    m = r.metrics
    assert m["reach_time_s"] <= m["reach_time_bound_s"]
    assert m["reach_time_bound_delta0_s"] < m["reach_time_s"]
    # the shipped beta = 0.9 (Fig. 7a's roll-com case) is under it too
    r9 = ex.run_case(cfg, ex.Case("roll-step", "ftsmc", com=True), seed=1)
    assert not r9.note and r9.metrics["reach_time_s"] <= r9.metrics["reach_time_bound_s"]
