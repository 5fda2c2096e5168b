"""Sessions end to end: plans, processes, recordings, verdicts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from bench import plan as plan_mod
from bench.errors import PlanError
from bench.session import Session
from protocols.codec import Codec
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
    ({"plant": {"perturbation": {"fc": "x"}}}, "expected a number"),
    ({"controller": {"kind": "bsc", "k9": 1.0}}, r"controller\.k9: unknown"),
    ({"criteria": [{"metric": "tracking_rms_m"}]}, r"criteria\[0\]: expected a min or a max"),
    ({"transport": "socketcan:a:b"}, "transport: expected socketcan"),
    ({"reference": {"kind": "square", "amplitude": 1}}, r"reference\.amplitude: unknown"),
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


def test_missing_plan_file_leaves_no_run_folder(runs_dir):
    r = hil_bench("run", "no-such-plan", "--runs-dir", str(runs_dir))
    assert r.returncode == 2 and "expected a .toml file" in r.stderr
    assert list(runs_dir.iterdir()) == []


def _check_files(run_dir: Path) -> dict:
    for f in ("record.json", "summary.json", "junit.xml", "can.asc", "can.blf", "recording.rrd"):
        assert (run_dir / f).is_file(), f
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["verdict"] in ("PASS", "MARGINAL", "FAIL")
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
    rrd = _rrd_scalars(rec.run_dir / "recording.rrd", "/plant/pressures")
    assert rrd.shape[0] == plant.shape[0]
    assert np.array_equal(rrd[:, 1:], plant[:, [3, 4]])


@needs_isolated
@pytest.mark.isolated
def test_lockstep_over_isolated_is_deterministic_and_logs_decode(runs_dir):
    plan = short_plan(duration=3.0, transport="isolated")
    a = Session(plan, runs_dir, progress=False).run()
    b = Session(plan, runs_dir, progress=False).run()
    assert a.error == "" and b.error == "", (a.error, b.error)
    for name in ("telemetry_plant.npy", "telemetry_controller.npy"):
        ta, tb = np.load(a.run_dir / name), np.load(b.run_dir / name)
        compute_cols = [10] if "plant" in name else [12, 13]  # wall-clock timing columns differ
        keep = [i for i in range(ta.shape[1]) if i not in compute_cols and i != 11]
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
    assert summary["metrics"]["joined_rows"] > 1000, r.stdout + r.stderr
    assert "latency_p50_us" in summary["metrics"] and "plant_lateness_p99_us" in summary["metrics"]


def _our_children() -> list[str]:
    out = subprocess.run(["pgrep", "-af", "python.*-m (plant_emulator|controller_target) run"],
                         capture_output=True, text=True)
    return [line for line in out.stdout.splitlines() if "pgrep" not in line]


@needs_isolated
@pytest.mark.isolated
def test_killed_controller_fails_the_run_by_name_and_leaves_no_orphans(runs_dir):
    proc = subprocess.Popen([sys.executable, "-m", "bench", "run", "seed-sine", "--duration", "20",
                             "--runs-dir", str(runs_dir), "--quiet", "--transport", "isolated"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pid = None
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and pid is None:
        time.sleep(0.5)
        for d in runs_dir.glob("*"):
            log = d / "plant.log"
            if log.is_file() and log.stat().st_size > 0:  # plant is up, so is the controller
                ctl = [ln for ln in _our_children() if "controller_target" in ln and str(d) in ln]
                if ctl:
                    time.sleep(3.0)  # let the run start
                    pid = int(ctl[0].split()[0])
    assert pid is not None, "controller never started"
    os.kill(pid, signal.SIGKILL)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1, out
    summary = json.loads(next(runs_dir.iterdir()).joinpath("summary.json").read_text())
    assert summary["verdict"] == "FAIL"
    assert "controller ended abnormally (signal SIGKILL)" in summary["error"]
    assert _our_children() == []


def _external_plan(side: str, transport: str) -> plan_mod.Plan:
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d.update(name=f"external-{side}", mode="realtime", duration_s=3.0, transport=transport, external=side,
             transient_s=1.0, criteria=[{"metric": "tracking_rms_after_transient_m", "max": 1e-4}])
    return plan_mod.from_dict(d)


@needs_isolated
@pytest.mark.isolated
@pytest.mark.parametrize("side", ["controller", "plant"])
def test_external_device_on_one_side_is_recorded_and_judged_from_the_bus(runs_dir, side):
    """The 'real device' is a standalone process the bench did not start (no MAVLink)."""
    from protocols.mavlink import free_udp_port

    transport = f"isolated:239.74.163.9:{free_udp_port()}"
    if side == "controller":
        argv = ["controller_target", "run", "--controller", "rbsc", "--preset", "tuned", "--arm",
                "--supervisor-timeout", "0"]
    else:
        argv = ["plant_emulator", "run", "--preset", "realistic", "--mode", "realtime"]
    device = subprocess.Popen([sys.executable, "-m", *argv, "--transport", transport], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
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
    assert summary["metrics"]["joined_rows"] > 2500


def test_streamed_position_demand_is_tracked_and_never_late(runs_dir):
    plan = short_plan("streamed-square", duration=9.0, transport="virtual")
    rec = Session(plan, runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    m = rec.metrics
    assert m["demand_late"] == 0 and m["demand_received"] >= 9000
    assert m["steady_state_rms_m"] < 1e-6  # the controller tracked what the bench streamed
    frames = rec.metrics["can_frames_recorded"]
    assert frames["EHA_PositionDemand"] >= 9000
