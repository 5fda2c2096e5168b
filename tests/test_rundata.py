"""A finished run's data is built once (bench/session/verdict.py `gather`) and judging, the report
and the recording read it alone: with the stream, the bus log and every builder made to fail after
it is built, the verdict is the one judged the whole way."""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest

from bench.judging import device_checks
from bench.rundata import external, recording
from bench.rundata import stream as ts
from bench.rundata import tables as tt
from bench.rundata.run import RunData
from bench.session import verdict
from protocols.codec import Codec
from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS
from tests.test_telemetry_loss import _lockstep_run, _plan


def _tables(run_dir: Path, plant_k: np.ndarray, ctrl_k: np.ndarray) -> tt.Tables:
    plant, ctrl = np.zeros((plant_k.size, len(PLANT_COLUMNS))), np.zeros((ctrl_k.size, len(CONTROLLER_COLUMNS)))
    plant[:, 0], ctrl[:, 0] = plant_k, ctrl_k
    run_dir.mkdir(exist_ok=True)
    tt.write(run_dir, {"plant": plant, "controller": ctrl})
    return tt.Tables(run_dir)


@pytest.mark.parametrize("seed", range(6))
def test_the_last_joined_sample_is_the_last_one_joined_yields(tmp_path, monkeypatch, seed):
    monkeypatch.setattr(tt, "CHUNK_ROWS", 7)
    rng = np.random.default_rng(seed)
    k = np.arange(300)
    plant_k = k[rng.random(k.size) < 0.6].astype(float)
    ctrl_k = k[rng.random(k.size) < (0.6 if seed % 2 else 0.05)].astype(float)
    if seed == 4:  # the controller's last samples lie past the plant's: read from its end first
        ctrl_k = np.concatenate([ctrl_k, np.arange(400.0, 450.0)])
    tables = _tables(tmp_path, plant_k, ctrl_k)
    joined = [int(k[-1]) for k, _, _ in tables.joined(rows=7)]
    assert tables.last_joined() == (joined[-1] if joined else None)
    assert joined  # the draws above join somewhere


def test_no_sample_joined_is_none(tmp_path):
    assert _tables(tmp_path / "a", np.arange(0.0, 100, 2), np.arange(1.0, 100, 2)).last_joined() is None
    assert _tables(tmp_path / "b", np.zeros(0), np.arange(10.0)).last_joined() is None
    assert _tables(tmp_path / "c", np.arange(10.0), np.zeros(0)).last_joined() is None


def _write_bus_log(run_dir: Path, n: int, wrong_echo_at: int = 1200) -> None:
    """The lockstep run's frames as the recorder logged them: an LVDT a sample, each answered, one
    command echoing a sample the plant never sent."""
    codec = Codec()
    w = can.ASCWriter(str(run_dir / "can.asc"))
    for k in range(n):
        t = 1.0 + k * 1e-3
        for name, values, dt in (("EHA_LVDT", {"Sample": k, "Position": 1e-3 * np.sin(k * 1e-3)}, 0.0),
                                 ("EHA_MotorSpeedCmd", {"EchoSample": k + 7 if k == wrong_echo_at else k,
                                                        "SpeedCmd": 0.0, "Enable": 1}, 2e-4)):
            msg = codec.encode(name, values)
            msg.timestamp = t + dt
            w.on_message_received(msg)
    w.stop()


def _evidence(run_dir: Path, external_side: str = "") -> verdict.Evidence:
    store = _lockstep_run(run_dir, {"plant": (100, 104)})  # a telemetry_lost window the windows must carry
    _write_bus_log(run_dir, 4000)
    return verdict.Evidence(_plan(external=external_side), run_dir, store, {}, {}, {}, 0, 0.0)


def _no_going_back(monkeypatch) -> None:
    """Every way back to the stream, the bus log or a rebuild fails from here on."""
    def refuse(*_a, **_k):
        raise AssertionError("judging went back to the raw data")

    for owner, name in ((ts, "blocks"), (ts, "read"), (recording, "can_log_formats"), (recording, "read_can_log"),
                        (verdict, "can_log_formats"), (device_checks, "scan"), (external, "replace_side"),
                        (external, "rebuild"), (tt, "build"), (tt, "write"), (tt, "clip"), (verdict, "telemetry")):
        monkeypatch.setattr(owner, name, refuse)
    monkeypatch.setattr(tt.Tables, "of_run", staticmethod(refuse))


def _text(judged: tuple) -> str:
    return json.dumps(judged, default=str, sort_keys=True)


@pytest.mark.parametrize("external_side", ["", "controller"])
def test_judging_reads_the_run_data_alone(tmp_path, monkeypatch, external_side):
    ev = _evidence(tmp_path / "run", external_side)
    want_events: list = []
    want = verdict.judge(ev, None, want_events)
    events: list = []
    run = verdict.gather(ev, events)
    assert run.device is not None and run.device["controller_wrong_echo"] >= 1  # the scan is in the data
    assert [w.first for w in run.windows] == [400] and run.stalls and run.run_dir == ev.run_dir
    _no_going_back(monkeypatch)
    got = verdict.judge(ev, None, events, run)
    assert _text(got) == _text(want)  # NaN as text: an external controller reports no compute times
    assert [e.code for e in events] == [e.code for e in want_events]


def test_a_bus_log_the_checks_cannot_read_is_said_when_judged(tmp_path, monkeypatch):
    ev = _evidence(tmp_path / "run")

    def unreadable(*_a, **_k):
        raise ValueError("a torn frame")

    monkeypatch.setattr(device_checks, "scan", unreadable)
    events: list = []
    run = verdict.gather(ev, events)
    assert (run.device, run.device_error) == (None, "ValueError: a torn frame")
    assert not [e for e in events if e.code == "device_checks_failed"]  # said by judging, as the verdict reads it
    _, _, m, _, _ = verdict.judge(ev, None, events, run)
    (said,) = [e for e in events if e.code == "device_checks_failed"]
    assert "a torn frame" in said.text and "controller_wrong_echo" not in m


def test_the_report_draws_the_data_it_is_given(tmp_path, monkeypatch):
    """The session hands the report its run's data: the folder is not opened again for it."""
    from bench.report import plots
    from bench.report import run as report_run

    run_dir = tmp_path / "run"
    tables = _tables(run_dir, np.arange(50.0), np.arange(50.0))
    (run_dir / "record.json").write_text(json.dumps({"run_id": "r", "plan": {"name": "p"}}))
    seen = []
    monkeypatch.setattr(plots, "series_figures", lambda t, *_: seen.append(t) or [])
    monkeypatch.setattr(plots, "timing_histograms", lambda t: seen.append(t))
    monkeypatch.setattr(report_run, "figure_img", lambda *_: "")
    _no_going_back(monkeypatch)
    monkeypatch.setattr(RunData, "of_run", staticmethod(lambda *_: pytest.fail("the folder was opened again")))
    data = RunData(tables)
    report_run.render_run_report(run_dir, data=data)
    assert seen == [tables, tables]


def test_the_recording_is_built_from_the_records_data(tmp_path, monkeypatch):
    from bench.core.outcomes import RunOutcome
    from bench.session import outputs
    from bench.session.record import RunRecord

    tables = _tables(tmp_path / "run", np.arange(20.0), np.arange(20.0))

    class Recording:
        parts = 0

        def __init__(self):
            self.pushed = []

        def push_tables(self, t):
            self.pushed.append(t)

        def event(self, *_a, **_k): ...
        def log_run(self, *_a, **_k): ...
        def close(self): ...

    _no_going_back(monkeypatch)
    monkeypatch.setattr(RunData, "open", staticmethod(lambda *_: pytest.fail("the folder was opened again")))
    rec = RunRecord("r", tmp_path / "run", {"name": "p"}, "virtual", "", "", 0.0, RunOutcome.PASS, (), {}, {}, (),
                    data=RunData(tables))
    rrd = Recording()
    out = outputs.recording_after_run(rrd, rec, (), 20, ())  # type: ignore[arg-type]
    assert rrd.pushed == [tables] and out.events[-1].code == "recording_built" and out.data is rec.data


def test_the_device_checks_read_the_log_in_stamp_order():
    """A command the recorder read before the LVDT frame it answers (stamped earlier) is judged
    after it: the host's queueing is not the device's wrong echo."""
    import can

    from bench.judging.device_checks import in_time_order

    frames = [can.Message(timestamp=t, arbitration_id=i) for t, i in ((0.000, 1), (0.0015, 3), (0.001, 2), (0.2, 4))]
    assert [m.arbitration_id for m in in_time_order(frames)] == [1, 2, 3, 4]
    late = [can.Message(timestamp=t, arbitration_id=i) for t, i in ((0.0, 1), (0.1, 2), (0.01, 3))]
    # beyond the horizon: after what was already let out, before what is still held
    assert [m.arbitration_id for m in in_time_order(late, horizon_s=0.05)] == [1, 3, 2]
