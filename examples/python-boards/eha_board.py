"""What both example boards share: the bus, the DBC, AUTOSAR E2E Profile 1, the fault switch.

Written from docs/protocol.md and protocols/eha.dbc alone, on python-can, cantools,
autosar-e2e and msgpack (python-can's udp_multicast needs it): nothing of the bench is imported.
"""

from __future__ import annotations

import argparse
import math
import signal
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from e2e import p01

DBC = Path(__file__).resolve().parents[2] / "protocols" / "eha.dbc"
INT32_MIN = -(2**31)  # what a C board's (int32_t)NAN becomes on x86: the bench reads it as invalid


@dataclass(frozen=True)
class Fault:
    """`--fault NAME[=S]`: the misbehaviour, from S seconds of the board's own samples on."""

    name: str = "none"
    after_s: float = 0.0

    def active(self, samples_done: int, io_hz: float) -> bool:
        return self.name != "none" and samples_done >= self.after_s * io_hz


def parse_fault(text: str, known: tuple[str, ...]) -> Fault:
    name, _, at = text.partition("=")
    if name not in ("none", *known):
        raise argparse.ArgumentTypeError(f"--fault: expected one of none, {', '.join(known)} (NAME[=S]), got {text!r}")
    try:
        return Fault(name, float(at) if at else 0.0)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--fault {name}=S: expected seconds, got {at!r}") from exc


def add_bus_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", default="udp_multicast", help="python-can interface (socketcan, udp_multicast, ...)")
    p.add_argument("--channel", default="239.74.163.2", help="python-can channel: vcan0, or the multicast group")
    p.add_argument("--port", type=int, default=43113, help="udp_multicast only: the bus's port (one port per bus)")
    p.add_argument("--dbc", type=Path, default=DBC, help="the bus's DBC (default: protocols/eha.dbc)")
    p.add_argument("--io-hz", type=float, default=1000.0, help="the plant's sample rate (the plan's plant.io_hz)")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: at SIGINT/SIGTERM)")


def open_bus(args: argparse.Namespace) -> can.BusABC:
    if args.interface == "udp_multicast":
        return can.Bus(interface="udp_multicast", channel=args.channel, port=args.port, hop_limit=1)
    return can.Bus(interface=args.interface, channel=args.channel)


def stop_on_signals() -> list[bool]:
    """A flag list set at SIGINT/SIGTERM: the loops end and the bus closes."""
    stop = [False]

    def handler(*_: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


class Frames:
    """Encode (with the sender's alive counter and CRC) and check-decode the DBC's frames."""

    def __init__(self, dbc: Path) -> None:
        self.db = cantools.database.load_file(str(dbc))
        self.counter: dict[int, int] = {}

    def has(self, name: str) -> bool:
        return any(m.name == name for m in self.db.messages)

    def encode(self, name: str, signals: dict[str, float], raw: dict[str, int] | None = None,
               bad_crc: bool = False, stuck_counter: bool = False) -> can.Message:
        """A protected frame; `raw` overwrites a 32-bit signal at byte 4 with a raw integer
        (a value beyond the DBC's range, which cantools would refuse to encode)."""
        msg = self.db.get_message_by_name(name)
        data = bytearray(msg.encode({"E2E_CRC": 0, "E2E_Counter": 0, **signals}, strict=raw is None))
        for _, value in (raw or {}).items():
            data[4:8] = int(value).to_bytes(4, "little", signed=True)
        n = self.counter.get(msg.frame_id, 0)
        data[1] = (data[1] & 0xF0) | n
        if not stuck_counter:
            self.counter[msg.frame_id] = (n + 1) % 15  # P01: 0..14
        p01.e2e_p01_protect(data, msg.frame_id, data_id_mode=p01.E2E_P01_DATAID_BOTH, length=8,
                            increment_counter=False)
        if bad_crc:
            data[0] ^= 0xA5
        return can.Message(arbitration_id=msg.frame_id, data=bytes(data), is_extended_id=False)

    def decode(self, frame: can.Message) -> tuple[str, dict[str, float]] | None:
        """(name, signals) of a frame of the DBC that passes the P01 check; None otherwise."""
        try:
            msg = self.db.get_message_by_frame_id(frame.arbitration_id)
        except KeyError:
            return None
        data = bytearray(frame.data)
        if len(data) != msg.length or not p01.e2e_p01_check(data, msg.frame_id, data_id_mode=p01.E2E_P01_DATAID_BOTH,
                                                            length=8):
            return None
        values = msg.decode(bytes(data), decode_choices=False)
        if any(isinstance(v, float) and not math.isfinite(v) for v in values.values()):
            return None
        return msg.name, values  # type: ignore[return-value]
