"""Counters and time across their wrap points: the 4-bit E2E alive counter, the 16-bit sample
counter on the wire and the run's sample index beyond 2**16, 2**24 and 2**32 (`--first-sample`)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.plans import plan as plan_mod
from bench.rundata import stream as telemetry_stream
from bench.rundata.tables import resolver
from bench.session import Session
from plant_emulator.node import PlantNode, PlantRates
from plant_emulator.params import load_preset
from protocols.codec import Codec, Receiver
from protocols.e2e import COUNTER_MODULUS, SampleClock, SequenceChecker, Verdict
from protocols.runtime.mavlink import TelemetryRing, dialect, stream

WRAPS = [2**16 - 40, 2**24 - 40, 2**32 - 40, 2**40 + 5, 2**48 - 2**17]


@pytest.mark.parametrize("origin", WRAPS)
def test_the_sample_clock_unwraps_from_its_origin_across_every_wrap(origin):
    clock = SampleClock(origin=origin)
    assert clock.nearest(origin & 0xFFFF) == origin  # a demand sent before the first LVDT frame
    for k in range(origin, origin + 200_000, 7):  # three 16-bit wraps, steps of 7 (gaps)
        assert clock.update(k & 0xFFFF) == k
    k = clock.k
    assert clock.nearest((k - 3) & 0xFFFF) == k - 3 and clock.nearest((k + 20) & 0xFFFF) == k + 20


def test_a_gap_across_the_16_bit_wrap_is_counted_exactly_and_a_step_back_is_not_a_gap():
    chk = SequenceChecker(modulus=65536, max_gap=100)
    assert chk.check(65534) is Verdict.OK and chk.check(65535) is Verdict.OK
    assert chk.check(2) is Verdict.LOST and chk.stats.lost == 2  # 0 and 1 lost across the wrap
    assert chk.check(1) is Verdict.REORDERED and chk.check(2) is Verdict.DUPLICATE and chk.stats.lost == 2


def test_the_alive_counter_wraps_at_15_and_a_receiver_sees_no_gap_over_many_wraps():
    codec = Codec()
    rx = Receiver(codec, accept=frozenset({"EHA_PlantStatus"}))
    counters = []
    for _ in range(10 * COUNTER_MODULUS + 3):
        msg = codec.encode("EHA_PlantStatus", {"Mode": 1})
        counters.append(msg.data[1] & 0x0F)
        assert rx.receive(msg) is not None
    assert max(counters) == COUNTER_MODULUS - 1 and counters[COUNTER_MODULUS] == 0
    st = rx.stats["EHA_PlantStatus"]
    assert st.lost == st.duplicate == st.reordered == 0 and st.accepted == len(counters)
    codec.encode("EHA_PlantStatus", {"Mode": 1})  # one frame lost on the way, across a wrap
    rx.receive(codec.encode("EHA_PlantStatus", {"Mode": 1}))
    assert st.lost == 1


@pytest.mark.parametrize("k", [2**24 + 1, 2**32 + 1, 2**48 - 1])
def test_the_sample_index_crosses_mavlink_exactly_beyond_float32(k):
    ring = TelemetryRing(4)
    for i in range(3):
        r = ring.row()
        r[:] = (k + i, 1.5, -2.0, 3.0)
        ring.commit()
    mav = dialect().MAVLink(None, srcSystem=2)
    (sample, n, values), = list(stream.batches(ring))
    wire = mav.eha_telemetry_encode(sample, 0, 0, n, 3, values).pack(mav)
    got = dialect().MAVLink(None).parse_char(wire)
    _, rows = stream.decode(got)
    assert [int(x) for x in rows[:, 0]] == [k, k + 1, k + 2]
    assert any(int(np.float32(x)) != x for x in (k, k + 1, k + 2))  # float32 would have misread one


def _plant(first: int) -> PlantNode:
    return PlantNode(load_preset("seed-table1"), PlantRates(1000.0, 10, 100.0, 100.0, 10.0), seed=3, first_sample=first)


def test_a_plant_started_near_2_to_the_32_lives_the_same_run_as_one_started_at_0():
    a, b = _plant(0), _plant(2**32 - 300)
    names_a, names_b, raw = [], [], []
    for i in range(1000):
        fa, fb = a.frames(), b.frames()
        names_a.append([a.codec.by_id[m.arbitration_id].name for m in fa])
        names_b.append([b.codec.by_id[m.arbitration_id].name for m in fb])
        raw.append(int(b.codec.decode_raw(fb[0].arbitration_id, fb[0].data)["Sample"]))
        for n in (a, b):
            n.cmds[:] = 50.0 * np.sin(i / 50.0)
            n.advance(n.cmds)
    assert names_a == names_b  # the frame rates keep their phase to the run's start
    assert np.array_equal(a.state, b.state) and a.t == b.t == 1.0
    assert b.sample == 2**32 + 700 and raw[301] == 1 and raw[299] == 65535
    assert b.counters()["samples"] == a.counters()["samples"] == 1000


def _plan(name: str, first_sample: int) -> plan_mod.Plan:
    return plan_mod.load(name).with_overrides(duration_s=3.0, transport_text="virtual", first_sample=first_sample)


def test_a_lockstep_run_across_2_to_the_32_matches_the_run_from_0(runs_dir):
    """The controller's and the plant's counters cross 2**32 and three 16-bit wraps in 3 s; the
    run is the one from sample 0, value for value (events, duration and metrics stay run-relative)."""
    first = 2**32 - 1500
    recs = [Session(_plan("seed-sine", k), runs_dir, progress=False, run_id=f"first-{k}").run() for k in (0, first)]
    for rec in recs:
        assert rec.error == "" and rec.verdict == "PASS", rec.error
        assert rec.metrics["samples_missing"] == 0 and rec.metrics["joined_rows"] == 3000, rec.metrics
    a, b = recs
    assert b.plan["first_sample"] == first
    # the stream kept compact beside the tables: its blocks read back through them
    streamed, _ = telemetry_stream.read(b.run_dir / telemetry_stream.FILE_NAME, resolver(b.run_dir))
    npy = np.load(b.run_dir / "telemetry_plant.npy")
    assert np.array_equal(np.unique(streamed["plant"], axis=0), npy)  # run-relative indices on disk as well
    for key in ("tracking_rms_m", "tracking_max_m", "joined_rows"):
        assert a.metrics[key] == b.metrics[key], key
