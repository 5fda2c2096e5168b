"""The wires under NodeBus and the recorder: one contract for each, and python-can on the other end.

`UdpMulticastWire` replaces python-can's udp_multicast send/recv calls on the hot path, so every
frame it sends is read back here by python-can's own UdpMulticastBus, and every frame python-can
sends is read by it, field by field, kernel timestamp included.
"""

from __future__ import annotations

import os
import threading
import time

import can
import pytest

from protocols.runtime import transport
from protocols.runtime.mavlink import free_udp_port
from protocols.runtime.transport import TransportSpec
from protocols.runtime.transport.wire import WIRES, BusWire, UdpMulticastWire, Wire, wire_for
from tests.conftest import needs_isolated

FIELDS = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "dlc", "is_fd",
          "bitrate_switch", "error_state_indicator")


def frames() -> list[can.Message]:
    """Standard, extended, remote, error, short and empty frames: what a fuzzer puts on the bus."""
    return [
        can.Message(arbitration_id=0x110, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02\x03", is_extended_id=True),
        can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(arbitration_id=0x0, data=b"", is_extended_id=False),
        can.Message(is_error_frame=True, arbitration_id=0x4, data=bytes(8)),
    ]


def same(a: can.Message, b: can.Message) -> bool:
    return all(getattr(a, f) == getattr(b, f) for f in FIELDS) and bytes(a.data) == bytes(b.data)


class WireContract:
    """Subclasses give `bus_spec()` and `wire_class`; every test here runs on each wire."""

    wire_class: type[Wire]
    direct = True  # how NodeBus asks the registry for this wire

    def bus_spec(self) -> TransportSpec:
        raise NotImplementedError

    @pytest.fixture
    def ends(self):
        spec = self.spec_used = self.bus_spec()
        a, b = transport.open_bus(spec), transport.open_bus(spec)
        assert self.wire_class.fits(a)
        yield self.wire_class(a), b
        a.shutdown()
        b.shutdown()

    def test_the_registry_picks_this_wire(self, ends):
        wire, _ = ends
        assert type(wire_for(wire.bus, direct=self.direct)) is self.wire_class
        assert type(wire_for(wire.bus, direct=False)) is BusWire

    def test_python_can_reads_every_frame_the_wire_sends(self, ends):
        wire, other = ends
        for msg in frames():
            wire.send(msg)
            got = other.recv(2.0)
            assert got is not None and same(got, msg), msg

    def test_the_wire_reads_every_frame_python_can_sends(self, ends):
        wire, other = ends
        for msg in frames():
            before = time.time()
            other.send(msg)
            got = wire.recv(2.0)
            while got is not None and not same(got, msg):  # udp_multicast: the wire's own frames come back
                got = wire.recv(2.0)
            assert got is not None, msg
            assert before - 1.0 < got.timestamp < time.time() + 1.0  # the receive time, not the sender's field

    def test_a_timeout_returns_none_and_zero_does_not_wait(self, ends):
        wire, _ = ends
        t0 = time.monotonic()
        assert wire.recv(0.05) is None
        assert time.monotonic() - t0 >= 0.045
        assert wire.recv(0.0) is None

    def test_no_timeout_waits_for_the_next_frame(self, ends):
        wire, other = ends
        msg = frames()[0]
        sender = threading.Timer(0.1, other.send, (msg,))
        sender.start()
        got = wire.recv(None)
        while got is not None and not same(got, msg):
            got = wire.recv(None)
        sender.join()
        assert got is not None and same(got, msg)


class TestBusWireVirtual(WireContract):
    wire_class = BusWire

    def bus_spec(self):
        return TransportSpec("virtual", channel=f"wire-{os.getpid()}-{id(self)}")


@needs_isolated
class TestBusWireUdpMulticast(WireContract):
    wire_class = BusWire
    direct = False

    def bus_spec(self):
        return TransportSpec("isolated", port=free_udp_port())


@needs_isolated
class TestUdpMulticastWire(WireContract):
    wire_class = UdpMulticastWire

    def bus_spec(self):
        return TransportSpec("isolated", port=free_udp_port())

    def test_an_fd_frame_on_a_classic_bus_is_dropped_as_python_can_drops_it(self, ends):
        _, fd_sender = ends  # python-can's udp_multicast is CAN FD unless told otherwise
        classic = can.Bus(**transport.bus_kwargs(self.spec_used), fd=False)
        try:
            wire = UdpMulticastWire(classic)
            fd_sender.send(can.Message(arbitration_id=0x110, data=bytes(12), is_fd=True, is_extended_id=False))
            fd_sender.send(frames()[0])
            got = wire.recv(2.0)
            assert got is not None and same(got, frames()[0])
            with pytest.raises(can.CanOperationError, match="FD"):
                wire.send(can.Message(arbitration_id=0x110, data=bytes(12), is_fd=True, is_extended_id=False))
        finally:
            classic.shutdown()

    def test_a_zero_timeout_returns_after_dropping_an_fd_frame(self, ends):
        _, fd_sender = ends
        classic = can.Bus(**transport.bus_kwargs(self.spec_used), fd=False)
        try:
            wire = UdpMulticastWire(classic)
            fd_sender.send(can.Message(arbitration_id=0x110, data=bytes(12), is_fd=True, is_extended_id=False))
            time.sleep(0.05)
            assert wire.recv(0.0) is None  # python-can: one dropped frame, no time left, None
        finally:
            classic.shutdown()

    def test_filters_set_after_the_wire_are_applied(self, ends):
        wire, other = ends
        wire.bus.set_filters([{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}])
        other.send(frames()[0])  # 0x110: filtered out
        other.send(frames()[2])  # 0x7FF: kept
        got = wire.recv(2.0)
        assert got is not None and got.arbitration_id == 0x7FF

    def test_a_bus_with_filters_gets_python_cans_own_calls(self, ends):
        wire, _ = ends
        wire.bus.set_filters([{"can_id": 0x110, "can_mask": 0x7FF}])
        assert not UdpMulticastWire.fits(wire.bus)
        assert type(wire_for(wire.bus)) is BusWire

    def test_a_closed_socket_raises_python_cans_error(self, ends):
        wire, _ = ends
        wire._sock.close()
        with pytest.raises(can.CanOperationError):
            wire.send(frames()[0])
        with pytest.raises(can.CanOperationError):
            wire.recv(0.0)


def test_every_wire_has_a_contract_class():
    tested = {c.wire_class for c in (TestBusWireVirtual, TestBusWireUdpMulticast, TestUdpMulticastWire)}
    assert tested == set(WIRES)
