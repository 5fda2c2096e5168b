"""The plain-Python gates of the frame kernels in protocols/generated_frames.py, one pair for every frame.

A kernel reproduces the reference (protocols/codec.py) bit for bit only for an int given to an integer
signal and a float to a scaled one; the encoder gate lets those through and answers None for anything
else (its caller then hands the values to the reference). The decoder gate turns the checker's tuple
into the signals' dict. The kernels stay per frame (numba compiles each for its layout); these gates
are the same logic for every frame, so they are written once here rather than generated per frame.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Encoder = Callable[..., "bytearray | None"]
Decoder = Callable[[bytes | bytearray], "dict[str, Any] | None"]


def encoder(kernel: Callable[..., int], integer: tuple[bool, ...]) -> Encoder:
    """`kernel(buf, counter, *values)` behind its gate; `integer[i]`: signal i takes an int (else a float)."""
    count = len(integer)

    def encode(counter: int, *values: Any) -> bytearray | None:
        """The payload (counter 0-14 given), or None: the reference encodes those values."""
        if len(values) != count:
            raise TypeError(f"expected {count} signal values, got {len(values)}")
        for value, is_int in zip(values, integer):
            if not (value.__class__ is int if is_int else isinstance(value, float)):
                return None
        buf = bytearray(8)
        try:
            if kernel(buf, counter, *values) == 0:
                return buf
        except OverflowError:  # an int beyond int64
            return None
        return None

    return encode


def decoder(kernel: Callable[[bytes | bytearray], tuple[Any, ...]], names: tuple[str, ...]) -> Decoder:
    """`kernel(data)` -> (P01 holds, every signal in the DBC's order) as {signal: value}, or None where P01 rejects it."""

    def decode(data: bytes | bytearray) -> dict[str, Any] | None:
        got = kernel(data)
        if not got[0]:
            return None
        return dict(zip(names, got[1:]))

    return decode
