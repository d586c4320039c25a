"""`flightstack bench jitter`: structure and internal consistency of the report, never speed."""

from __future__ import annotations

import dataclasses
import errno
import gc
import os
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.runtime.realtime import percentiles_us
from flightstack.tools.jitter import bench_jitter
from flightstack.runtime.realtime import RealtimeOps

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_config([str(QUAD)])


def _check_loop(loop: dict, expected_deadlines: int, windows: int = 1) -> None:
    lat = loop["lateness_us"]
    assert 0.0 <= lat["p50_us"] <= lat["p99_us"] <= lat["p999_us"] <= lat["max_us"]
    assert lat["n"] == loop["ticks"] >= 1
    # every deadline of the window was either served or skipped (absolute deadlines: no drift, none lost)
    assert loop["ticks"] + loop["skipped_deadlines"] == loop["deadlines"]
    assert abs(loop["deadlines"] - expected_deadlines) <= windows  # one deadline either way per window


def test_percentiles_are_exact_nearest_rank():
    # GIVEN 1..1000 µs WHEN summarised THEN nearest rank: p50 = 500, p99 = 990, p99.9 = 999, max = 1000
    s = percentiles_us([i * 1000 for i in range(1000, 0, -1)])
    assert (s["p50_us"], s["p99_us"], s["p999_us"], s["max_us"], s["mean_us"]) == (500.0, 990.0, 999.0, 1000.0,
                                                                                     500.5)
    assert percentiles_us([])["n"] == 0


def test_bench_jitter_report_is_consistent_and_restores_the_process(cfg):
    policy_before = os.sched_getscheduler(0)
    gc_before = gc.isenabled()
    seconds = 0.5
    r = bench_jitter(cfg, seconds=seconds)
    # 200 Hz for seconds/2 each: 50 deadlines per loop, about seconds * 200 in total
    per_loop = round(seconds / 2 * cfg.loops.attitude_hz)
    # the loops alternate (bare, stack, bare, stack): both see the same machine, not one half each
    assert r["windows_per_loop"] >= 2
    _check_loop(r["bare"], per_loop, r["windows_per_loop"])
    _check_loop(r["stack"], per_loop, r["windows_per_loop"])
    comp = r["stack"]["compute_us"]
    assert 0.0 < comp["p50_us"] <= comp["p99_us"] <= comp["max_us"]  # the tick does real work
    assert comp["n"] == r["stack"]["ticks"]
    b99, s99 = r["bare"]["lateness_us"]["p99_us"], r["stack"]["lateness_us"]["p99_us"]
    assert r["ratio_p99"] == pytest.approx(max(s99, 1.0) / max(b99, 1.0), rel=1e-2)
    assert r["meets_target"] == (r["ratio_p99"] <= r["target_ratio_p99"] == 1.2)
    # the policy the loops ran with is reported, with the reason when FIFO was refused
    assert r["policy"] in ("SCHED_FIFO", "SCHED_OTHER")
    assert (r["policy"] == "SCHED_FIFO") == (not any("SCHED_FIFO" in w for w in r["realtime_warnings"]))
    # THEN the test process is left as it was: not SCHED_FIFO, GC on, nothing frozen
    assert os.sched_getscheduler(0) == policy_before and gc.isenabled() == gc_before
    assert gc.get_freeze_count() == 0 and r["restore_failures"] == []


def test_bench_jitter_reports_the_fallback_when_fifo_is_refused(cfg):
    def refuse(pid, policy, param):
        raise OSError(errno.EPERM, os.strerror(errno.EPERM))

    ops = dataclasses.replace(RealtimeOps(), sched_setscheduler=refuse)
    r = bench_jitter(cfg, seconds=0.2, lock_memory=False, freeze_gc=False, ops=ops)
    assert r["policy"] != "SCHED_FIFO" and r["fifo_requested"] == 80
    assert any("EPERM" in w and "LimitRTPRIO=" in w for w in r["realtime_warnings"])
    assert "refused" in r["realtime"]
    _check_loop(r["stack"], round(0.1 * cfg.loops.attitude_hz), r["windows_per_loop"])


def test_bench_jitter_interleaves_the_two_loops(cfg, monkeypatch):
    # the order of the windows is bare, stack, bare, stack, ...: recorded from the calls themselves
    import flightstack.tools.jitter as jitter

    calls = []
    real_bare, real_stack = jitter.bare_loop, jitter.stack_loop
    monkeypatch.setattr(jitter, "bare_loop", lambda *a, **k: calls.append("bare") or real_bare(*a, **k))
    monkeypatch.setattr(jitter, "stack_loop", lambda *a, **k: calls.append("stack") or real_stack(*a, **k))
    r = bench_jitter(cfg, seconds=0.4, lock_memory=False, freeze_gc=False, sched_fifo_priority=None)
    assert calls == ["bare", "stack"] * r["windows_per_loop"] and len(calls) >= 4
    assert r["bare"]["lateness_us"]["n"] == r["bare"]["ticks"]  # the windows' samples merged
