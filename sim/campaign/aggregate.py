"""Aggregation of a campaign's records: per cell of the sweep, each metric's mean with a 95 % confidence interval,
the failure rates, and the worst seeds with the command that reproduces each one.

Numbers: the mean of the seeds that have the metric (a settling that never came is missing, and counted in
``n``), the interval mean ± t(0.975, n-1) s / sqrt(n) (Student's t: seeds are few). Booleans: the rate with a
Wilson 95 % interval (sound at 0 % and 100 %, where the normal one collapses). A run whose flight raised counts
as a failed mission and in ``errors``.
"""

from __future__ import annotations

import math
import shlex
from typing import Any

from sim.campaign.spec import Campaign

#: Student's t at 0.975 for 1..30 degrees of freedom.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045,
         2.042)
RATES = ("mission_failed", "crashed", "failsafe_fired")
Z95 = 1.959964


def t975(df: int) -> float:
    """Student's t quantile 0.975 (beyond 30 degrees of freedom, the Cornish-Fisher term on z: error < 0.001)."""
    if df < 1:
        return math.nan
    return _T975[df - 1] if df <= len(_T975) else Z95 + (Z95**3 + Z95) / (4 * df)


def mean_ci(values: list[float]) -> dict[str, Any]:
    """{n, mean, lo, hi, sd} of the values (lo = hi = mean for one value: no interval from one seed)."""
    n = len(values)
    if not n:
        return {"n": 0, "mean": None, "lo": None, "hi": None, "sd": None}
    mean = math.fsum(values) / n
    if n == 1:
        return {"n": 1, "mean": mean, "lo": mean, "hi": mean, "sd": 0.0}
    sd = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))
    half = t975(n - 1) * sd / math.sqrt(n)
    return {"n": n, "mean": mean, "lo": mean - half, "hi": mean + half, "sd": sd}


def wilson(k: int, n: int) -> dict[str, Any]:
    """{n, k, rate, lo, hi}: the rate k/n with its Wilson 95 % interval."""
    if not n:
        return {"n": 0, "k": 0, "rate": None, "lo": None, "hi": None}
    p = k / n
    d = 1 + Z95**2 / n
    c = (p + Z95**2 / (2 * n)) / d
    h = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / d
    # At 0 % and 100 % the bound is exactly 0 or 1 (c - h and c + h are, but for rounding).
    lo = 0.0 if k == 0 else max(0.0, c - h)
    hi = 1.0 if k == n else min(1.0, c + h)
    return {"n": n, "k": k, "rate": p, "lo": lo, "hi": hi}


def replay_command(campaign: Campaign, run_id: str) -> str:
    """The command that flies exactly this one run again (and prints its summary)."""
    return f"flightstack campaign {shlex.quote(campaign.path)} --replay {run_id}"


def aggregate(campaign: Campaign, records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One entry per cell, in the records' cell order: {cell_id, params, runs, errors, metrics: {name: mean_ci},
    rates: {name: wilson}, worst: [{seed, run_id, value, command}]}."""
    by_cell: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by_cell.setdefault(r["cell_id"], []).append(r)
    out = []
    for cell_id, recs in by_cell.items():
        recs.sort(key=lambda r: r["seed"])
        names = list(dict.fromkeys(k for r in recs for k in r["metrics"]))
        numbers = {}
        for name in names:
            vals = [r["metrics"].get(name) for r in recs]
            if any(isinstance(v, bool) for v in vals) or not all(v is None or isinstance(v, (int, float))
                                                                  for v in vals):
                continue
            numbers[name] = mean_ci([float(v) for v in vals if v is not None])
        rates = {}
        for name in RATES:
            # A flight that raised has no metrics: its mission failed; crash/failsafe unknown (not counted).
            ks = [r["metrics"].get(name, True if name == "mission_failed" else None) for r in recs]
            known = [bool(k) for k in ks if k is not None]
            rates[name] = wilson(sum(known), len(known))
        out.append({"cell_id": cell_id, "params": recs[0]["params"], "runs": len(recs),
                    "errors": sum(1 for r in recs if r.get("error")), "metrics": numbers, "rates": rates,
                    "worst": _worst(campaign, recs)})
    return out


def _worst(campaign: Campaign, recs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The worst_n runs of the cell: errors and crashes first, then the largest worst_by."""
    def badness(r: dict[str, Any]) -> tuple[int, float]:
        m = r["metrics"]
        v = m.get(campaign.worst_by)
        return (2 if r.get("error") else 1 if m.get("crashed") else 0,
                float(v) if isinstance(v, (int, float)) else -math.inf)

    ranked = sorted(recs, key=lambda r: (badness(r), -r["seed"]), reverse=True)[: campaign.worst_n]
    return [{"seed": r["seed"], "run_id": r["run_id"], "value": r["metrics"].get(campaign.worst_by),
             "error": r.get("error"), "crashed": r["metrics"].get("crashed"),
             "command": replay_command(campaign, r["run_id"])} for r in ranked]


def _fmt(x: Any) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def short_names(keys: Any) -> dict[str, str]:
    """Each dotted key's shortest dotted suffix that no other key ends with: `com_roll_z` for sim.plant.com_roll_z,
    but `attitude.controller` and `position.controller` when both loops' controller keys are swept (a list index
    keeps its list: `position_m.0`)."""
    keys = list(dict.fromkeys(keys))
    out = {}
    for k in keys:
        parts = k.split(".")
        for n in range(1, len(parts) + 1):
            tail = ".".join(parts[-n:])
            if parts[-n].isdigit():  # a list index alone says nothing: name its list too
                continue
            if not any(o != k and (o == tail or o.endswith("." + tail)) for o in keys):
                break
        out[k] = tail
    return out


def format_table(campaign: Campaign, cells: list[dict[str, Any]], metric_names: tuple[str, ...] = ()) -> str:
    """The per-cell table as text: the swept values, runs, failure rates, and each metric's mean [95 % CI]."""
    keys = list(campaign.swept_keys)
    metric_names = metric_names or (campaign.worst_by,)
    names = short_names(keys)
    head = [names[k] for k in keys] + ["runs", "failed", "crash", "failsafe"] + list(metric_names)
    rows = []
    for c in cells:
        row = [_fmt(c["params"].get(k)) for k in keys] + [str(c["runs"])]
        for name in RATES:
            w = c["rates"][name]
            row.append("-" if w["rate"] is None else f"{100 * w['rate']:.0f}%")
        for name in metric_names:
            m = c["metrics"].get(name)
            row.append("-" if not m or m["mean"] is None else f"{m['mean']:.4g} [{m['lo']:.4g}, {m['hi']:.4g}]")
        rows.append(row)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)


def format_worst(cells: list[dict[str, Any]], worst_by: str) -> str:
    """The worst seeds of every cell, each with its reproducing command."""
    lines = [f"worst seeds by {worst_by} (errors and crashes first):"]
    names = short_names(k for c in cells for k in c["params"])
    for c in cells:
        label = ", ".join(f"{names[k]}={_fmt(v)}" for k, v in c["params"].items()) or "(one cell)"
        for w in c["worst"]:
            what = (f"error: {w['error']}" if w["error"] else
                    ("crashed, " if w["crashed"] else "") + f"{worst_by} {_fmt(w['value'])}")
            lines.append(f"  {label}: seed {w['seed']} ({what})\n    {w['command']}")
    return "\n".join(lines)
