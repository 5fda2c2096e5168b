"""Telemetry the supervisor loses in lockstep is the bench's: a bench-fault window named
telemetry_lost, judged by the `*_outside_bench_faults` metrics, never a FAIL of the device
(`samples_missing` is judged without the rows the bench lost). Dropped on purpose at the
telemetry store's sink, the seam where the ground station hands each batch over."""

from __future__ import annotations

import json
from typing import ClassVar

import numpy as np
import pytest

from bench import session as session_mod
from bench.core.outcomes import RunOutcome
from bench.judging import stalls as bf
from bench.judging.criteria import Criterion
from bench.plans import plan as plan_mod
from bench.rundata import tables as telemetry_tables
from bench.rundata.stream import TelemetryStore
from bench.rundata.tables import Tables
from bench.session import Session
from bench.session.verdict import Evidence, bench_faults_found, judge, not_charged
from protocols.telemetry import CONTROLLER, CONTROLLER_COLUMNS, PLANT, PLANT_COLUMNS

BATCH = 4  # rows a telemetry batch carries (the nodes' EHA_TELEMETRY)


class LosingStore(TelemetryStore):
    """A store whose sink discards the batches numbered `lost[name]` (first, last), as a supervisor
    whose socket overflowed loses them: the sequence numbers jump, the rows never arrive."""

    lost: ClassVar[dict[str, tuple[int, int]]] = {}

    def sink(self, sysid: int, name: str, seq: int | np.ndarray, first: int, rows: np.ndarray) -> None:
        lo, hi = self.lost.get(name, (1, 0))
        seq = np.broadcast_to(seq, rows.shape[:1])  # the batch number of each row of the block
        keep = (seq < lo) | (seq > hi)
        if keep.any():
            super().sink(sysid, name, seq[keep], first, rows[keep])


def test_gaps_are_found_and_each_lost_sample_counted_once():
    k = np.array([0, 1, 2, 7, 8, 12])
    found = bf.telemetry_gaps(k)
    assert [(f.first, f.last, f.kind, f.swallowed) for f in found] == [
        (3, 7, bf.TELEMETRY_LOST, 4), (9, 12, bf.TELEMETRY_LOST, 3)]
    assert bf.telemetry_gaps(np.array([5, 6]), k_before=2)[0].swallowed == 2  # across a chunk's edge
    assert bf.telemetry_gaps(np.arange(10)) == []
    # the same samples lost on both sides count once; another kind of fault counts nothing
    other = bf.telemetry_gaps(np.array([0, 4, 5, 10]))  # 1-3 and 6-9
    stall = bf.Fault(20, 30, bf.STALL, 10)
    assert bf.telemetry_lost(found + other + [stall], 0, 12) == 11  # 3-6, 9-11 and 1-3, 6-9: 1-11 once (not 14)
    assert bf.telemetry_lost(found, 0, 5) == 3  # clipped at the span


def _batches(store: TelemetryStore, name: str, rows: np.ndarray) -> None:
    for seq, i in enumerate(range(0, rows.shape[0], BATCH)):
        store.sink(1, name, seq, i, rows[i:i + BATCH])


def _lockstep_run(run_dir, lost: dict[str, tuple[int, int]], n: int = 4000) -> TelemetryStore:
    """A lockstep run at 1 kHz tracking perfectly, fed to the store batch by batch."""
    k = np.arange(n, dtype=float)
    plant, ctrl = np.zeros((n, len(PLANT_COLUMNS))), np.zeros((n, len(CONTROLLER_COLUMNS)))
    plant[:, 0] = ctrl[:, 0] = k
    ref = 1e-3 * np.sin(k * 1e-3)
    ctrl[:, CONTROLLER["x_ref"]] = ctrl[:, CONTROLLER["y_lvdt"]] = plant[:, PLANT["x"]] = ref
    store = LosingStore()
    store.lost = lost
    _batches(store, "plant", plant)
    _batches(store, "controller", ctrl)
    run_dir.mkdir()
    return store


def _plan(max_fraction: float = bf.MAX_FRACTION, **kw) -> plan_mod.Plan:
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d.update(duration_s=4.0, bench_faults={"max_fraction": max_fraction}, **kw)
    return plan_mod.from_dict(d)


@pytest.mark.parametrize("max_fraction", [bf.MAX_FRACTION, 0.01])
def test_lost_batches_are_a_named_window_pass_or_invalid_never_fail(tmp_path, max_fraction):
    lost = {"plant": (100, 104), "controller": (500, 500)}  # 20 plant rows, 4 controller rows
    store = _lockstep_run(tmp_path / "run", lost)
    assert store.batch_gaps == {"plant": 5, "controller": 1}
    events: list = []
    outcome, judgements, m, _, error = judge(Evidence(_plan(max_fraction), tmp_path / "run", store, {}, {}, {}, 0, 0.0),
                                             None, events)
    wins = m["bench_faults"]["windows"]
    assert [(w["first_sample"], w["kinds"]) for w in wins] == [(400, ["telemetry_lost"]), (2000, ["telemetry_lost"])]
    assert m["samples_missing"] == 24 and m["samples_missing" + bf.OUTSIDE] == 0
    assert m["bench_faults"]["telemetry_lost_samples"] == 24
    (sm,) = [j for j in judgements if j["metric"] == "samples_missing"]
    assert sm["outcome"] == "PASS" and sm["value"] == 0
    assert "24 samples missing, 24 of them rows the bench's telemetry lost" in sm["reason"]
    assert "400-" in sm["reason"] and "2000-" in sm["reason"]
    assert {e.sample for e in events if e.code == "bench_fault_window"} == {400, 2000}  # named as it happened
    assert all(j["outcome"] != "FAIL" for j in judgements), judgements
    if max_fraction == bf.MAX_FRACTION:
        assert outcome is RunOutcome.PASS and error == "", error
    else:  # 24 samples and their settling (164 in all) cover more than 1%: nothing may be concluded
        assert outcome is RunOutcome.INVALID and "telemetry_lost" in error and "max_fraction = 1%" in error


def test_an_external_sides_gap_is_the_devices(tmp_path):
    """With an external controller its rows come from the bus log: a gap there is a command the
    device did not send, no bench fault; the plant's rows are the bench's own. With an external
    plant the bench's controller lacks the samples the plant skipped: not the bench's loss."""
    k = np.arange(100, dtype=float)
    plant, ctrl = np.zeros((100, len(PLANT_COLUMNS))), np.zeros((100, len(CONTROLLER_COLUMNS)))
    plant[:, 0] = ctrl[:, 0] = k
    tmp_path.joinpath("run").mkdir()
    telemetry_tables.write(tmp_path / "run", {"plant": plant[k != 10], "controller": ctrl[(k != 10) & (k != 50)]})
    tables = Tables(tmp_path / "run")
    # the controller answers what the plant sent: its gap at 10 is the plant's (an external plant's
    # skip is the device's doing), its gap at 50 the bench's own loss
    for external, gaps in (("controller", [10]), ("", [10, 50]), ("plant", [50])):
        ev = Evidence(_plan(external=external), tmp_path / "run", TelemetryStore(), {}, {}, {}, 0, 0.0)
        assert [f.first for f in bench_faults_found(ev, tables)] == gaps
    # the device's missing sample is still charged: 2 missing, 1 of them the bench's
    found = bench_faults_found(Evidence(_plan(external="controller"), tmp_path / "run", TelemetryStore(),
                                        {}, {}, {}, 0, 0.0), tables)
    m = {"samples_missing": 2, "bench_faults": {"telemetry_lost_samples": bf.telemetry_lost(found, 0, 99),
                                                "windows": [w.as_dict() for w in bf.windows(found, 10)]}}
    j = not_charged(Criterion("samples_missing", max=0).judge(m), m)
    assert (j.outcome.value, j.value) == ("FAIL", 1.0) and "1 of them rows the bench's telemetry lost" in j.reason


def test_a_lockstep_session_that_loses_telemetry_passes_with_the_window(runs_dir, monkeypatch):
    """A real session (in one process, python-can's virtual bus): the ground station's batch
    110 of the plant and 300 of the controller never reach the store."""
    monkeypatch.setattr(LosingStore, "lost", {"plant": (110, 110), "controller": (300, 300)})
    monkeypatch.setattr(session_mod, "TelemetryStore", LosingStore)
    plan = plan_mod.load("seed-sine").with_overrides(duration_s=3.0, transport_text="virtual")
    rec = Session(plan, runs_dir, progress=False).run()
    summary = json.loads((rec.run_dir / "summary.json").read_text())
    m = summary["metrics"]
    assert m["telemetry_batch_gaps"] == {"plant": 1, "controller": 1}
    assert m["samples_missing"] == 8 and m["samples_missing" + bf.OUTSIDE] == 0
    kinds = [w["kinds"] for w in m["bench_faults"]["windows"]]
    assert kinds == [["telemetry_lost"], ["telemetry_lost"]], m["bench_faults"]
    assert summary["verdict"] == "PASS", (summary["verdict"], rec.error)
    assert any(e.code == "bench_fault_window" and "telemetry_lost" in e.text for e in rec.events)
    # the recording is built from the stored tables after the run: the rows kept, the windows marked
    built = [e for e in rec.events if e.code == "recording_built"]
    assert len(built) == 1 and built[0].fields["parts"] == 1 and built[0].fields["seconds"] > 0
    plant = np.load(rec.run_dir / "telemetry_plant.npy")
    got = _rrd_samples(rec.run_dir / "recording.rrd", "plant")
    assert got == plant[:, 0].astype(int).tolist()  # every row the table kept, none of the lost
    assert set(_rrd_samples(rec.run_dir / "recording.rrd", "bench_faults")) >= {
        w["first_sample"] for w in m["bench_faults"]["windows"]}


def _rrd_samples(path, entity: str) -> list[int]:
    from rerun.chunk import RrdReader

    out: list[int] = []
    for chunk in RrdReader(str(path)).stream():
        b = chunk.to_record_batch()
        if str(chunk.entity_path).strip("/") == entity and "Scalars:scalars" in b.schema.names:
            out += b.column("sample").to_pylist()
    return sorted(out)


def test_without_a_live_viewer_the_monitor_pushes_nothing_and_keeps_the_faults_for_later():
    from bench.session.monitor import Monitor

    d = plan_mod.load("smoke-realtime").to_dict()
    d.pop("resolved")
    mon = Monitor(plan_mod.from_dict(d), None, None, None, False)  # type: ignore[arg-type]
    rows = np.zeros((400, len(PLANT_COLUMNS)))
    rows[:, 0] = np.arange(400)
    mon.bench_faults(rows[:200], 0.01, None)
    mon.bench_faults(rows[200:], 2 * bf.SUPERVISOR_BEHIND_S, mon.scanner.k_last)
    assert mon.marks == [(200, "bench fault at sample 200: supervisor fell behind")]
