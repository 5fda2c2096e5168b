"""One session per CAN bus: a second session on a shared SocketCAN channel refuses to start.

Two sessions on one vcan0 (two users, two CI jobs) would each take the other's frames for its
own: the frames carry the same IDs and the E2E counters look plausible. Before a session opens
its buses it claims each SocketCAN channel it will use: an exclusive lock per channel (sessions
started at the same instant on one machine, before either sends a frame) and a short listen
with kernel filters for frames of the IDs its own nodes will send (a sender the lock cannot
see: another namespace sharing the bus, a bench without the lock, a real device). Either
refuses with a message naming a channel that is free. Other transports need no claim: each
isolated session has its own namespace and port, each virtual session its own channel.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Iterable
from pathlib import Path

import can

from bench.errors import BusInUse
from protocols.codec import Codec
from protocols.runtime.transport import TransportSpec, netns

LISTEN_S = 0.5  # a running bench sends tens of frames in this window, even a lockstep one under emulation
LOCK_DIRS = (Path("/run/lock"), Path("/tmp"))  # noqa: S108 - a lock per channel, shared by every user


def _lock_path(channel: str) -> Path:
    for d in LOCK_DIRS:
        if d.is_dir() and os.access(d, os.W_OK):
            return d / f"hil-bench-socketcan-{channel}.lock"
    raise BusInUse(f"socketcan:{channel}: no writable folder for the bus lock (tried {[str(d) for d in LOCK_DIRS]})")


def _try_lock(channel: str) -> int | None:
    """An fd holding the channel's lock, or None when another process holds it."""
    path = _lock_path(channel)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


def _holder(channel: str) -> str:
    try:
        pid = _lock_path(channel).read_text().strip()
    except OSError:
        return "another session"
    return f"another session (pid {pid})" if pid else "another session"


def vcan_channels() -> list[str]:
    names = set(netns.interfaces())
    names.update(p.name for p in Path("/sys/class/net").glob("vcan*"))
    return sorted((n for n in names if n.startswith("vcan")), key=lambda n: (len(n), n))


def free_channels(exclude: Iterable[str]) -> list[str]:
    """vcan channels nobody has claimed (checked by taking and dropping their lock)."""
    out = []
    for ch in vcan_channels():
        if ch in exclude:
            continue
        fd = _try_lock(ch)
        if fd is not None:
            os.close(fd)
            out.append(ch)
    return out


def _advice(busy: str, claimed: Iterable[str]) -> str:
    free = free_channels({busy, *claimed})
    if free:
        return "free: " + ", ".join(f"--transport socketcan:{ch}" for ch in free)
    return ("no free vcan here: make one (ip link add dev vcan2 type vcan; ip link set up vcan2) "
            "and pass --transport socketcan:vcan2")


def _foreign_frame(channel: str, ids: frozenset[int], listen_s: float) -> can.Message | None:
    """The first frame with one of `ids` heard within `listen_s` (kernel filters: nothing else wakes us)."""
    bus = can.Bus(interface="socketcan", channel=channel,
                  can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(ids)])
    try:
        deadline = time.monotonic() + listen_s
        while (left := deadline - time.monotonic()) > 0:
            msg = bus.recv(left)
            if msg is not None and not msg.is_error_frame and msg.arbitration_id in ids:
                return msg
        return None
    finally:
        bus.shutdown()


class BusClaim:
    """The locks of the channels one session uses; released at the end of the session."""

    def __init__(self, fds: dict[str, int]) -> None:
        self.fds = fds

    @property
    def channels(self) -> list[str]:
        return list(self.fds)

    def release(self) -> None:
        for fd in self.fds.values():
            os.close(fd)
        self.fds = {}

    def __del__(self) -> None:
        self.release()


def claim(specs: Iterable[TransportSpec], own_ids: frozenset[int], listen_s: float = LISTEN_S) -> BusClaim:
    """Claim every SocketCAN channel in `specs`, or raise BusInUse naming a free one.

    `own_ids`: the IDs this session's own nodes send (not an external device's)."""
    channels = list(dict.fromkeys(s.channel for s in specs if s.kind == "socketcan"))
    got = BusClaim({})
    for ch in channels:
        fd = _try_lock(ch)
        if fd is None:
            got.release()
            raise BusInUse(f"socketcan:{ch} is in use by {_holder(ch)}: two sessions on one bus would mix their "
                           f"frames; {_advice(ch, channels)}")
        got.fds[ch] = fd
    for ch in channels:
        msg = _foreign_frame(ch, own_ids, listen_s) if own_ids else None
        if msg is not None:
            got.release()
            name = Codec().by_id.get(msg.arbitration_id)
            raise BusInUse(f"socketcan:{ch} already carries frame 0x{msg.arbitration_id:03X}"
                           f"{f' ({name.name})' if name else ''} that this session's nodes send: another "
                           f"bench or device is on this bus; {_advice(ch, channels)}")
    return got


def session_ids(external: str) -> frozenset[int]:
    """The IDs the bench's own nodes send in a session with `external` ('' , 'plant', 'controller')."""
    codec = Codec()
    nodes = [n for n, side in (("Plant", "plant"), ("Controller", "controller")) if side != external]
    return frozenset().union(*(codec.ids_sent_by(n) for n in nodes))
