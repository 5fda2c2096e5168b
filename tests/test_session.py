"""Sessions end to end: plans, processes, recordings, verdicts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest

from bench.errors import PlanError
from bench.plans import plan as plan_mod
from bench.rundata.recording import blf_readable_end, read_can_log
from bench.session import Session, forkserver
from protocols.codec import Codec
from protocols.telemetry import (
    CONTROLLER,
    CONTROLLER_COLUMNS,
    CONTROLLER_TIMING,
    PLANT,
    PLANT_COLUMNS,
    PLANT_TIMING,
    deterministic,
)
from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent


def short_plan(name: str = "seed-sine", duration: float = 3.0, transport: str | None = None) -> plan_mod.Plan:
    return plan_mod.load(name).with_overrides(duration_s=duration, transport_text=transport)


def hil_bench(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


@pytest.mark.parametrize(("patch", "message"), [
    ({"duraton_s": 1.0}, "duraton_s: unknown key"),
    ({"duration_s": "long"}, "duration_s: expected float, got str"),
    ({"mode": "fast"}, "mode: expected 'realtime' or 'lockstep', got 'fast'"),
    ({"plant": {"preset": "nope"}}, "plant preset: expected one of"),
    ({"plant": {"perturbation": {"fc": "x"}}}, r"plant\.perturbation\.fc: expected float, got str"),
    ({"controller": {"kind": "bsc", "k9": 1.0}}, r"controller\.k9: unknown"),
    ({"criteria": [{"metric": "tracking_rms_m"}]}, r"criteria\[0\]: expected a min or a max"),
    ({"transport": "socketcan:a:b"}, "transport: expected socketcan"),
    ({"reference": {"kind": "square", "amplitude": 1}}, r"reference\.amplitude: unknown"),
    ({"duration_s": -3.0}, "duration_s: expected > 0"),
    ({"plant": {"io_hz": 0}}, r"plant\.io_hz: expected 1 to 20000, got 0"),
    ({"plant": {"watchdog_s": 100.0}}, r"plant\.watchdog_s: expected 0\.001 to 10"),
    ({"plant": {"substeps": 0}}, r"plant\.substeps: expected 1 to 1000"),
    ({"external": "both"}, "external: expected 'controller', 'plant'"),
    ({"events": [{"at_s": 1.0, "target": "bus", "action": "fault", "name": "drop", "value": 2.0}]},
     r"events\[0\]\.value: expected a probability"),
    ({"events": [{"at_s": 1.0, "target": "bus", "action": "fault", "name": "drop", "value": 0.5, "frame": "EHA_X"}]},
     r"events\[0\]\.frame: expected a frame of the DBC"),
    ({"reference": {"kind": "stream"}}, "demand: expected a reference table"),
])
def test_bad_plans_are_rejected_with_the_field_named(patch, message):
    data = {"name": "t", "duration_s": 1.0, **patch}
    with pytest.raises(PlanError, match=message):
        plan_mod.from_dict(data)


def test_all_shipped_plans_validate():
    files = plan_mod.plan_files()
    assert len(files) >= 8
    for f in files:
        plan_mod.load(f)


def test_malformed_toml_and_records_name_the_file_and_leave_no_run_folder(runs_dir, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration_s = = 3\n')
    r = hil_bench("run", str(bad), "--runs-dir", str(runs_dir))
    assert r.returncode == 2 and "bad.toml: invalid TOML" in r.stderr
    rec = tmp_path / "record.json"
    rec.write_text('{"plan": {"name": "x", "duration_s": 3, "plant": {"io_hz": "fast"}}}')
    r = hil_bench("run", str(rec), "--runs-dir", str(runs_dir))
    assert r.returncode == 2 and "plant.io_hz: expected float, got str" in r.stderr
    rec.write_text('{"plan": ')
    r = hil_bench("run", str(rec), "--runs-dir", str(runs_dir))
    assert r.returncode == 2 and "invalid JSON" in r.stderr
    assert list(runs_dir.iterdir()) == []


def test_missing_plan_file_leaves_no_run_folder(runs_dir):
    r = hil_bench("run", "no-such-plan", "--runs-dir", str(runs_dir))
    assert r.returncode == 2 and "expected a .toml file" in r.stderr
    assert list(runs_dir.iterdir()) == []


def _check_files(run_dir: Path) -> dict:
    for f in ("record.json", "summary.json", "junit.xml", "can.blf", "recording.rrd"):
        assert (run_dir / f).is_file(), f
    assert not (run_dir / "can.asc").exists() and not (run_dir / "can.log").exists()  # made on demand (export)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["verdict"] in ("PASS", "MARGINAL", "FAIL", "INVALID")  # INVALID: the bench could not measure
    assert summary["exit_code"] == {"PASS": 0, "MARGINAL": 0, "FAIL": 1, "INVALID": 3}[summary["verdict"]]
    for key in ("tracking_rms_m", "tracking_max_m", "tracking_rms_after_transient_m", "tracking_rms_lvdt_m",
                "control_effort_rms_rad_s", "saturation_time_s"):
        assert key in summary["metrics"], key
    return summary


def _rrd_scalars(path: Path, entity: str) -> np.ndarray:
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(str(path)).stream():
        if str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" in batch.schema.names:
            k = batch.column("sample").to_numpy()
            vals = batch.column("Scalars:scalars").to_pylist()
            rows += [(kk, *v) for kk, v in zip(k, vals)]
    return np.array(sorted(rows))


def test_lockstep_over_virtual_in_one_process(runs_dir):
    rec = Session(short_plan(transport="virtual"), runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    summary = _check_files(rec.run_dir)
    assert summary["verdict"] == "PASS"
    # the recording holds exactly the recorded telemetry values
    plant = np.load(rec.run_dir / "telemetry_plant.npy")
    rrd = _rrd_scalars(rec.run_dir / "recording.rrd", "/plant")  # one vector entity per source
    assert rrd.shape[0] == plant.shape[0]
    assert np.array_equal(rrd[:, 1:], plant[:, 1:])


@needs_isolated
@pytest.mark.isolated
def test_lockstep_over_isolated_is_deterministic_and_logs_decode(runs_dir, monkeypatch):
    plan = short_plan(duration=3.0, transport="isolated")
    unplaced = plan.to_dict()
    unplaced.pop("resolved")
    unplaced["cpus"] = {"placement": "off"}
    monkeypatch.setenv(forkserver.LAUNCH_ENV, "fork")
    forkserver.warm()
    a = Session(plan, runs_dir, progress=False).run()
    monkeypatch.setenv(forkserver.LAUNCH_ENV, "exec")
    # the same, nodes not pinned and started as new interpreters, not forked from the warm server
    b = Session(plan_mod.from_dict(unplaced), runs_dir, progress=False).run()
    assert a.error == "" and b.error == "", (a.error, b.error)
    for rec, how in ((a, "fork"), (b, "exec")):
        launched = {e.fields["target"]: e.fields["launch"] for e in rec.events if e.code == "launched"}
        assert launched == {"plant": how, "controller": how}, (rec.run_dir.name, launched)
    cpus = sorted(os.sched_getaffinity(0))
    for rec, want in ((a, cpus[-1:] if len(cpus) >= 2 else cpus), (b, cpus)):  # bench/plans/placement.py
        for name in ("plant", "controller"):
            ran = json.loads((rec.run_dir / f"{name}.report.json").read_text())["scheduling"]["cpus"]
            assert ran == want, (rec.run_dir.name, name, ran, want)
    for name in ("telemetry_plant.npy", "telemetry_controller.npy"):
        ta, tb = np.load(a.run_dir / name), np.load(b.run_dir / name)
        # every column but the wall-clock timing ones (protocols/telemetry.py), the commands included
        cols, timing, motor_cmd = ((PLANT_COLUMNS, PLANT_TIMING, PLANT["motor_cmd"]) if "plant" in name
                                   else (CONTROLLER_COLUMNS, CONTROLLER_TIMING, CONTROLLER["motor_cmd"]))
        keep = deterministic(cols, timing)
        assert motor_cmd in keep and len(keep) == ta.shape[1] - len(timing)
        assert np.array_equal(ta[:, keep], tb[:, keep]), name
    summary = _check_files(a.run_dir)
    # both children end on their own or on SIGTERM, never need SIGKILL, and leave their reports
    for name in ("plant", "controller"):
        assert summary["processes"][name]["exit_code"] == 0, summary["processes"]
        report = json.loads((a.run_dir / f"{name}.report.json").read_text())
        assert report["usage"]["loop_wall_s"] > 0
    assert not [e for e in summary["events"] if "SIGKILL" in e["text"]]
    # replaying the logged LVDT frames into a fresh controller reproduces every logged command
    r = hil_bench("replay", str(a.run_dir), "--json")
    res = json.loads(r.stdout)
    assert r.returncode == 0 and res["first_mismatch"] is None and res["commands_compared"] >= 2999, r.stdout + r.stderr
    codec = Codec()
    r = hil_bench("export", str(a.run_dir), "--format", "asc")
    assert r.returncode == 0 and "frames ->" in r.stdout, r.stdout + r.stderr
    for reader in (can.ASCReader(str(a.run_dir / "can.asc")), can.BLFReader(str(a.run_dir / "can.blf"))):
        names = {}
        for msg in reader:
            spec = codec.by_id[msg.arbitration_id]
            codec.decode_raw(msg.arbitration_id, msg.data)
            names[spec.name] = names.get(spec.name, 0) + 1
        assert names["EHA_LVDT"] >= 2000 and names["EHA_MotorSpeedCmd"] >= 2000


@needs_isolated
@pytest.mark.isolated
def test_realtime_smoke_session(runs_dir):
    """Function only: frames flow and a verdict comes; no wall-clock figure is asserted."""
    r = hil_bench("run", "smoke-realtime", "--duration", "3", "--runs-dir", str(runs_dir), "--quiet")
    run_dir = next(runs_dir.iterdir())
    summary = _check_files(run_dir)
    # frames flowed both ways: a loaded CI machine (the SocketCAN guest on the other core, load 8)
    # recorded 918 of 3,000 samples here once and judged the run INVALID, rightly; that is no failure
    assert summary["metrics"]["joined_rows"] > 100, r.stdout + r.stderr
    assert "latency_p50_us" in summary["metrics"] and "plant_lateness_p99_us" in summary["metrics"]
    assert summary["verdict"] in ("PASS", "MARGINAL", "INVALID"), r.stdout + r.stderr
    if summary["verdict"] == "INVALID":  # only ever for the bench's own faults, and then said so
        assert "bench faults covered" in summary["error"], summary["error"]


def _background_run(runs_dir: Path, plan: str, duration: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bench", "run", plan, "--duration", str(duration),
                             "--runs-dir", str(runs_dir), "--quiet", "--transport", "isolated"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_run_dir(runs_dir: Path, ready: Callable[[Path], bool], timeout: float = 90.0) -> Path | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(0.5)
        for d in runs_dir.glob("*"):
            if ready(d):
                return d
    return None


def _our_children() -> list[str]:
    out = subprocess.run(["pgrep", "-af", "python.*-m (plant_emulator|controller_target) run"],
                         capture_output=True, text=True)
    return [line for line in out.stdout.splitlines() if "pgrep" not in line]


@needs_isolated
@pytest.mark.isolated
def test_killed_controller_fails_the_run_by_name_and_leaves_no_orphans(runs_dir):
    proc = _background_run(runs_dir, "seed-sine", 300)  # lockstep runs ~10x real time: still going at the kill

    def controller_up(d: Path) -> bool:
        log = d / "plant.log"  # the plant is up, so is the controller
        return log.is_file() and log.stat().st_size > 0 and any(
            "controller_target" in ln and str(d) in ln for ln in _our_children())

    run_dir = _wait_run_dir(runs_dir, controller_up)
    assert run_dir is not None, "controller never started"
    time.sleep(3.0)  # let the run start
    pid = int(next(ln for ln in _our_children() if "controller_target" in ln and str(run_dir) in ln).split()[0])
    os.kill(pid, signal.SIGKILL)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1, out
    summary = json.loads(next(runs_dir.iterdir()).joinpath("summary.json").read_text())
    assert summary["verdict"] == "FAIL"
    assert "controller ended abnormally (signal SIGKILL)" in summary["error"]
    assert [ln for ln in _our_children() if str(runs_dir) in ln] == []  # this test's runs only


EXTERNAL_HZ = 250.0  # real time at a quarter of the bench's rate: the test is of function, and a CI
# machine 2.5x slower than this one (the same suite took 28 min there) still holds it
EXTERNAL_SUBSTEPS = 40  # the RK4 step stays 1 kHz's 100 us


def _external_plan(side: str, transport: str) -> plan_mod.Plan:
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d["plant"].update(io_hz=EXTERNAL_HZ, substeps=EXTERNAL_SUBSTEPS, speed_hz=EXTERNAL_HZ, pressure_hz=EXTERNAL_HZ)
    d["controller"] = {**d["controller"], "rate_hz": EXTERNAL_HZ}
    d.update(name=f"external-{side}", mode="realtime", duration_s=3.0, transport=transport, external=side,
             transient_s=1.0, bench_faults={"max_fraction": 1.0},  # function only: a loaded VM stalls
             criteria=[{"metric": "tracking_rms_after_transient_m", "max": 5e-3,
                        "description": "tracks at all (real time on a loaded VM: function only)"}])
    return plan_mod.from_dict(d)


def _wait_until_on_the_bus(device: subprocess.Popen, within_s: float = 90.0) -> None:
    """Until the node says which transport it opened (its stderr then drained in the background)."""
    import threading

    deadline = time.monotonic() + within_s
    assert device.stderr is not None
    for line in device.stderr:
        if "transport" in line:
            break
        assert time.monotonic() < deadline and device.poll() is None, f"the device never opened its bus: {line}"
    threading.Thread(target=device.stderr.read, daemon=True).start()


@needs_isolated
@pytest.mark.isolated
@pytest.mark.parametrize("side", ["controller", "plant"])
def test_external_device_on_one_side_is_recorded_and_judged_from_the_bus(runs_dir, side):
    """The 'real device' is a standalone process the bench did not start (no MAVLink)."""
    from protocols.runtime.mavlink import free_udp_port

    transport = f"isolated:239.74.163.9:{free_udp_port()}"
    hz = repr(EXTERNAL_HZ)
    if side == "controller":
        argv = ["controller_target", "run", "--controller", "rbsc", "--preset", "tuned", "--set", f"rate_hz={hz}",
                "--arm", "--supervisor-timeout", "0"]
    else:
        argv = ["plant_emulator", "run", "--preset", "realistic", "--mode", "realtime", "--rate", hz,
                "--substeps", str(EXTERNAL_SUBSTEPS), "--speed-hz", hz, "--pressure-hz", hz]
    device = subprocess.Popen([sys.executable, "-m", *argv, "--transport", transport], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _wait_until_on_the_bus(device)  # the contract: a device is up before the bench starts the run
        time.sleep(4.0 if side == "plant" else 0.0)  # a rig is already running when the bench connects
        rec = Session(_external_plan(side, transport), runs_dir, progress=False).run()
    finally:
        device.terminate()
        device.wait(10)
    assert rec.error == "", rec.error
    assert set(rec.processes) == ({"plant", "controller"} - {side})
    summary = _check_files(rec.run_dir)
    assert summary["verdict"] == "PASS", summary["criteria"]
    assert summary["metrics"]["external"] == side
    assert summary["metrics"]["true_position_recorded"] is (side != "plant")
    assert summary["metrics"]["joined_rows"] > 3.0 * EXTERNAL_HZ / 2  # real time: a loaded VM drops some; half is plenty


def test_streamed_position_demand_is_tracked_and_never_late(runs_dir):
    plan = short_plan("streamed-square", duration=9.0, transport="virtual")
    rec = Session(plan, runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    m = rec.metrics
    assert m["demand_late"] == 0 and m["demand_received"] >= 9000
    assert m["steady_state_rms_m"] < 1e-6  # the controller tracked what the bench streamed
    frames = rec.metrics["can_frames_recorded"]
    assert frames["EHA_PositionDemand"] >= 9000


@needs_isolated
@pytest.mark.isolated
@pytest.mark.slow
def test_sigkill_of_the_supervisor_leaves_readable_logs_and_no_process_behind(runs_dir):
    """The supervisor dies mid-run: the BLF (to its last checkpoint, a second at most) and the telemetry stay
    readable; the plant, the controller and the gateway stop by themselves (heartbeat lost, parent gone)."""
    plan_file = runs_dir.parent / "kill-me.toml"
    plan_file.write_text("gateway = true\n" + (ROOT / "plans" / "seed-sine.toml").read_text()
                         .replace('mode = "lockstep"', 'mode = "realtime"'))
    proc = _background_run(runs_dir, str(plan_file), 60)
    run_dir = _wait_run_dir(runs_dir, lambda d: (d / "can.blf").is_file() and (d / "can.blf").stat().st_size > 50_000)
    assert run_dir is not None, "the run never started"
    time.sleep(2.0)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    deadline = time.monotonic() + 20  # plant: 3 s without heartbeat; controller: 6 s; gateway: parent gone
    left = [ln for ln in _our_children() if str(run_dir) in ln]
    while left and time.monotonic() < deadline:
        time.sleep(0.5)
        left = [ln for ln in _our_children() + _gateways() if str(run_dir) in ln]
    assert left == [], left
    codec = Codec()
    blf = run_dir / "can.blf"
    end = blf_readable_end(blf)  # unclosed: read to its last whole container, as python-can reads a file cut there
    assert end is not None and 144 < end <= blf.stat().st_size
    cut = runs_dir.parent / "cut" / "can.blf"
    cut.parent.mkdir()
    cut.write_bytes(blf.read_bytes()[:end])
    n = 0
    for msg in can.BLFReader(str(cut)):
        if msg.arbitration_id in codec.by_id and len(msg.data) == codec.by_id[msg.arbitration_id].length:
            codec.decode_raw(msg.arbitration_id, msg.data)
            n += 1
    assert n > 2000 and n == len(read_can_log(run_dir))  # what replay, identify and export read of it
    # the recording is built from the tables after the run (unless --live): what a killed run keeps
    # is its telemetry stream, every block the kernel took (hil-bench export reads it)
    from bench.rundata import stream as telemetry_stream
    rows = telemetry_stream.read(run_dir / telemetry_stream.FILE_NAME)[0]
    assert rows["plant"].shape[0] > 2000 and rows["controller"].shape[0] > 2000
    record = json.loads((run_dir / "record.json").read_text())
    assert record["status"] == "running" and not (run_dir / "summary.json").exists()  # not mistaken for complete


def _gateways() -> list[str]:
    out = subprocess.run(["pgrep", "-af", "python.*-m bench.nodes.gateway"], capture_output=True, text=True)
    return [line for line in out.stdout.splitlines() if "pgrep" not in line]


def test_plan_schema_names_paths_rejects_unknown_metrics_and_short_runs(capsys):
    with pytest.raises(PlanError, match=r"events\[0\]\.at_s: expected float, got str 'soon'"):
        plan_mod.from_dict({"name": "t", "duration_s": 5.0, "events": [
            {"at_s": "soon", "target": "plant", "action": "fault", "name": "stall"}]})
    with pytest.raises(PlanError, match=r"criteria\[0\]\.metric: expected a declared metric.*'trackin_rms_m'"):
        plan_mod.from_dict({"name": "t", "duration_s": 5.0, "criteria": [{"metric": "trackin_rms_m", "max": 1.0}]})
    with pytest.raises(PlanError, match=r"duration_s: expected longer than transient_s \(2 s\)"):
        plan_mod.from_dict({"name": "t", "duration_s": 2.0})
    from bench.cli import main

    assert main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    props = schema["$defs"]["PlanTable"]["properties"]
    assert sorted(props["mode"]["enum"]) == ["lockstep", "realtime"] and "duration_s" in schema["$defs"]["PlanTable"]["required"]
    assert schema["$defs"]["PlantTable"]["properties"]["io_hz"]["maximum"] == 20000.0


def test_a_criterion_the_run_did_not_produce_is_not_measured_with_the_reason():
    from bench.core.outcomes import CriterionOutcome, RunOutcome, run_outcome
    from bench.judging.criteria import Criterion, judge_all

    metrics = {"tracking_rms_m": 1e-4, "not_measured": {"tracking_rms_after_transient_m": "no joined sample after"}}
    js = judge_all((Criterion("tracking_rms_m", max=1e-3), Criterion("tracking_rms_after_transient_m", max=1e-3),
                    Criterion("latency_p99_us", max=500.0)), metrics, "lockstep")
    assert [j.outcome for j in js] == [CriterionOutcome.PASS, CriterionOutcome.NOT_MEASURED,
                                       CriterionOutcome.NOT_MEASURED]
    assert js[1].reason.startswith("no joined sample after")
    assert "realtime runs only; this run was lockstep" in js[2].reason
    assert run_outcome(j.outcome for j in js) is RunOutcome.INVALID


def test_a_run_with_a_criterion_not_measured_is_invalid_exit_3_and_a_junit_error(runs_dir, tmp_path, capsys):
    plan = tmp_path / "nm.toml"
    plan.write_text('name = "nm"\nduration_s = 1.5\ntransient_s = 0.5\ntransport = "virtual"\n'
                    '[[criteria]]\nmetric = "tracking_rms_m"\nmax = 1.0\n'
                    '[[criteria]]\nmetric = "demand_late"\nmax = 0\n')  # only a streamed demand produces it
    from bench.cli import main

    code = main(["run", str(plan), "--runs-dir", str(runs_dir), "--quiet"])  # in-process: the virtual bus
    out = capsys.readouterr().out
    assert code == 3, out
    assert "demand_late needs a streamed demand; this run had none" in out  # the table says why
    (run_dir,) = runs_dir.iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["verdict"] == "INVALID" and summary["exit_code"] == 3
    outcomes = {c["metric"]: c["outcome"] for c in summary["criteria"]}  # the plan's two, and the device checks
    assert (outcomes["tracking_rms_m"], outcomes["demand_late"]) == ("PASS", "NOT_MEASURED")
    junit = (run_dir / "junit.xml").read_text()
    assert 'failures="0" errors="1"' in junit and "<error message=\"demand_late not measured" in junit


def test_a_sessions_events_carry_the_nodes_codes_samples_and_fields(runs_dir):
    """From the node to summary.json as data: EHA_EVENT's code, sample and fields, each event once."""
    d = short_plan(transport="virtual").to_dict()
    d.pop("resolved")
    d["events"] = [{"at_s": 1.0, "target": "plant", "action": "fault", "name": "lvdt_offset", "value": 1e-4,
                    "duration_s": 0.2},
                   {"at_s": 1.5, "target": "controller", "action": "set_param", "name": "CTRL_KR", "value": 30.0}]
    rec = Session(plan_mod.from_dict(d), runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    events = json.loads((rec.run_dir / "summary.json").read_text())["events"]
    applied = [(e["source"], e["sample"], e["fields"]["target"], e["fields"]["action"], e["level"])
               for e in events if e["code"] == "event_applied"]
    assert applied == [("plant", 1000, "plant", "fault", "WARN"), ("plant", 1200, "plant", "clear", "WARN"),
                       ("controller", 1500, "controller", "set_param", "WARN")]
    (offset,) = [e for e in events if e["code"] == "event_applied" and e["sample"] == 1000]
    assert offset["fields"]["value"] == pytest.approx(1e-4) and offset["text"] == "ev 1000 plant fault lvdt_offset"
    stopped = {e["source"]: e for e in events if e["code"] == "stopped"}
    assert set(stopped) == {"plant", "controller"} and stopped["plant"]["sample"] is None
    # each node speaks EHA_EVENT: its STATUSTEXT (the same text, for people) is not a second event
    assert not [e for e in events if e["source"] in ("plant", "controller") and e["code"] == "statustext"], events
