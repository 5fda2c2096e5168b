"""How a node's frames reach the socket: python-can's own bus calls, or a shorter path to the same socket.

A node's hot loop sends about one frame and receives about two per period (its own come back on
udp_multicast). On this 2-core VM python-can 4.6.1's udp_multicast `recv` costs 22-23 us of CPU
per frame and `send` 9-10 us, against 15 and 8.5 us on this path (`python -m bench.tools.measure.wire`):
python-can selects before every `recvmsg`, even when a datagram is waiting, and adds three
layers of calls. `UdpMulticastWire` keeps python-can's socket, its wire format (`pack_message`,
`unpack_message`: the same bytes, the same messages) and its kernel timestamps, and only shortens
the path: `recvmsg` at once, `select` only when nothing waits. Every other bus goes through `BusWire`, python-can's own calls.

One abstract base, one registry (`WIRES`, first match wins), the base choosing nothing itself:
a bus a wire does not recognise exactly (another python-can version, filters set on the bus)
gets `BusWire`.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import time
from abc import ABC, abstractmethod
from typing import ClassVar

import can

WIRE_ENV = "HIL_BENCH_WIRE"  # "python-can": every bus through python-can's own calls (A/B measurements)


class Wire(ABC):
    """send/recv of one python-can bus, with python-can's semantics and errors."""

    name: ClassVar[str]

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus

    @classmethod
    def fits(cls, bus: can.BusABC) -> bool:
        """True when this wire can carry `bus` exactly as python-can would."""
        return True

    @abstractmethod
    def send(self, msg: can.Message) -> None:
        """Raises can.CanOperationError or OSError as python-can does (UdpMulticastWire also keeps
        the errno in error_code, so NodeBus retries a full buffer there)."""

    @abstractmethod
    def recv(self, timeout: float | None) -> can.Message | None:
        """The next frame, or None when none came within `timeout` (None: wait for ever)."""


class BusWire(Wire):
    """python-can's own calls: every interface."""

    name = "python-can"

    def send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def recv(self, timeout: float | None) -> can.Message | None:
        return self.bus.recv(timeout)


class UdpMulticastWire(Wire):
    """python-can's udp_multicast socket and wire format, without its per-call layers."""

    name = "udp_multicast-direct"

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus)
        from can.interfaces.udp_multicast.utils import pack_message, unpack_message

        mc = bus._multicast  # type: ignore[attr-defined]
        self._sock: socket.socket = mc._socket
        self._dest = mc._send_destination
        self._max = int(mc.max_buffer)
        self._anc = int(mc.received_ancillary_buffer_size)
        self._stamp = struct.Struct(mc.received_timestamp_struct)
        self._pack = pack_message
        self._unpack = unpack_message
        self._fd = bus.protocol is can.CanProtocol.CAN_FD

    @classmethod
    def fits(cls, bus: can.BusABC) -> bool:
        try:
            from can.interfaces.udp_multicast import UdpMulticastBus
        except ImportError:
            return False
        if not isinstance(bus, UdpMulticastBus) or bus.filters:  # filters set later are applied in recv
            return False
        mc = getattr(bus, "_multicast", None)
        needed = ("_socket", "_send_destination", "max_buffer", "received_ancillary_buffer_size",
                  "received_timestamp_struct", "timestamp_nanosecond")
        return mc is not None and all(hasattr(mc, a) for a in needed) and bool(mc.timestamp_nanosecond)

    def send(self, msg: can.Message) -> None:
        if msg.is_fd and not self._fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        try:
            self._sock.sendto(self._pack(msg), self._dest)
        except OSError as exc:
            raise can.CanOperationError("failed to send via socket", error_code=exc.errno) from exc

    def recv(self, timeout: float | None) -> can.Message | None:
        sock = self._sock
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                data, anc, _, _ = sock.recvmsg(self._max, self._anc, socket.MSG_DONTWAIT)
            except BlockingIOError:
                # select, as python-can: poll and epoll round a timeout up to whole milliseconds,
                # and a real-time loop waits here for what is left of a 1 ms period
                if deadline is None:
                    ready = select.select((sock,), (), ())[0]
                else:
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        return None
                    ready = select.select((sock,), (), (), left)[0]
                if not ready:
                    return None
                continue
            except OSError as exc:
                raise can.CanOperationError(f"Failed to receive: {exc}", error_code=exc.errno) from exc
            if len(anc) != 1:
                raise can.CanOperationError("Only requested a single extra field but got a different amount")
            seconds, nanoseconds = self._stamp.unpack(anc[0][2])
            try:
                msg = self._unpack(data, replace={"timestamp": seconds + nanoseconds * 1.0e-9}, check=True)
            except Exception as exc:
                raise can.CanOperationError("could not unpack received message") from exc
            if (msg.is_fd and not self._fd) or (self.bus.filters and not self.bus._matches_filters(msg)):
                # python-can drops it and waits on for what is left of the timeout; so does this
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            return msg


WIRES: tuple[type[Wire], ...] = (UdpMulticastWire, BusWire)


def wire_for(bus: can.BusABC, direct: bool | None = None) -> Wire:
    """The first wire of WIRES that fits `bus`; python-can's own calls when `direct` is False
    (None: unless $HIL_BENCH_WIRE is "python-can"). Each node's report names the wire it used."""
    if direct is None:
        direct = os.environ.get(WIRE_ENV, "") != "python-can"
    for cls in WIRES if direct else (BusWire,):
        if cls.fits(bus):
            return cls(bus)
    return BusWire(bus)
