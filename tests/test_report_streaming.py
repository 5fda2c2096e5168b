"""The run report, export and replay read a run a chunk at a time: a short run's figures are its
samples as before, a long run's envelope keeps a single-sample spike, and what is held does not
grow with the run (tracemalloc, not wall time); export works on a run that has only its stream."""

from __future__ import annotations

import argparse
import io
import json
import tracemalloc

import numpy as np
import pytest

from bench.cli import export
from bench.report import plots, render_run_report
from bench.rundata import stream as ts
from bench.rundata import tables as tt
from bench.rundata.rrd.layout import SERIES, VIEWS
from bench.rundata.tables import Tables
from protocols.telemetry import CONTROLLER, CONTROLLER_COLUMNS, PLANT, PLANT_COLUMNS

BIG = 2_000_000
SPIKE_K, SPIKE = 1_234_567, 0.5  # one LVDT sample among the 2 million
DIP_K, DIP = 777_777, -0.3  # one true position sample


def _rows(k: np.ndarray, columns: tuple[str, ...], rng: np.random.Generator) -> np.ndarray:
    """A table's rows on samples k: smooth signals, and timing columns drawn (latency sometimes NaN)."""
    out = np.empty((k.size, len(columns)))
    out[:, 0] = k
    for j, c in enumerate(columns[1:], start=1):
        if c.endswith("_us"):
            out[:, j] = rng.exponential(40.0 * j, k.size)
        else:
            out[:, j] = 0.01 * np.sin(2 * np.pi * k / 5000.0 + j)
    if "latency_us" in columns:
        out[rng.random(k.size) < 0.01, columns.index("latency_us")] = np.nan
    return out


def _record(run_dir, io_hz: float = 1000.0) -> None:
    (run_dir / "record.json").write_text(json.dumps({
        "run_id": run_dir.name, "status": "finished",
        "plan": {"name": "synthetic", "mode": "lockstep", "plant": {"io_hz": io_hz}, "events": []}}))


def _short_run(run_dir, n: int = 2500):
    """A run shorter than MAX_POINTS samples: the controller misses every 97th sample and runs 40 longer."""
    run_dir.mkdir()
    rng = np.random.default_rng(5)
    kp = 100.0 + np.arange(n)
    kc = 100.0 + np.arange(n + 40)
    kc = kc[(kc % 97) != 0]
    plant, ctrl = _rows(kp, PLANT_COLUMNS, rng), _rows(kc, CONTROLLER_COLUMNS, rng)
    tt.write(run_dir, {"plant": plant, "controller": ctrl})
    _record(run_dir)
    return plant, ctrl


@pytest.fixture(scope="module")
def big_run(tmp_path_factory):
    """2 million samples a side with the real columns, written a chunk at a time (about 420 MB on disk)."""
    run_dir = tmp_path_factory.mktemp("big") / "20261217T000000Z-synthetic"
    run_dir.mkdir()
    rng = np.random.default_rng(9)
    for name, columns in (("plant", PLANT_COLUMNS), ("controller", CONTROLLER_COLUMNS)):
        table = np.lib.format.open_memmap(run_dir / tt.FILES[name], mode="w+", dtype="<f8", shape=(BIG, len(columns)))
        for i in range(0, BIG, 1 << 18):
            table[i:i + (1 << 18)] = _rows(np.arange(i, min(i + (1 << 18), BIG), dtype=float), columns, rng)
        if name == "plant":
            table[DIP_K, PLANT["x"]] = DIP
        else:
            table[SPIKE_K, CONTROLLER["y_lvdt"]] = SPIKE
        table.flush()
        del table
    _record(run_dir)
    return run_dir


def _lines(figs):
    """(series name, x, y) of every plotted line, in the figures' order of VIEWS."""
    out = []
    for (_, group), (_, fig) in zip(VIEWS, figs):
        for ax, view in zip(fig.axes, group):
            names = [f"{entity}/{c}" for entity, cols in view.shows for c in cols]
            lines = ax.get_lines()
            assert [ln.get_label() for ln in lines] == [SERIES[n.split("/")[0]][n.split("/")[1]] for n in names]
            out += [(n, np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())) for n, ln in zip(names, lines)]
    return out


def _close(figs) -> None:
    import matplotlib.pyplot as plt

    for _, fig in figs:
        plt.close(fig)


def test_a_short_runs_figures_are_its_samples_and_its_histograms_exact(tmp_path):
    plant, ctrl = _short_run(tmp_path / "run")
    tables = Tables(tmp_path / "run")
    figs = plots.series_figures(tables, 1e-3, [])
    assert [len(fig.axes) for _, fig in figs] == [len(group) for _, group in VIEWS]
    want = plots.joined(plant, ctrl)  # what the whole-array report plotted
    lines = _lines(figs)
    assert len(lines) == sum(len(cols) for _, g in VIEWS for v in g for _, cols in v.shows)
    for name, x, y in lines:
        np.testing.assert_array_equal(x, want["k"] * 1e-3)
        np.testing.assert_array_equal(y, want[name])
    _close(figs)
    stats = plots.timing_stats(tables)
    assert list(stats) == [("plant", "lateness_us"), ("plant", "compute_us"), ("plant", "latency_us"),
                           ("controller", "lateness_us"), ("controller", "compute_us")]
    for (who, c), h in stats.items():
        rows = plant if who == "plant" else ctrl
        v = rows[:, (PLANT if who == "plant" else CONTROLLER)[c]]
        v = v[np.isfinite(v)]
        counts, edges = np.histogram(v, bins=60)
        np.testing.assert_array_equal(h.counts, counts)
        np.testing.assert_array_equal(h.edges, edges)
        assert h.p99_exact and h.p99 == np.percentile(v, 99)


def test_a_long_tables_histograms_are_accumulated_by_chunk(tmp_path, monkeypatch):
    monkeypatch.setattr(plots, "EXACT_ROWS", 100)  # the long-run path, on a short table
    plant, ctrl = _short_run(tmp_path / "run")
    stats = plots.timing_stats(Tables(tmp_path / "run"), rows=333)
    for (who, c), h in stats.items():
        rows = plant if who == "plant" else ctrl
        v = rows[:, (PLANT if who == "plant" else CONTROLLER)[c]]
        v = v[np.isfinite(v)]
        counts, edges = np.histogram(v, bins=60)
        np.testing.assert_array_equal(h.counts, counts)  # the same bins, summed over chunks
        np.testing.assert_allclose(h.edges, edges, rtol=1e-12)
        assert not h.p99_exact
        assert abs(h.p99 - np.percentile(v, 99)) <= (v.max() - v.min()) / plots.FINE_BINS


def test_a_short_runs_report_has_its_figures(tmp_path):
    _short_run(tmp_path / "run")
    html = render_run_report(tmp_path / "run").read_text()
    assert "Signals (dotted lines" in html and "Timing histograms" in html
    assert html.count("<img") == len(VIEWS) + 1  # a figure per group of views, and the histograms


def test_the_envelope_of_2_million_samples_keeps_a_single_sample_spike(big_run):
    figs = plots.series_figures(Tables(big_run), 1e-3, [])
    assert [len(fig.axes) for _, fig in figs] == [len(group) for _, group in VIEWS]
    lines = _lines(figs)
    _close(figs)
    assert all(x.size <= plots.MAX_POINTS and x.size >= plots.MAX_POINTS // 2 for _, x, _ in lines)
    width = plots.Envelope(0, BIG - 1, []).width
    seen = set()
    for name, x, y in lines:
        if name in ("controller/y_lvdt", "error/lvdt_minus_ref"):  # the spike, and the error computed with it
            assert y.max() >= SPIKE - 0.011 and abs(x[np.argmax(y)] - SPIKE_K * 1e-3) < width * 1e-3, name
            assert name != "controller/y_lvdt" or y.max() == SPIKE
        elif name in ("plant/x", "error/true_minus_ref"):
            assert y.min() <= DIP + 0.011 and abs(x[np.argmin(y)] - DIP_K * 1e-3) < width * 1e-3, name
            assert name != "plant/x" or y.min() == DIP
        else:
            assert np.nanmax(np.abs(y)) <= 0.02 or name.endswith("_us"), name  # the signals themselves
            continue
        seen.add(name)
    assert seen == {"controller/y_lvdt", "error/lvdt_minus_ref", "plant/x", "error/true_minus_ref"}


def test_the_report_holds_a_chunk_of_a_long_run_not_the_run(big_run):
    tables = Tables(big_run)
    whole = sum(tables.rows(n) * tables.cols(n) * 8 for n in tt.FILES)
    tracemalloc.start()
    try:
        env = plots.envelopes(tables)
        stats = plots.timing_stats(tables)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert whole > 400e6 and peak < whole / 8, f"peak {peak / 1e6:.0f} MB for {whole / 1e6:.0f} MB of tables"
    # what is kept is per bin, never per row: the same state for 2 million samples as for 20,000
    assert env.first_k.size == plots.Envelope(0, BIG - 1, []).first_k.size <= plots.MAX_POINTS // 2
    assert plots.Envelope(0, BIG * 1000 - 1, []).first_k.size <= plots.MAX_POINTS // 2  # a 10-hour run's too
    assert all(a.size == env.first_k.size for a in [*env.lo.values(), *env.hi.values()])
    assert all(h is not None and h.counts.sum() > 0.98 * BIG and not h.p99_exact for h in stats.values())
    latency = np.load(big_run / tt.FILES["plant"], mmap_mode="r")[:, PLANT["latency_us"]]
    latency = latency[np.isfinite(latency)]
    np.testing.assert_array_equal(stats["plant", "latency_us"].counts, np.histogram(latency, bins=60)[0])
    assert abs(stats["plant", "latency_us"].p99 - np.percentile(latency, 99)) <= np.ptp(latency) / plots.FINE_BINS


def _export(run_dir) -> str:
    args = argparse.Namespace(run=str(run_dir), runs_dir=run_dir.parent, output=None, format="csv")
    assert export.run(args) == 0
    return (run_dir / "signals.csv").read_text()


def test_export_of_a_killed_run_reads_its_stream_a_chunk_at_a_time(tmp_path, monkeypatch):
    monkeypatch.setattr(export, "READ_ROWS", 64)  # many chunks
    run_dir = tmp_path / "20261217T000000Z-killed"
    run_dir.mkdir()
    _record(run_dir)
    rng = np.random.default_rng(3)
    plant = _rows(np.arange(1000.0), PLANT_COLUMNS, rng)
    ctrl = _rows(np.arange(3.0, 1010.0), CONTROLLER_COLUMNS, rng)
    w = ts.StreamWriter(run_dir / ts.FILE_NAME)  # all a SIGKILLed supervisor leaves: no tables
    for i in range(0, 1000, 50):
        w.append("plant", plant[i:i + 50])
        w.append("controller", ctrl[i:i + 50])
    w.append("controller", ctrl[1000:])
    w.close()
    got = _export(run_dir)
    k, p, c = np.intersect1d(plant[:, 0], ctrl[:, 0], return_indices=True)
    want = io.StringIO()
    header = ["sample"] + [f"plant_{n}" for n in PLANT_COLUMNS[1:]] + [f"ctrl_{n}" for n in CONTROLLER_COLUMNS[1:]]
    np.savetxt(want, np.column_stack([k, plant[p, 1:], ctrl[c, 1:]]), delimiter=",", header=",".join(header),
               comments="", fmt="%.9g")  # what the whole-array export wrote
    assert got == want.getvalue() and len(got.splitlines()) == 1 + 997
