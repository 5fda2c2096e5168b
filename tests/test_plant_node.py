"""The plant as a CAN node: watchdog, bad commands, and the real-time runner's stall handling."""

from __future__ import annotations

import threading
import time

import can
import numpy as np
import pytest

from plant_emulator.node import (
    F_BAD_COMMAND,
    F_WATCHDOG,
    WD_OK,
    WD_TRIPPED,
    PlantNode,
    PlantRates,
    WatchdogConfig,
)
from plant_emulator.params import load_preset
from plant_emulator.runner import PlantRunner, RunOptions
from protocols.codec import Codec, Receiver
from protocols.nodeevents import EventCode
from protocols.runtime.transport.nodebus import NodeBus


def _node(recovery: str = "auto") -> PlantNode:
    return PlantNode(load_preset("seed-table1"), PlantRates(), watchdog=WatchdogConfig(0.05, recovery))


def _cmd(codec: Codec, w: float, echo: int = 0, enable: int = 1) -> can.Message:
    return codec.encode("EHA_MotorSpeedCmd", {"EchoSample": echo, "SpeedCmd": w, "Enable": enable})


def _status(node: PlantNode) -> dict[str, float]:
    msg = node.status_frame()
    return Codec().decode_raw(msg.arbitration_id, msg.data)


@pytest.mark.parametrize("recovery", ["auto", "latch"])
def test_watchdog_zeroes_the_motor_flags_it_and_recovers_by_policy(recovery):
    node, codec = _node(recovery), Codec()
    assert node.on_frame(_cmd(codec, 50.0), now=0.0) == pytest.approx(50.0)
    assert not node.check_watchdog(0.049)
    assert node.check_watchdog(0.051)  # no valid command for longer than the timeout
    assert node.held_cmd == 0.0 and node.wd_state == WD_TRIPPED and node.fault_flags & F_WATCHDOG
    (trip,) = [e for e in node.events if e.code is EventCode.WATCHDOG_TRIPPED]
    assert trip.sample == node.sample and trip.fields["silent_s"] == pytest.approx(0.051)
    assert trip.text.startswith(f"watchdog tripped at sample {node.sample}")
    st = _status(node)
    assert st["WatchdogState"] == WD_TRIPPED and int(st["FaultFlags"]) & F_WATCHDOG
    got = node.on_frame(_cmd(codec, 30.0), now=0.06)
    if recovery == "auto":
        assert got == pytest.approx(30.0) and node.wd_state == WD_OK and not node.fault_flags & F_WATCHDOG
        assert node.events[-1].code is EventCode.WATCHDOG_RECOVERED and node.events[-1].sample == node.sample
    else:
        assert got is None and node.held_cmd == 0.0 and node.wd_state == WD_TRIPPED
        node.reset_watchdog()
        assert node.on_frame(_cmd(codec, 30.0), now=0.07) == pytest.approx(30.0)


def test_bad_commands_are_never_applied_and_are_counted():
    node, codec = _node(), Codec()
    assert node.on_frame(_cmd(codec, 10.0), now=0.0) == pytest.approx(10.0)
    # corrupted: one bit flipped after the CRC was computed
    bad = _cmd(codec, 99.0)
    bad.data[5] ^= 0x04
    assert node.on_frame(bad, now=0.001) is None
    # repeated: the same alive counter again
    first = _cmd(codec, 20.0)
    assert node.on_frame(first, now=0.002) == pytest.approx(20.0)
    assert node.on_frame(first, now=0.003) is None
    # stale echo: answers a sample older than the window, or one not yet published
    for _ in range(100):
        node.advance(np.full(node.rates.substeps, node.held_cmd))
    assert node.on_frame(_cmd(codec, 33.0, echo=0), now=0.004) is None
    assert node.on_frame(_cmd(codec, 33.0, echo=node.sample + 5), now=0.005) is None
    # out of range: clamped to the DBC's +-200 rad/s and flagged
    assert node.on_frame(_cmd(codec, 1000.0, echo=node.sample), now=0.006) == pytest.approx(200.0)
    # Enable = 0 means zero, whatever the speed field says
    assert node.on_frame(_cmd(codec, 50.0, echo=node.sample, enable=0), now=0.007) == pytest.approx(0.0)
    rx = node.receiver.stats["EHA_MotorSpeedCmd"]
    assert rx.bad_crc == 1 and rx.duplicate == 1
    assert node.cmd_stats.rejected_echo == 2 and node.cmd_stats.clamped == 1
    assert node.fault_flags & F_BAD_COMMAND
    assert _status(node)["CmdRejected"] == 4  # CRC, duplicate, two stale echoes
    assert node.held_cmd == 0.0


def test_garbage_frames_never_raise_and_each_is_counted():
    node = _node()
    rng = np.random.default_rng(3)
    n = 2000
    for _ in range(n):
        fid = int(rng.choice([0x100, 0x310, int(rng.integers(0, 0x800))]))
        data = bytes(rng.integers(0, 256, int(rng.integers(0, 9))).astype(np.uint8))
        node.on_frame(can.Message(arbitration_id=fid, data=data, is_extended_id=False), now=0.0)  # never raises
    rx = node.receiver
    assert sum(s.received for s in rx.stats.values()) + rx.unknown_id + rx.ignored == n
    cmd = rx.stats["EHA_MotorSpeedCmd"]
    assert cmd.bad_length + cmd.bad_crc > 0.9 * cmd.received
    # with this seed no random frame passes length, CRC, counter and echo checks (regression value):
    # not one may be acted on, so the held command stays zero
    assert node.cmd_stats.accepted == 0 and node.held_cmd == 0.0


def _answering_controller(bus: can.BusABC, stop: threading.Event) -> None:
    """Echoes each LVDT sample with a small command, like a controller would."""
    codec, rx = Codec(), Receiver(Codec(), accept=frozenset({"EHA_LVDT"}))
    while not stop.is_set():
        msg = bus.recv(0.05)
        if msg is None:
            continue
        got = rx.receive(msg)
        if got is not None and got[0] == "EHA_LVDT":
            bus.send(codec.encode("EHA_MotorSpeedCmd", {"EchoSample": int(got[1]["Sample"]), "SpeedCmd": 1.0,
                                                        "Enable": 1}))


def test_realtime_runner_integrates_a_stall_instead_of_bursting():
    """A forced 40 ms stall: the missed periods are integrated and counted as overruns, and the
    LVDT sample counter jumps; no burst of frames follows. Function only, no timing figure."""
    channel = f"plant-rt-{time.monotonic_ns()}"
    node = PlantNode(load_preset("seed-table1"), PlantRates(), watchdog=WatchdogConfig(0.5))
    plant_bus = NodeBus(can.Bus(interface="virtual", channel=channel), node.own_ids, node.listen_ids)
    ctrl_bus = can.Bus(interface="virtual", channel=channel)
    spy = can.Bus(interface="virtual", channel=channel)
    runner = PlantRunner(node, plant_bus, RunOptions(mode="realtime", duration_s=0.4, supervisor_timeout_s=0))
    real_advance = node.advance
    stalled = []

    def advance(cmds: np.ndarray) -> None:
        if node.sample == 150 and not stalled:
            stalled.append(True)
            time.sleep(0.04)
        real_advance(cmds)

    node.advance = advance  # type: ignore[method-assign]
    stop = threading.Event()
    ctl = threading.Thread(target=_answering_controller, args=(ctrl_bus, stop), daemon=True)
    ctl.start()
    try:
        runner.run()
    finally:
        stop.set()
        ctl.join(2)
    samples = []
    while (m := spy.recv(0)) is not None:
        if m.arbitration_id == 0x110:
            samples.append(int(Codec().decode_raw(0x110, m.data)["Sample"]))
    for b in (plant_bus, ctrl_bus, spy):
        b.shutdown()
    assert runner.exit_reason == "duration reached"
    assert node.overruns >= 30  # the 40 ms stall, integrated period by period
    gaps = np.diff(samples)
    assert gaps.max() >= 30 and np.all(gaps >= 1)  # the counter shows the gap, never goes back
    # after the stall, one LVDT frame per period again: frames sent < samples simulated
    assert len(samples) < node.sample - 25
    assert node.cmd_stats.accepted > 100 and node.wd_state == WD_OK


def test_a_stop_while_lockstep_waits_for_an_answer_ends_the_wait_with_its_own_reason():
    """SIGTERM (the stop flag) during a lockstep wait: the plant stops at once with the stop's reason,
    not after its lockstep timeout as a 'controller silent' (exit PEER_SILENT)."""
    from protocols.runtime.realtime import StopFlag

    channel = f"plant-ls-{time.monotonic_ns()}"
    node = PlantNode(load_preset("seed-table1"), PlantRates(), watchdog=WatchdogConfig(0.5))
    bus = NodeBus(can.Bus(interface="virtual", channel=channel), node.own_ids, node.listen_ids)
    stop = StopFlag()
    runner = PlantRunner(node, bus, RunOptions(mode="lockstep", lockstep_timeout_s=60.0, supervisor_timeout_s=0),
                         stop=stop)
    t = threading.Thread(target=runner.run, daemon=True)
    t.start()
    time.sleep(0.3)
    stop.set("SIGTERM")
    t.join(20)  # far below the 60 s lockstep timeout the old wait sat out
    bus.shutdown()
    assert not t.is_alive()
    assert runner.exit_reason == "SIGTERM" and not runner.peer_silent
