"""Lockstep is deterministic: under load and (with recoveries) when pacing frames are lost."""

from __future__ import annotations

import json
import time

import can
import cantools
import pytest

from bench.nodes import demand
from bench.plans import plan as plan_mod
from bench.session import Session
from protocols.codec import DBC_PATH, Codec, Receiver
from protocols.e2e import MAX_REPEATS, Verdict


def _lvdt(db: cantools.database.Database, sample: int, repeat: int, counter: int) -> can.Message:
    """An LVDT frame packed by cantools from the DBC and protected by autosar-e2e (not our codec)."""
    p01 = pytest.importorskip("e2e.p01", reason="autosar-e2e is a dev dependency")
    m = db.get_message_by_name("EHA_LVDT")
    data = bytearray(m.encode({"E2E_CRC": 0, "E2E_Counter": (counter - 1) % 15, "SensorOK": 1, "Repeat": repeat,
                               "Sample": sample & 0xFFFF, "Position": 1e-3}))
    p01.e2e_p01_protect(data, m.frame_id, data_id_mode=p01.E2E_P01_DATAID_BOTH, length=m.length)  # counter + 1
    assert data[1] & 0x0F == counter
    return can.Message(arbitration_id=m.frame_id, data=bytes(data), is_extended_id=False)


def test_a_repeat_is_neither_a_duplicate_nor_a_freeze_and_is_bounded():
    db = cantools.database.load_file(DBC_PATH)
    rx = Receiver(Codec(), accept=frozenset({"EHA_LVDT"}))

    def verdict(msg: can.Message) -> Verdict | None:
        got = rx.receive(msg)
        return got[2] if got is not None else None

    k = 65534  # across the 16-bit wrap
    assert verdict(_lvdt(db, k, 0, 3)) is Verdict.OK
    again = _lvdt(db, k, 1, 4)
    assert verdict(again) is Verdict.REPEAT  # same sample, Repeat set, next alive counter
    assert verdict(again) is None  # the same bytes twice: a duplicate, not another repeat
    assert verdict(_lvdt(db, k, 0, 5)) is None  # the gateway's freeze: fresh counter, no Repeat: a duplicate
    assert [verdict(_lvdt(db, k, 1, c)) for c in (6, 7, 8)] == [Verdict.REPEAT] * (MAX_REPEATS - 1) + [None]
    assert verdict(_lvdt(db, k + 2, 1, 9)) is Verdict.LOST  # k+1's original and k+2's original lost
    st = rx.stats["EHA_LVDT"]
    assert (st.repeated, st.duplicate, st.lost) == (MAX_REPEATS, 3, 2), st


def _streamed(first_sample: int = 0) -> plan_mod.Plan:
    return plan_mod.load("streamed-square").with_overrides(duration_s=3.0, transport_text="virtual",
                                                           first_sample=first_sample)


def test_a_streamed_demand_in_lockstep_is_never_late_and_the_run_repeats_with_a_starved_streamer(runs_dir,
                                                                                                  monkeypatch):
    """The controller waits for the demand of its sample as it waits for the LVDT (the plant waits
    for the controller): a streamer thread that falls behind its lead (what a busy core does to
    it, here on purpose: 0.3 s stalls) changes nothing, also with the counters crossing 2**32."""
    base = Session(_streamed(0), runs_dir, progress=False, run_id="steady").run()
    send = demand.DemandStreamer._send

    def starved(self: demand.DemandStreamer, k: int) -> None:
        if k % 500 == 0 and self.sent > demand.LEAD:
            time.sleep(0.3)
        send(self, k)

    monkeypatch.setattr(demand.DemandStreamer, "_send", starved)
    first = 2**32 - 1500
    stalled = Session(_streamed(first), runs_dir, progress=False, run_id="starved").run()
    for rec in (base, stalled):
        assert rec.error == "" and rec.verdict == "PASS", rec.error
        assert rec.metrics["demand_late"] == 0 and rec.metrics["demand_received"] >= 3000, rec.metrics
    for key in ("tracking_rms_m", "tracking_max_m", "steady_state_rms_m", "joined_rows"):
        assert base.metrics[key] == stalled.metrics[key], key


def _dropping(drops: bool) -> plan_mod.Plan:
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d.update(transport="virtual", gateway=True, duration_s=3.0, transient_s=1.0, seed=5, criteria=[
        {"metric": "tracking_rms_after_transient_m", "max": 1e-4, "description": "tracks"}])
    if drops:  # both pacing frames, each way: the answer (plant side) and the sample (controller side)
        d["events"] = [{"at_s": 0.5, "target": "bus", "action": "fault", "name": "drop", "value": 0.002,
                        "duration_s": 2.0, "frame": f, "direction": side}
                       for f, side in (("EHA_MotorSpeedCmd", "to_plant"), ("EHA_LVDT", "to_controller"))]
    return plan_mod.from_dict(d)


def test_lost_pacing_frames_in_lockstep_are_recovered_and_the_run_passes_unchanged(runs_dir):
    """The plant re-sends an unanswered sample (Repeat set, next alive counter); the controller
    answers a repeat with the command it already computed: the trajectory is the one without
    drops, value for value, and every drop is counted by its receiver and recovered."""
    clean = Session(_dropping(False), runs_dir, progress=False, run_id="clean").run()
    lossy = Session(_dropping(True), runs_dir, progress=False, run_id="lossy").run()
    for rec in (clean, lossy):
        assert rec.error == "" and rec.verdict == "PASS", (rec.error, [j for j in rec.judgements])
    plant = json.loads((lossy.run_dir / "plant.report.json").read_text())
    ctrl = json.loads((lossy.run_dir / "controller.report.json").read_text())
    sides = json.loads((lossy.run_dir / "gateway.report.json").read_text())["sides"]
    dropped = sides["to_plant"]["dropped"] + sides["to_controller"]["dropped"]
    assert sides["to_plant"]["dropped"] >= 1 and sides["to_controller"]["dropped"] >= 1, sides
    assert plant["lockstep"]["recoveries"] >= dropped, (plant["lockstep"], dropped)
    assert ctrl["answers_repeated"] >= sides["to_plant"]["dropped"]  # answered again, not recomputed
    clean_ctrl = json.loads((clean.run_dir / "controller.report.json").read_text())
    assert ctrl["commands_sent"] == clean_ctrl["commands_sent"]  # one computation per sample, repeats or not
    assert lossy.metrics["bus_drop_detected"] >= 1.0  # each loss still seen by its receiver's E2E check
    assert ctrl["rx"]["frames"]["EHA_LVDT"]["duplicate"] == 0  # a repeat is not a duplicate
    for key in ("tracking_rms_m", "tracking_max_m", "joined_rows"):
        assert clean.metrics[key] == lossy.metrics[key], key
