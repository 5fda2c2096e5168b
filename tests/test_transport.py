"""One contract, run against every transport this machine has."""

from __future__ import annotations

import errno
import os
import threading

import can
import pytest

from protocols.codec import Codec
from protocols.errors import TransportConfigError, UnsafeNetwork
from protocols.runtime import transport
from protocols.runtime.mavlink import free_udp_port
from protocols.runtime.transport import TransportSpec
from protocols.runtime.transport.nodebus import NodeBus
from tests.conftest import needs_isolated
from tests.test_protocol import SAMPLE_VALUES


class TransportContract:
    """Subclasses provide `spec()`; every test here runs on each transport."""

    def spec(self) -> TransportSpec:
        raise NotImplementedError

    @pytest.fixture
    def pair(self):
        spec = self.spec()
        a = transport.open_bus(spec)
        b = transport.open_bus(spec)
        codec = Codec()
        na = NodeBus(a, codec.ids_sent_by("Plant"))
        nb = NodeBus(b, frozenset())  # a recorder: keeps every frame
        yield na, nb
        na.shutdown()
        nb.shutdown()

    def test_every_frame_crosses_exactly(self, pair):
        na, nb = pair
        codec = Codec()
        for name, values in SAMPLE_VALUES.items():
            msg = codec.encode(name, values)
            assert na.send(msg)
            got = nb.recv(2.0)
            while got is not None and got.arbitration_id in nb.own_ids:
                got = nb.recv(2.0)
            assert got is not None, name
            assert got.arbitration_id == msg.arbitration_id and bytes(got.data) == bytes(msg.data)

    def test_own_frames_never_come_back(self, pair):
        na, nb = pair
        codec = Codec()
        na.send(codec.encode("EHA_LVDT", SAMPLE_VALUES["EHA_LVDT"]))
        assert nb.recv(2.0) is not None
        assert na.recv(0.2) is None  # udp_multicast echoes it; NodeBus drops it

    def test_filters(self):
        spec = self.spec()
        codec = Codec()
        a = NodeBus(transport.open_bus(spec), codec.ids_sent_by("Plant"))
        b = NodeBus(transport.open_bus(spec), frozenset(), listen_ids=frozenset({0x100}))
        try:
            a.send(codec.encode("EHA_LVDT", SAMPLE_VALUES["EHA_LVDT"]))
            a.send(codec.encode("EHA_MotorSpeedCmd", SAMPLE_VALUES["EHA_MotorSpeedCmd"]))
            got = b.recv(2.0)
            assert got is not None and got.arbitration_id == 0x100
            assert b.recv(0.2) is None
            assert b.rx_filtered == 1  # the LVDT frame: ignored, and counted
        finally:
            a.shutdown()
            b.shutdown()

    def test_a_polling_recv_gets_what_a_sleeping_one_gets(self, pair):
        """Lockstep's poll (NodeBus.spin_s): a frame waiting, one that comes after the poll is
        over, and a timeout shorter than the poll, on this transport's own recv(0)."""
        na, nb = pair
        codec = Codec()
        lvdt = codec.spec("EHA_LVDT").frame_id
        nb.spin_s = 0.5
        na.send(codec.encode("EHA_LVDT", SAMPLE_VALUES["EHA_LVDT"]))
        got = nb.recv(2.0)
        assert got is not None and got.arbitration_id == lvdt
        assert nb.recv(0.05) is None  # the timeout ends the poll
        nb.spin_s = 0.01
        later = threading.Timer(0.2, lambda: na.send(codec.encode("EHA_LVDT", SAMPLE_VALUES["EHA_LVDT"])))
        later.start()
        try:
            got = nb.recv(5.0)  # polls 10 ms, then sleeps until the frame
        finally:
            later.join()
        assert got is not None and got.arbitration_id == lvdt

    def test_full_transmit_buffer_is_retried_and_counted(self, pair, monkeypatch):
        na, _ = pair
        real_send = na.wire.send
        calls = {"n": 0}

        def flaky(msg):
            calls["n"] += 1
            if calls["n"] % 3:
                raise can.CanOperationError("No buffer space available", error_code=errno.ENOBUFS)
            return real_send(msg)

        monkeypatch.setattr(na.wire, "send", flaky)
        msg = Codec().encode("EHA_LVDT", SAMPLE_VALUES["EHA_LVDT"])
        assert all(na.send(msg) for _ in range(5))
        assert na.tx.retried == 10 and na.tx.dropped == 0

        def always_full(msg):
            raise OSError(errno.ENOBUFS, "No buffer space available")

        monkeypatch.setattr(na.wire, "send", always_full)
        assert na.send(msg) is False
        assert na.tx.dropped == 1


class TestVirtual(TransportContract):
    def spec(self):
        return TransportSpec("virtual", channel=f"contract-{os.getpid()}-{id(self)}")


@needs_isolated
class TestIsolated(TransportContract):
    def spec(self):
        return TransportSpec("isolated", port=free_udp_port())


@pytest.mark.socketcan
@pytest.mark.skipif(not os.path.exists("/sys/class/net/vcan0"), reason="no vcan0 on this machine (no SocketCAN kernel)")
class TestSocketCan(TransportContract):
    def spec(self):
        return TransportSpec("socketcan", channel="vcan0")


@pytest.mark.parametrize(("text", "field"), [
    ("nope", "expected one of"), ("isolated:10.0.0.1", "transport.group"), ("isolated:239.1.1.1:99999", "transport.port"),
    ("can:notaninterface:x", "transport.interface"), ("can:pcan", "can:INTERFACE:CHANNEL"), ("auto:x", "auto"),
    ("can:pcan:PCAN_USBBUS1:fast", "transport.bitrate"),
])
def test_bad_transport_spec_names_the_field(text, field):
    with pytest.raises(TransportConfigError, match=field):
        transport.parse(text)


def test_spec_round_trips_through_text():
    for text in ("socketcan:vcan1", "isolated:239.1.2.3:40000", "virtual:x", "can:pcan:PCAN_USBBUS1:500000",
                 "socketcan:can0,bitrate=500000,data_bitrate=2000000,fd=true", "isolated:239.1.2.3:40000,fd=true",
                 "can:kvaser:0:1000000,accept_virtual=true"):
        assert str(transport.parse(text)) == text


def test_isolated_refuses_outside_a_private_namespace(monkeypatch):
    monkeypatch.setattr(transport.netns, "in_private_namespace", lambda: False)
    with pytest.raises(UnsafeNetwork, match="leave the machine"):
        transport.open_bus(TransportSpec("isolated"))


def test_python_cans_udp_multicast_named_directly_refuses_outside_a_private_namespace(monkeypatch):
    monkeypatch.setattr(transport.netns, "in_private_namespace", lambda: False)
    with pytest.raises(UnsafeNetwork, match="leave the machine"):
        transport.open_bus(transport.parse("can:udp_multicast:239.74.163.9,port=47001"))


@pytest.mark.parametrize(("vcan", "netns_ok", "kind", "word"), [
    (True, True, "socketcan", "vcan0 exists"), (False, True, "isolated", "namespace can be made"),
    (False, False, "virtual", "no network namespace")])
def test_auto_chooses_by_what_the_machine_has_and_says_why(monkeypatch, vcan, netns_ok, kind, word):
    monkeypatch.setattr(transport.BACKENDS["socketcan"], "unavailable_reason", lambda spec: None if vcan else "no vcan0")
    monkeypatch.setattr(transport.netns, "in_private_namespace", lambda: False)
    monkeypatch.setattr(transport.netns, "can_unshare", lambda: netns_ok)
    spec, why = transport.resolve_auto(transport.parse("auto"))
    assert spec.kind == kind and word in why


class _ScriptedWire:
    """A wire that answers from a script and records the timeout of every call."""

    name = "scripted"

    def __init__(self, answers):
        self.answers = list(answers)  # None: nothing there; "block": a frame, but only to a sleeping call
        self.timeouts: list[float | None] = []

    def recv(self, timeout):
        self.timeouts.append(timeout)
        frame = can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False)
        if self.answers and self.answers[0] == "block":
            if timeout == 0.0:
                return None
            self.answers.pop(0)
            return frame
        return frame if self.answers and self.answers.pop(0) else None


def _bus_on(wire) -> NodeBus:
    nb = NodeBus(can.Bus(interface="virtual", channel=f"scripted-{os.getpid()}-{id(wire)}"), frozenset())
    nb.wire = wire
    return nb


def test_the_poll_asks_the_wire_with_a_zero_timeout_and_never_sleeps_in_it():
    wire = _ScriptedWire([None, None, None, True])
    nb = _bus_on(wire)
    nb.spin_s = 10.0
    assert nb.recv(30.0) is not None
    assert wire.timeouts == [0.0, 0.0, 0.0, 0.0]
    nb.shutdown()


def test_without_a_poll_the_wire_sleeps_for_the_whole_timeout():
    wire = _ScriptedWire([True])
    nb = _bus_on(wire)
    assert nb.recv(30.0) is not None
    assert len(wire.timeouts) == 1 and wire.timeouts[0] > 29.0
    nb.shutdown()


@pytest.mark.parametrize("timeout", [5.0, None], ids=["timeout", "forever"])
def test_after_the_poll_the_wire_sleeps_for_what_is_left(timeout):
    wire = _ScriptedWire(["block"])
    nb = _bus_on(wire)
    nb.spin_s = 0.002
    assert nb.recv(timeout) is not None
    polls, last = wire.timeouts[:-1], wire.timeouts[-1]
    assert polls and all(t == 0.0 for t in polls)
    assert last is None if timeout is None else 4.0 < last < 5.0
    nb.shutdown()


def test_a_timeout_inside_the_poll_ends_it_without_sleeping():
    wire = _ScriptedWire([])
    nb = _bus_on(wire)
    nb.spin_s = 10.0
    assert nb.recv(0.01) is None
    assert wire.timeouts and all(t == 0.0 for t in wire.timeouts)
    nb.shutdown()
