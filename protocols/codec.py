"""Encode and decode the bench's frames, protected by AUTOSAR E2E Profile 1.

The DBC (protocols/eha.dbc) is the only definition of every frame. cantools reads it; the hot
path runs encoders and decoders generated from cantools' signal definitions when a Codec is made
(protocols/codegen.py: cantools' bytes and values exactly, checked frame by frame in
tests/test_fastcodec.py), because cantools' own encode and decode cost a large part of a lockstep
step (`hil-bench bench` and `python -m bench.tools.measure.codec` print both).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools

from protocols import codegen as fastcodec
from protocols.e2e import ACCEPTED, COUNTER_MODULUS, DataIdMode, FrameCrc, PlainFrameCrc, SequenceChecker, SequenceStats, Verdict
from protocols.errors import FrameError

DBC_PATH = Path(str(resources.files("protocols") / "eha.dbc"))
SAMPLE_MAX_GAP = 1024  # samples: a stall longer than about 1 s at 1 kHz needs 3 frames to resync


def load_database(path: Path = DBC_PATH) -> cantools.database.can.Database:
    return cantools.database.load_file(str(path))


@dataclass
class _FrameSpec:
    name: str
    frame_id: int
    length: int
    message: Any  # cantools Message
    signals: tuple[str, ...]
    sequence_signal: str  # "Sample" where present, else the 4-bit counter
    sender: str
    cycle_ms: int
    data_id: int  # E2EDataID: the AUTOSAR E2E P01 data ID (the CAN ID on this bus)
    data_id_mode: DataIdMode  # E2EDataIDMode
    fast: fastcodec.FrameCodec  # the generated encoder and decoder (or cantools', see fast.fallback)
    p01: FrameCrc | PlainFrameCrc  # the E2E P01 CRC and check of this frame, precomputed (or plain: the reference)
    encode: Callable[..., bytearray]  # (E2E counter, E2E CRC, {signal: value}): a signal left out is 0


def _sequence_signal(m: Any) -> str:
    """The DBC's E2ESequenceSignal: `Sample` for frames sent every I/O period (a 16-bit counter
    that tells the size of a gap), the 4-bit alive counter for the rest."""
    attrs = m.dbc.attributes if m.dbc is not None else {}
    name = attrs["E2ESequenceSignal"].value if "E2ESequenceSignal" in attrs else "E2E_Counter"
    if name not in {s.name for s in m.signals}:
        raise FrameError(f"{m.name}: E2ESequenceSignal: expected one of its signals, got {name!r}")
    return str(name)


def _attr(m: Any, name: str, default: object) -> object:
    attrs = m.dbc.attributes if m.dbc is not None else {}
    return attrs[name].value if name in attrs else default


def _e2e_config(m: Any) -> tuple[int, DataIdMode]:
    """(data ID, mode) from the DBC's E2EDataID and E2EDataIDMode (defaults: the CAN ID, BOTH)."""
    data_id = _attr(m, "E2EDataID", m.frame_id)
    if not isinstance(data_id, int) or not 0 <= data_id <= 0xFFFF:
        raise FrameError(f"{m.name}: E2EDataID: expected an integer 0-65535, got {data_id!r}")
    raw = _attr(m, "E2EDataIDMode", "BOTH")
    try:
        mode = DataIdMode.parse(raw if isinstance(raw, int | str) else str(raw))
    except ValueError as exc:
        raise FrameError(f"{m.name}: {exc}") from None
    if mode is DataIdMode.NIBBLE and any(s.start < 16 and s.start + s.length > 12 for s in m.signals):
        raise FrameError(f"{m.name}: E2EDataIDMode NIBBLE: expected bits 12-15 free for the data-ID nibble, "
                         f"got signals there")
    return data_id, mode


class Codec:
    """One per node: keeps its own transmit counters."""

    def __init__(self, path: Path = DBC_PATH, generated: bool = True) -> None:
        """generated False: cantools and the plain P01 CRC on every frame (the reference)."""
        self.db = load_database(path)
        self.frames: dict[str, _FrameSpec] = {}
        self.by_id: dict[int, _FrameSpec] = {}
        for m in self.db.messages:
            names = tuple(s.name for s in m.signals)
            data_id, mode = _e2e_config(m)
            fast = fastcodec.build(m, generated)
            spec = _FrameSpec(
                name=m.name, frame_id=m.frame_id, length=m.length, message=m, signals=names,
                sequence_signal=_sequence_signal(m),
                sender=m.senders[0] if m.senders else "", cycle_ms=int(m.cycle_time or 0),
                data_id=data_id, data_id_mode=mode, fast=fast,
                p01=FrameCrc(data_id, mode, m.length) if generated else PlainFrameCrc(data_id, mode),
                encode=fast.packer(("E2E_Counter", "E2E_CRC"), rest=True),
            )  # fmt: skip
            self.frames[m.name] = spec
            self.by_id[m.frame_id] = spec
        self._tx_counter = {name: 0 for name in self.frames}

    def spec(self, name: str) -> _FrameSpec:
        try:
            return self.frames[name]
        except KeyError:
            raise FrameError(f"frame: expected one of {sorted(self.frames)}, got {name!r}") from None

    def ids_sent_by(self, node: str) -> frozenset[int]:
        return frozenset(s.frame_id for s in self.frames.values() if s.sender == node)

    def fallbacks(self) -> dict[str, str]:
        """Frames the generator could not express, each with the reason: cantools encodes those."""
        return {name: spec.fast.fallback for name, spec in self.frames.items() if spec.fast.fallback}

    def encode(self, name: str, signals: dict[str, float], counter: int | None = None) -> can.Message:
        """A frame protected by AUTOSAR E2E P01: alive counter advanced (0..14), CRC computed;
        a signal left out is sent as 0, one the frame does not have is ignored."""
        spec = self.frames.get(name) or self.spec(name)
        if counter is None:
            counter = self._tx_counter[name]
            self._tx_counter[name] = (counter + 1) % COUNTER_MODULUS
        elif not 0 <= counter < COUNTER_MODULUS:
            raise FrameError(f"{name}: E2E counter: expected 0-{COUNTER_MODULUS - 1}, got {counter!r}")
        data = spec.encode(counter, 0, signals)
        spec.p01.protect(data)
        return can.Message(arbitration_id=spec.frame_id, data=data, is_extended_id=False)

    def decode_raw(self, frame_id: int, data: bytes | bytearray) -> dict[str, float]:
        """The signals of a frame, unchecked (as cantools' decode with scaling, without choices)."""
        return self.by_id[frame_id].fast.decode(data)

    def scale(self, name: str, signal: str) -> float:
        return float(self.spec(name).message.get_signal_by_name(signal).scale)


TIMELINE_MAX = 20_000  # marks kept (one per 50 samples at most: 1,000 s of anomalies at 1 kHz)
PLAIN = ("received", "accepted")  # traffic, not anomalies: left out of the timeline

@dataclass
class Receiver:
    """Checks and decodes frames for one node; counts every rejection by frame and reason."""

    codec: Codec
    accept: frozenset[str] | None = None  # frame names this node listens to; None = all
    stats: dict[str, SequenceStats] = field(default_factory=dict)
    unknown_id: int = 0
    ignored: int = 0
    _checkers: dict[int, SequenceChecker] = field(default_factory=dict)
    _alive: dict[int, int] = field(default_factory=dict)  # last E2E alive counter per ID (a repeat has a fresh one)
    # (sample, {frame: {counter: value}}) whenever a counter moved: see mark()
    timeline: list[tuple[int, dict[str, dict[str, int]]]] = field(default_factory=list)
    _moved: int = 0
    # by frame ID: a P01 check and decode in one call, None where P01 rejects (protocols/compiled_frames.py)
    decoders: dict[int, Callable[[bytes | bytearray], dict[str, Any] | None]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for spec in self.codec.frames.values():
            if self.accept is None or spec.name in self.accept:
                sampled = spec.sequence_signal == "Sample"
                checker = SequenceChecker(modulus=65536 if sampled else COUNTER_MODULUS, max_gap=SAMPLE_MAX_GAP if sampled else 0)
                self._checkers[spec.frame_id] = checker
                self.stats[spec.name] = checker.stats

    def receive(self, msg: can.Message) -> tuple[str, dict[str, float], Verdict] | None:
        """(frame name, signals, verdict) for an accepted frame; None for anything rejected.
        A REPEAT (a lockstep re-send of the last sample) comes back too: its receiver answers it
        again and must not act on it as a new sample.

        Never raises on bad input: that is counted instead."""
        fid = msg.arbitration_id
        spec = self.codec.by_id.get(fid)
        if spec is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.unknown_id += 1
            return None
        checker = self._checkers.get(fid)
        if checker is None:
            self.ignored += 1
            return None
        st = checker.stats
        data = msg.data
        if len(data) != spec.length:
            st.received += 1
            st.bad_length += 1
            return None
        decode = self.decoders.get(fid)
        values = decode(data) if decode is not None else None  # a compiled check and decode: None, see below
        if values is None and not spec.p01.valid(data):  # CRC, counter 0..14, data-ID nibble
            st.received += 1
            st.bad_crc += 1
            return None
        try:
            values = spec.fast.decode(data) if values is None else values
        except Exception:
            st.received += 1
            st.decode_error += 1
            return None
        alive = data[1] & 0x0F
        repeat = bool(values.get("Repeat")) and alive != self._alive.get(fid)
        verdict = checker.check(int(values[spec.sequence_signal]), repeat)
        if verdict not in ACCEPTED and verdict is not Verdict.REPEAT:
            return None
        self._alive[fid] = alive
        return spec.name, values, verdict

    def mark(self, sample: int) -> None:
        """Stamp the counters with the node's run-relative sample when any moved since the last mark.
        Counters are whole-run totals; the timeline lets the bench attribute what a receiver counted
        to the fault window it fell in (a fuzzer's bad CRCs are not a corruption's). Called every 50
        samples; costs a sum of ints when nothing moved; at most TIMELINE_MAX marks."""
        moved = sum(s.anomalies() for s in self.stats.values())
        if moved == self._moved or len(self.timeline) >= TIMELINE_MAX:
            return
        self._moved = moved
        self.timeline.append((sample, {name: {k: v for k, v in s.as_dict().items() if v and k not in PLAIN}
                                       for name, s in self.stats.items() if s.anomalies()}))

    def rejected(self) -> int:
        """Frames this node received for its IDs and did not act on, summed over IDs."""
        return sum(s.rejected for s in self.stats.values())

    def summary(self) -> dict[str, Any]:
        return {
            "frames": {name: s.as_dict() for name, s in self.stats.items()},
            "unknown_id": self.unknown_id,
            "ignored": self.ignored,
            "timeline": [[k, frames] for k, frames in self.timeline],
        }
