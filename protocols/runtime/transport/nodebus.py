"""A node's view of the bus: its own frames dropped, a full transmit queue retried in bounds.

udp_multicast hands every node its own frames back, and vcan's default transmit queue of 10
frames raises ENOBUFS (python-can #2004, #1495); both are handled here once for every node.
"""

from __future__ import annotations

import errno
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from protocols.runtime.transport.wire import Wire, wire_for

MAX_TX_TRIES = 4
TX_RETRY_SLEEP_S = 0.0002


@dataclass
class TxStats:
    sent: int = 0
    retried: int = 0
    dropped: int = 0
    own_dropped: int = 0  # own frames echoed back by the transport and discarded

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def _buffer_full(exc: Exception) -> bool:
    if isinstance(exc, OSError) and exc.errno in (errno.ENOBUFS, errno.EAGAIN):
        return True
    return isinstance(exc, can.CanOperationError) and (
        getattr(exc, "error_code", None) in (errno.ENOBUFS, errno.EAGAIN) or "buffer" in str(exc).lower()
    )


class NodeBus:
    """Wraps a python-can bus for one node (the plant, the controller, a gateway side)."""

    def __init__(self, bus: can.BusABC, own_ids: frozenset[int], listen_ids: frozenset[int] | None = None,
                 drop_own: bool = True, echoes_own: bool = False) -> None:
        self.bus = bus
        self.wire: Wire = wire_for(bus)  # the same frames and errors as bus.send/recv, fewer layers
        self.echoes_own = echoes_own  # the transport hands our own frames back (udp_multicast)
        self.own_ids = own_ids
        self.listen_ids = listen_ids
        self.drop_own = drop_own
        self.tx = TxStats()
        # filtered here, not by python-can's set_filters, which discards silently: a babbling node or
        # a fuzzer's frames must be counted (by ID class) before they are ignored
        self.rx_filtered = 0  # standard IDs this node does not listen to
        self.rx_extended = 0  # 29-bit IDs (the bench uses none)
        self.rx_error_frames = 0
        self.spin_s = 0.0  # recv polls this long before it sleeps (NodeRunner sets it in lockstep)

    def send(self, msg: can.Message) -> bool:
        """True when sent; a full buffer is retried MAX_TX_TRIES times, then counted as dropped."""
        for attempt in range(MAX_TX_TRIES):
            try:
                self.wire.send(msg)
                self.tx.sent += 1
                return True
            except (can.CanOperationError, OSError) as exc:
                if not _buffer_full(exc) or attempt == MAX_TX_TRIES - 1:
                    break
                self.tx.retried += 1
                time.sleep(TX_RETRY_SLEEP_S)
        self.tx.dropped += 1
        return False

    def recv(self, timeout: float | None) -> can.Message | None:
        """Next frame from another node, or None at the timeout. With `spin_s` set, the first
        spin_s of the wait poll the wire (recv with a zero timeout) instead of sleeping in it."""
        now = time.monotonic()
        deadline = None if timeout is None else now + timeout
        spin_end = now + self.spin_s if self.spin_s > 0.0 else 0.0
        while True:
            now = time.monotonic()
            remaining = None if deadline is None else max(0.0, deadline - now)
            if spin_end:
                if now < spin_end and remaining != 0.0:
                    remaining = 0.0
                else:
                    spin_end = 0.0  # the poll is over: sleep for what is left
            try:
                msg = self.wire.recv(remaining)
            except (can.CanOperationError, OSError):
                return None
            if msg is None:
                if spin_end:
                    continue
                return None
            if msg.is_error_frame:
                self.rx_error_frames += 1
                continue
            if msg.is_extended_id:
                self.rx_extended += 1
                continue
            fid = msg.arbitration_id
            if self.drop_own and fid in self.own_ids:
                self.tx.own_dropped += 1
                continue
            if self.listen_ids is not None and fid not in self.listen_ids:
                self.rx_filtered += 1
                continue
            return msg

    def rx_counts(self) -> dict[str, int]:
        """Frames ignored before any E2E check, by reason. `own_id_foreign`: frames with one of our
        IDs that we did not send (a babbling node or a fuzzer); on a transport that echoes our own
        frames it is what came beyond one echo per frame sent."""
        own = self.tx.own_dropped - (self.tx.sent if self.echoes_own else 0)
        return {"filtered": self.rx_filtered, "extended": self.rx_extended, "error_frames": self.rx_error_frames,
                "own_id_foreign": max(0, own)}

    def shutdown(self) -> None:
        self.bus.shutdown()


SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux: beyond net.core.rmem_max, for a privileged process


def enlarge_receive_buffer(bus: can.BusABC, nbytes: int) -> int:
    """Ask the kernel for `nbytes` of receive buffer on the bus's socket (the effective size, 0 when the
    bus has no socket). A listener that drains in batches (the CAN recorder) must hold what arrives
    while the supervisor's other threads have the GIL: the default (~200 KB, a few hundred datagrams
    of skb overhead on udp_multicast) is 0.1 s of the bench's traffic. A privileged process gets it
    past net.core.rmem_max; any other gets what the limit allows."""
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return 0
    if fd is None or fd < 0:
        return 0
    sock = socket.socket(fileno=os.dup(fd))
    try:
        for opt in (SO_RCVBUFFORCE, socket.SO_RCVBUF):
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, nbytes)
                break
            except OSError:
                continue
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    finally:
        sock.close()


def socket_drops(bus: can.BusABC | Any) -> int | None:
    """Datagrams the kernel dropped on the bus's UDP socket (or a plain socket's) for want of room
    in its receive buffer (the `drops` column of /proc/net/udp and udp6, found by the socket's
    inode); None when there is no UDP socket (python-can's virtual bus, SocketCAN)."""
    try:
        fd = bus.fileno()
        inode = os.fstat(fd).st_ino if fd is not None and fd >= 0 else None
    except (NotImplementedError, AttributeError, OSError):
        return None
    for table in ("udp", "udp6"):
        try:
            lines = Path(f"/proc/self/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) > 12 and f[9] == str(inode):
                return int(f[12])
    return None
