"""The bench as a CAN node that arms, disarms and E-stops: EHA_BenchCommand on the device's bus.

An external board speaks CAN, not MAVLink, so the bus is where it is armed. Each new command
goes out REPEATS times GAP_S apart with one Sequence (a receiver acts once per Sequence, so a
lost copy costs nothing and a re-send is never a second command). The bus is opened for each
command and closed after it: a sender that never reads would otherwise hold every frame of the
run (python-can's virtual bus queues them without bound).
"""

from __future__ import annotations

import random
import time

from protocols.codec import Codec
from protocols.runtime import transport
from protocols.runtime.transport import TransportSpec

FRAME = "EHA_BenchCommand"
COMMANDS = {"disarm": 0, "arm": 1, "estop": 2}  # the DBC's VAL_ of Command
TARGETS = {"all": 0, "controller": 1, "plant": 2}  # the DBC's VAL_ of Target
REPEATS = 3
GAP_S = 0.01


class BenchCommander:
    """Sends EHA_BenchCommand; opened on the bus the commanded node sits on."""

    def __init__(self, spec: TransportSpec, allow_lan: bool = False) -> None:
        self.codec = Codec()
        self.spec, self.allow_lan = spec, allow_lan
        self.own = frozenset({self.codec.spec(FRAME).frame_id})
        self.sequence = random.randrange(256)  # a board that outlives a session sees a new Sequence first
        self.sent: list[tuple[str, str, int]] = []  # (command, target, sequence), one per new command

    def send(self, command: str, target: str = "controller", repeats: int = REPEATS, gap_s: float = GAP_S) -> int:
        """One new command, `repeats` copies `gap_s` apart; returns its Sequence."""
        if command not in COMMANDS:
            raise ValueError(f"bench command: expected one of {sorted(COMMANDS)}, got {command!r}")
        if target not in TARGETS:
            raise ValueError(f"bench command target: expected one of {sorted(TARGETS)}, got {target!r}")
        self.sequence = (self.sequence + 1) % 256
        values = {"Command": COMMANDS[command], "Target": TARGETS[target], "Sequence": self.sequence}
        bus = transport.open_node_bus(self.spec, self.own, frozenset(), self.allow_lan)
        try:
            for i in range(repeats):
                if i:
                    time.sleep(gap_s)
                bus.send(self.codec.encode(FRAME, values))
        finally:
            bus.shutdown()
        self.sent.append((command, target, self.sequence))
        return self.sequence

    def close(self) -> None:
        """Nothing stays open between commands; kept so a session closes it like its other resources."""
