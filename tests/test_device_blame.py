"""A device that misbehaves is the device's FAIL with the cause named, on either side and in both
modes; INVALID stays the bench's. Each board is an example of examples/python-boards/ (nothing of
this repository), started beside the bench on the test's own udp_multicast bus."""

from __future__ import annotations

import html
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.core.outcomes import ExitCode
from bench.plans import plan as plan_mod
from bench.session import Session
from protocols.telemetry import PLANT_COLUMNS
from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent
BOARDS = ROOT / "examples" / "python-boards"
HZ = 100.0  # function, not timing: a loaded 2-core VM holds a Python board at 100 Hz in real time
GROUP = "239.74.163.11"

pytestmark = [needs_isolated, pytest.mark.isolated, pytest.mark.timeout(180)]


def _plan(side: str, mode: str, transport: str, criteria: list[dict] | None = None) -> plan_mod.Plan:
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d["plant"].update(io_hz=HZ, substeps=100, speed_hz=HZ, pressure_hz=HZ)
    d["controller"] = {**d["controller"], "rate_hz": HZ}
    d.update(name=f"blame-{side}", mode=mode, duration_s=2.5, transport=transport, external=side, transient_s=1.0,
             timeout_s=40.0, bench_faults={"max_fraction": 1.0},
             criteria=criteria if criteria is not None else [
                 {"metric": "tracking_rms_lvdt_m", "max": 5e-3, "units": "m", "description": "tracks at all"}])
    return plan_mod.from_dict(d)


class Board:
    """An example board as a process of its own, up (its bus open) before the bench starts."""

    def __init__(self, side: str, mode: str, fault: str, port: int) -> None:
        argv = [sys.executable, str(BOARDS / f"{side}_board.py"), "--channel", GROUP, "--port", str(port),
                "--io-hz", repr(HZ), "--fault", fault, "--duration-s", "120"]
        if side == "plant":
            argv += ["--mode", mode]
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        assert self.proc.stdout is not None and self.proc.stdout.readline().strip() == "ready"

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)


def run_beside(side: str, mode: str, fault: str, runs_dir: Path, early_s: float = 0.0,
               criteria: list[dict] | None = None):
    from protocols.runtime.mavlink import free_udp_port

    port = free_udp_port()
    board = Board(side, mode, fault, port)
    try:
        time.sleep(early_s)  # a rig streaming from power-up, before the bench
        return Session(_plan(side, mode, f"isolated:{GROUP}:{port}", criteria), runs_dir, progress=False).run()
    finally:
        board.stop()


# (side, mode, --fault, the cause the verdict names, the device criterion that FAILs)
ROWS = [
    ("controller", "lockstep", "bad-crc", "frames failing the E2E check", "controller_bad_e2e"),
    ("controller", "realtime", "bad-crc", "frames failing the E2E check", "controller_bad_e2e"),
    ("controller", "lockstep", "silent-after=1", "the external controller went silent", "controller_silent_s"),
    ("controller", "realtime", "silent-after=1", "the external controller went silent", "controller_silent_s"),
    ("controller", "lockstep", "wrong-echo", "commands echoing a sample the plant did not send", "controller_wrong_echo"),
    ("controller", "realtime", "wrong-echo", "commands echoing a sample the plant did not send", "controller_wrong_echo"),
    ("controller", "lockstep", "stuck-counter", "frames repeating their E2E alive counter", "controller_counter_stuck"),
    ("controller", "lockstep", "out-of-range", "values beyond the DBC's range", "controller_out_of_range"),
    ("controller", "lockstep", "nan", "non-finite values", "controller_non_finite"),
    ("plant", "lockstep", "bad-crc", "frames failing the E2E check", "plant_bad_e2e"),
    ("plant", "realtime", "bad-crc", "frames failing the E2E check", "plant_bad_e2e"),
    ("plant", "lockstep", "silent-after=1", "the external plant went silent", "plant_silent_s"),
    ("plant", "realtime", "silent-after=1", "the external plant went silent", "plant_silent_s"),
    ("plant", "lockstep", "stuck-counter=1", "LVDT frames repeating a sample", "plant_sample_stuck"),
    ("plant", "lockstep", "sample-jump=1", "sample counter jumps with no gap in the E2E counter", "plant_sample_jump"),
    ("plant", "lockstep", "out-of-range=1", "values beyond the DBC's range", "plant_out_of_range"),
    ("plant", "lockstep", "nan=1", "non-finite values", "plant_non_finite"),
]


@pytest.mark.parametrize(("side", "mode", "fault", "cause", "metric"), ROWS,
                         ids=[f"{r[0]}-{r[1]}-{r[2]}" for r in ROWS])
def test_a_misbehaving_board_is_the_devices_fail_with_its_cause(runs_dir, side, mode, fault, cause, metric):
    rec = run_beside(side, mode, fault, runs_dir)
    assert rec.exit_code == ExitCode.FAIL, (rec.verdict, rec.error)
    assert rec.error.startswith("device fault: ") and cause in rec.error, rec.error
    summary = json.loads((rec.run_dir / "summary.json").read_text())
    assert summary["verdict"] == "FAIL" and cause in summary["error"]
    failed = {c["metric"] for c in summary["criteria"] if c["outcome"] == "FAIL"}
    assert metric in failed, summary["criteria"]
    report = (rec.run_dir / "report.html").read_text()
    assert html.escape(cause) in report and f"External device: the {side}" in report
    # what is known of the device is what the bus showed, not a configuration the bench never ran
    record = json.loads((rec.run_dir / "record.json").read_text())
    assert ("controller_config" if side == "controller" else "plant_params") not in record["plan"]["resolved"]
    assert "external" in record["plan"][side] and summary["metrics"][f"{side}_frames_sent"]


@pytest.mark.parametrize("side", ["controller", "plant"])
def test_a_good_board_passes_in_lockstep(runs_dir, side):
    rec = run_beside(side, "lockstep", "none", runs_dir)
    assert rec.exit_code == ExitCode.OK, (rec.error, [j for j in rec.judgements if j["outcome"] != "PASS"])
    assert rec.metrics[f"{side}_silent_s"] < 1.0
    if side == "plant":  # the rig's half, rebuilt from the bus: its motor speed as its EHA_MotorSpeed said
        speed = np.load(rec.run_dir / "telemetry_plant.npy")[:, PLANT_COLUMNS.index("motor_speed")]
        assert np.isfinite(speed).all() and np.abs(speed).max() > 0


def test_a_rig_streaming_from_power_up_passes(runs_dir):
    """Up 2 s before the bench: its earlier samples are not the run's, and none is missing."""
    rec = run_beside("plant", "realtime", "none", runs_dir, early_s=2.0, criteria=[
        {"metric": "tracking_rms_lvdt_m", "max": 5e-3, "units": "m", "description": "tracks at all"},
        {"metric": "samples_missing", "max": 0, "description": "every sample the rig sent was recorded"}])
    assert rec.exit_code == ExitCode.OK, (rec.error, [j for j in rec.judgements if j["outcome"] != "PASS"])


def test_no_plant_on_the_bus_ends_soon_as_the_plants_fail(runs_dir):
    """No device at all: the run ends by itself (not after the plan's timeout), the plant never heard."""
    from protocols.runtime.mavlink import free_udp_port

    rec = Session(_plan("plant", "realtime", f"isolated:{GROUP}:{free_udp_port()}"), runs_dir, progress=False).run()
    assert rec.exit_code == ExitCode.FAIL, rec.error
    assert "the external plant was never heard on the bus" in rec.error
    assert "external plant: no new sample for" in rec.error and "timeout" not in rec.error  # not waited out


def _nodes_of(run_dir: Path) -> list[str]:
    out = subprocess.run(["pgrep", "-af", "python.*-m (plant_emulator|controller_target) run"], capture_output=True,
                         text=True)
    return [ln for ln in out.stdout.splitlines() if "pgrep" not in ln and str(run_dir) in ln]


def test_a_bench_stopped_by_sigterm_stops_its_nodes_and_records_invalid_with_the_reason(runs_dir):
    """The bench's own failure stays INVALID, named: here it was told to stop mid-run."""
    import signal

    from protocols.runtime.mavlink import free_udp_port

    plan_file = runs_dir.parent / "long.toml"
    plan_file.write_text((ROOT / "plans" / "seed-sine.toml").read_text()
                         .replace('transport = "auto"', f'transport = "isolated:{GROUP}:{free_udp_port()}"'))
    proc = subprocess.Popen([sys.executable, "-m", "bench", "run", str(plan_file), "--runs-dir", str(runs_dir),
                             "--quiet", "--no-plots"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not any(
            len(_nodes_of(d)) == 2 for d in runs_dir.iterdir()):
        time.sleep(0.2)
    run_dir = next(runs_dir.iterdir())
    time.sleep(2.0)  # under way
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=90)
    assert proc.returncode == ExitCode.INVALID, out
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["verdict"] == "INVALID" and "stopped by SIGTERM" in summary["error"], summary["error"]
    assert json.loads((run_dir / "record.json").read_text())["status"] == "finished"
    assert _nodes_of(run_dir) == []
