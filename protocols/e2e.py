"""End-to-end protection: AUTOSAR E2E Profile 1 (P01), exactly as the standard specifies it.

Byte 0 carries the CRC, the low nibble of byte 1 the alive counter (0..14; 15 is invalid in P01).
The CRC is CRC-8 SAE J1850 (polynomial 0x1D) chained the way P01 chains AUTOSAR's
Crc_CalculateCRC8: over the data ID (per the data-ID mode) and then every payload byte but the
CRC slot, which makes the effective register start at 0x00 and end without a final XOR. The
data ID and its inclusion mode are per frame (DBC attributes E2EDataID, E2EDataIDMode; the
bench uses DATAID_BOTH with the data ID equal to the CAN ID). The independent implementation
in PyPI's `autosar-e2e` accepts every frame this module protects (tests/test_e2e_standard.py).

Where a frame has a 16-bit sample counter it, not the 4-bit counter, tells the size of a gap (an
alive counter of 15 values wraps during a 15 ms stall).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, IntEnum
from functools import lru_cache


def _table() -> list[int]:
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        out.append(crc)
    return out


_TABLE = _table()
COUNTER_MODULUS = 15  # P01's alive counter runs 0..14


class DataIdMode(IntEnum):
    """How P01 folds the 16-bit data ID into the CRC; values as AUTOSAR's E2E_P01DataIDMode."""

    BOTH = 0  # low byte, then high byte
    ALT = 1  # low byte with an even counter, high byte with an odd one
    LOW = 2  # low byte only
    NIBBLE = 3  # low byte, then 0x00; the high byte's low nibble is sent in bits 12..15

    @classmethod
    def parse(cls, text: str | int) -> DataIdMode:
        try:
            return cls[text] if isinstance(text, str) else cls(text)
        except (KeyError, ValueError):
            raise ValueError(f"E2EDataIDMode: expected one of {[m.name for m in cls]}, got {text!r}") from None


_BOTH, _ALT, _LOW, _NIBBLE = DataIdMode.BOTH, DataIdMode.ALT, DataIdMode.LOW, DataIdMode.NIBBLE  # plain names: an
# Enum class's member look-up costs about ten of them in Python 3.11, a per-frame cost here


def crc8_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8 SAE J1850 as catalogued (init 0xFF, final XOR 0xFF); crc8_j1850(b"123456789") == 0x4B."""
    for b in data:
        crc = _TABLE[crc ^ b]
    return crc ^ 0xFF


def frame_crc(data_id: int, payload: bytes | bytearray, mode: DataIdMode = DataIdMode.BOTH) -> int:
    """The P01 CRC of a frame whose byte 0 is the CRC slot (excluded) and byte 1 holds the counter."""
    lo, hi = data_id & 0xFF, (data_id >> 8) & 0xFF
    if mode is _BOTH:
        crc = _TABLE[_TABLE[lo] ^ hi]
    elif mode is _LOW:
        crc = _TABLE[lo]
    elif mode is _ALT:
        crc = _TABLE[hi if payload[1] & 0x01 else lo]
    else:  # NIBBLE: the high byte counts as 0x00 in the CRC; its nibble travels in the frame
        crc = _TABLE[_TABLE[lo]]
    for b in payload[1:]:
        crc = _TABLE[crc ^ b]
    return crc


def p01_valid(data_id: int, payload: bytes | bytearray, mode: DataIdMode = DataIdMode.BOTH) -> bool:
    """The P01 check of one frame on its own: counter in range, data-ID nibble, CRC."""
    if payload[1] & 0x0F >= COUNTER_MODULUS:
        return False
    if mode is _NIBBLE and payload[1] >> 4 != (data_id >> 8) & 0x0F:
        return False
    return frame_crc(data_id, payload, mode) == payload[0]


@lru_cache(maxsize=64)
def _shifted_tables(length: int) -> tuple[tuple[int, ...], ...]:
    """tables[i][b]: what byte b at position i of a `length`-byte frame adds to the CRC register
    after the last byte (the table CRC is linear: T[a ^ b] == T[a] ^ T[b]); position 0, the CRC slot,
    adds nothing."""
    power = tuple(range(256))  # T^0
    shifted: list[tuple[int, ...]] = []
    for _ in range(length - 1):
        power = tuple(_TABLE[x] for x in power)
        shifted.append(power)
    return ((0,) * 256, *shifted[::-1])


class FrameCrc:
    """The P01 CRC and check of one frame (data ID, mode, length). For an 8-byte frame (classic CAN,
    every frame of this bench) each byte's share of the CRC is precomputed: seven table look-ups
    and no loop, about a third of frame_crc's register walk, which any other length keeps. Gives
    frame_crc's result for every payload (tests/test_fastcodec.py)."""

    def __init__(self, data_id: int, mode: DataIdMode, length: int) -> None:
        if length < 2:
            raise ValueError(f"P01 frame length: expected at least 2 bytes (CRC, counter), got {length}")
        self.data_id, self.mode, self.length = data_id, mode, length
        self._tables = _shifted_tables(length)
        zeros = bytes(length)
        odd = b"\x00\x01" + zeros[2:]
        # the data ID's share (the CRC of an all-zero payload), for an even and an odd counter (ALT)
        self._start = (frame_crc(data_id, zeros, mode), frame_crc(data_id, odd, mode) ^ self._tables[1][1])
        self._nibble = (data_id >> 8) & 0x0F if mode is _NIBBLE else -1  # -1: no nibble sent

    def crc(self, payload: bytes | bytearray) -> int:
        if len(payload) != 8 or self.length != 8:
            return frame_crc(self.data_id, payload, self.mode)
        _, b1, b2, b3, b4, b5, b6, b7 = payload
        _, t1, t2, t3, t4, t5, t6, t7 = self._tables
        return self._start[b1 & 0x01] ^ t1[b1] ^ t2[b2] ^ t3[b3] ^ t4[b4] ^ t5[b5] ^ t6[b6] ^ t7[b7]

    def valid(self, payload: bytes | bytearray) -> bool:
        """p01_valid for this frame."""
        if payload[1] & 0x0F >= COUNTER_MODULUS:
            return False
        if self._nibble >= 0 and payload[1] >> 4 != self._nibble:
            return False
        return self.crc(payload) == payload[0]

    def protect(self, payload: bytearray) -> None:
        """The data-ID nibble (mode NIBBLE) and the CRC into a frame whose counter is in place."""
        if self._nibble >= 0:
            payload[1] = (payload[1] & 0x0F) | (self._nibble << 4)
        payload[0] = self.crc(payload)


@dataclass(frozen=True)
class PlainFrameCrc:
    """frame_crc and p01_valid for one frame, as FrameCrc's interface: the reference it is compared with."""

    data_id: int
    mode: DataIdMode

    def crc(self, payload: bytes | bytearray) -> int:
        return frame_crc(self.data_id, payload, self.mode)

    def valid(self, payload: bytes | bytearray) -> bool:
        return p01_valid(self.data_id, payload, self.mode)

    def protect(self, payload: bytearray) -> None:
        if self.mode is _NIBBLE:
            payload[1] = (payload[1] & 0x0F) | (((self.data_id >> 8) & 0x0F) << 4)
        payload[0] = self.crc(payload)


class Verdict(Enum):
    OK = "ok"
    LOST = "ok_after_loss"  # accepted; frames were lost before it
    DUPLICATE = "duplicate"
    REORDERED = "reordered"
    BAD_CRC = "bad_crc"
    BAD_LENGTH = "bad_length"
    OUT_OF_WINDOW = "out_of_window"
    REPEAT = "repeat"  # a lockstep re-send of the last sample (its Repeat signal set): answer it again, never recompute


ACCEPTED = (Verdict.OK, Verdict.LOST)
MAX_REPEATS = 3  # lockstep re-sends of one sample before the plant declares its peer silent


@dataclass
class SequenceStats:
    """Per-frame receive counters; every rejection counted by reason."""

    received: int = 0
    accepted: int = 0
    lost: int = 0
    duplicate: int = 0
    reordered: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    decode_error: int = 0
    out_of_window: int = 0  # a jump ahead larger than any credible gap (a forged or garbled frame)
    repeated: int = 0  # lockstep re-sends of a sample already received (not rejected: answered again)
    resynced: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)

    def anomalies(self) -> int:
        """Every counter that is not plain traffic (a frame lost counts though none was rejected)."""
        return self.rejected + self.lost + self.repeated + self.resynced

    @property
    def rejected(self) -> int:
        """Frames of this ID not acted on, whatever the reason."""
        return (self.bad_crc + self.bad_length + self.duplicate + self.reordered + self.decode_error
                + self.out_of_window)


@dataclass
class SequenceChecker:
    """Tracks one frame's counter; `check` classifies each arriving frame.

    With `max_gap`, a jump further ahead than that is rejected as out of window (a random frame
    that passed the CRC by chance would otherwise be accepted half the time on a 16-bit counter);
    `resync_after` consecutive frames that follow each other out there are taken as a real jump."""

    modulus: int = COUNTER_MODULUS
    max_gap: int = 0  # 0: anything up to half the modulus ahead is accepted
    resync_after: int = 3
    max_repeats: int = MAX_REPEATS  # re-sends of one sample taken as REPEAT; any more are duplicates
    last: int | None = None
    stats: SequenceStats = field(default_factory=SequenceStats)
    _candidate: int | None = None
    _run: int = 0
    _repeats: int = 0

    def check(self, counter: int, repeat: bool = False) -> Verdict:
        """`repeat`: the frame says it re-sends its sample with a fresh alive counter (a lockstep
        recovery); the same sample is then REPEAT (bounded), and a new one means its original was lost."""
        self.stats.received += 1
        if self.last is None:
            self.last = counter
            self.stats.accepted += 1
            return Verdict.OK
        delta = (counter - self.last) % self.modulus
        if delta == 0 and repeat and self._repeats < self.max_repeats:
            self._repeats += 1
            self.stats.repeated += 1
            return Verdict.REPEAT
        if delta == 0:
            self.stats.duplicate += 1
            return Verdict.DUPLICATE
        if delta > self.modulus // 2:
            self.stats.reordered += 1
            return Verdict.REORDERED
        if self.max_gap and delta > self.max_gap:
            self._run = self._run + 1 if self._candidate is not None and (counter - self._candidate) % self.modulus == 1 else 1
            self._candidate = counter
            if self._run < self.resync_after:
                self.stats.out_of_window += 1
                return Verdict.OUT_OF_WINDOW
            self.stats.resynced += 1
            self._run, self._candidate = 0, None
            delta = 1  # the gap itself was counted as out of window frame by frame
        self._candidate, self._run, self._repeats = None, 0, 0
        self.last = counter
        self.stats.accepted += 1
        lost = delta - 1 + repeat  # a re-send that comes first: its sample's original was lost too
        if lost:
            self.stats.lost += lost
            return Verdict.LOST
        return Verdict.OK

    def reset(self) -> None:
        self.last = None
        self._candidate, self._run = None, 0


@dataclass
class SampleClock:
    """The plant's 16-bit sample counter, unwrapped, for any node that follows it.

    Fed only with frames a receiver has accepted (no duplicate or reordered one), so each step
    forward is the modular distance from the last sample."""

    k: int = 0
    last_raw: int | None = None
    origin: int = 0  # the run's first sample (`--first-sample`): the first frame is read near it

    def update(self, raw: int) -> int:
        """The unwrapped sample of an accepted frame carrying `raw`."""
        self.k = self.nearest(raw) if self.last_raw is None else self.k + (raw - self.last_raw) % 65536
        self.last_raw = raw
        return self.k

    def nearest(self, raw: int) -> int:
        """The unwrapped sample closest to the current one for a counter value that may lie a
        little ahead or behind (an echo, a demand sent ahead); before any sample, the one
        at or after the origin."""
        if self.last_raw is None:
            return self.origin + (raw - self.origin) % 65536
        return self.k + ((raw - self.last_raw + 32768) % 65536) - 32768
