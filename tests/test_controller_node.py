"""The controller as a board: safety paths, the parameter protocol, its own clock."""

from __future__ import annotations

import collections
import threading
import time

import can
import pytest

from controller_target.config import from_dict
from controller_target.node import (
    PARAMS,
    R_ESTOP,
    R_LVDT_TIMEOUT,
    R_SOFT_LIMIT,
    R_SUPERVISOR_LOST,
    ControllerNode,
)
from controller_target.runner import ControllerRunner, RunOptions
from protocols.codec import Codec
from protocols.nodeevents import EventCode, NodeEvent
from protocols.runtime.mavlink import CONTROLLER_SYSID, ComponentLink, GroundStation, free_udp_port, mavutil
from protocols.runtime.transport.nodebus import NodeBus


def _armed_node(**cfg: object) -> ControllerNode:
    node = ControllerNode(from_dict({"kind": "rbsc", "preset": "tuned", **cfg}), {"kind": "seed"}, lvdt_timeout_s=0.05)
    assert node.command("arm", [1.0])[0] and node.command("start", [0.0])[0]
    return node


def _lvdt(codec: Codec, sample: int, pos: float = 0.0, ok: int = 1) -> can.Message:
    return codec.encode("EHA_LVDT", {"SensorOK": ok, "Sample": sample, "Position": pos})


def _step(node: ControllerNode, msg: can.Message, now: float) -> dict[str, float] | None:
    """What the runner does with a frame: the command's signals, or None when not acted on."""
    got = node.receiver.receive(msg)
    if got is None or got[0] != "EHA_LVDT":
        return None
    out = node.on_lvdt(got[1], now)
    return Codec().decode_raw(out.arbitration_id, out.data)


def _status(node: ControllerNode) -> dict[str, float]:
    msg = node.status_frame()
    return Codec().decode_raw(msg.arbitration_id, msg.data)


def test_stale_repeated_and_corrupted_lvdt_frames_are_never_acted_on():
    node, codec = _armed_node(), Codec()
    first = _lvdt(codec, 10, 0.001)
    cmd = _step(node, first, 0.0)
    assert cmd is not None and cmd["Enable"] == 1 and cmd["EchoSample"] == 10
    assert _step(node, first, 0.001) is None  # repeated
    bad = _lvdt(codec, 11, 0.002)
    bad.data[6] ^= 0x10
    assert _step(node, bad, 0.001) is None  # corrupted
    assert _step(node, _lvdt(codec, 9, 0.002), 0.001) is None  # back in time (reordered)
    short = can.Message(arbitration_id=0x110, data=bytes(_lvdt(codec, 12).data[:6]), is_extended_id=False)
    assert _step(node, short, 0.001) is None  # wrong length
    st = node.receiver.stats["EHA_LVDT"]
    assert (st.duplicate, st.bad_crc, st.reordered, st.bad_length) == (1, 1, 1, 1)
    assert node.commands_sent == 1
    assert _status(node)["Rejected"] == 4
    # a sensor that reports a fault is read but never drives the motor
    cmd = _step(node, _lvdt(codec, 13, 0.002, ok=0), 0.002)
    assert cmd["Enable"] == 0 and cmd["SpeedCmd"] == 0.0


def test_lvdt_timeout_zeroes_the_command_and_the_status_says_why():
    node, codec = _armed_node(), Codec()
    _step(node, _lvdt(codec, 1), 0.0)
    assert not node.check_lvdt_timeout(0.04)
    assert node.check_lvdt_timeout(0.06)
    zero = Codec().decode_raw(0x100, node.zero_command().data)
    assert zero["SpeedCmd"] == 0.0 and zero["Enable"] == 0
    assert _status(node)["Reason"] == R_LVDT_TIMEOUT
    (timeout,) = [e for e in node.events if e.code is EventCode.LVDT_TIMEOUT]
    assert timeout.sample == node.k == 1 and timeout.fields == {"timeout_s": node.lvdt_timeout_s}
    _step(node, _lvdt(codec, 2), 0.07)  # fresh frames again: the reason clears
    node.check_lvdt_timeout(0.071)
    assert _status(node)["Reason"] == 0


def test_estop_disarms_latches_and_needs_a_reset():
    node, codec = _armed_node(), Codec()
    ok, _ = node.command("estop", [])
    assert ok and not node.armed and node.estop
    assert _step(node, _lvdt(codec, 1, 0.005), 0.0)["Enable"] == 0
    st = _status(node)
    assert st["EStop"] == 1 and st["Armed"] == 0 and st["Reason"] == R_ESTOP
    ok, why = node.command("arm", [1.0])
    assert not ok and "e-stop" in why
    node.command("reset", [])
    assert node.command("arm", [1.0])[0] and node.armed


def test_soft_limit_disarms():
    node, codec = _armed_node(soft_limit_m=0.02), Codec()
    for k in range(5):
        _step(node, _lvdt(codec, k, 0.03), k * 1e-3)
    assert not node.armed and node.reason == R_SOFT_LIMIT
    assert _step(node, _lvdt(codec, 6, 0.03), 0.006)["SpeedCmd"] == 0.0


class _SilentSupervisor:
    """A link whose ground station went quiet 10 s ago."""

    def __init__(self) -> None:
        self.pending_commands: collections.deque = collections.deque()
        self.sent: list[NodeEvent] = []

    def gcs_age(self, now: float) -> float:
        return 10.0

    def events(self, pending: list[NodeEvent]) -> None:
        self.sent += pending
        pending.clear()

    def ring(self, name: str, ncols: int) -> None:
        return None


def test_losing_the_supervisors_heartbeat_disarms_and_then_exits():
    node = _armed_node()
    bus = NodeBus(can.Bus(interface="virtual", channel=f"sup-{time.monotonic_ns()}"), node.own_ids, node.listen_ids)
    runner = ControllerRunner(node, bus, RunOptions(supervisor_timeout_s=3.0, exit_on_supervisor_loss_s=0.0),
                              link=_SilentSupervisor())  # type: ignore[arg-type]
    runner._started -= 1.0
    runner._housekeeping(time.monotonic())
    bus.shutdown()
    assert not node.armed and node.reason == R_SUPERVISOR_LOST
    assert runner.stop.reason == "supervisor heartbeat lost"
    (disarmed,) = [*runner.link.sent, *node.events]  # type: ignore[union-attr]  # sent at the next housekeeping
    assert disarmed.code is EventCode.DISARMED and disarmed.fields == {"reason": R_SUPERVISOR_LOST}


def test_internal_clock_steps_on_its_own_deadlines_with_the_latest_frame():
    """Function only: commands flow and each echoes a sample the plant published."""
    channel = f"ctl-clock-{time.monotonic_ns()}"
    node = _armed_node()
    bus = NodeBus(can.Bus(interface="virtual", channel=channel), node.own_ids, node.listen_ids)
    plant = can.Bus(interface="virtual", channel=channel)
    runner = ControllerRunner(node, bus, RunOptions(clock="internal", supervisor_timeout_s=0.0))
    t = threading.Thread(target=runner.run, daemon=True)
    t.start()
    codec, published, echoes = Codec(), set(), []
    deadline = time.monotonic()
    for k in range(300):
        plant.send(_lvdt(codec, k, 1e-4))
        published.add(k)
        deadline += 1e-3
        while (left := deadline - time.monotonic()) > 0:
            m = plant.recv(left)
            if m is not None and m.arbitration_id == 0x100:
                echoes.append(int(codec.decode_raw(0x100, m.data)["EchoSample"]))
    runner.stop.set("test over")
    t.join(2)
    bus.shutdown()
    plant.shutdown()
    assert len(echoes) > 50
    assert set(echoes) <= published
    assert echoes == sorted(echoes)


def test_parameter_protocol_round_trip_over_mavlink():
    node = ControllerNode(from_dict({"kind": "rbsc", "preset": "tuned"}), {"kind": "seed"})
    port = free_udp_port()
    gcs = GroundStation(port, {CONTROLLER_SYSID})
    link = ComponentLink(f"127.0.0.1:{port}", CONTROLLER_SYSID, node.params, command_handler=node.command)
    link.start()
    try:
        assert not gcs.wait_heartbeats({CONTROLLER_SYSID}, 10.0)
        listed = gcs.fetch_params(CONTROLLER_SYSID)
        assert set(PARAMS) <= set(listed) and "REF_KIND" in listed
        assert listed["CTRL_KR"] == pytest.approx(node.config.kr)
        assert gcs.set_param(CONTROLLER_SYSID, "CTRL_KR", 33.5) == pytest.approx(33.5)
        assert node.config.kr == pytest.approx(33.5)  # applied to the running law's config
        # out of range: refused, the old value comes back, a STATUSTEXT says why
        from protocols.errors import MavlinkError

        with pytest.raises(MavlinkError, match="expected"):
            gcs.set_param(CONTROLLER_SYSID, "CTRL_KR", -5.0)
        assert node.config.kr == pytest.approx(33.5)
        assert gcs.wait_for(lambda: any(e.code is EventCode.PARAM_REFUSED and e.fields == {"value": -5.0}
                                        for _, _, e in gcs.node_events), 3.0)
        assert not gcs.events  # its STATUSTEXT repeats the EHA_EVENT: not kept twice
        assert gcs.command(CONTROLLER_SYSID, "arm", 1.0) and node.armed
        # a stranger (system 77) writing to the controller's socket, or to the ground station's, is ignored
        mu = mavutil()
        ctrl_port = link.conn.port.getsockname()[1]
        for target in (ctrl_port, port):
            stranger = mu.mavlink_connection(f"udpout:127.0.0.1:{target}", source_system=77)
            stranger.mav.param_set_send(CONTROLLER_SYSID, 1, b"CTRL_KR", 99.0, mu.mavlink.MAV_PARAM_TYPE_REAL32)
            stranger.mav.heartbeat_send(6, 8, 0, 0, 0)
            stranger.close()
        time.sleep(0.5)
        assert node.config.kr == pytest.approx(33.5)
        assert link.ignored_foreign >= 2 and gcs.ignored_foreign >= 2
    finally:
        link.stop()
        gcs.close()
