"""The summary of a SITL flight as `flightstack sitl` prints it (`format_summary`) and the command's exit codes
(`exit_code`, EXIT_*): pure functions of the summary dict `Sitl.summary()` returns."""

from __future__ import annotations

from typing import Any

_LIST_MAX = 20  # lines per list (failsafes, faults, touchdowns) in the printed summary; the JSON has them all


def _tail(items: list, label: str, lines: list[str]) -> list:
    if len(items) > _LIST_MAX:
        lines.append(f"  ... {len(items) - _LIST_MAX} earlier {label} not shown (--json has them)")
        return items[-_LIST_MAX:]
    return items


def _verdict(s: dict[str, Any]) -> str:
    """The first words of the summary: how the flight ended, checked in this order."""
    if s.get("error"):
        verdict = f"FAILED (error in {s.get('error_in', 'the flight code')})"
    elif s.get("stopped_by_signal"):
        verdict = "STOPPED (signal)"
    elif s["ok"] and s.get("pilot_landed"):
        verdict = "LANDED BY GROUND STATION"
    elif s["ok"]:
        verdict = "OK"
    elif s.get("failsafe_landed"):
        verdict = "LANDED BY FAILSAFE"
    elif s.get("stopped_at_duration") and not s["crashed"]:
        verdict = "STOPPED (--duration)"
    else:
        verdict = "FAILED"
    if s["crashed"] and not verdict.startswith("FAILED"):
        verdict += ", CRASHED"
    return verdict


def format_summary(s: dict[str, Any]) -> str:
    """The summary as the text `flightstack sitl` prints: a verdict line, then one line per fact."""
    verdict = _verdict(s)
    lines = [f"mission {s['mission']} (seed {s['seed']}): {verdict} after {s['sim_time_s']:.2f} s simulated"]
    stop = s.get("stop") or {}
    if stop:
        lines.append(f"  run ended at {stop['t_s']:.2f} s ({stop['reason']})"
                     + (f"; the world ran on {s['run_on_s']:.2f} s until the vehicle was at rest"
                        if s.get("run_on_s") else ""))
    if s.get("error"):
        lines.append(f"  ERROR: {s['error']}")
    if s["crashed"]:
        lines.append(f"  CRASHED: {s['crash_reason']}")
    if "landing_at_end_t_s" in s:
        lines.append(f"  still flying when the time was up ({s['landing_at_end_t_s']:.2f} s): landed first")
    if s.get("timed_out"):
        lines.append("  mission did not finish before the time-out")
    for d in s.get("disarmed_in_air", []):
        line = f"  disarmed in the air at {d['t_s']:.2f} s ({d['how']}), {d['height_m']:.2f} m up"
        if "impact_speed_mps" in d:
            line += (f": fell, impact {d['impact_speed_mps']:.2f} m/s, tilt {d['impact_tilt_deg']:.1f} deg"
                     + (" (crash)" if d["crash"] else ""))
        lines.append(line)
    for name, e in s["tracking_error"].items():
        lines.append(f"  tracking error during {name:<6}: mean {e['mean_m']:.3f} m, max {e['max_m']:.3f} m")
    if "estimator_rms_deg" in s:
        e = s["estimator_rms_deg"]
        lines.append(f"  estimator RMS error: roll {e['roll']:.3f} deg, pitch {e['pitch']:.3f} deg")
    for f in _tail(s.get("failsafes", []), "failsafes", lines):
        why = f.get("why", "")
        detail = why[why.find("(") + 1:-1] if why.endswith(")") and "(" in why else ""
        lines.append(f"  failsafe at {f['t_s']:.2f} s: {f['failsafe'].lower()} -> {f['action'].lower()}"
                     + (f" ({detail[:160]}{'…' if len(detail) > 160 else ''})" if detail else ""))
    for f in _tail(s.get("faults", []), "fault events", lines):
        lines.append(f"  fault at {f['t_s']:.2f} s: {f['event']}")
    for spec in s.get("faults_never_fired", []):
        lines.append(f"  fault {spec}: never fired (scheduled after the end of the run)")
    for td in _tail(s["touchdowns"], "touchdowns", lines):
        lines.append(f"  touchdown at {td['t_s']:.2f} s: {td['speed_mps']:.2f} m/s, tilt {td['tilt_deg']:.1f} deg")
    for name, st in s["loops"].items():
        lat, comp = st["lateness"], st["compute"]
        if isinstance(lat, dict):
            timing = (f"overruns {st['overruns']}, lateness p99 {lat['p99_us']:.0f} µs / max "
                      f"{lat['max_us'] / 1000:.1f} ms (wall clock)")
        else:
            timing = f"overruns {st['overruns']} (simulated stalls only), lateness {lat}"
        lines.append(f"  {name} loop: {st['ticks']} ticks, {timing}, compute p50 {comp['p50_us']:.0f} µs / p99 "
                     f"{comp['p99_us']:.0f} µs")
    m = s["mocap"]
    lines.append(f"  mocap: {m.get('accepted', 0)} poses accepted, {m.get('datagrams_read', 0)} datagrams read"
                 + (f", {m['time_base_resyncs']} time-base re-synchronisations" if m.get("time_base_resyncs")
                    else ""))
    ml = s.get("mocap_latency")
    if ml is not None:
        emitted = f"the emulated mocap's {ml['emitted_ms']:.1f} ms"
        if ml.get("configured_emitted_ms", ml["emitted_ms"]) != ml["emitted_ms"]:
            emitted += f" at the end, {ml['configured_emitted_ms']:.1f} ms configured"
        lines.append("  mocap latency measured against the gyro: "
                     + ("not yet (no motion)" if ml["ms"] is None else f"{ml['ms']:.1f} ms")
                     + f" ({emitted}); the fusion flew on {ml['used_ms']:.1f} ms, "
                     + ("the measurement" if ml["used"] == "measured" else "estimator.mocap_latency_s")
                     + ("" if ml.get("flight_ms") is None
                        else f"; the in-flight check's last: {ml['flight_ms']:.1f} ms ({ml['flight_by']})"))
    lines.append(f"  landed: {s['landed']}, armed at end: {s['armed_at_end']}; motor outputs at exit "
                 f"{s['outputs_at_exit_us']} µs")
    return "\n".join(lines)

#: `flightstack sitl` exit codes (README, "Commands").
EXIT_OK = 0  # the mission flown and landed (or taken over and landed by a ground station); or stopped by a
# signal or --duration without a crash
EXIT_FAILED = 1  # crashed, the mission did not complete (time-out, arming abandoned), or the flight code raised
EXIT_USAGE = 2  # a bad configuration, mission file or --fault spec (nothing flew)
EXIT_FAILSAFE = 3  # a failsafe ended the flight and the vehicle landed under control


def exit_code(summary: dict[str, Any]) -> int:
    """The exit code of a flight from its summary (EXIT_* above, checked in this order)."""
    if summary["crashed"] or summary.get("error"):
        return EXIT_FAILED
    if summary["stopped_by_signal"]:
        return EXIT_OK
    if summary["failsafe_landed"]:
        return EXIT_FAILSAFE
    if summary.get("stopped_at_duration"):
        return EXIT_OK
    return EXIT_OK if summary["ok"] else EXIT_FAILED
