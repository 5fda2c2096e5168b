"""An external side's telemetry rebuilt from the bus log in bounded memory (issue 19): chunk by
chunk, the same table as one pass holding the whole log in dicts (the way it was done before)."""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from bench.plans import plan as plan_mod
from bench.rundata import external
from bench.rundata import tables as tt
from controller_target.references import reference_table
from protocols.codec import Codec, Receiver
from protocols.e2e import SampleClock
from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS

FIRST, N = 65_000, 3_000  # the 16-bit sample counter wraps inside the log


def _write_log(run_dir: Path) -> None:
    """LVDT frames (two samples lost), commands echoing them: every 7th missing, every 11th sent
    twice (the first counts), every 13th disabled (a zero command)."""
    codec = Codec()
    w = can.ASCWriter(str(run_dir / "can.asc"))
    t = 0.0
    for k in range(FIRST, FIRST + N):
        if k in (FIRST + 500, FIRST + 501):
            continue
        t += 1e-3
        w.on_message_received(_at(codec.encode("EHA_LVDT", {"Sample": k % 65536, "Position": 1e-3 * np.sin(k / 300)}), t))
        if k % 7 == 0:
            continue
        for rep in range(2 if k % 11 == 0 else 1):
            w.on_message_received(_at(codec.encode("EHA_MotorSpeedCmd", {"EchoSample": k % 65536, "SpeedCmd": 0.5 * rep + k % 90,
                                                                        "Enable": 0 if k % 13 == 0 else 1}), t + 2e-4))
    w.stop()


def _at(msg: can.Message, t: float) -> can.Message:
    msg.timestamp = t
    return msg


def _whole_log(run_dir: Path, plan: plan_mod.Plan, side: str) -> np.ndarray:
    """The rebuild as it was: the whole log in two dicts, the reference for the whole span at once."""
    from bench.rundata.recording import read_can_log

    rx, clock = Receiver(Codec(), accept=frozenset({"EHA_LVDT", "EHA_MotorSpeedCmd"})), SampleClock()
    lvdt, cmds = {}, {}
    for msg in read_can_log(run_dir):
        got = rx.receive(msg)
        if got is None:
            continue
        name, v, _ = got
        if name == "EHA_LVDT":
            lvdt[clock.update(int(v["Sample"]))] = float(v["Position"])
        else:
            cmds.setdefault(clock.nearest(int(v["EchoSample"])), float(v["SpeedCmd"]) if v["Enable"] else 0.0)
    ks = np.array(sorted(lvdt), dtype=np.int64)
    cmd, y = np.array([cmds.get(int(k), np.nan) for k in ks]), np.array([lvdt[int(k)] for k in ks])
    if side == "controller":
        t = np.full((ks.size, len(CONTROLLER_COLUMNS)), np.nan)
        c = {n: i for i, n in enumerate(CONTROLLER_COLUMNS)}
        ref = reference_table(plan.reference, int(ks[-1] - ks[0]) + 1, 1.0 / plan.plant.io_hz)[ks - ks[0], 0]
        t[:, c["k"]], t[:, c["x_ref"]], t[:, c["y_lvdt"]], t[:, c["motor_cmd"]] = ks, ref, y, cmd
        return t[~np.isnan(cmd)]
    t = np.full((ks.size, len(PLANT_COLUMNS)), np.nan)
    p = {n: i for i, n in enumerate(PLANT_COLUMNS)}
    t[:, p["k"]], t[:, p["x"]], t[:, p["motor_cmd"]], t[:, p["latency_us"]] = ks, y, cmd, -1.0
    return t


@pytest.fixture
def small_chunks(monkeypatch):
    """Chunks of a few hundred rows, so a 3,000-sample log crosses many chunk and flush boundaries."""
    monkeypatch.setattr(external, "BUS_CHUNK_ROWS", 256)
    monkeypatch.setattr(tt, "FLUSH_ROWS", 300)
    monkeypatch.setattr(tt, "LATE_SLACK", 40)


@pytest.mark.parametrize("reference", [{"kind": "seed"}, {"kind": "square", "amplitude_m": 0.005, "period_s": 1.0,
                                                           "tau_s": 0.05}])
@pytest.mark.parametrize("side", ["controller", "plant"])
def test_the_side_rebuilt_chunk_by_chunk_is_the_whole_log_rebuild(tmp_path, small_chunks, side, reference):
    _write_log(tmp_path)
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d.update(reference=reference)
    plan = plan_mod.from_dict(d)
    want = _whole_log(tmp_path, plan, side)
    assert want.shape[0] > 2000 and (side == "plant" or np.isnan(want[:, 0]).sum() == 0)
    n = external.rebuild(tmp_path, plan, side)
    got = np.load(tmp_path / tt.FILES[side])
    assert n == want.shape[0]
    np.testing.assert_array_equal(got, want)  # bit for bit, NaN where the bus cannot tell
    assert not list(tmp_path.glob(".bus-*"))  # the bus tables were temporary


def test_a_rigs_tables_are_kept_to_the_planned_window(tmp_path, small_chunks):
    """External plant: the rig ran before and after the run; both tables keep the run's samples."""
    _write_log(tmp_path)
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d.update(external="plant", duration_s=2.0, transient_s=0.5)
    plan = plan_mod.from_dict(d)
    c = {n: i for i, n in enumerate(CONTROLLER_COLUMNS)}
    ctrl = np.full((N, len(CONTROLLER_COLUMNS)), 0.0)
    ctrl[:, c["k"]] = np.arange(FIRST + 300, FIRST + 300 + N)
    tt.write(tmp_path, {"plant": np.zeros((0, len(PLANT_COLUMNS))), "controller": ctrl})
    external.replace_side(tmp_path, plan)
    tables = tt.Tables(tmp_path)
    whole = _whole_log(tmp_path, plan, "plant")
    window = (FIRST + 300, FIRST + 300 + 2000)
    np.testing.assert_array_equal(tables.load("plant"), whole[(whole[:, 0] >= window[0]) & (whole[:, 0] < window[1])])
    np.testing.assert_array_equal(tables.load("controller"), ctrl[ctrl[:, 0] < window[1]])


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_streamed_reference_is_rebuilt_as_the_projects_controller_followed_it(runs_dir):
    """An external controller's x_ref for reference.kind = "stream" is the demand the bench streamed
    through the plan's prefilter (it was all zeros): rebuilt from the bus log of a run of the
    project's own controller, it matches what that controller reported it tracked."""
    from bench.session import Session

    d = plan_mod.load("streamed-square").to_dict()
    d.pop("resolved")
    d.update({"duration_s": 2.0, "transient_s": 0.5, "criteria": [],
              "demand": {**d["demand"], "period_s": 1.0}})  # two edges inside the run
    plan = plan_mod.from_dict(d)
    rec = Session(plan, runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    own = tt.Tables(rec.run_dir, tt.FILES).read("controller", 0, 1 << 30)
    external.rebuild(rec.run_dir, plan, "controller")
    rebuilt = tt.Tables(rec.run_dir, tt.FILES).read("controller", 0, 1 << 30)
    c = CONTROLLER_COLUMNS.index("x_ref")
    k = CONTROLLER_COLUMNS.index("k")
    common, i, j = np.intersect1d(own[:, k], rebuilt[:, k], return_indices=True)
    assert common.size > 1500
    assert np.ptp(own[i, c]) > 0.015  # the square's edges are in the run
    np.testing.assert_allclose(rebuilt[j, c], own[i, c], atol=1e-6)
