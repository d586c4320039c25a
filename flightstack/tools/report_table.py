"""The human side of `flightstack bench`: each figure a benchmark measured beside its target, with pass/miss.

`checks(what, result)` turns a benchmark's result (the dict `flightstack.tools.bench.run` returns; its measuring
code is bench's own) into `Check` rows; `format_table` prints them; `bench --json` prints the result with the
checks under "checks". A figure without a target is shown with "-" in the target and verdict columns.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

#: README "Measured figures": the plant alone must run at least this many times faster than real time
PLANT_REALTIME_TARGET = 200.0


@dataclass(frozen=True)
class Check:
    """One measured figure: name, value, unit, target and whether the value must stay at or below it ("<=") or
    reach it (">="); passed is None without a target."""

    name: str
    value: float
    unit: str
    target: float | None = None
    sense: str = "<="
    passed: bool | None = None

    @staticmethod
    def of(name: str, value: float, unit: str, target: float | None = None, sense: str = "<=") -> Check:
        passed = None if target is None else (value <= target if sense == "<=" else value >= target)
        return Check(name, float(value), unit, target, sense, passed)


def checks(what: str, r: Mapping[str, Any]) -> list[Check]:
    """The rows of one benchmark's result (what: stack, control, plant or jitter)."""
    if what == "control":
        t = r.get("target_us")
        return [Check.of("attitude update", r["attitude_update_us"], "µs", t),
                Check.of("position update", r["position_update_us"], "µs", t),
                Check.of("allocation + thrust curve", r["allocation_thrust_curve_us"], "µs", t)]
    if what == "plant":
        return [Check.of("plant RK4 step (median)", r["plant_step_us_median"], "µs"),
                Check.of("plant-only real-time factor", r["plant_realtime_factor"], "x", PLANT_REALTIME_TARGET,
                         ">=")]
    if what == "jitter":
        return [Check.of("bare loop lateness p99", r["bare"]["lateness_us"]["p99_us"], "µs"),
                Check.of("stack loop lateness p99", r["stack"]["lateness_us"]["p99_us"], "µs"),
                Check.of("stack compute p99", r["stack"]["compute_us"]["p99_us"], "µs"),
                Check.of("lateness p99 ratio stack / bare", r["ratio_p99"], "x", r.get("target_ratio_p99"))]
    targets = r.get("targets", {})
    return [Check.of("attitude tick (median)", r["attitude_tick_us"]["median"], "µs", targets.get("attitude_tick_us")),
            Check.of("attitude tick p99", r["attitude_tick_us"]["p99"], "µs"),
            Check.of("position tick (median)", r["position_tick_us"]["median"], "µs", targets.get("position_tick_us")),
            Check.of("position tick p99", r["position_tick_us"]["p99"], "µs"),
            Check.of("SITL real-time factor (lockstep demo)", r["sitl_realtime_factor"], "x",
                     targets.get("sitl_realtime_factor"), ">=")]


def format_table(rows: Sequence[Check], notes: Sequence[str] = ()) -> str:
    """A plain-text table: figure, measured, target, pass/miss; then a verdict line and the notes."""
    body = [("figure", "measured", "target", "pass/miss")]
    for c in rows:
        value = f"{c.value:.3g} {c.unit}" if abs(c.value) < 1000 else f"{c.value:.0f} {c.unit}"
        target = "-" if c.target is None else f"{c.sense} {c.target:g} {c.unit}"
        verdict = "-" if c.passed is None else ("pass" if c.passed else "MISS")
        body.append((c.name, value, target, verdict))
    w = [max(len(r[i]) for r in body) for i in range(4)]
    lines = [f"{r[0]:<{w[0]}}  {r[1]:>{w[1]}}  {r[2]:>{w[2]}}  {r[3]}" for r in body]
    lines.insert(1, "-" * (sum(w) + 6))
    missed = [c.name for c in rows if c.passed is False]
    lines.append("")
    lines.append(f"missed: {', '.join(missed)}" if missed else "every target met")
    lines += [f"note: {n}" for n in notes]
    return "\n".join(lines)


def as_json(what: str, r: Mapping[str, Any]) -> dict[str, Any]:
    """The result with its checks (a list of {name, value, unit, target, sense, passed}) and `all_passed`."""
    rows = checks(what, r)
    return dict(r, checks=[asdict(c) for c in rows], all_passed=all(c.passed is not False for c in rows))
