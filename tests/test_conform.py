"""`hil-bench conform`: the device contract checked against the project's own controller and
plant started as external devices, against deliberately broken devices (the suite must fail
them, naming the clause), with its junit.xml read back by junitparser, an independent reader."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest

from bench.tools import conform
from bench.tools.conform.clauses import BY_SIDE, Outcome
from protocols.codec import Codec
from protocols.runtime import transport
from tests.conftest import needs_isolated

junitparser = pytest.importorskip("junitparser", reason="junitparser is a dev dependency (pip install -e .[dev])")

ROOT = Path(__file__).resolve().parent.parent
PLANT_HZ = 200  # a real-time plant a loaded 2-core VM holds (20 substeps: RK4 at 250 us, stable with the end stops)
pytestmark = [needs_isolated, pytest.mark.isolated]


def _group(n: int) -> str:
    """A bus of its own: python-can's udp_multicast binds its port on every address, so buses on
    two groups but one port hear each other (a device left over from one test in the next)."""
    return f"can:udp_multicast:239.74.163.{60 + n},port={43160 + n}"


def _conform(side: str, bus: str, out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench", "conform", "--external", side, "--transport", bus,
                           "--junit", str(out / "junit.xml"), "--out", str(out / "conform"), "--wait-s", "60", *extra],
                          capture_output=True, text=True, timeout=150, cwd=ROOT)


def _read_junit(path: Path) -> dict[str, str]:
    """clause -> PASS / FAIL / SKIP, as junitparser reads the file."""
    xml = junitparser.JUnitXml.fromfile(str(path))
    out = {}
    for suite in xml:
        for case in suite:
            out[case.name] = "SKIP" if case.is_skipped else "PASS" if case.is_passed else "FAIL"
    return out


def _stop(device: subprocess.Popen) -> None:
    """SIGTERM; a lockstep plant inside its answer window is SIGKILLed after 10 s (it may wait 20)."""
    device.terminate()
    try:
        device.wait(10)
    except subprocess.TimeoutExpired:
        device.kill()
        device.wait(10)


def _device(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", *argv], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


@pytest.mark.timeout(200)
def test_the_projects_controller_as_an_external_device_passes_every_clause(tmp_path):
    bus = _group(0)
    device = _device(["controller_target", "run", "--controller", "rbsc", "--preset", "tuned",
                      "--supervisor-timeout", "0", "--transport", bus])  # no --arm: the bus arms it
    try:
        run = _conform("controller", bus, tmp_path)
    finally:
        _stop(device)
    assert run.returncode == 0, run.stdout + run.stderr
    got = _read_junit(tmp_path / "junit.xml")
    assert set(got) == {c.id for c in BY_SIDE["controller"]}
    assert set(got.values()) == {"PASS"}, got
    assert "16 clauses: 16 PASS, 0 FAIL" in run.stdout
    assert (tmp_path / "conform" / "junit.xml").read_text() == (tmp_path / "junit.xml").read_text()


@pytest.mark.timeout(200)
@pytest.mark.parametrize(("mode", "skipped"), [("realtime", {"resends"}), ("lockstep", {"lvdt_cycle", "watchdog"})])
def test_the_projects_plant_as_an_external_device_passes_in_either_mode(tmp_path, mode, skipped):
    bus = _group(1 if mode == "realtime" else 8)
    # a lockstep plant gives up on a sample unanswered for its timeout: 20 s (a re-send every 0.5 s, as
    # the default 2 s with 3) lets the suite's own start-up, seconds on a loaded VM, come first
    patience = ["--lockstep-timeout", "20", "--lockstep-repeats", "39"] if mode == "lockstep" else []
    device = _device(["plant_emulator", "run", "--preset", "realistic", "--mode", mode, "--rate", str(PLANT_HZ),
                      "--substeps", "20", "--supervisor-timeout", "0", *patience, "--transport", bus])
    try:
        run = _conform("plant", bus, tmp_path, "--io-hz", str(PLANT_HZ))
    finally:
        _stop(device)
    assert run.returncode == 0, run.stdout + run.stderr
    got = _read_junit(tmp_path / "junit.xml")
    assert {k for k, v in got.items() if v == "SKIP"} == skipped  # the other mode's clauses
    assert {v for k, v in got.items() if k not in skipped} == {"PASS"}, got


class BrokenController:
    """A controller board with one defect, on its own thread: what the suite must catch."""

    def __init__(self, bus: str, fault: str) -> None:
        self.codec, self.fault = Codec(), fault
        listen = self.codec.ids_sent_by("Plant") | self.codec.ids_sent_by("Bench")
        self.bus = transport.open_node_bus(transport.parse(bus), self.codec.ids_sent_by("Controller"), listen)
        self.armed = fault == "always_armed"
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        n = 0
        while not self.stop.is_set():
            msg = self.bus.recv(0.01)
            n += 1
            if n % 10 == 0:
                self.bus.send(self.codec.encode("EHA_ControllerStatus", {"Armed": int(self.armed)}))
            if msg is None:
                continue
            values = self.codec.decode_raw(msg.arbitration_id, msg.data)
            name = self.codec.by_id[msg.arbitration_id].name
            if name == "EHA_BenchCommand" and self.fault != "always_armed":
                self.armed = values["Command"] == 1
            if name != "EHA_LVDT":
                continue
            echo = (int(values["Sample"]) + (1 if self.fault == "wrong_echo" else 0)) & 0xFFFF
            cmd = self.codec.encode("EHA_MotorSpeedCmd", {"EchoSample": echo, "Enable": int(self.armed),
                                                          "SpeedCmd": 10.0 if self.armed else 0.0})
            if self.fault == "bad_crc":
                cmd.data[0] ^= 0xFF
            self.bus.send(cmd)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("fault", "failing", "evidence"), [
    ("bad_crc", {"e2e_crc", "first_answer", "answer_window"}, "frames failed"),
    ("wrong_echo", {"echo", "first_answer"}, "got echo"),
    ("always_armed", {"unarmed_safe", "disarm", "estop"}, "before Arm had Enable = 1"),
    ("no_range_check", {"range_refused", "sensor_fault_refused"}, "out-of-range readings"),
])
def test_a_broken_controller_fails_the_clause_it_breaks_with_evidence(tmp_path, fault, failing, evidence):
    from bench.tools.conform import report

    bus = _group(2 + list(("bad_crc", "wrong_echo", "always_armed", "no_range_check")).index(fault))
    device = BrokenController(bus, fault)
    try:
        result = conform.run("controller", transport.parse(bus), wait_s=10.0)
    finally:
        device.close()
    failed = {r.clause.id: r for r in result.results if r.outcome is Outcome.FAIL}
    assert failing <= set(failed), {k: r.evidence for k, r in failed.items()}
    assert not result.passed
    assert any(evidence in r.evidence for r in failed.values()), {k: r.evidence for k, r in failed.items()}
    report.write(tmp_path, None, result.side, result.device, result.results, result.elapsed_s)
    read = _read_junit(tmp_path / "junit.xml")
    assert {k for k, v in read.items() if v == "FAIL"} == set(failed)
    xml = junitparser.JUnitXml.fromfile(str(tmp_path / "junit.xml"))
    (case,) = [c for s in xml for c in s if c.name == sorted(failing)[0]]
    assert case.result and case.result[0].message == failed[case.name].evidence  # the evidence travels


class BrokenPlant:
    """A real-time plant whose Sample counter jumps +50 every 100 frames and whose position lies
    beyond the DBC's range; it ignores every command."""

    def __init__(self, bus: str) -> None:
        self.codec = Codec()
        self.bus = transport.open_node_bus(transport.parse(bus), self.codec.ids_sent_by("Plant"), frozenset())
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        k = 0
        while not self.stop.wait(0.002):
            k += 50 if k % 100 == 99 else 1
            self.bus.send(self.codec.encode("EHA_LVDT", {"Sample": k & 0xFFFF, "SensorOK": 1, "Position": 0.5}))
            if k % 50 == 0:
                self.bus.send(self.codec.encode("EHA_PlantStatus", {"WatchdogState": 0}))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()


@pytest.mark.timeout(120)
def test_a_broken_plant_fails_on_its_counter_its_range_and_its_deafness():
    bus = _group(7)
    device = BrokenPlant(bus)
    try:
        result = conform.run("plant", transport.parse(bus), wait_s=10.0, io_hz=PLANT_HZ)
    finally:
        device.close()
    outcome = {r.clause.id: r for r in result.results}
    for cid in ("sample_counter", "range", "responds", "watchdog"):
        assert outcome[cid].outcome is Outcome.FAIL, (cid, outcome[cid].evidence)
    assert "skipped" in outcome["sample_counter"].evidence and "EHA_LVDT" in outcome["range"].evidence


def test_a_bus_nobody_else_can_join_is_refused_naming_what_works(capsys):
    from bench.cli import main

    assert main(["conform", "--external", "controller", "--transport", "virtual"]) == 2
    assert "virtual is in-process only" in capsys.readouterr().err


def test_every_clause_states_a_limit_and_a_unit_once():
    for side, clauses in BY_SIDE.items():
        ids = [c.id for c in clauses]
        assert len(ids) == len(set(ids)), side
        for c in clauses:
            assert c.side == side and c.unit and c.bound in ("max", "min"), c


@pytest.mark.timeout(120)
def test_a_device_never_heard_from_fails_every_clause_it_could_not_show():
    result = conform.run("controller", transport.parse(_group(9)), wait_s=1.0)
    outcome = {r.clause.id: r for r in result.results}
    assert {k for k, r in outcome.items() if r.outcome is not Outcome.FAIL} == set(), \
        {k: r.evidence for k, r in outcome.items() if r.outcome is not Outcome.FAIL}
    assert "nothing from the controller within 1 s" in outcome["heard"].evidence
    assert "no valid EHA_MotorSpeedCmd at all" in outcome["range_refused"].evidence
