"""Campaign plots: the distribution of each criterion's metric, and that metric against each varied parameter."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from bench.campaign.sampling import columns
from bench.campaign.spec import Campaign


def _finite(values: list[Any]) -> list[float]:
    return [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]


def write(c: Campaign, rows: list[dict[str, Any]], folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = list(dict.fromkeys(cr.metric for case in c.cases for cr in case.criteria))
    params = [p for p in columns(c) if p != "reference.kind"]
    cases = [case.name for case in c.cases]
    paths = []
    for m in metrics:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        every = _finite([r.get(m) for r in rows])
        log = bool(every) and min(every) > 0 and max(every) > 100 * min(every)  # cases decades apart
        for name in cases:
            vals = _finite([r.get(m) for r in rows if r["case"] == name])
            if vals:
                n_bins = min(60, max(5, len(vals) // 10))
                lo, hi = min(vals), max(vals)
                bins = [lo * (hi / lo) ** (i / n_bins) for i in range(n_bins + 1)] if log and hi > lo else n_bins
                ax.hist(vals, bins=bins, alpha=0.55, label=f"{name} (n={len(vals)})")
        if log:
            ax.set_xscale("log")
        limits = {x for case in c.cases for cr in case.criteria if cr.metric == m for x in (cr.min, cr.max) if x is not None}
        for lim in sorted(limits):
            ax.axvline(lim, color="k", ls="--", lw=0.8)
        ax.set_xlabel(m)
        ax.set_ylabel("runs")
        ax.set_title(f"{c.name}: distribution of {m} (dashed: criteria limits)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = folder / f"distribution-{m}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)
        if not params:
            continue
        ncol = min(3, len(params))
        nrow = math.ceil(len(params) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.3 * nrow), squeeze=False)
        for ax, p in zip(axes.flat, params):
            for name in cases:
                pts = [(r[p], r[m]) for r in rows if r["case"] == name and r.get(p) is not None
                       and isinstance(r.get(m), float) and math.isfinite(r[m])]
                if pts:
                    ax.scatter(*zip(*pts), s=4, alpha=0.5, label=name)
            if log:
                ax.set_yscale("log")
            ax.set_xlabel(p + (" (factor)" if any(v.relative for v in c.variables if v.name == p) else ""))
            ax.set_ylabel(m)
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(params):]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=7, markerscale=3)
        fig.suptitle(f"{c.name}: {m} against each varied parameter")
        fig.tight_layout()
        path = folder / f"{m}-vs-parameters.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)
    return paths
