"""Named parameters with limits and a MAVLink type, and their encoding on the wire.

PARAM_VALUE and PARAM_SET carry every value in a float field. REAL32 parameters are the
float itself; INT32 parameters (enumerations: controller kind, reference kind, switches) use
MAVLink's C-cast encoding, the integer converted to float (3 -> 3.0), which is what MAVProxy
shows as is and what the component advertises with MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST.
Names are at most 16 characters.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from protocols.errors import MavlinkError

MAX_PARAM_NAME = 16
REAL32 = 9  # MAV_PARAM_TYPE_REAL32
INT32 = 6  # MAV_PARAM_TYPE_INT32
_INT32_RANGE = (-(2**31), 2**31 - 1)


def encode(value: float, mav_type: int) -> float:
    """The float that goes into param_value (C-cast: an INT32 travels as its own value)."""
    return float(int(value)) if mav_type == INT32 else float(value)


def decode(wire: float, mav_type: int) -> float:
    """The parameter's value from param_value; an INT32 that is not a whole number stays as is
    so the table refuses it with a message naming the value."""
    if mav_type == INT32 and math.isfinite(wire) and float(wire).is_integer():
        return float(int(wire))
    return float(wire)


@dataclass
class Param:
    name: str
    value: float
    lo: float = -float("inf")
    hi: float = float("inf")
    description: str = ""
    mav_type: int = REAL32


@dataclass
class ParamTable:
    """Named parameters with limits; writes outside the limits (or non-integers to an INT32) are refused."""

    params: dict[str, Param] = field(default_factory=dict)
    version: int = 0  # bumped on every accepted change
    on_change: Callable[[str], None] | None = None  # runs on the link thread, off the loop

    def add(self, name: str, value: float, lo: float = -float("inf"), hi: float = float("inf"),
            description: str = "", mav_type: int = REAL32) -> None:
        if len(name) > MAX_PARAM_NAME:
            raise MavlinkError(f"parameter name: expected at most {MAX_PARAM_NAME} characters, got {name!r}")
        if mav_type not in (REAL32, INT32):
            raise MavlinkError(f"parameter {name}: expected type REAL32 ({REAL32}) or INT32 ({INT32}), got {mav_type}")
        if mav_type == INT32:
            lo, hi = max(lo, _INT32_RANGE[0]), min(hi, _INT32_RANGE[1])
        self.params[name] = Param(name, float(value), lo, hi, description, mav_type)

    def add_enum(self, name: str, value: int, count: int, description: str = "") -> None:
        """An INT32 parameter taking 0..count-1."""
        self.add(name, value, 0, count - 1, description, INT32)

    def set(self, name: str, value: float) -> str | None:
        """None when accepted, else why not."""
        p = self.params.get(name)
        if p is None:
            return f"unknown parameter {name!r}"
        if not math.isfinite(value) or not p.lo <= value <= p.hi:
            return f"{name}: expected a finite value in [{p.lo}, {p.hi}], got {value}"
        if p.mav_type == INT32 and not float(value).is_integer():
            return f"{name}: expected a whole number (INT32), got {value}"
        old = p.value
        if float(value) == old:
            return None
        p.value = float(value)
        if self.on_change is not None:
            try:
                self.on_change(name)
            except Exception as exc:
                p.value = old
                return f"{name}: {exc}"
        self.version += 1
        return None

    def get(self, name: str) -> float:
        return self.params[name].value

    def type_of(self, name: str) -> int:
        return self.params[name].mav_type

    def names(self) -> list[str]:
        return list(self.params)
