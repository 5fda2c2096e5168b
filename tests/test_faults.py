"""Scheduled faults: each applied at its sample, detected, recorded and judged."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.errors import PlanError
from bench.plans import plan as plan_mod
from bench.session import Session
from plant_emulator.node import F_SENSOR, PlantNode, PlantRates
from plant_emulator.params import load_preset
from protocols.codec import Codec
from protocols.nodeevents import EventCode
from protocols.schedule import ACTIONS, TARGETS, Schedule, ScheduledEvent
from tests.conftest import needs_isolated


def _plant(*events: ScheduledEvent) -> PlantNode:
    return PlantNode(load_preset("seed-table1"), PlantRates(), schedule=Schedule(list(events)))


def _run(node: PlantNode, n: int, w: float = 20.0) -> list[dict[str, dict[str, float]]]:
    codec, out = Codec(), []
    for _ in range(n):
        frames = {codec.by_id[m.arbitration_id].name: codec.decode_raw(m.arbitration_id, m.data) for m in node.frames()}
        out.append(frames)
        node.advance(np.full(node.rates.substeps, w))
    return out


def _lvdt(frames: list[dict]) -> np.ndarray:
    return np.array([f["EHA_LVDT"]["Position"] for f in frames])


@pytest.mark.parametrize(("name", "value"), [("lvdt_offset", 1e-3), ("lvdt_drift", 0.01), ("lvdt_noise", 1e-4)])
def test_lvdt_faults_change_the_reading_not_the_piston(name, value):
    clean, faulty = _plant(), _plant(ScheduledEvent(100, "plant", "fault", name, value))
    a, b = _lvdt(_run(clean, 300)), _lvdt(_run(faulty, 300))
    assert np.array_equal(a[:100], b[:100])  # applied from the frame of sample 100 on
    assert np.array_equal(clean.state, faulty.state)  # the actuator itself is untouched
    d = b[150:] - a[150:]
    if name == "lvdt_offset":
        assert np.allclose(d, value, atol=2e-8)
    elif name == "lvdt_drift":
        assert d[-1] == pytest.approx(value * (299 - 100) / 1000, rel=0.02) and np.all(np.diff(d) >= -2e-8)
    else:
        assert 0.5 * value < d.std() < 2 * value
    (ev,) = faulty.events
    assert (ev.code, ev.sample, ev.text) == (EventCode.EVENT_APPLIED, 100, f"ev 100 plant fault {name}")
    assert ev.fields == {"target": TARGETS.index("plant"), "action": ACTIONS.index("fault"), "value": pytest.approx(value)}


def test_lvdt_stuck_freezes_and_clears_after_its_duration():
    node = _plant(ScheduledEvent(100, "plant", "fault", "lvdt_stuck", duration_samples=50))
    y = _lvdt(_run(node, 300))
    assert np.all(y[100:150] == y[99]) and y[150] != y[99]  # frozen at the last reading, then live again
    assert [(e.code, e.sample, e.text) for e in node.events] == [
        (EventCode.EVENT_APPLIED, 100, "ev 100 plant fault lvdt_stuck"),
        (EventCode.EVENT_APPLIED, 150, "ev 150 plant clear lvdt_stuck")]


def test_failed_sensors_say_so_in_their_frames():
    node = _plant(ScheduledEvent(10, "plant", "fault", "lvdt_fail"), ScheduledEvent(10, "plant", "fault", "pressure_fail"))
    frames = _run(node, 40)
    assert frames[5]["EHA_LVDT"]["SensorOK"] == 1 and frames[20]["EHA_LVDT"]["SensorOK"] == 0
    assert "EHA_Pressures" in frames[0] and not any("EHA_Pressures" in f for f in frames[11:])
    assert node.fault_flags & F_SENSOR


@pytest.mark.parametrize(("name", "value"), [("speed_limit", 5.0), ("dead_zone", 50.0), ("stall", 0.0),
                                             ("force", 2000.0)])
def test_actuator_faults_change_the_motion(name, value):
    clean, faulty = _plant(), _plant(ScheduledEvent(100, "plant", "fault", name, value))
    _run(clean, 400, w=20.0)
    _run(faulty, 400, w=20.0)
    x_clean, x_faulty = clean.state[0], faulty.state[0]
    if name == "force":  # a force opposing the motion slows it a little (the pump is stiff)
        assert x_faulty < x_clean
    else:
        assert x_faulty < 0.6 * x_clean


def test_plans_reject_bad_events_naming_the_field():
    base = plan_mod.load("seed-sine").to_dict()
    base.pop("resolved")
    for ev, msg in [({"at_s": 1.0, "target": "plant", "action": "fault", "name": "nope"}, r"events\[0\]\.name"),
                    ({"at_s": 1.0, "target": "moon", "action": "fault"}, r"events\[0\]\.target"),
                    ({"at_s": 99.0, "target": "plant", "action": "fault", "name": "stall"}, r"within the run"),
                    ({"target": "plant", "action": "fault", "name": "stall"}, "exactly one of at_s or at_sample"),
                    ({"at_s": 1.0, "target": "plant", "action": "fault", "name": "stall", "colour": 1}, "unknown key")]:
        with pytest.raises(PlanError, match=msg):
            plan_mod.from_dict({**base, "events": [ev]})


def _fault_plan(transport: str, mode: str, duration: float, events: list[dict]) -> plan_mod.Plan:
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d.update(name="fault-test", transport=transport, mode=mode, duration_s=duration, events=events, transient_s=0.5)
    return plan_mod.from_dict(d)


def test_sensor_failure_in_lockstep_is_detected_judged_and_recorded(runs_dir):
    plan = _fault_plan("virtual", "lockstep", 2.0, [
        {"at_s": 0.5, "target": "plant", "action": "fault", "name": "lvdt_fail", "duration_s": 0.2},
        {"at_s": 1.0, "target": "controller", "action": "set_param", "name": "CTRL_KR", "value": 30.0},
    ])
    rec = Session(plan, runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    summary = json.loads((rec.run_dir / "summary.json").read_text())
    crit = {c["metric"]: c for c in summary["criteria"]}
    assert crit["sensor_fault_reaction_s"]["outcome"] == "PASS"
    assert crit["sensor_fault_reaction_s"]["value"] <= 0.002
    assert crit["events_confirmed"]["value"] == 2 and crit["events_confirmed"]["outcome"] == "PASS"
    applied = [(e["source"], e["sample"], e["text"]) for e in summary["events"] if e["code"] == "event_applied"]
    assert applied == [("plant", 500, "ev 500 plant fault lvdt_fail"), ("plant", 700, "ev 700 plant clear lvdt_fail"),
                       ("controller", 1000, "ev 1000 controller set_param CTRL_KR")]


@needs_isolated
@pytest.mark.isolated
def test_killing_the_controller_in_lockstep_is_reported_as_silence_not_a_hang(runs_dir):
    plan = _fault_plan("isolated", "lockstep", 4.0, [{"at_s": 1.0, "target": "controller", "action": "kill"}])
    rec = Session(plan, runs_dir, progress=False).run()
    summary = json.loads((rec.run_dir / "summary.json").read_text())
    crit = {c["metric"]: c for c in summary["criteria"]}
    assert crit["silent_side_reported"]["outcome"] == "PASS", summary
    assert summary["processes"]["controller"]["exit_signal"] == "SIGKILL"
    assert "controller silent" in summary["processes"]["plant"]["exit_reason"]
    assert rec.error == "" and (rec.run_dir / "can.blf").stat().st_size > 0


@needs_isolated
@pytest.mark.isolated
def test_silent_controller_in_real_time_trips_the_watchdog(runs_dir):
    """Function: the watchdog trips and the detection time is measured and judged (its value is
    wall-clock dependent on this VM, so only its presence and the trip are asserted)."""
    plan = _fault_plan("isolated", "realtime", 3.0, [{"at_s": 1.5, "target": "controller", "action": "fault",
                                                      "name": "silence"}])
    rec = Session(plan, runs_dir, progress=False).run()
    summary = json.loads((rec.run_dir / "summary.json").read_text())
    assert "watchdog_detection_s" in summary["metrics"], summary["metrics"].keys()
    assert any(e["code"] == "watchdog_tripped" and e["sample"] > 1500 for e in summary["events"])
    plant = np.load(rec.run_dir / "telemetry_plant.npy")
    assert np.all(plant[plant[:, 0] > 1700, 8] == 0.0)  # motor command zero after the trip


def _bus_event(name: str, frame: str = "", direction: str = "both", value: float = 0.0, **kw: object) -> dict:
    return {"at_s": 0.5, "target": "bus", "action": "fault", "name": name, "frame": frame, "direction": direction,
            "value": value, "duration_s": 0.6, **kw}


@pytest.mark.parametrize(("event", "metric"), [
    (_bus_event("duplicate", "EHA_LVDT", "to_controller", 0.3), "bus_duplicate_detected"),
    (_bus_event("corrupt", "EHA_MotorSpeed", "to_controller", 0.5), "bus_corrupt_detected"),
    (_bus_event("corrupt", "EHA_ControllerStatus", "to_plant", 1.0, burst=3), "bus_corrupt_detected"),
    (_bus_event("reorder", "EHA_MotorSpeed", "to_controller", 0.5), "bus_reorder_detected"),
    (_bus_event("drop", "EHA_Pressures", "to_controller", 0.3), "bus_drop_detected"),
    (_bus_event("freeze_stale", "EHA_MotorSpeed", "to_controller"), "bus_freeze_stale_detected"),
    (_bus_event("flood", direction="to_plant", value=400.0, frame_id=0x7FF), "bus_flood_counted"),
    (_bus_event("silence", direction="to_plant"), "silent_side_reported"),
    (_bus_event("fuzz", value=3000.0), "bus_fuzz_acted_on"),
])
def test_each_bus_fault_is_injected_detected_and_judged(runs_dir, event, metric):
    """Lockstep through the gateway (threads on the in-process bus; the isolated bus runs it as a process)."""
    plan = _fault_plan("virtual", "lockstep", 1.5, [event])
    rec = Session(plan, runs_dir, progress=False).run()
    summary = json.loads((rec.run_dir / "summary.json").read_text())
    crit = {c["metric"]: c for c in summary["criteria"]}
    assert crit[metric]["outcome"] == "PASS", (crit, rec.error)
    if event["name"] == "fuzz":  # neither node crashed, every junk frame counted by a reason
        assert crit["bus_fuzz_counted"]["outcome"] == "PASS" and rec.metrics["bus_fuzz_injected"] > 1000
    assert crit["events_confirmed"]["outcome"] == "PASS"
    assert rec.error == ""
    assert (rec.run_dir / "can_controller_side.blf").stat().st_size > 0  # both sides of the gateway logged


def test_delaying_pacing_frames_in_lockstep_changes_no_recorded_value(runs_dir):
    base = Session(_fault_plan("virtual", "lockstep", 1.0, []), runs_dir, progress=False).run()
    late = Session(_fault_plan("virtual", "lockstep", 1.0, [
        _bus_event("delay", "EHA_MotorSpeedCmd", "to_plant", 0.002, jitter_s=0.001)]), runs_dir, progress=False).run()
    assert late.metrics["bus_delayed"] >= 500
    a, b = (np.load(r.run_dir / "telemetry_plant.npy") for r in (base, late))
    assert np.array_equal(a[:, :9], b[:, :9])  # lockstep: the plant waits, so the values are the same


def test_freeze_with_a_fresh_counter_passes_e2e_and_is_reported_as_applied(runs_dir):
    """A frozen payload with a fresh alive counter and CRC is, by design, invisible to E2E checks on a
    frame sequenced by its alive counter: the gateway counts it; the controller accepts it."""
    rec = Session(_fault_plan("virtual", "lockstep", 1.5, [_bus_event("freeze", "EHA_MotorSpeed", "to_controller")]),
                  runs_dir, progress=False).run()
    assert rec.error == "" and rec.metrics["gateway"]["to_controller"]["frozen"] >= 50
    st = rec.metrics["frames"]["controller"]["EHA_MotorSpeed"]
    assert st["bad_crc"] == 0 and st["duplicate"] == 0 and st["accepted"] >= 140


@needs_isolated
@pytest.mark.isolated
def test_silencing_the_lvdt_in_real_time_times_out_the_controller_and_trips_the_watchdog(runs_dir):
    plan = _fault_plan("isolated", "realtime", 3.0, [{"at_s": 1.5, "target": "bus", "action": "fault",
                                                      "name": "silence", "frame": "EHA_LVDT",
                                                      "direction": "to_controller"}])
    rec = Session(plan, runs_dir, progress=False).run()
    summary = json.loads((rec.run_dir / "summary.json").read_text())
    codes = [e["code"] for e in summary["events"]]
    assert "lvdt_timeout" in codes and "watchdog_tripped" in codes, summary["events"]
    assert "watchdog_detection_s" in summary["metrics"]
    assert summary["processes"]["gateway"]["exit_code"] == 0


@needs_isolated
@pytest.mark.isolated
def test_the_shipped_bus_fault_plan_passes_through_a_gateway_process(runs_dir):
    """plans/fault-bus.toml through hil-bench: the gateway is a process on two isolated buses, where
    every socket gets its own frames back (its injected junk must not be forwarded as a node's)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "-m", "bench", "run", "fault-bus", "--transport", "isolated", "--quiet",
                        "--runs-dir", str(runs_dir)], capture_output=True, text=True, timeout=110, cwd=root)
    (run_dir,) = runs_dir.iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert r.returncode == 0 and summary["verdict"] == "PASS", summary["criteria"]
    assert summary["processes"]["gateway"]["exit_code"] == 0
    sides = summary["metrics"]["gateway"]
    assert sides["to_plant"]["flooded"] > 100 and sides["to_controller"]["fuzzed"] > 100
    for name in ("can.blf", "can_controller_side.blf"):
        assert (run_dir / name).stat().st_size > 0


def _timeline(marks: dict[int, int], frame: str, key: str) -> list:
    return [[k, {frame: {key: n}}] for k, n in sorted(marks.items())]


def test_a_window_settles_past_a_following_fault_that_counts_elsewhere_but_never_into_a_rival():
    """Freeze 700-900, fuzz from 900: the last frozen frame, counted by the plant at sample 901 (the
    lane's emulated guest), is the freeze's. Corrupt 700-900, fuzz from 900: a CRC failure from 900 on
    is the fuzzer's (its random frames fail the CRC), never the corruption's."""
    from types import SimpleNamespace

    from bench.judging.reactions import _bus_metrics

    def ev(name: str, sample: int, frame: str = "EHA_ControllerStatus") -> SimpleNamespace:
        return SimpleNamespace(target="bus", action="fault", name=name, sample=sample, duration_samples=200,
                               frame=frame if name != "fuzz" else "", direction="to_plant" if name != "fuzz" else "both")

    def reports(done: str, n_done: int, counted: str, total: int, marks: dict[int, int]) -> dict:
        """The gateway did `n_done` of `done` to EHA_ControllerStatus; the plant counted it as `counted`."""
        frame = "EHA_ControllerStatus"
        return {"gateway": {"report": {"sides": {"to_plant": {done: n_done}}}},
                "plant": {"report": {"rx": {"frames": {frame: {counted: total}},
                                            "timeline": _timeline(marks, frame, counted)}}}}

    # three frames frozen; the plant counted two by its mark at 900 and the third by 950
    freeze = reports("frozen", 3, "duplicate", 3, {650: 0, 700: 0, 900: 2, 950: 3, 1100: 3})
    m = _bus_metrics([ev("freeze_stale", 700), ev("fuzz", 900)], freeze)
    assert m["bus_freeze_stale_detected"] == 1.0, m
    # corrupt: 3 spoiled, all counted by 900; the fuzzer's CRC failures after 900 are not the corruption's
    corrupt = reports("corrupted", 3, "bad_crc", 40, {650: 0, 700: 0, 900: 3, 950: 20, 1100: 40})
    m = _bus_metrics([ev("corrupt", 700), ev("fuzz", 900)], corrupt)
    assert m["bus_corrupt_detected"] == 1.0, m
    # and a freeze followed at once by a duplicate fault on the same frame: the duplicate's counts stay its own
    m = _bus_metrics([ev("freeze_stale", 700), ev("duplicate", 900)],
                     {**freeze, "gateway": {"report": {"sides": {"to_plant": {"frozen": 2, "duplicated": 1}}}}})
    assert m["bus_freeze_stale_detected"] == 1.0, m
