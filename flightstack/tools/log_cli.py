"""`flightstack log`: the flight logs a vehicle or the SITL wrote (flightstack/io/flightlog.py).

- ``log list [DIR]``: the logs of a directory (default: the logs directory `flightstack run` writes), oldest
  first, with start, duration, size and whether a failsafe acted.
- ``log info LOG``: duration, arming times, failsafes, events, the configuration sources and controllers, the
  rows of each stream, the parameters flown (MAVLink names; ``--params`` lists them). ``--json`` for a script.
- ``log export LOG --ulog [--out FILE]``: PX4 ULog (pyulog, PlotJuggler, Flight Review; flightstack/io/ulog.py).
  ``log export LOG --csv [--out DIR]``: one CSV per stream (header row ``name [unit]``) and the events.

LOG is a log's base path, its ``.json`` header or one of its stream files. Offline only: nothing here runs on the
flight path. A log that cannot be read is one line and exit 2.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

from flightstack.tools.cli_common import EXIT_CONFIG


def _duration(log: dict[str, Any]) -> float:
    att = log["attitude"]
    return float(att["t"][-1] - att["t"][0]) if len(att) > 1 else 0.0


def _arming(att: Any, events: list[tuple[float, str]]) -> list[tuple[float, float | None]]:
    """[(armed at [s], disarmed at [s] or None)]: from the "armed" / "disarmed ..." events, else (a log without
    events) from the attitude stream's armed column."""
    import numpy as np

    if any(text == "armed" for _, text in events):
        spans: list[tuple[float, float | None]] = []
        for t, text in events:
            if text == "armed":
                spans.append((t, None))
            elif text.startswith("disarmed") and spans and spans[-1][1] is None:
                spans[-1] = (spans[-1][0], t)
        return spans
    if not len(att):
        return []
    armed = att["armed"] > 0.5
    edges = np.flatnonzero(np.diff(armed.astype(np.int8))) + 1
    out: list[tuple[float, float | None]] = []
    start = float(att["t"][0]) if armed[0] else None
    for i in edges:
        if armed[i]:
            start = float(att["t"][i])
        elif start is not None:
            out.append((start, float(att["t"][i])))
            start = None
    if start is not None:
        out.append((start, None))
    return out


def _parameters(config: Any) -> dict[str, float]:
    """The MAVLink parameter table's values of the logged configuration ({} if the log has none)."""
    if not isinstance(config, dict):
        return {}
    from flightstack.config.params_table import build_table, get_path

    out = {}
    for spec in build_table(config):
        value = spec.encode(get_path(config, spec.path))
        if math.isfinite(value):
            out[spec.name] = value
    return out


def log_summary(path: str | Path) -> dict[str, Any]:
    """What `log info` shows, as plain data (JSON-serialisable)."""
    from flightstack.io.flightlog import base_path, load_events, load_log, read_header

    base = base_path(path)
    header = read_header(base)
    log = load_log(base)
    events = load_events(base)
    meta = header.get("meta", {})
    att = log["attitude"]
    return {"log": str(base), "start_utc": meta.get("start_utc"), "mission": meta.get("mission"),
            "seed": meta.get("seed"), "duration_s": round(_duration(log), 3),
            "t_first_s": float(att["t"][0]) if len(att) else None,
            "rows": {s: len(a) for s, a in log.items()},
            "arming": [{"armed_s": round(a, 3), "disarmed_s": None if d is None else round(d, 3)}
                       for a, d in _arming(att, events)],
            "failsafes": [{"t_s": round(t, 3), "text": text} for t, text in events if text.startswith("FAILSAFE")],
            "events": [{"t_s": round(t, 3), "text": text} for t, text in events],
            "parameters": _parameters(meta.get("config")),
            "config_sources": meta.get("config_sources", []),
            "controllers": {"attitude": meta.get("attitude_controller"),
                            "position": meta.get("position_controller")},
            "loop_hz": {"attitude": meta.get("attitude_hz"), "position": meta.get("position_hz")}}


def cmd_log_list(args: argparse.Namespace) -> int:
    from flightstack.io.flightlog import LogError, load_events
    from flightstack.io.logdir import default_log_dir, list_logs

    d = Path(args.dir) if args.dir else default_log_dir()
    if not d.is_dir():
        print(f"error: {d}: no such logs directory", file=sys.stderr)
        return EXIT_CONFIG
    entries = list_logs(d)
    if not entries:
        print(f"no flight logs in {d}")
        return 0
    print(f"{'log':<44} {'size':>9}  failsafe")
    for e in entries:
        try:
            failsafe = any(text.startswith("FAILSAFE") for _, text in load_events(e.base))
        except LogError:
            failsafe = False
        print(f"{e.base.name:<44} {e.size_bytes / 1e6:7.1f} MB  {'yes' if failsafe else '-'}")
    print(f"{len(entries)} log(s), {sum(e.size_bytes for e in entries) / 1e6:.1f} MB in {d}")
    return 0


def cmd_log_info(args: argparse.Namespace) -> int:
    s = log_summary(args.log)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"log: {s['log']}")
    if s["start_utc"]:
        print(f"start: {s['start_utc']}")
    print(f"duration: {s['duration_s']:.2f} s ({s['rows']['attitude']} attitude, {s['rows']['position']} "
          f"position records)")
    what = [f"mission {s['mission']}"] if s["mission"] else []
    if s["seed"] is not None:
        what.append(f"seed {s['seed']} (SITL)")
    c = s["controllers"]
    what.append(f"controllers: attitude {c['attitude']}, position {c['position']}")
    print("; ".join(what))
    print(f"configuration: {' + '.join(s['config_sources']) or '(not recorded)'}")
    for a in s["arming"]:
        end = "still armed at the end" if a["disarmed_s"] is None else f"disarmed at {a['disarmed_s']:.2f} s"
        print(f"armed at {a['armed_s']:.2f} s, {end}")
    if not s["arming"]:
        print("never armed")
    print(f"failsafes: {len(s['failsafes'])}")
    for f in s["failsafes"]:
        print(f"  [{f['t_s']:8.3f}] {f['text']}")
    print(f"events: {len(s['events'])}")
    for e in s["events"]:
        print(f"  [{e['t_s']:8.3f}] {e['text']}")
    params = s["parameters"]
    if args.params:
        print(f"parameters ({len(params)}, MAVLink names):")
        for name, value in params.items():
            print(f"  {name:<16} {value:g}")
    else:
        print(f"parameters: {len(params)} (the configuration flown; --params lists them)")
    return 0


def cmd_log_export(args: argparse.Namespace) -> int:
    from flightstack.io.flightlog import base_path, load_events, load_log, read_header

    base = base_path(args.log)
    header = read_header(base)
    log = load_log(base)
    events = load_events(base)
    if args.ulog:
        from flightstack import __version__
        from flightstack.io.ulog import write_ulog

        out = Path(args.out) if args.out else base.with_name(base.name + ".ulg")
        if out.is_dir():
            out = out / (base.name + ".ulg")
        if not out.parent.is_dir():
            print(f"error: --out {out}: {out.parent} does not exist", file=sys.stderr)
            return EXIT_CONFIG
        counts = write_ulog(out, header, log, events, version=__version__)
        print(f"ulog: {out} ({counts['attitude']} attitude, {counts['position']} position records, "
              f"{counts['events']} events, {counts['parameters']} parameters)")
        return 0
    out_dir = Path(args.out) if args.out else base.parent
    if out_dir.exists() and not out_dir.is_dir():
        print(f"error: --out {out_dir}: expected a directory for --csv, found a file", file=sys.stderr)
        return EXIT_CONFIG
    out_dir.mkdir(parents=True, exist_ok=True)
    for stream, rec in log.items():
        s = header["streams"][stream]
        p = out_dir / f"{base.name}.{stream}.csv"
        with open(p, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow([f"{c} [{u}]" if u else c for c, u in zip(s["columns"], s["units"])])
            for row in rec.tolist():
                w.writerow(["" if isinstance(v, float) and math.isnan(v) else repr(v) for v in row])
        print(f"csv: {p} ({len(rec)} rows)")
    p = out_dir / f"{base.name}.events.csv"
    with open(p, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["t [s]", "event"])
        w.writerows([repr(t), text] for t, text in events)
    print(f"csv: {p} ({len(events)} events)")
    return 0


def register(sub: Any) -> None:
    """Add `log` (list, info, export) to the `flightstack` subparsers."""
    p = sub.add_parser("log", help="flight logs: list, info, export to ULog (pyulog, PlotJuggler, Flight Review) "
                                   "or CSV")
    lsub = p.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    g = lsub.add_parser("list", help="the logs of a directory (default: the flight logs directory)")
    g.add_argument("dir", nargs="?", metavar="DIR", default=None)
    g.set_defaults(func=cmd_log_list)
    g = lsub.add_parser("info", help="duration, arming, failsafes, events, configuration of one log")
    g.add_argument("log", metavar="LOG", help="the log's base path or its .json header")
    g.add_argument("--json", action="store_true", help="print JSON")
    g.add_argument("--params", action="store_true", help="list every parameter (MAVLink name and value)")
    g.set_defaults(func=cmd_log_info)
    g = lsub.add_parser("export", help="convert a log: --ulog (PX4 ULog) or --csv")
    g.add_argument("log", metavar="LOG", help="the log's base path or its .json header")
    fmt = g.add_mutually_exclusive_group(required=True)
    fmt.add_argument("--ulog", action="store_true", help="PX4 ULog (.ulg)")
    fmt.add_argument("--csv", action="store_true", help="one CSV per stream, and the events")
    g.add_argument("--out", metavar="PATH", default=None,
                   help="--ulog: the .ulg file (default LOG.ulg); --csv: the directory (default LOG's)")
    g.set_defaults(func=cmd_log_export)
