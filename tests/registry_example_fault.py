"""A bus fault defined in one file, as a new fault would be: behaviour, counter and detection as data.

tests/test_registries.py imports it first thing in a fresh interpreter and checks every table has it."""

from __future__ import annotations

from typing import Any

import can

from protocols import faults


@faults.register
class Truncate(faults.BusFault):
    name = "truncate"
    description = "cut frames to 4 bytes: value = probability"
    probability = True
    counter = "truncated"
    detected_by = "bad_length"

    @classmethod
    def forward(cls, link: faults.Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        if link.rng.random() < f.value:
            link.count(cls.counter)
            return [can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data[:4]), is_extended_id=False)], 0.0
        return out, 0.0
