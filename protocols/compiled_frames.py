"""A node's per-step frames through the kernels of protocols/generated_frames.py, the codec behind them.

One compiled call per frame instead of several Python ones (signals, E2E counter, CRC, decode).
Wherever a kernel does not take a value (a type or a raw value it does not reproduce bit for bit)
the reference, protocols/codec.py, encodes it, so bytes, errors and counters are the reference's
for every input (tests/test_generated_frames.py feeds both the same values).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import can

from protocols import generated_frames
from protocols.codec import Codec
from protocols.e2e import COUNTER_MODULUS
from protocols.errors import FrameError

Decoder = Callable[[bytes | bytearray], dict[str, Any] | None]


class FrameSender:
    """One frame a node sends, with its own E2E alive counter: every send of this frame by the node
    goes through here (the codec's own counter for the frame is left unused). `compiled` False: the
    codec on every frame, the reference."""

    def __init__(self, codec: Codec, name: str, fields: tuple[str, ...], compiled: bool = True) -> None:
        """`fields`: the order the node passes values in, checked here against the DBC's (every signal
        but the E2E counter and CRC, in the DBC's order, as the kernel takes them)."""
        spec = codec.spec(name)
        self.codec, self.name, self.frame_id = codec, name, spec.frame_id
        self.fields = tuple(s for s in spec.signals if s not in ("E2E_CRC", "E2E_Counter"))
        if fields != self.fields:
            raise FrameError(f"{name}: expected the signals {list(self.fields)} in this order, got {list(fields)}")
        self.kernel = generated_frames.ENCODERS.get(name) if compiled else None
        self.counter = 0
        if self.kernel is not None:  # compiled (or loaded from numba's cache) now, not at the first step
            self.kernel(0, *generated_frames.EXAMPLES[name])

    def frame(self, *values: Any) -> can.Message:
        """The frame of these signal values (in the DBC's order, without the E2E counter and CRC), the
        alive counter advanced (0..14): as `codec.encode(name, dict(zip(fields, values)))` would be."""
        c = self.counter
        self.counter = (c + 1) % COUNTER_MODULUS
        data = self.kernel(c, *values) if self.kernel is not None else None
        if data is None:
            return self.codec.encode(self.name, dict(zip(self.fields, values)), counter=c)
        return can.Message(arbitration_id=self.frame_id, data=data, is_extended_id=False)


def decoders(codec: Codec, names: Iterable[str]) -> dict[int, Decoder]:
    """The compiled P01 check and decode of each named frame that has one, by frame ID, for a Receiver;
    each is called once now (compiled or loaded from numba's cache before the first step)."""
    out = {}
    for name in names:
        decode = generated_frames.DECODERS.get(name)
        if decode is not None:
            decode(bytearray(codec.spec(name).length))  # a can.Message holds a bytearray: that signature
            out[codec.spec(name).frame_id] = decode
    return out
