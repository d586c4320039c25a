"""`flightstack bench`'s human table and JSON checks: every figure beside its target, pass or MISS, for every
benchmark kind, on real (short) results of the benchmarks' own measuring code, not only on hand-written dicts."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from flightstack.config import load_layered
from flightstack.tools import bench
from flightstack.tools.cli import main
from flightstack.tools.report_table import as_json, checks, format_table, notes

ROOT = Path(__file__).resolve().parents[1]
QUAD = str(ROOT / "config" / "quad.yaml")


@pytest.fixture(scope="module")
def cfg():
    return load_layered([QUAD])


def _table(what: str, result: dict) -> str:
    text = format_table(checks(what, result), notes(what, result))
    assert "{" not in text and "Traceback" not in text  # no Python reprs
    json.dumps(as_json(what, result))  # the --json form serialises
    return text


def test_each_target_is_passed_or_missed_in_its_direction() -> None:
    stack = {"compiled": {"attitude_tick_us": 52.0, "position_tick_us": 10.0, "sitl_realtime_factor": 27.0,
                          "sitl_realtime_factor_mavlink_log": 61.0, "sitl_cpu_realtime_factor": 30.0,
                          "sitl_cpu_realtime_factor_mavlink_log": 62.0, "telemetry_ms_per_sim_s": 2.0,
                          "telemetry_wall_ms_per_sim_s": 2.5, "link_relays_ms_per_sim_s": 1.0,
                          "sitl_realtime_factor_ticks_at_target": 50.0, "ticks_share_of_wall": 0.4,
                          "import_ms": 151.0, "loaded_build": ["compiled"]},
             "targets": bench.STACK_TARGETS, "method": "m"}
    stack["python"] = dict(stack["compiled"], attitude_tick_us=20.0, loaded_build=["python"])
    rows = {c.name: c for c in checks("stack", stack)}
    assert rows["attitude tick (median)"].passed is False  # 52 > 25 (at most)
    assert rows["attitude tick (median)"].pure_passed is True  # the pure build's own verdict: 20 <= 25
    assert rows["position tick (median)"].passed is True  # 10 <= 12
    assert rows["SITL real-time factor, demo, no endpoint"].passed is False  # 27 < 80 (at least)
    assert rows["SITL real-time factor, demo, endpoint + log"].passed is True  # 61 >= 60
    assert rows["import of `flightstack run`'s modules"].passed is False
    assert rows["SITL CPU real-time factor, no endpoint"].passed is None  # no target
    text = _table("stack", stack)
    assert "pure Python" in text.splitlines()[0]
    assert "missed: SITL real-time factor, demo, no endpoint, attitude tick (median), import" in text
    assert "no compiled SITL world" not in text


def test_stack_table_from_real_lockstep_flights_shows_both_builds(cfg) -> None:
    # GIVEN real stack runs (a short demo, bare and with the endpoint + log) filed under both builds
    bare, full = bench.stack_run([QUAD], 0.5, False), bench.stack_run([QUAD], 0.5, True)
    raw = {b: {"bare": [bare], "mavlink_log": [full]} for b in ("compiled", "python")}
    result = bench.summarise_stack(raw, {"compiled": 100.0, "python": 110.0}, 1, os.getloadavg()[0])
    # THEN every target of issue 14's stack figures is a row with a verdict, fast build beside pure
    rows = {c.name: c for c in checks("stack", result)}
    for key, target in bench.STACK_TARGETS.items():
        assert any(c.target == target and c.passed is not None and c.pure is not None for c in rows.values()), key
    assert rows["import of `flightstack run`'s modules"].pure == 110.0
    assert rows["telemetry per simulated second (CPU)"].value == round(full["telemetry_ms_per_sim_s"], 3)
    assert 0.0 < rows["flight ticks' share of the bare wall time"].value < 1.0
    assert rows["SITL real-time factor, ticks at target (estimate)"].value > 0.0
    text = _table("stack", result)
    assert "load average" in text
    if bare["build"] == "python":  # the 'compiled' column ran the pure world: the table says so
        assert "no compiled SITL world is built here" in text


def test_plant_table_from_real_runs(cfg) -> None:
    from sim.world.bench_plant import bench_plant
    import sim.world

    r = dict(bench_plant(seconds=0.2, step_s=cfg.sim.step_s), build=sim.world.build())
    result = bench.summarise_plant({"compiled": [r], "python": [r]}, cfg.sim.step_s, 0.2, 1, 0.0)
    rows = {c.name: c for c in checks("plant", result)}
    step = rows["plant RK4 step (median)"]
    assert step.target == 1.0 and step.value == round(r["plant_step_us_median"], 3) and step.pure == step.value
    assert rows["plant-only real-time factor"].sense == ">="
    assert "plant RK4 step" in _table("plant", result)


def test_control_table_from_a_real_run(cfg) -> None:
    result = bench.bench_control(cfg)
    rows = checks("control", result)
    assert [c.target for c in rows] == [15.0] * 3 and all(c.value > 0.0 for c in rows)
    assert "measured" in _table("control", result).splitlines()[0]


def test_jitter_table_from_a_real_run(cfg) -> None:
    from flightstack.tools.jitter import bench_jitter

    result = bench_jitter(cfg, 0.2, sched_fifo_priority=None, lock_memory=False)
    rows = {c.name: c for c in checks("jitter", result)}
    assert rows["lateness p99 ratio stack / bare"].value == result["ratio_p99"]
    assert "lateness p99" in _table("jitter", result)


def test_memory_table_from_a_real_run(cfg) -> None:
    result = bench.bench_memory(cfg, 3.0, warm_s=0.5, every_s=1.0)
    rows = {c.name: c for c in checks("memory", result)}
    assert rows["RSS growth per hour"].target == 5.0 and rows["RSS after warm-up"].value > 10.0
    assert "RSS growth" in _table("memory", result)
    # a run too short to measure anything is an error line, not a table
    assert "warm-up" in bench.bench_memory(cfg, 1.0, warm_s=30.0, every_s=60.0)["error"]


def test_campaign_table_from_a_result_shaped_like_bench_campaign() -> None:
    # the real run (dask cluster, 8 flights x 3 rounds) is the slow test below; the shape is its output's
    result = {"local_1": {"flights_per_min": 60.0, "overhead_per_flight_s": 0.1, "flight_wall_s": 0.9,
                          "wall_s": 8.0}, "flights": 8, "repeats": 3, "records_identical": False, "cores": 2,
              "load_avg_1min": 1.0, "method": "m"}
    rows = {c.name: c for c in checks("campaign", result)}
    assert rows["local_1: flights per minute"].value == 60.0
    assert rows["records identical across executors"].passed is False
    assert "MISS" in _table("campaign", result)


def test_bench_cli_prints_a_table_not_a_traceback(capsys) -> None:
    assert main(["bench", "control", "--config", QUAD]) == 0
    out = capsys.readouterr().out
    assert "attitude update" in out and "pass/miss" in out
    # a memory run shorter than its warm-up: one error line, nothing measured
    assert main(["bench", "memory", "--config", QUAD, "--seconds", "10"]) != 0
    err = capsys.readouterr().err
    assert err.startswith("error: bench memory: --seconds") and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_bench_stack_and_campaign_cli_end_to_end(capsys) -> None:
    assert main(["bench", "stack", "--config", QUAD, "--runs", "1", "--seconds", "0.5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {c["name"] for c in out["checks"]} >= {"attitude tick (median)", "telemetry per simulated second (CPU)"}
    assert main(["bench", "stack", "--config", QUAD, "--runs", "1", "--seconds", "0.5"]) == 0
    assert "pure Python" in capsys.readouterr().out
    assert main(["bench", "campaign", "--config", os.path.relpath(QUAD)]) == 0  # a relative base config
    assert "records identical across executors" in capsys.readouterr().out
