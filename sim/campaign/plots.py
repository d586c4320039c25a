"""A plot per swept axis: a metric's cell mean against the axis value, with its 95 % interval as error bars, one
line per combination of the other axes' values (matplotlib: the plot extra). A categorical axis (a controller
kind) is plotted at evenly spaced positions labelled with its values."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sim.campaign.aggregate import short_names
from sim.campaign.spec import Campaign


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_axes(c: Campaign, cells: list[dict[str, Any]], directory: str | Path,
              metric: str | None = None) -> list[Path]:
    """One PNG per swept axis in `directory` (axis-KEY.png); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = metric or c.worst_by
    out = []
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    names = short_names(c.swept_keys)
    for key in c.swept_keys:
        values = list(dict.fromkeys(cell["params"].get(key) for cell in cells))
        numeric = _numeric(values)
        pos = {v: (v if numeric else i) for i, v in enumerate(values)}
        series: dict[tuple, list[tuple[Any, dict[str, Any]]]] = {}
        for cell in cells:
            others = tuple((names[k], cell["params"].get(k)) for k in c.swept_keys if k != key)
            m = cell["metrics"].get(metric)
            if m and m["mean"] is not None:
                series.setdefault(others, []).append((cell["params"].get(key), m))
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for others, pts in series.items():
            pts.sort(key=lambda p: pos[p[0]])
            xs = [pos[v] for v, _ in pts]
            ys = [m["mean"] for _, m in pts]
            err = [[m["mean"] - m["lo"] for _, m in pts], [m["hi"] - m["mean"] for _, m in pts]]
            label = ", ".join(f"{k}={v}" for k, v in others) or metric
            ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=label)
        if not numeric:
            ax.set_xticks(range(len(values)), [str(v) for v in values])
        ax.set_xlabel(key)
        ax.set_ylabel(f"{metric} (cell mean, 95 % CI)")
        ax.set_title(f"{c.name}: {metric} vs {key.split('.')[-1]}")
        ax.grid(True, alpha=0.3)
        if len(series) > 1:
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = d / f"axis-{key}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    return out
