"""EHA_BenchCommand: the controller obeys the bus's arm, disarm and E-stop; the bench sends them
at bring-up and on the stop path (an abort E-stops)."""

from __future__ import annotations

import json

import can
import pytest

from bench.plans import plan as plan_mod
from bench.session import Session
from controller_target.config import from_dict
from controller_target.node import R_DISARMED, R_ESTOP, ControllerNode
from protocols.codec import Codec
from tests.conftest import needs_isolated
from tests.test_controller_node import _status, _step


def _node() -> ControllerNode:
    return ControllerNode(from_dict({"kind": "rbsc", "preset": "tuned"}), {"kind": "seed"}, lvdt_timeout_s=0.05)


def _bench(codec: Codec, command: int, sequence: int, target: int = 1) -> can.Message:
    return codec.encode("EHA_BenchCommand", {"Command": command, "Target": target, "Sequence": sequence})


def _feed(node: ControllerNode, msg: can.Message) -> None:
    """What the runner does with a frame that is not an LVDT."""
    got = node.receiver.receive(msg)
    assert got is not None and got[0] != "EHA_LVDT"
    node.on_other(got[0], got[1])


def _answer(node: ControllerNode, codec: Codec, sample: int) -> dict[str, float]:
    cmd = _step(node, codec.encode("EHA_LVDT", {"SensorOK": 1, "Sample": sample, "Position": -0.002}), 0.001 * sample)
    assert cmd is not None
    return cmd


def test_an_unarmed_controller_answers_with_enable_0_and_the_bus_arms_and_disarms_it():
    node, codec = _node(), Codec()
    cmd = _answer(node, codec, 0)
    assert (cmd["Enable"], cmd["SpeedCmd"], cmd["EchoSample"]) == (0, 0.0, 0)  # answered, echoed, not driven
    assert _status(node)["Armed"] == 0
    _feed(node, _bench(codec, 1, 7))  # Arm, no MAVLink and no --arm: the bus alone arms and starts it
    cmd = _answer(node, codec, 1)
    assert cmd["Enable"] == 1 and cmd["SpeedCmd"] != 0.0 and cmd["EchoSample"] == 1
    assert _status(node)["Armed"] == 1
    _feed(node, _bench(codec, 0, 8))  # Disarm
    cmd = _answer(node, codec, 2)
    assert (cmd["Enable"], cmd["SpeedCmd"], cmd["EchoSample"]) == (0, 0.0, 2)
    assert _status(node)["Armed"] == 0 and node.reason == R_DISARMED


def test_a_resend_keeps_its_sequence_and_is_acted_on_once_and_a_command_for_the_plant_is_ignored():
    node, codec = _node(), Codec()
    _feed(node, _bench(codec, 1, 200))
    assert node.armed
    node.command("arm", [0.0])  # disarmed by MAVLink in between
    _feed(node, _bench(codec, 1, 200))  # a late copy of the same Arm: not a new command
    assert not node.armed
    _feed(node, _bench(codec, 1, 201, target=2))  # for the plant
    assert not node.armed
    _feed(node, _bench(codec, 1, 202, target=0))  # for all
    assert node.armed


def test_estop_latches_and_a_later_arm_is_refused():
    node, codec = _node(), Codec()
    _feed(node, _bench(codec, 1, 1))
    _feed(node, _bench(codec, 2, 2))
    assert not node.armed and node.estop and node.reason == R_ESTOP
    _feed(node, _bench(codec, 1, 3))
    cmd = _answer(node, codec, 0)
    assert not node.armed and cmd["Enable"] == 0
    status = _status(node)
    assert (status["Armed"], status["EStop"]) == (0, 1)
    assert any("arm refused" in e.text for e in node.events)


def test_mavlink_and_the_arm_flag_still_arm():
    node = _node()
    assert node.command("arm", [1.0])[0] and node.command("start", [0.0])[0]
    assert _answer(node, Codec(), 0)["Enable"] == 1


def _bench_frames(run_dir) -> list[tuple[float, dict[str, float]]]:
    """(timestamp, signals) of every EHA_BenchCommand in the run's CAN log, and the first LVDT's time."""
    codec = Codec()
    fid = codec.spec("EHA_BenchCommand").frame_id
    return [(m.timestamp, codec.decode_raw(fid, m.data)) for m in can.BLFReader(str(run_dir / "can.blf"))
            if m.arbitration_id == fid]


def _first_lvdt(run_dir) -> float:
    fid = Codec().spec("EHA_LVDT").frame_id
    return next(m.timestamp for m in can.BLFReader(str(run_dir / "can.blf")) if m.arbitration_id == fid)


def test_the_bench_arms_on_the_bus_before_sample_0_and_disarms_at_a_normal_stop(runs_dir):
    plan = plan_mod.load("seed-sine").with_overrides(duration_s=3.0, transport_text="virtual")
    rec = Session(plan, runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    frames = _bench_frames(rec.run_dir)
    commands = [(int(v["Command"]), int(v["Target"])) for _, v in frames]
    assert commands == [(1, 1)] * 3 + [(0, 1)] * 3, commands  # Arm x3 to the controller, Disarm x3
    assert len({v["Sequence"] for _, v in frames[:3]}) == 1 and frames[3][1]["Sequence"] != frames[0][1]["Sequence"]
    assert frames[2][0] <= _first_lvdt(rec.run_dir)  # armed before the plant's sample 0
    events = [e.code for e in rec.events]
    assert events.count("bench_command") == 2


class _PlantFailsToStart(Session):
    def acquire(self, name, make):
        if name == "plant":
            raise RuntimeError("injected: the plant did not start")
        return make()


def test_an_abort_estops_the_controller_on_the_bus(runs_dir):
    plan = plan_mod.load("seed-sine").with_overrides(duration_s=3.0, transport_text="virtual")
    rec = _PlantFailsToStart(plan, runs_dir, progress=False).run()
    assert rec.verdict == "INVALID" and "injected" in rec.error
    assert [int(v["Command"]) for _, v in _bench_frames(rec.run_dir)] == [2, 2, 2]  # no Arm: bring-up never ran
    report = json.loads((rec.run_dir / "controller.report.json").read_text())
    assert report["estop"] is True and report["reason"] == "estop", report


@pytest.mark.parametrize(("command", "target", "message"), [
    ("fire", "controller", "expected one of ['arm', 'disarm', 'estop'], got 'fire'"),
    ("arm", "gateway", "expected one of ['all', 'controller', 'plant'], got 'gateway'"),
])
def test_a_bad_command_names_what_was_expected(command, target, message):
    from bench.nodes.arming import BenchCommander
    from protocols.runtime import transport
    sender = BenchCommander(transport.parse("virtual"))
    try:
        with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
            sender.send(command, target)
    finally:
        sender.close()


@needs_isolated
@pytest.mark.isolated
@pytest.mark.timeout(240)
def test_an_external_controller_armed_only_by_the_bus_passes_the_shipped_device_plan(runs_dir):
    """The project's controller as a board nobody arms by MAVLink or --arm: the bench's bus Arm
    arms it before sample 0, it tracks the plan's reference on the plant's samples, and the bus
    Disarm ends it."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    bus = "can:udp_multicast:239.74.163.59,port=43159"
    device = subprocess.Popen([sys.executable, "-m", "controller_target", "run", "--controller", "rbsc", "--preset",
                               "tuned", "--lockstep",
                               "--supervisor-timeout", "0", "--transport", bus, "--report", str(runs_dir / "board.json")],
                              cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for_status(bus)  # powered up first, as the contract says
        plan = plan_mod.load(root / "plans" / "devices" / "controller-lockstep.toml").with_overrides(
            duration_s=3.0, transport_text=bus)
        rec = Session(plan, runs_dir, progress=False).run()
    finally:
        device.terminate()
        device.wait(10)
    assert rec.verdict == "PASS", (rec.error, [j for j in rec.judgements if j["outcome"] != "PASS"])
    frames = _bench_frames(rec.run_dir)
    assert [int(v["Command"]) for _, v in frames] == [1, 1, 1, 0, 0, 0]
    codec = Codec()
    fid = codec.spec("EHA_MotorSpeedCmd").frame_id
    first = next(m for m in can.BLFReader(str(rec.run_dir / "can.blf")) if m.arbitration_id == fid)
    assert codec.decode_raw(fid, first.data)["Enable"] == 1  # sample 0 answered armed
    board = json.loads((runs_dir / "board.json").read_text())
    assert board["armed"] is False and board["reason"] == "disarmed"


def _wait_for_status(bus: str, timeout_s: float = 60.0) -> None:
    import time

    from protocols.runtime import transport
    codec = Codec()
    fid = codec.spec("EHA_ControllerStatus").frame_id
    rx = transport.open_node_bus(transport.parse(bus), frozenset(), frozenset({fid}))
    try:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if rx.recv(0.5) is not None:
                return
        raise AssertionError(f"the board sent no EHA_ControllerStatus on {bus} within {timeout_s:g} s")
    finally:
        rx.shutdown()
