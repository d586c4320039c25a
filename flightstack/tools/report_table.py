"""The human side of `flightstack bench`: each figure a benchmark measured beside its target, with pass/miss.

`checks(what, result)` turns a benchmark's result (the dict `flightstack.tools.bench.run` returns; its measuring
code is bench's own) into `Check` rows; `format_table` prints them; `bench --json` prints the result with the
checks under "checks". A figure without a target is shown with "-" in the target and verdict columns.

The `stack` and `plant` results are nested per SITL build ("compiled": the fast world, "python": the pure-Python
fallback, measured side by side in one run): their rows carry the fast build's figure as `value` (the verdict is
the fast build's: the targets are the compiled world's) and the pure build's as `pure` (with its own
`pure_passed`), and the table prints the two side by side.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

#: README "Measured figures": the plant alone must run at least this many times faster than real time
PLANT_REALTIME_TARGET = 200.0
#: Builds of the SITL world in a nested result: the fast one first (the verdict's), then the pure-Python one.
BUILDS = ("compiled", "python")


def _passes(value: float, target: float | None, sense: str) -> bool | None:
    if target is None:
        return None
    return value <= target if sense == "<=" else value >= target


@dataclass(frozen=True)
class Check:
    """One measured figure: name, value, unit, target and whether the value must stay at or below it ("<=") or
    reach it (">="); passed is None without a target. pure: the same figure of the pure-Python SITL world when
    the benchmark measured both builds (None otherwise), pure_passed its verdict."""

    name: str
    value: float
    unit: str
    target: float | None = None
    sense: str = "<="
    passed: bool | None = None
    pure: float | None = None
    pure_passed: bool | None = None

    @staticmethod
    def of(name: str, value: float, unit: str, target: float | None = None, sense: str = "<=",
           pure: float | None = None) -> Check:
        pure_f = None if pure is None else float(pure)
        return Check(name, float(value), unit, target, sense, _passes(value, target, sense), pure_f,
                     None if pure_f is None else _passes(pure_f, target, sense))


def _per_build(r: Mapping[str, Any], rows: Sequence[tuple[str, str, str, float | None, str]]) -> list[Check]:
    """Rows (name, key, unit, target, sense) of a result nested per build: the fast build's value beside the
    pure build's."""
    fast, pure = r[BUILDS[0]], r[BUILDS[1]]
    return [Check.of(name, fast[key], unit, target, sense, pure[key]) for name, key, unit, target, sense in rows]


def _stack(r: Mapping[str, Any]) -> list[Check]:
    t = r.get("targets", {})
    return _per_build(r, [
        ("SITL real-time factor, demo, no endpoint", "sitl_realtime_factor", "x", t.get("sitl_realtime_factor"),
         ">="),
        ("SITL real-time factor, demo, endpoint + log", "sitl_realtime_factor_mavlink_log", "x",
         t.get("sitl_realtime_factor_mavlink_log"), ">="),
        ("SITL CPU real-time factor, no endpoint", "sitl_cpu_realtime_factor", "x", None, ">="),
        ("SITL CPU real-time factor, endpoint + log", "sitl_cpu_realtime_factor_mavlink_log", "x", None, ">="),
        ("attitude tick (median)", "attitude_tick_us", "µs", t.get("attitude_tick_us"), "<="),
        ("position tick (median)", "position_tick_us", "µs", t.get("position_tick_us"), "<="),
        ("SITL real-time factor, ticks at target (estimate)", "sitl_realtime_factor_ticks_at_target", "x", None,
         ">="),
        ("flight ticks' share of the bare wall time", "ticks_share_of_wall", "", None, "<="),
        ("telemetry per simulated second (CPU)", "telemetry_ms_per_sim_s", "ms", t.get("telemetry_ms_per_sim_s"),
         "<="),
        ("telemetry per simulated second (wall)", "telemetry_wall_ms_per_sim_s", "ms", None, "<="),
        ("SITL link relays per simulated second", "link_relays_ms_per_sim_s", "ms", None, "<="),
        ("import of `flightstack run`'s modules", "import_ms", "ms", t.get("import_ms"), "<="),
    ])


def _plant(r: Mapping[str, Any]) -> list[Check]:
    return _per_build(r, [
        ("plant RK4 step (median)", "plant_step_us_median", "µs", r.get("target_step_us"), "<="),
        ("plant-only real-time factor", "plant_realtime_factor", "x", PLANT_REALTIME_TARGET, ">="),
    ])


def _campaign(r: Mapping[str, Any]) -> list[Check]:
    rows = []
    for name, e in r.items():
        if isinstance(e, Mapping) and "flights_per_min" in e:
            rows += [Check.of(f"{name}: flights per minute", e["flights_per_min"], "/min"),
                     Check.of(f"{name}: overhead per flight", e["overhead_per_flight_s"], "s"),
                     Check.of(f"{name}: one flight's wall time", e["flight_wall_s"], "s")]
    # the executors must fly the same records: 1 = identical, 0 = not
    rows.append(Check.of("records identical across executors", 1.0 if r["records_identical"] else 0.0, "", 1.0,
                         ">="))
    return rows


def checks(what: str, r: Mapping[str, Any]) -> list[Check]:
    """The rows of one benchmark's result (what: stack, control, plant, jitter, memory or campaign)."""
    if what == "control":
        t = r.get("target_us")
        return [Check.of("attitude update", r["attitude_update_us"], "µs", t),
                Check.of("position update", r["position_update_us"], "µs", t),
                Check.of("allocation + thrust curve", r["allocation_thrust_curve_us"], "µs", t)]
    if what == "plant":
        return _plant(r)
    if what == "jitter":
        return [Check.of("bare loop lateness p99", r["bare"]["lateness_us"]["p99_us"], "µs"),
                Check.of("stack loop lateness p99", r["stack"]["lateness_us"]["p99_us"], "µs"),
                Check.of("stack compute p99", r["stack"]["compute_us"]["p99_us"], "µs"),
                Check.of("lateness p99 ratio stack / bare", r["ratio_p99"], "x", r.get("target_ratio_p99"))]
    if what == "memory":
        return [Check.of("RSS after warm-up", r["rss_after_warmup_mb"], "MB"),
                Check.of(f"RSS growth over {r['over_sim_s']:g} s simulated", r["rss_growth_mb"], "MB"),
                Check.of("RSS growth per hour", r["growth_mb_per_hour"], "MB/h", r.get("target_mb_per_hour"))]
    if what == "campaign":
        return _campaign(r)
    if what == "stack":
        return _stack(r)
    raise ValueError(f"unknown benchmark {what!r}")


def notes(what: str, r: Mapping[str, Any]) -> list[str]:
    """The lines printed under the table: the method, the result's note, the load average, and a warning when
    the "compiled" column ran the pure-Python world (no compiled world is built here) or a flight failed."""
    out = [str(r[k]) for k in ("method", "note", "error") if r.get(k)]
    if "load_avg_1min" in r:
        out.append(f"load average (1 min) while measured: {r['load_avg_1min']}")
    fast = r.get(BUILDS[0])
    if isinstance(fast, Mapping) and "loaded_build" in fast and list(fast["loaded_build"]) != ["compiled"]:
        out.append(f"no compiled SITL world is built here: the {BUILDS[0]!r} column ran the "
                   f"{'/'.join(fast['loaded_build'])} world (install with `pip install -e .` and a C compiler)")
    for build, b in (r.get("breakdown") or {}).items():  # bench stack: where the bare demo's wall time goes
        parts = ", ".join(f"{name} {us / 1000:.2f}" for name, us in b["us_per_sim_s"].items())
        out.append(f"{build} world, ms per simulated second (one instrumented run, factor "
                   f"{b['instrumented_realtime_factor']:g}x): {parts}")
    for build in BUILDS:
        if isinstance(r.get(build), Mapping) and r[build].get("mission_ok") is False:
            out.append(f"the {build} build's demo did not complete its mission in the simulated time flown")
    return out


def _value(v: float, unit: str) -> str:
    return f"{v:.3g} {unit}".rstrip() if abs(v) < 1000 else f"{v:.0f} {unit}".rstrip()


def format_table(rows: Sequence[Check], notes: Sequence[str] = ()) -> str:
    """A plain-text table: figure, measured (the fast build's, then the pure-Python build's when a row has
    one), target, pass/miss (the fast build's); then a verdict line and the notes."""
    both = any(c.pure is not None for c in rows)
    head = ("figure", "compiled", "pure Python", "target", "pass/miss") if both else (
        "figure", "measured", "target", "pass/miss")
    body = [head]
    for c in rows:
        target = "-" if c.target is None else f"{c.sense} {c.target:g} {c.unit}".rstrip()
        verdict = "-" if c.passed is None else ("pass" if c.passed else "MISS")
        pure = [] if not both else ["-" if c.pure is None else _value(c.pure, c.unit)]
        body.append((c.name, _value(c.value, c.unit), *pure, target, verdict))
    n = len(head)
    w = [max(len(r[i]) for r in body) for i in range(n)]
    lines = ["  ".join([f"{r[0]:<{w[0]}}", *(f"{r[i]:>{w[i]}}" for i in range(1, n - 1)), r[n - 1]]).rstrip()
             for r in body]
    lines.insert(1, "-" * (sum(w) + 2 * (n - 1)))
    missed = [c.name for c in rows if c.passed is False]
    lines.append("")
    lines.append(f"missed: {', '.join(missed)}" if missed else "every target met")
    lines += [f"note: {n_}" for n_ in notes]
    return "\n".join(lines)


def as_json(what: str, r: Mapping[str, Any]) -> dict[str, Any]:
    """The result with its checks (a list of {name, value, unit, target, sense, passed, pure, pure_passed}) and
    `all_passed` (the fast build's verdicts)."""
    rows = checks(what, r)
    return dict(r, checks=[asdict(c) for c in rows], all_passed=all(c.passed is not False for c in rows))
