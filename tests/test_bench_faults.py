"""The bench's own timing faults are found, marked and kept apart from the device's judgement
(issue 16): pure functions on made-up rows, the verdict on a synthetic run, and a real-time
session whose plant is stopped for 100 ms (SIGSTOP, SIGCONT) on the isolated bus."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bench.core.outcomes import RunOutcome
from bench.errors import PlanError
from bench.judging import stalls as bf
from bench.judging.metrics import METRICS
from bench.plans import plan as plan_mod
from bench.rundata.stream import TelemetryStore
from bench.session.verdict import Evidence, judge
from protocols.telemetry import CONTROLLER, CONTROLLER_COLUMNS, PLANT, PLANT_COLUMNS
from tests.conftest import needs_isolated


def test_faults_are_found_by_kind_in_the_plant_rows():
    k = np.array([0, 1, 2, 3, 10, 11, 12, 20, 21, 22, 24])
    late = np.array([0, 0, 3500, 0, 7200, 0, 0, 100, 0, 2900.0, 1500])  # us at 1 kHz, bound 3 periods = 3000 us
    found = bf.faults_in(k, late, 1e-3, 3.0)
    assert [(f.first, f.last, f.kind, f.swallowed) for f in found] == [
        (2, 2, bf.LATE, 0),  # late beyond the bound
        (4, 10, bf.STALL, 6),  # 6 samples never sent, the row after late by about that: the plant stalled
        (13, 20, bf.TELEMETRY_LOST, 7),  # a gap the plant was not late for: rows lost on the way
    ]  # 2900 us is inside the bound, and so is one period swallowed 1.5 ms late (jitter, never sent): not faults
    wins = bf.windows(found, settle_samples=1, k_last=20)
    assert [(w.first, w.last) for w in wins] == [(2, 11), (13, 20)]  # 2..3 and 4.. touch: merged; clipped at the end
    assert bf.covered(0, 22, wins) == 18 and bf.covered(5, 14, wins) == 9
    assert bf.mask(k, wins).tolist() == [False, False, True, True, True, True, False, True, False, False, False]
    # the live scanner sees the same faults batch by batch
    live = bf.LiveScanner(1e-3, bf.Tolerance())
    rows = np.column_stack([k, late])
    seen = live.feed(rows[:5], 0, 1) + live.feed(rows[5:], 0, 1) + live.feed(rows[5:], 0, 1)  # a batch twice
    assert seen == found


def test_the_plan_key_has_documented_defaults_and_is_checked():
    p = plan_mod.load("smoke-realtime")
    assert p.bench_faults == {"max_fraction": bf.MAX_FRACTION, "late_periods": bf.LATE_PERIODS, "settle_s": bf.SETTLE_S}
    d = p.to_dict()
    d.pop("resolved")
    d["bench_faults"] = {"max_fraction": 2.0}
    with pytest.raises(PlanError, match=r"bench_faults\.max_fraction: expected 0 to 1, got 2\.0"):
        plan_mod.from_dict(d)
    d["bench_faults"] = {"max_fraktion": 0.1}
    with pytest.raises(PlanError, match=r"bench_faults\.max_fraktion: unknown key"):
        plan_mod.from_dict(d)
    # every per-sample metric has its outside form, declared so a plan can name it
    for name in ("tracking_rms_after_transient_m", "tracking_max_m", "plant_lateness_p99_us", "samples_missing"):
        assert name + bf.OUTSIDE in METRICS


def _synthetic(run_dir: Path, n: int = 4000, stall_at: int = 2500, swallowed: int = 100) -> TelemetryStore:
    """A real-time run at 1 kHz tracking perfectly but for a plant stall: error 50 um after it."""
    k = np.concatenate([np.arange(stall_at), np.arange(stall_at + swallowed, n)]).astype(float)
    plant = np.zeros((k.size, len(PLANT_COLUMNS)))
    ctrl = np.zeros((k.size, len(CONTROLLER_COLUMNS)))
    plant[:, 0] = ctrl[:, 0] = k
    ref = 1e-3 * np.sin(k * 1e-3)
    ctrl[:, CONTROLLER["x_ref"]] = ctrl[:, CONTROLLER["y_lvdt"]] = ref
    hit = (k >= stall_at + swallowed) & (k < stall_at + swallowed + 50)
    plant[:, PLANT["x"]] = ref + np.where(hit, 50e-6, 0.0)
    plant[:, PLANT["lateness_us"]] = 100.0
    plant[k == stall_at + swallowed, PLANT["lateness_us"]] = swallowed * 1000.0 + 300.0
    store = TelemetryStore()
    store.sink(1, "plant", 0, 0, plant)
    store.sink(2, "controller", 0, 0, ctrl)
    run_dir.mkdir()
    return store


def _plan(max_fraction: float) -> plan_mod.Plan:
    d = plan_mod.load("smoke-realtime").to_dict()
    d.pop("resolved")
    d.update(duration_s=4.0, bench_faults={"max_fraction": max_fraction}, criteria=[
        {"metric": "tracking_max_after_transient_m", "max": 1e-6},
        {"metric": "tracking_max_after_transient_m" + bf.OUTSIDE, "max": 1e-6}])
    return plan_mod.from_dict(d)


@pytest.mark.parametrize("max_fraction", [0.5, 0.01])
def test_a_stall_is_excluded_beside_the_full_judgement_and_too_many_make_the_run_invalid(tmp_path, max_fraction):
    ev = Evidence(_plan(max_fraction), tmp_path / "run", _synthetic(tmp_path / "run"), {}, {}, {}, 0, 0.0)
    events: list = []
    outcome, judgements, m, _, error = judge(ev, None, events)
    (w,) = m["bench_faults"]["windows"]
    # the window: the 100 swallowed samples, the late row after them and the settling time (0.1 s)
    assert (w["first_sample"], w["last_sample"], w["kinds"]) == (2500, 2700, ["stall"])
    assert w["periods_swallowed"] == 100
    assert m["bench_faults"]["excluded_samples"] == 201 and m["bench_faults"]["samples"] == 4000
    assert m["bench_fault_fraction"] == pytest.approx(201 / 4000)
    assert m["tracking_max_after_transient_m"] == pytest.approx(50e-6)  # all samples: the error is there
    assert m["tracking_max_after_transient_m" + bf.OUTSIDE] == pytest.approx(0.0, abs=1e-12)
    assert m["samples_missing"] == 100 and m["samples_missing" + bf.OUTSIDE] == 0  # the gap is inside the window
    assert [e.sample for e in events if e.code == "bench_fault_window"] == [2500]  # never excluded silently
    outcomes = [j["outcome"] for j in judgements]
    if max_fraction == 0.5:  # within tolerance: judged on all samples (FAIL) and, beside, outside the window
        assert outcomes == ["FAIL", "PASS"] and outcome is RunOutcome.FAIL and error == ""
    else:  # the bench shaped this run: INVALID, never a FAIL of the device
        assert outcome is RunOutcome.INVALID
        assert re.search(r"bench faults covered 5\.0[23]% of the samples", error) and "max_fraction = 1%" in error


def _rrd_scalars(path: Path, entity: str) -> list[tuple[int, float]]:
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(path)).stream():
        if str(chunk.entity_path).strip("/") == entity:
            batch = chunk.to_record_batch()
            if "Scalars:scalars" in batch.schema.names:
                out += [(int(s), v[0]) for s, v in zip(batch.column("sample").to_pylist(),
                                                       batch.column("Scalars:scalars").to_pylist())]
    return sorted(out)


def _plant_pid(run_dir: Path) -> int | None:
    """Found as a user finds it: by its command line (a node forked from the fork server shows its own)."""
    out = subprocess.run(["pgrep", "-af", "python.*-m plant_emulator run"], capture_output=True, text=True).stdout
    return next((int(ln.split()[0]) for ln in out.splitlines() if str(run_dir) in ln), None)


@needs_isolated
@pytest.mark.isolated
def test_sigstop_of_the_plant_is_found_marked_and_excluded(runs_dir):
    """The plant stopped for 100 ms mid-run: one stall window found where the telemetry has its gap,
    marked in the events, summary.json and the .rrd, excluded from the outside metrics only; the
    plant integrated the swallowed periods (never sent, not lost on the wire) and its watchdog did
    not blame the controller for the bench's stall. Asserts samples and windows, no wall-clock figure."""
    from bench.session import Session

    d = plan_mod.load("smoke-realtime").to_dict()
    d.pop("resolved")
    # max_fraction 1: this shared machine stalls on its own too; INVALID is tested above, here the window
    d.update(name="sigstop-plant", duration_s=5.0, transport="isolated", bench_faults={"max_fraction": 1.0})
    session = Session(plan_mod.from_dict(d), runs_dir, progress=False)
    stopped: dict[str, int] = {}

    def stop_the_plant() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not any(e.code == "started" for e in session.events):
            time.sleep(0.02)
        pid = _plant_pid(session.run_dir)
        if pid is None:
            return
        time.sleep(1.5)  # past the transient
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.1)
        os.kill(pid, signal.SIGCONT)
        stopped["pid"] = pid

    helper = threading.Thread(target=stop_the_plant, daemon=True)
    helper.start()
    rec = session.run()
    helper.join(5)
    assert stopped, "the plant never got going"
    summary = json.loads((rec.run_dir / "summary.json").read_text())
    m = summary["metrics"]
    bfm = m["bench_faults"]
    plant = np.load(rec.run_dir / "telemetry_plant.npy")
    ctrl = np.load(rec.run_dir / "telemetry_controller.npy")
    # the stop: the plant's longest gap in samples, never sent; the rows on both sides of it are there
    k = plant[:, 0].astype(int)
    i = int(np.argmax(np.diff(k)))
    first, after = k[i] + 1, k[i + 1]
    assert after - first >= 50  # 100 ms at 1 kHz; the exact count is the machine's
    # found and marked: a stall window holding the whole gap and the row after it
    (w,) = [w for w in bfm["windows"] if w["first_sample"] <= first and w["last_sample"] >= after]
    assert "stall" in w["kinds"] and w["periods_swallowed"] >= after - first
    events = summary["events"]
    assert any(e["code"] == "bench_fault_window" and e["sample"] == w["first_sample"] for e in events)
    assert any(e["code"] == "bench_fault" and e["sample"] == first and e["fields"]["kind"] == "stall"
               for e in events)  # seen live, as it happened
    assert any(e["source"] == "plant" and e["code"] == "stall" and e["sample"] == first
               and e["fields"]["swallowed"] >= 50 for e in events), events
    marks = dict(_rrd_scalars(rec.run_dir / "recording.rrd", "bench_faults"))
    assert marks[w["first_sample"]] == 1.0 and marks[w["last_sample"]] == 1.0
    # counted apart: never sent (stalls beyond the bound are in windows; a period or two is jitter) and
    # lost on the wire: the controller's sequence gaps less what was never sent (0 is the target; a
    # heavily loaded 2-core machine can drop frames at a descheduled receiver, so it is not asserted)
    assert m["lvdt_never_sent"] >= sum(x["periods_swallowed"] for x in bfm["windows"]) >= after - first
    lvdt_gaps = m["frames"]["controller"]["EHA_LVDT"]["lost"]
    assert m["lvdt_lost_on_wire"] == lvdt_gaps - m["lvdt_never_sent"] >= 0
    assert m["commands_lost_on_wire"] == m["frames"]["plant"]["EHA_MotorSpeedCmd"]["lost"]
    # the modelling choice after a stall: the plant integrated the lost time and its watchdog did not
    # count the bench's stall against the controller (MODEL.md)
    # (elsewhere a loaded machine may stall the controller itself: then the watchdog trips, as it should)
    trips = [e["sample"] for e in events if e["source"] == "plant" and e["code"] == "watchdog_tripped"]
    assert not [t for t in trips if first <= t <= after + 5], (trips, first, after)
    row = {int(r[0]): r for r in plant}
    before, resumed = row[first - 1], row[after]
    # the first period after the stall applies what waited on the bus: the controller's last output
    # before the stop (as the CAN frame carries it: 1e-5 rad/s steps; which one arrived last is the
    # machine's), or, when the stop outlasted its LVDT timeout, its zero command, the device's correct
    # reaction, which it announced as an lvdt_timeout event inside the window
    applied = resumed[PLANT["motor_cmd"]]
    recent = (ctrl[:, 0] >= first - 200) & (ctrl[:, 0] < first)
    held = ctrl[recent, CONTROLLER["motor_cmd"]]
    assert held.size
    if applied == 0.0:
        assert any(e["source"] == "controller" and e["code"] == "lvdt_timeout" and first - 200 <= e["sample"] <= after
                   for e in events), events
    else:
        assert min(abs(applied - h) for h in held) <= 2e-5, (applied, held)
    dt = (after - first + 1) / 1000.0  # the plant moved on through the swallowed periods
    # the piston went on between its speeds at the two ends (its speed moves one way through the
    # window: toward the held command, or to rest within milliseconds after a zero command; the
    # trapezoid of the two speeds failed that braking case in a CI trial beside the SocketCAN guest)
    dx = resumed[PLANT["x"]] - before[PLANT["x"]]
    v0, v1 = before[PLANT["v"]], resumed[PLANT["v"]]
    lo, hi = min(v0, v1) * dt, max(v0, v1) * dt
    slack = 0.1 * max(abs(lo), abs(hi)) + 2e-6
    assert lo - slack <= dx <= hi + slack, (dx, lo, hi)
    # excluded as said: the outside metric is the metric over the joined samples outside the windows
    common, ip, ic = np.intersect1d(plant[:, 0], ctrl[:, 0], return_indices=True)
    inside = np.zeros(common.shape, dtype=bool)
    for x in bfm["windows"]:
        inside |= (common >= x["first_sample"]) & (common <= x["last_sample"])
    assert inside.any() and not inside.all()
    e = plant[ip, PLANT["x"]] - ctrl[ic, CONTROLLER["x_ref"]]
    assert m["tracking_rms_m" + bf.OUTSIDE] == pytest.approx(float(np.sqrt(np.mean(e[~inside] ** 2))), rel=1e-9)
    assert m["tracking_rms_m"] == pytest.approx(float(np.sqrt(np.mean(e ** 2))), rel=1e-9)
    span = (int(common[0]), int(common[-1]))
    assert bfm["excluded_samples"] == sum(min(x["last_sample"], span[1]) - max(x["first_sample"], span[0]) + 1
                                          for x in bfm["windows"])
    assert bfm["fraction"] == m["bench_fault_fraction"] == bfm["excluded_samples"] / (span[1] - span[0] + 1)
    # the plan's tracking criterion is the outside form (smoke-realtime)
    assert [j["metric"] for j in summary["criteria"]] == ["tracking_rms_after_transient_m" + bf.OUTSIDE]
    report = (rec.run_dir / "report.html").read_text()
    assert "bench-fault windows cover" in report


class _Marks:
    def __init__(self) -> None:
        self.marked: list[tuple[int, str]] = []

    def event(self, sample: int, text: str, level: str = "INFO") -> None:
        self.marked.append((sample, text))


def test_the_supervisor_falling_behind_is_a_bench_fault_found_as_it_happens():
    from bench.session.monitor import Monitor

    d = plan_mod.load("smoke-realtime").to_dict()
    d.pop("resolved")
    logged: list = []
    mon = Monitor(plan_mod.from_dict(d), None, None, _Marks(), False, logged.append)  # type: ignore[arg-type]
    rows = np.zeros((400, len(PLANT_COLUMNS)))
    rows[:, 0] = np.arange(400)
    mon.bench_faults(rows[:200], 0.01, None)  # on time, the plant on time: nothing
    mon.bench_faults(rows[200:], 2 * bf.SUPERVISOR_BEHIND_S, mon.scanner.k_last)  # the monitor woke 2 s late
    assert [(f.first, f.last, f.kind) for f in mon.supervisor_faults] == [(200, 399, bf.SUPERVISOR_BEHIND)]
    assert [(e.code, e.sample, e.fields["kind"]) for e in logged] == [("bench_fault", 200, bf.SUPERVISOR_BEHIND)]
    assert mon.rrd.marked == [(200, "bench fault at sample 200: supervisor fell behind")]

