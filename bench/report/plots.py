"""The run's plots as matplotlib figures: the viewer's views (one unit per axis) drawn static,
with the plan's scheduled events marked, and the timing histograms."""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.rrd.layout import VIEWS
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL_COLUMNS
from protocols.telemetry import PLANT_COLUMNS


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def joined(plant: np.ndarray, ctrl: np.ndarray) -> dict[str, np.ndarray]:
    """Per series name (entity/column), on the samples both sides recorded."""
    common, ip, ic = np.intersect1d(plant[:, 0], ctrl[:, 0], return_indices=True)
    out = {"k": common}
    out.update({f"plant/{c}": plant[ip, i] for i, c in enumerate(PLANT_COLUMNS)})
    out.update({f"controller/{c}": ctrl[ic, i] for i, c in enumerate(CTRL_COLUMNS)})
    out["error/true_minus_ref"] = out["plant/x"] - out["controller/x_ref"]
    out["error/lvdt_minus_ref"] = out["controller/y_lvdt"] - out["controller/x_ref"]
    return out


MAX_POINTS = 3000  # per line: a min/max envelope keeps every spike a full-rate line would show


def envelope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(y)
    if n <= MAX_POINTS:
        return t, y
    bins = MAX_POINTS // 2
    m = n // bins * bins
    yb = y[:m].reshape(bins, -1)
    tb = t[:m].reshape(bins, -1)[:, 0]
    return np.repeat(tb, 2), np.column_stack([yb.min(axis=1), yb.max(axis=1)]).ravel()


def series_figures(plant: np.ndarray, ctrl: np.ndarray, period: float, events: list[tuple[float, str]]) -> list[Any]:
    """One figure per group of the Rerun layout, one axis per view; events as vertical lines (s)."""
    from bench.rrd.layout import SERIES

    plt = _plt()
    data = joined(plant, ctrl)
    t = data["k"] * period
    figs = []
    for title, group in VIEWS:
        fig, axes = plt.subplots(len(group), 1, figsize=(11, 2.1 * len(group)), sharex=True, squeeze=False)
        for ax, view in zip(axes[:, 0], group):
            for entity, cols in view.shows:
                for c in cols:
                    ax.plot(*envelope(t, data[f"{entity}/{c}"]), lw=0.8, label=SERIES[entity][c])
            for at, _ in events:
                ax.axvline(at, color="k", ls=":", lw=0.8)
            ax.set_title(view.name, fontsize=9, loc="left")
            ax.legend(fontsize=7, loc="upper right")
            ax.grid(alpha=0.3)
        axes[-1, 0].set_xlabel("t [s]")
        fig.suptitle(title)
        fig.subplots_adjust(left=0.08, right=0.98, top=1 - 0.35 / len(group), bottom=0.25 / len(group) + 0.02, hspace=0.45)
        figs.append((title, fig))
    return figs


def timing_histograms(plant: np.ndarray, ctrl: np.ndarray) -> Any:
    plt = _plt()
    cols = [("plant", plant, PLANT_COLUMNS, c) for c in ("lateness_us", "compute_us", "latency_us")]
    cols += [("controller", ctrl, CTRL_COLUMNS, c) for c in ("lateness_us", "compute_us")]
    fig, axes = plt.subplots(1, len(cols), figsize=(14, 2.8))
    for ax, (who, rows, names, c) in zip(axes, cols):
        v = rows[:, names.index(c)] if rows.size else np.zeros(0)
        v = v[np.isfinite(v)]
        if v.size:
            counts, edges = np.histogram(v, bins=60)
            ax.stairs(np.maximum(counts, 0.5), edges, fill=True)  # one artist, not 60 patches
            ax.set_yscale("log")
            p99 = float(np.percentile(v, 99))
            ax.axvline(p99, color="r", lw=0.8)
            ax.text(0.97, 0.9, f"p99 {p99:.0f} us", transform=ax.transAxes, ha="right", fontsize=7, color="r")
        ax.set_title(f"{who} {c}", fontsize=9)
    fig.subplots_adjust(left=0.04, right=0.99, bottom=0.12, top=0.88, wspace=0.3)
    return fig


def histogram(values: np.ndarray, title: str, limit: float | None = None) -> Any:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 2.8))
    counts, edges = np.histogram(values[np.isfinite(values)], bins=40)
    ax.stairs(counts, edges, fill=True)
    if limit is not None:
        ax.axvline(limit, color="r", lw=1, label="limit")
        ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.12, top=0.88)
    return fig


def scatter(x: np.ndarray, y: np.ndarray, xlabel: str, ylabel: str) -> Any:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4, 2.8))
    ax.plot(x, y, ".", ms=3)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.2, right=0.97, bottom=0.18, top=0.95)
    return fig
