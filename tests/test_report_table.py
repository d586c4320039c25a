"""`flightstack bench`'s human table and JSON checks: every figure beside its target, pass or MISS."""

from __future__ import annotations

import json

from flightstack.tools.report_table import as_json, checks, format_table

STACK = {"attitude_tick_us": {"median": 52.0, "p99": 300.0}, "position_tick_us": {"median": 19.0, "p99": 90.0},
         "sitl_realtime_factor": 27.0, "targets": {"attitude_tick_us": 50, "position_tick_us": 30,
                                                   "sitl_realtime_factor": 50}, "note": "bins"}


def test_each_target_is_passed_or_missed_in_its_direction() -> None:
    rows = {c.name: c for c in checks("stack", STACK)}
    assert rows["attitude tick (median)"].passed is False  # 52 > 50 (at most)
    assert rows["position tick (median)"].passed is True  # 19 <= 30
    assert rows["SITL real-time factor (lockstep demo)"].passed is False  # 27 < 50 (at least)
    assert rows["attitude tick p99"].passed is None  # no target
    text = format_table(list(rows.values()), ["bins"])
    assert "MISS" in text and "pass" in text and "note: bins" in text
    assert "missed: attitude tick (median), SITL real-time factor (lockstep demo)" in text
    assert "{" not in text  # no Python dict reprs


def test_json_carries_the_checks() -> None:
    out = json.loads(json.dumps(as_json("jitter", {
        "bare": {"lateness_us": {"p99_us": 100.0}}, "stack": {"lateness_us": {"p99_us": 110.0},
                                                             "compute_us": {"p99_us": 40.0}},
        "ratio_p99": 1.1, "target_ratio_p99": 1.2})))
    ratio = next(c for c in out["checks"] if c["name"].startswith("lateness p99 ratio"))
    assert ratio["passed"] is True and ratio["target"] == 1.2 and out["all_passed"] is True
    control = as_json("control", {"attitude_update_us": 2.0, "position_update_us": 16.0,
                                  "allocation_thrust_curve_us": 5.0, "target_us": 15.0})
    assert control["all_passed"] is False
