"""The run's plots as matplotlib figures: the viewer's views (one unit per axis) drawn static,
with the plan's scheduled events marked, and the timing histograms.

They are drawn at the end of every run by the supervisor, so they read the run's tables a chunk
at a time (bench/rundata/tables.py) and keep only what is drawn: O(MAX_POINTS) per line and
O(bins) per histogram, whatever the run's length."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.rundata.rrd.layout import VIEWS
from bench.rundata.tables import Tables
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL_COLUMNS
from protocols.telemetry import PLANT_COLUMNS


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def series(k: np.ndarray, plant: np.ndarray, ctrl: np.ndarray) -> dict[str, np.ndarray]:
    """Per series name (entity/column), of rows already joined on their samples `k`."""
    out = {"k": k}
    out.update({f"plant/{c}": plant[:, i] for i, c in enumerate(PLANT_COLUMNS)})
    out.update({f"controller/{c}": ctrl[:, i] for i, c in enumerate(CTRL_COLUMNS)})
    out["error/true_minus_ref"] = out["plant/x"] - out["controller/x_ref"]
    out["error/lvdt_minus_ref"] = out["controller/y_lvdt"] - out["controller/x_ref"]
    return out


def joined(plant: np.ndarray, ctrl: np.ndarray) -> dict[str, np.ndarray]:
    """Per series name (entity/column), on the samples both sides recorded."""
    common, ip, ic = np.intersect1d(plant[:, 0], ctrl[:, 0], return_indices=True)
    return series(common, plant[ip], ctrl[ic])


MAX_POINTS = 3000  # per line: a min/max envelope keeps every spike a full-rate line would show
READ_ROWS = 1 << 15  # rows a side read at a time for the plots: some 25 MB held while two chunks are joined and binned


class Envelope:
    """Each series' min and max per bin of samples, accumulated a chunk at a time: at most MAX_POINTS
    points a line whatever the run's length, and every spike kept (a bin's extremes are exact).

    The bins are `width` samples wide over [k_first, k_last], so the state is O(MAX_POINTS) per series,
    never O(rows). A run of at most MAX_POINTS samples has bins one sample wide: its lines are the
    samples themselves, as a whole-array plot draws them."""

    def __init__(self, k_first: float, k_last: float, names: Iterable[str]) -> None:
        span = max(0, int(k_last - k_first) + 1)
        self.k_first = k_first
        self.width = 1 if span <= MAX_POINTS else -(-span // (MAX_POINTS // 2))
        bins = -(-span // self.width)
        self.first_k = np.full(bins, np.nan)  # the bin's first sample present: where its points sit in time
        self.lo = {n: np.full(bins, np.inf) for n in names}
        self.hi = {n: np.full(bins, -np.inf) for n in names}

    def add(self, k: np.ndarray, values: dict[str, np.ndarray]) -> None:
        """Samples `k` in increasing order (a chunk of the join) and each series' values on them."""
        b = ((k - self.k_first) // self.width).astype(np.int64)
        inside = (b >= 0) & (b < self.first_k.size)
        if not inside.all():
            k, b = k[inside], b[inside]
            values = {n: v[inside] for n, v in values.items()}
        if not k.size:
            return
        starts = np.flatnonzero(np.concatenate([[True], b[1:] != b[:-1]]))
        at = b[starts]
        new = np.isnan(self.first_k[at])
        self.first_k[at[new]] = k[starts[new]]
        for n in self.lo:  # fmin/fmax: a NaN sample (a latency not measured) does not blank its whole bin
            self.lo[n][at] = np.fmin(self.lo[n][at], np.fmin.reduceat(values[n], starts))
            self.hi[n][at] = np.fmax(self.hi[n][at], np.fmax.reduceat(values[n], starts))

    def line(self, name: str, period: float) -> tuple[np.ndarray, np.ndarray]:
        """(t [s], y) to plot: each bin's min then max at its first sample's time (one point per sample
        when the bins are one sample wide)."""
        have = ~np.isnan(self.first_k)
        t = self.first_k[have] * period
        lo, hi = self.lo[name][have], self.hi[name][have]
        only_nan = (lo == np.inf) & (hi == -np.inf)  # a gap in the line, as a NaN sample draws it
        lo, hi = np.where(only_nan, np.nan, lo), np.where(only_nan, np.nan, hi)
        if self.width == 1:
            return t, lo
        return np.repeat(t, 2), np.column_stack([lo, hi]).ravel()


def _shown() -> list[str]:
    """The series the figures draw (entity/column)."""
    return sorted({f"{entity}/{c}" for _, group in VIEWS for view in group for entity, cols in view.shows for c in cols})


def envelopes(tables: Tables, rows: int = READ_ROWS) -> Envelope:
    """The envelope of every series the figures show, read from the run's tables a chunk at a time
    (the error series computed on each chunk, before binning)."""
    ends = {n: (tables.read(n, 0, 1), tables.read(n, tables.rows(n) - 1, tables.rows(n))) for n in ("plant", "controller")}
    if any(not first.size for first, _ in ends.values()):
        return Envelope(0.0, -1.0, _shown())
    k_first = max(float(first[0, 0]) for first, _ in ends.values())
    k_last = min(float(last[0, 0]) for _, last in ends.values())
    env = Envelope(k_first, k_last, _shown())
    for k, p, c in tables.joined(rows):
        data = series(k, p, c)
        env.add(k, {n: data[n] for n in env.lo})
    return env


def series_figures(tables: Tables, period: float, events: list[tuple[float, str]]) -> list[Any]:
    """One figure per group of the Rerun layout, one axis per view; events as vertical lines (s)."""
    from bench.rundata.rrd.layout import SERIES

    plt = _plt()
    env = envelopes(tables)
    figs = []
    for title, group in VIEWS:
        fig, axes = plt.subplots(len(group), 1, figsize=(11, 2.1 * len(group)), sharex=True, squeeze=False)
        for ax, view in zip(axes[:, 0], group):
            for entity, cols in view.shows:
                for c in cols:
                    ax.plot(*env.line(f"{entity}/{c}", period), lw=0.8, label=SERIES[entity][c])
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


TIMING = (("plant", PLANT_COLUMNS, ("lateness_us", "compute_us", "latency_us")),
          ("controller", CTRL_COLUMNS, ("lateness_us", "compute_us")))
HIST_BINS = 60
EXACT_ROWS = 1 << 18  # a table up to this long is read whole for its histograms: its p99 is exact
FINE_BINS = 1 << 14  # a longer one's p99 comes from a histogram this fine between its min and max


@dataclass(frozen=True)
class Timing:
    """One timing column's histogram (HIST_BINS between its finite min and max) and its p99."""

    counts: np.ndarray
    edges: np.ndarray
    p99: float
    p99_exact: bool  # False: from a FINE_BINS histogram, within (max - min) / FINE_BINS of np.percentile


def _p99_of(counts: np.ndarray, edges: np.ndarray) -> float:
    """np.percentile(v, 99) from v's histogram: the two order statistics it interpolates between, each
    placed inside its bin (so within one bin of the true one), interpolated as np.percentile does."""
    cum = np.cumsum(counts)
    rank = 0.99 * (cum[-1] - 1)
    below = int(np.floor(rank))

    def order_statistic(i: int) -> float:
        j = int(np.searchsorted(cum, i, side="right"))
        before = cum[j - 1] if j else 0
        return float(edges[j] + (edges[j + 1] - edges[j]) * (i - before + 0.5) / counts[j])

    lo = order_statistic(below)
    return lo + (rank - below) * (order_statistic(min(below + 1, int(cum[-1]) - 1)) - lo)


def timing_stats(tables: Tables, rows: int = READ_ROWS) -> dict[tuple[str, str], Timing | None]:
    """Each timing column's histogram over all of its table's rows (None: no finite value). A short
    table is read whole and its p99 is exact (np.percentile); a longer one is read twice a chunk at a
    time, for the min and max, then for the same HIST_BINS counts and a FINE_BINS histogram whose p99
    is within one fine bin of the exact one."""
    out: dict[tuple[str, str], Timing | None] = {}
    for who, names, cols in TIMING:
        idx = [names.index(c) for c in cols]
        if tables.rows(who) <= EXACT_ROWS:  # only its timing columns held: a few MB
            timing = np.concatenate([chunk[:, idx] for chunk in tables.chunks(who, rows=rows)] or [np.zeros((0, len(idx)))])
            for j, c in enumerate(cols):
                v = timing[:, j][np.isfinite(timing[:, j])]
                out[who, c] = Timing(*np.histogram(v, bins=HIST_BINS), float(np.percentile(v, 99)), True) if v.size else None
            continue
        lo, hi = np.full(len(cols), np.inf), np.full(len(cols), -np.inf)
        for chunk in tables.chunks(who, rows=rows):
            for j, i in enumerate(idx):
                v = chunk[:, i][np.isfinite(chunk[:, i])]
                if v.size:
                    lo[j], hi[j] = min(lo[j], v.min()), max(hi[j], v.max())
        counts = [np.zeros(HIST_BINS, np.int64) for _ in cols]
        fine = [np.zeros(FINE_BINS, np.int64) for _ in cols]
        for chunk in tables.chunks(who, rows=rows):
            for j, i in enumerate(idx):
                if np.isfinite(lo[j]):
                    v = chunk[:, i][np.isfinite(chunk[:, i])]
                    counts[j] += np.histogram(v, bins=HIST_BINS, range=(lo[j], hi[j]))[0]
                    fine[j] += np.histogram(v, bins=FINE_BINS, range=(lo[j], hi[j]))[0]
        for j, c in enumerate(cols):
            if not np.isfinite(lo[j]):
                out[who, c] = None
                continue
            edges = np.histogram_bin_edges(np.zeros(0), bins=HIST_BINS, range=(lo[j], hi[j]))
            fine_edges = np.histogram_bin_edges(np.zeros(0), bins=FINE_BINS, range=(lo[j], hi[j]))
            out[who, c] = Timing(counts[j], edges, _p99_of(fine[j], fine_edges), False)
    return out


def timing_histograms(tables: Tables) -> Any:
    plt = _plt()
    stats = timing_stats(tables)
    fig, axes = plt.subplots(1, len(stats), figsize=(14, 2.8))
    for ax, ((who, c), h) in zip(axes, stats.items()):
        if h is not None:
            ax.stairs(np.maximum(h.counts, 0.5), h.edges, fill=True)  # one artist, not 60 patches
            ax.set_yscale("log")
            ax.axvline(h.p99, color="r", lw=0.8)
            ax.text(0.97, 0.9, f"p99 {h.p99:.0f} us", transform=ax.transAxes, ha="right", fontsize=7, color="r")
        ax.set_title(f"{who} {c}", fontsize=9)
    fig.subplots_adjust(left=0.04, right=0.99, bottom=0.12, top=0.88, wspace=0.3)
    return fig


def _few_ticks(axis: Any) -> None:
    """At most five tick labels, in engineering notation with one shared exponent: long labels of
    small values (1.0884e-07) do not run into each other."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    axis.set_major_locator(MaxNLocator(nbins=5))
    fmt = ScalarFormatter(useMathText=True)
    fmt.set_powerlimits((-3, 4))
    axis.set_major_formatter(fmt)


def histogram(values: np.ndarray, title: str, limit: float | None = None) -> Any:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.0))
    counts, edges = np.histogram(values[np.isfinite(values)], bins=40)
    ax.stairs(counts, edges, fill=True)
    if limit is not None:
        ax.axvline(limit, color="r", lw=1, label="limit")
        ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel("runs", fontsize=8)
    _few_ticks(ax.xaxis)
    ax.tick_params(labelsize=7)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.15, top=0.88)
    return fig


def scatter(x: np.ndarray, y: np.ndarray, xlabel: str, ylabel: str) -> Any:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4, 2.8))
    ax.plot(x, y, ".", ms=3)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    _few_ticks(ax.xaxis)
    _few_ticks(ax.yaxis)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.2, right=0.97, bottom=0.18, top=0.88)
    return fig
