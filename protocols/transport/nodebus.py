"""A node's view of the bus: its own frames dropped, a full transmit queue retried in bounds.

udp_multicast hands every node its own frames back, and vcan's default transmit queue of 10
frames raises ENOBUFS (python-can #2004, #1495); both are handled here once for every node.
"""

from __future__ import annotations

import errno
import time
from dataclasses import dataclass

import can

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
                 drop_own: bool = True) -> None:
        self.bus = bus
        self.own_ids = own_ids
        self.drop_own = drop_own
        self.tx = TxStats()
        if listen_ids is not None:
            bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(listen_ids)])

    def send(self, msg: can.Message) -> bool:
        """True when sent; a full buffer is retried MAX_TX_TRIES times, then counted as dropped."""
        for attempt in range(MAX_TX_TRIES):
            try:
                self.bus.send(msg)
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
        """Next frame from another node, or None at the timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                msg = self.bus.recv(remaining)
            except (can.CanOperationError, OSError):
                return None
            if msg is None:
                return None
            if self.drop_own and msg.arbitration_id in self.own_ids and not msg.is_extended_id:
                self.tx.own_dropped += 1
                continue
            return msg

    def shutdown(self) -> None:
        self.bus.shutdown()
