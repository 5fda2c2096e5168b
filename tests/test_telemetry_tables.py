"""The sorted telemetry tables: built from the stream in bounded memory, read back by chunk,
by sample and joined, with the same rows the whole-table path gave."""

from __future__ import annotations

import numpy as np
import pytest

from bench.errors import BenchError
from bench.judging.metrics import joined
from bench.rundata import stream as ts
from bench.rundata import tables as tt

NCOLS = {"plant": 3, "controller": 4}


def _stream(tmp_path, rng, n=5000, dup=0.05, gap=0.1, jitter=20):
    """Rows of both streams in a nearly sorted arrival order, with duplicates and gaps, as a stream file."""
    path = tmp_path / ts.FILE_NAME
    w = ts.StreamWriter(path)
    sent = {}
    for name, cols in NCOLS.items():
        k = np.flatnonzero(rng.random(n) > gap).astype(float)
        again = rng.integers(0, k.size, int(dup * k.size))  # repeats of a sample, arriving near it
        key = np.concatenate([np.arange(k.size), again]) + rng.integers(0, jitter, k.size + again.size)
        k = np.concatenate([k, k[again]])[np.argsort(key, kind="stable")]
        rows = np.column_stack([k, rng.normal(size=(k.size, cols - 1))])
        sent[name] = rows
        for i in range(0, rows.shape[0], 7):
            w.append(name, rows[i:i + 7])
    w.close()
    return path, sent


def _first_arrival(rows):
    _, idx = np.unique(rows[:, 0], return_index=True)
    return rows[idx]


def test_tables_equal_the_whole_table_first_arrival_kept(tmp_path, monkeypatch):
    monkeypatch.setattr(tt, "FLUSH_ROWS", 300)  # many flushes: the sorter's bounded path, not one sort
    monkeypatch.setattr(tt, "LATE_SLACK", 64)
    path, sent = _stream(tmp_path, np.random.default_rng(1))
    stats = tt.build(path, tmp_path, NCOLS)
    tables = tt.Tables(tmp_path)
    for name in NCOLS:
        want = _first_arrival(sent[name])
        np.testing.assert_array_equal(tables.load(name), want)
        np.testing.assert_array_equal(np.load(tmp_path / tt.FILES[name]), want)  # a plain .npy for numpy
        assert stats.rows[name] == want.shape[0]
        assert stats.duplicates[name] + stats.dropped_behind[name] == sent[name].shape[0] - want.shape[0]


def test_a_row_later_than_the_slack_is_dropped_and_counted(tmp_path, monkeypatch):
    monkeypatch.setattr(tt, "FLUSH_ROWS", 10)
    monkeypatch.setattr(tt, "LATE_SLACK", 5)
    path = tmp_path / ts.FILE_NAME
    w = ts.StreamWriter(path)
    w.append("plant", np.column_stack([np.arange(100.0), np.zeros((100, 2))]))
    w.append("plant", np.array([[50.5, 1.0, 1.0]]))  # 49 samples behind: its part is written
    w.close()
    stats = tt.build(path, tmp_path, NCOLS)
    assert stats.rows["plant"] == 100 and stats.dropped_behind["plant"] == 1
    assert 50.5 not in tt.Tables(tmp_path).load("plant")[:, 0]


def test_a_torn_last_block_is_left_out(tmp_path):
    path, sent = _stream(tmp_path, np.random.default_rng(2), n=500)
    data = path.read_bytes()
    path.write_bytes(data[:-5])  # the writer was killed inside its last block
    tt.build(path, tmp_path, NCOLS)
    tables = tt.Tables(tmp_path)
    assert tables.rows("plant") == _first_arrival(sent["plant"]).shape[0]
    assert 0 < tables.rows("controller") <= _first_arrival(sent["controller"]).shape[0]


def test_a_block_with_other_columns_is_refused_by_name(tmp_path):
    path = tmp_path / ts.FILE_NAME
    w = ts.StreamWriter(path)
    w.append("controller", np.zeros((2, 9)))
    w.close()
    with pytest.raises(BenchError, match="stream controller: expected 4 columns, got 9"):
        tt.build(path, tmp_path, NCOLS)


@pytest.mark.parametrize("chunk", [1, 3, 64, 1000, 100000])
def test_joined_chunks_are_the_whole_join_cut_in_pieces(tmp_path, chunk):
    path, _ = _stream(tmp_path, np.random.default_rng(3), n=3000, gap=0.3)
    tt.build(path, tmp_path, NCOLS)
    tables = tt.Tables(tmp_path)
    k, p, c = joined(tables.load("plant"), tables.load("controller"))
    parts = list(tables.joined(rows=chunk))
    assert all(part[0].size for part in parts)
    np.testing.assert_array_equal(np.concatenate([x[0] for x in parts]), k)
    np.testing.assert_array_equal(np.concatenate([x[1] for x in parts]), p)
    np.testing.assert_array_equal(np.concatenate([x[2] for x in parts]), c)
    assert all(a[0][-1] < b[0][0] for a, b in zip(parts, parts[1:]))  # increasing, never overlapping


def test_index_and_between_read_by_sample(tmp_path):
    path, _ = _stream(tmp_path, np.random.default_rng(4), n=2000, gap=0.5)
    tt.build(path, tmp_path, NCOLS)
    tables = tt.Tables(tmp_path)
    k = tables.load("plant")[:, 0]
    for q in (-1.0, 0.0, 17.0, 17.5, 999.0, float(k[-1]), 1e9):
        assert tables.index("plant", q) == np.searchsorted(k, q)
        assert tables.index("plant", q, "right") == np.searchsorted(k, q, "right")
    rows = tables.between("plant", 100.0, 200.0)
    np.testing.assert_array_equal(rows[:, 0], k[(k >= 100) & (k <= 200)])


def test_a_killed_runs_tables_are_built_from_its_stream(tmp_path):
    path = tmp_path / ts.FILE_NAME  # no tables yet: of_run sorts the stream, with the real schema's columns
    w = ts.StreamWriter(path)
    w.append("plant", np.column_stack([np.arange(5.0), np.zeros((5, 11))]))
    w.close()
    tables = tt.Tables.of_run(tmp_path)
    assert tables.rows("plant") == 5 and tables.rows("controller") == 0
    with pytest.raises(BenchError, match="expected the telemetry tables"):
        tt.Tables(tmp_path / "nowhere")


def _scalars(m: dict) -> dict:
    return {k: v for k, v in m.items() if isinstance(v, int | float) and not isinstance(v, bool)}


@pytest.mark.parametrize("chunk", [97, 4096])
def test_the_verdict_in_chunks_equals_the_verdict_in_one_piece(tmp_path, monkeypatch, chunk):
    """A stall, its window and the metrics inside and outside it: the same from the stream file read
    a few rows at a time as from a store in memory read in one chunk."""
    from bench.rundata.stream import TelemetryStore
    from bench.session.verdict import Evidence, judge
    from tests.test_bench_faults import _plan, _synthetic

    whole = _synthetic(tmp_path / "whole")
    ev = Evidence(_plan(0.5), tmp_path / "whole", whole, {}, {}, {}, 0, 0.0)
    want = judge(ev, None, [])
    streamed = TelemetryStore(0, tmp_path / "streamed.stream")
    for name in ("plant", "controller"):
        rows = whole.table(name)
        for i in range(0, rows.shape[0], 4):  # as the ground station hands them over
            streamed.sink(0, name, i // 4, 0, rows[i:i + 4])
    streamed.close()
    (tmp_path / "streamed").mkdir()
    monkeypatch.setattr(tt, "CHUNK_ROWS", chunk)
    got = judge(Evidence(_plan(0.5), tmp_path / "streamed", streamed, {}, {}, {}, 0, 0.0), None, [])
    assert got[0] == want[0] and [j["outcome"] for j in got[1]] == [j["outcome"] for j in want[1]]
    assert got[2]["bench_faults"] == want[2]["bench_faults"]
    assert _scalars(got[2]) == pytest.approx(_scalars(want[2]), rel=1e-12, abs=1e-18)
    assert (tmp_path / "streamed" / tt.FILES["plant"]).is_file()
