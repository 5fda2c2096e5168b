"""What a run keeps on disk: the tables and a compact stream (nothing lost), a control-plane tlog
that `hil-bench export --format tlog` fills back with the telemetry (read by pymavlink), and a
recording.rrd built on demand equal to the one built after the run (read by Rerun's reader)."""

from __future__ import annotations

import json
import os
import shutil
import zlib

import numpy as np
import pytest

from bench.cli import main as cli_main
from bench.plans import plan as plan_mod
from bench.rundata import stream as ts
from bench.rundata import tables as tt
from bench.session import Session, outputs
from protocols.runtime.mavlink import PLANT_SYSID
from protocols.runtime.mavlink.link import dialect, mavutil
from protocols.runtime.mavlink.tlog import TlogWriter
from tests.conftest import needs_isolated

NCOLS = {"plant": 3, "controller": 4}


def _stream(path, rng, n=3000):
    """Both streams in nearly sorted arrival order, blocks of 7 rows, with repeats (some with other
    data) and a row later than the tables' slack; each block stamped with its own arrival time."""
    w = ts.StreamWriter(path)
    sent, t = [], 1_700_000_000_000_000
    for name, cols in NCOLS.items():
        k = np.arange(n, dtype=float)
        rows = np.column_stack([k, rng.normal(size=(n, cols - 1)).astype(np.float32)])
        again = rows[100:110].copy()  # a repeat carrying the same data
        other = rows[200:203].copy()
        other[:, 1] += 1.0  # a repeat carrying other data
        rows = np.concatenate([rows[:1500], again, other, rows[1500:]])
        for i in range(0, rows.shape[0], 7):
            t += 1000
            w.append(name, rows[i:i + 7], arrival_us=t, seq=i // 4)
            sent.append((name, t, i // 4 & 0xFFFF, rows[i:i + 7]))
    w.close()
    return sent


def _stored(path, resolve=None):
    return [(b.name, b.arrival_us, b.seq, b.rows if b.rows is not None else resolve(b.name, b.first, b.n))
            for b in ts.records(path)]


def _same(a, b):
    assert len(a) == len(b)
    for (n1, t1, s1, r1), (n2, t2, s2, r2) in zip(a, b):
        assert (n1, t1, s1) == (n2, t2, s2) and r1.tobytes() == np.ascontiguousarray(r2, "<f8").tobytes()


def test_the_compact_stream_with_the_tables_gives_back_every_block_as_it_arrived(tmp_path):
    path = tmp_path / ts.FILE_NAME
    sent = _stream(path, np.random.default_rng(1))
    stats = tt.build(path, tmp_path, NCOLS)
    assert stats.duplicates["plant"] == 13 and stats.stream_rows["plant"] == 3013
    before = path.stat().st_size
    kept = tt.keep_tables(path, tmp_path, stats)
    assert kept.compact and kept.bytes_before == before and kept.bytes_after == path.stat().st_size < before / 4
    _same(_stored(path, tt.resolver(tmp_path)), sent)  # arrival times, batch numbers, every row, the repeats too
    inline = [b for b in ts.records(path) if b.rows is not None]
    assert inline and all(b.n <= 7 for b in inline)  # the block with other data kept its rows
    with pytest.raises(Exception, match="compact stream"):
        ts.read(path)  # the rows are in the tables: never read as if the stream held them


def test_a_torn_stream_or_a_count_that_does_not_add_up_keeps_both(tmp_path):
    path = tmp_path / ts.FILE_NAME
    _stream(path, np.random.default_rng(2))
    stats = tt.build(path, tmp_path, NCOLS)
    with path.open("ab") as fh:
        fh.write(b"EHT2\x00")  # a torn block after the build
    whole = path.read_bytes()
    kept = tt.keep_tables(path, tmp_path, stats)
    assert not kept.compact and "torn" in kept.why and path.read_bytes() == whole
    path.write_bytes(whole[:-5])
    short = tt.BuildStats({**stats.rows, "plant": stats.rows["plant"] - 1}, stats.duplicates, stats.dropped_behind,
                          stats.stream_bytes, stats.stream_rows)
    kept = tt.keep_tables(path, tmp_path, short)
    assert not kept.compact and "plant" in kept.why and path.read_bytes() == whole[:-5]


def test_an_eht1_stream_still_reads_and_builds(tmp_path):
    path = tmp_path / ts.FILE_NAME
    rows = np.column_stack([np.arange(10.0), np.ones((10, 2))])
    payload = rows.astype("<f8").tobytes()
    path.write_bytes(ts.HEADER_V1.pack(ts.MAGIC_V1, 0, 3, 10, zlib.crc32(payload)) + payload)
    (b,) = ts.records(path)
    assert b.arrival_us == ts.NO_ARRIVAL and np.array_equal(b.rows, rows)
    tt.build(path, tmp_path, NCOLS)
    assert np.array_equal(tt.Tables(tmp_path).load("plant"), rows)


def _run_folder(tmp_path, rng):
    """A run folder as a session leaves it: a control-plane tlog, a stream, its tables, the stream compact."""
    from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS

    d = tmp_path / "run"
    d.mkdir()
    (d / "record.json").write_text(json.dumps({"plan": {"first_sample": 1000}}))
    w = TlogWriter(d / "mavlink.tlog")
    import io

    mav = dialect().MAVLink(io.BytesIO(), srcSystem=255, srcComponent=190)
    mav.set_send_callback(w.sent)
    mav.heartbeat_send(6, 8, 0, 0, 4)
    w.flush()
    t_mid = int(os.path.getmtime(d / "mavlink.tlog") * 1e6)
    sw = ts.StreamWriter(d / ts.FILE_NAME)
    sides = (("plant", len(PLANT_COLUMNS)), ("controller", len(CONTROLLER_COLUMNS)))
    want = {name: np.column_stack([np.arange(40.0), rng.normal(size=(40, cols - 1)).astype(np.float32)])
            for name, cols in sides}
    for part, dt in ((slice(0, 20), -5_000_000), (slice(20, 40), 5_000_000)):  # in arrival order, as a run writes
        for name, _ in sides:
            sw.append(name, want[name][part], arrival_us=t_mid + dt, seq=part.start // 4)
    sw.close()
    mav.heartbeat_send(6, 8, 0, 0, 4)
    w.close()
    stats = tt.build(d / ts.FILE_NAME, d, {"plant": len(PLANT_COLUMNS), "controller": len(CONTROLLER_COLUMNS)})
    assert tt.keep_tables(d / ts.FILE_NAME, d, stats).compact
    return d, want, t_mid


def test_export_tlog_packs_the_telemetry_back_at_its_arrival_times_and_pymavlink_reads_it(tmp_path):
    d, want, t_mid = _run_folder(tmp_path, np.random.default_rng(3))
    assert cli_main(["export", str(d), "--format", "tlog"]) == 0
    log = mavutil().mavlink_connection(str(d / "mavlink_full.tlog"))
    log.mav = dialect().MAVLink(log)
    got = {0: [], 1: []}
    seen = []
    while (m := log.recv_match()) is not None:
        seen.append((m.get_type(), m._timestamp))
        if m.get_type() == "EHA_TELEMETRY":  # pymavlink's own fields, not our decoder
            assert m.get_srcSystem() == (PLANT_SYSID if m.stream == 0 else m.get_srcSystem())
            for i in range(m.rows):
                got[m.stream].append([m.sample[i], *m.values[i * m.cols:(i + 1) * m.cols]])
    types = [t for t, _ in seen]
    assert types.count("HEARTBEAT") == 2 and types.count("EHA_TELEMETRY") == 20  # 4 rows a message
    assert [t for _, t in seen] == sorted(t for _, t in seen)  # in time order, the control plane between
    assert types.index("HEARTBEAT") == 10 and seen[0][1] == pytest.approx((t_mid - 5_000_000) / 1e6)
    for sid, name in ((0, "plant"), (1, "controller")):
        rows = np.array(got[sid])
        expect = want[name].copy()
        expect[:, 0] += 1000  # the samples travel absolute
        assert np.array_equal(rows, expect.astype(np.float32).astype(np.float64)), name


@needs_isolated
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_run_on_demand_leaves_no_rrd_a_control_plane_tlog_and_view_builds_the_same_recording(runs_dir):
    from rerun.chunk import RrdReader

    def scalars(rrd):
        out = {}
        for chunk in RrdReader(str(rrd)).stream():
            b = chunk.to_record_batch()
            col = next((n for n in b.schema.names if n.endswith("Scalars:scalars")), None)
            if col is not None and "sample" in b.schema.names:
                out.setdefault(chunk.entity_path, []).extend(zip(b.column("sample").to_pylist(), b.column(col).to_pylist()))
        return {k: sorted(v) for k, v in out.items()}

    base = plan_mod.load("seed-sine").with_overrides(duration_s=3.0, transport_text="isolated")
    d = base.to_dict()
    d.pop("resolved")
    d["outputs"] = {"rrd": "on_demand"}
    rec = Session(plan_mod.from_dict(d), runs_dir, progress=False, outputs=outputs.WRITERS_WITHOUT_PLOTS).run()
    run = rec.run_dir
    assert rec.verdict == "PASS" and not (run / "recording.rrd").exists()
    codes = [e.code for e in rec.events]
    assert "telemetry_kept" in codes and "recording_on_demand" in codes
    assert not (run / "telemetry.stream").stat().st_size > 50_000  # compact: headers and first samples
    log = mavutil().mavlink_connection(str(run / "mavlink.tlog"))
    log.mav = dialect().MAVLink(log)
    types = set()
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "PARAM_VALUE", "COMMAND_ACK"} <= types and "EHA_TELEMETRY" not in types
    built = outputs.build_recording(run)
    assert any(e.code == "recording_built" for e in built.events) and (run / "recording.rrd").is_file()
    on_demand = scalars(run / "recording.rrd")
    # the recording the session builds after the run, from the same folder: the same series
    after = runs_dir / "after"
    shutil.copytree(run, after)
    (after / "recording.rrd").unlink()
    rrd = outputs.RerunWriter(after / "recording.rrd", rec.run_id, 1e-3, arrivals=outputs.stream_arrivals(after))
    outputs.recording_after_run(rrd, rec, base.scheduled_events(), 3000, ())
    assert on_demand and scalars(after / "recording.rrd") == on_demand


def test_the_outputs_key_is_checked_and_soak_builds_its_recording_on_demand():
    assert not plan_mod.load("soak").rrd_after and plan_mod.load("seed-sine").rrd_after
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d["outputs"] = {"rrd": "later"}
    with pytest.raises(Exception, match="outputs"):
        plan_mod.from_dict(d)

