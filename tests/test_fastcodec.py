"""The generated codec gives cantools' bytes and values, frame by frame, for every message of the DBC.

The reference is cantools itself (encode strict=False, scaling=True; decode decode_choices=False,
scaling=True): same bytes, or the same exception type where cantools refuses a value; the same
signals in the same order with the same types and reprs (so -0.0 or an int for a float counts).
"""

from __future__ import annotations

import math
import random
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from typing import Any

import can
import cantools
import numpy as np
import pytest
from cantools.database.namedsignalvalue import NamedSignalValue

from protocols import codegen as fastcodec
from protocols.codec import DBC_PATH, Codec, Receiver
from protocols.e2e import COUNTER_MODULUS, DataIdMode, FrameCrc, PlainFrameCrc, frame_crc, p01_valid
from protocols.errors import FrameError

DRAWS = 3000  # value sets per message


def _db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC_PATH))


def _field(sig: Any) -> tuple[int, int]:
    n = sig.length
    return (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)


def _draw(sig: Any, rng: random.Random, wild: bool = False) -> Any:
    """One physical value for a signal: in range, at the DBC's and the field's edges, between raw
    steps (ties too), negative, of other types; `wild`: one cantools refuses (outside the bit field,
    not a number, an unknown choice) or, for a signed field, far outside the DBC's range."""
    scale, offset = sig.scale, sig.offset
    lo, hi = sig.minimum if sig.minimum is not None else 0, sig.maximum if sig.maximum is not None else 0
    raw_lo, raw_hi = _field(sig)

    def phys(raw: float) -> float:
        return raw * scale + offset

    if wild:
        kind = rng.randrange(6)
        if kind == 0:
            return phys(rng.choice([raw_lo - 1, raw_hi + 1]))  # just outside the field
        if kind == 1:
            return rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300])
        if kind == 2:
            return rng.uniform(phys(raw_lo), phys(raw_hi)) * 3.0
        if kind == 3:
            return rng.choice([raw_lo - rng.randint(1, 5), raw_hi + rng.randint(1, 5)])  # an int, raw steps of 1
        if kind == 4 and sig.choices:
            raw, name = rng.choice(list(sig.choices.items()))
            return rng.choice(["NoSuchChoice", NamedSignalValue(raw + 1, str(name))])
        return -abs(rng.uniform(phys(raw_lo), phys(raw_hi)))
    kind = rng.randrange(10)
    if kind == 0:
        return rng.uniform(lo, hi)
    if kind == 1:
        return rng.choice([lo, hi])
    if kind == 2:
        return phys(rng.choice([raw_lo, raw_hi]))  # the field's own edges, past the DBC's range
    if kind == 3:  # between two raw steps, ties included: the rounding itself
        return phys(rng.randint(raw_lo, raw_hi - 1) + rng.choice([0.5, 0.49999, 0.50001, 0.25, 0.75]))
    if kind == 4:
        return phys(rng.randint(raw_lo, 0))  # negative where the field allows it, else 0
    if kind == 5:
        return rng.randint(raw_lo, raw_hi) * (int(scale) if float(scale).is_integer() else scale)
    if kind == 6:
        return rng.choice([True, False])
    if kind == 7:
        return np.float64(rng.uniform(lo, hi))
    if kind == 8 and sig.choices:
        raw, name = rng.choice(list(sig.choices.items()))
        return rng.choice([str(name), NamedSignalValue(raw, str(name))])
    return float(phys(rng.randint(raw_lo, raw_hi)))  # a raw step as a float


def _values(message: Any, rng: random.Random, skip: str = "") -> dict[str, Any]:
    """A value set: a third of them with one value cantools refuses."""
    names = [s.name for s in message.signals if not (skip and s.name.startswith(skip))]
    wild = rng.choice(names) if names and rng.random() < 1 / 3 else ""
    return {s.name: _draw(s, rng, s.name == wild) for s in message.signals if s.name in names}


def _outcome(encode: Callable[[dict[str, Any]], Any], values: dict[str, Any]) -> tuple[str, bytes | None]:
    """("ok", the payload) or (the exception's type, None); a can.Message counts by its data."""
    try:
        out = encode(values)
        return "ok", bytes(out.data if isinstance(out, can.Message) else out)
    except Exception as exc:  # the exception's type is the result
        return type(exc).__name__, None


def _typed(values: dict[str, Any]) -> list[tuple[str, str, str]]:
    return [(k, type(v).__name__, repr(v)) for k, v in values.items()]


def encode_mismatches(fc: fastcodec.FrameCodec, message: Any, rng: random.Random, n: int,
                      outcomes: Counter[str] | None = None) -> list[Any]:
    """Value sets on which the codec's encode and cantools' differ (bytes, or raising); `outcomes`
    counts what cantools did."""
    bad = []
    for _ in range(n):
        values = _values(message, rng)
        want = _outcome(lambda v: message.encode(v, strict=False, scaling=True), values)
        got = _outcome(fc.encode, values)
        if outcomes is not None:
            outcomes[want[0]] += 1
        if got != want:
            bad.append((values, want, got))
    return bad


def decode_mismatches(fc: fastcodec.FrameCodec, message: Any, payloads: list[bytes]) -> list[Any]:
    """Payloads on which the codec's decode and cantools' differ (values, order, types, raising)."""
    bad = []
    for data in payloads:
        try:
            want: Any = _typed(message.decode(data, decode_choices=False, scaling=True))
        except Exception as exc:
            want = type(exc).__name__
        try:
            got: Any = _typed(fc.decode(data))
        except Exception as exc:
            got = type(exc).__name__
        if got != want:
            bad.append((data.hex(), want, got))
    return bad


def _payloads(message: Any, rng: random.Random, n: int) -> list[bytes]:
    length = message.length
    out = [rng.randbytes(length) for _ in range(n)]
    out += [bytes(length), b"\xff" * length, rng.randbytes(length + 3), rng.randbytes(max(length - 1, 0)), b""]
    return out


def test_every_message_of_the_dbc_is_generated():
    assert Codec().fallbacks() == {}
    for m in _db().messages:
        fc = fastcodec.build(m)
        assert fc.fallback == "" and "def encode" in fc.source and "def decode" in fc.source, m.name


@pytest.mark.parametrize("name", [m.name for m in _db().messages])
def test_the_generated_encoder_gives_cantools_bytes(name):
    message = _db().get_message_by_name(name)
    rng, outcomes = random.Random(zlib.crc32(name.encode())), Counter[str]()
    assert encode_mismatches(fastcodec.build(message), message, rng, DRAWS, outcomes)[:3] == []
    assert outcomes["ok"] > DRAWS / 2 and outcomes["OverflowError"] > DRAWS / 10, outcomes  # both kinds tried


@pytest.mark.parametrize("name", [m.name for m in _db().messages])
def test_the_generated_decoder_gives_cantools_values(name):
    message = _db().get_message_by_name(name)
    fc, rng = fastcodec.build(message), random.Random(7)
    payloads = _payloads(message, rng, DRAWS)
    for _ in range(DRAWS):  # and frames as a sender makes them
        values = _values(message, rng)
        kind, data = _outcome(fc.encode, values)
        if data is not None:
            payloads.append(data)
    assert decode_mismatches(fc, message, payloads)[:3] == []


@pytest.mark.parametrize("name", [m.name for m in _db().messages])
def test_a_generated_packer_gives_cantools_bytes(name):
    message = _db().get_message_by_name(name)
    assert packer_mismatches(fastcodec.build(message), message, random.Random(23), 500)[:3] == []


def test_the_check_catches_a_wrong_byte_order_and_an_off_by_one_rounding(monkeypatch):
    message = _db().get_message_by_name("EHA_LVDT")
    fc, rng = fastcodec.build(message), random.Random(3)
    swapped = replace(fc, encode=lambda v: bytearray(reversed(fc.encode(v))),
                      decode=lambda d: fc.decode(bytes(reversed(d))))
    assert encode_mismatches(swapped, message, rng, 200)
    assert decode_mismatches(swapped, message, _payloads(message, rng, 200))
    # truncation where cantools rounds: a raw value one step off for half of all positions
    monkeypatch.setattr(fastcodec, "_fast_raw", lambda i, conv: ("isinstance(v, float)", [f"r = int(v / s{i})"]))
    truncating = fastcodec.build(message)
    assert len(encode_mismatches(truncating, message, rng, 500)) > 50


def test_the_check_catches_ties_rounded_half_up(monkeypatch):
    """cantools rounds a raw value half way between two steps to the even one (Python's round)."""
    fast_raw, encoder_source = fastcodec._fast_raw, fastcodec._encoder_source

    def half_up(i: int, conv: Any) -> tuple[str, list[str]]:
        test, lines = fast_raw(i, conv)
        return test, [line.replace("round(", "_floor(0.5 + ") for line in lines]

    def with_floor(*args: Any) -> tuple[str, dict[str, Any]]:
        source, ns = encoder_source(*args)
        return source, {**ns, "_floor": math.floor}

    monkeypatch.setattr(fastcodec, "_fast_raw", half_up)
    monkeypatch.setattr(fastcodec, "_encoder_source", with_floor)
    message = _db().get_message_by_name("EHA_Pressures")
    assert encode_mismatches(fastcodec.build(message), message, random.Random(1), DRAWS)


FALLBACK_DBC = """VERSION ""
BU_: A
BO_ 1 Big: 8 A
 SG_ Word : 7|16@0+ (1,0) [0|65535] "" A
 SG_ Low : 16|8@1+ (1,0) [0|255] "" A
BO_ 2 Floaty: 8 A
 SG_ Value : 0|32@1- (1,0) [0|0] "" A
BO_ 3 Muxed: 8 A
 SG_ Sel M : 0|8@1+ (1,0) [0|1] "" A
 SG_ OnZero m0 : 8|16@1+ (0.5,-3) [0|0] "" A
 SG_ OnOne m1 : 8|16@1- (1,0) [0|0] "" A
BO_ 4 Offset: 8 A
 SG_ Temp : 0|12@1- (0.25,-40) [-40|100] "" A
 SG_ Gain : 12|20@1+ (-0.5,7) [0|0] "" A
 SG_ Count : 32|32@1+ (3,-9) [0|0] "" A
BO_ 5 Wide: 8 A
 SG_ Big64 : 0|64@1- (1,0) [0|0] "" A
BO_ 6 Gaps: 8 A
 SG_ S16 : 8|16@1- (0.1,0) [-3000|3000] "" A
 SG_ Odd : 27|3@1+ (1,0) [0|7] "" A
 SG_ B8 : 48|8@1- (2,1) [0|0] "" A
 SG_ Top : 60|4@1- (1,0) [0|0] "" A
BO_ 7 Short: 3 A
 SG_ X : 0|8@1+ (1,0) [0|0] "" A
 SG_ Y : 8|16@1- (0.001,0.5) [0|0] "" A
BO_ 8 Odd6: 6 A
 SG_ P24 : 0|24@1- (1,0) [0|0] "" A
 SG_ Q24 : 24|24@1+ (1,0) [0|0] "" A
BO_ 9 Empty: 0 A
BO_ 10 NoSignals: 2 A
SIG_VALTYPE_ 2 Value : 1;
"""


def test_a_layout_the_generator_cannot_express_keeps_cantools_and_says_why():
    db = cantools.database.load_string(FALLBACK_DBC, "dbc")
    reasons = {m.name: fastcodec.build(m).fallback for m in db.messages}
    assert "big-endian" in reasons["Big"] and "float" in reasons["Floaty"] and "multiplexed" in reasons["Muxed"]
    # offsets, negative and integer scales, sub-byte and 24/64-bit signed fields, unused bytes, 0, 2, 3 and 6 bytes
    generated = ["Offset", "Wide", "Gaps", "Short", "Odd6", "Empty", "NoSignals"]
    assert [reasons[n] for n in generated] == [""] * len(generated)
    rng = random.Random(5)
    for m in db.messages:
        fc = fastcodec.build(m)
        assert encode_mismatches(fc, m, rng, 1000)[:3] == [], m.name
        assert decode_mismatches(fc, m, _payloads(m, rng, 1000))[:3] == [], m.name
        assert packer_mismatches(fc, m, rng, 300)[:3] == [], m.name


def packer_mismatches(fc: fastcodec.FrameCodec, message: Any, rng: random.Random, n: int) -> list[Any]:
    """A packer of some signals (the rest 0, or from a mapping missing one) against cantools."""
    bad = []
    for _ in range(n):
        values = _values(message, rng)
        names = list(values)
        fields = tuple(rng.sample(names, rng.randint(min(1, len(names)), len(names))))
        rest = {k: v for k, v in values.items() if k not in fields}
        if rest and rng.random() < 0.5:
            rest.pop(rng.choice(list(rest)))
        for with_rest in (False, True):
            given = {**dict.fromkeys(names, 0), **(rest if with_rest else {}), **{f: values[f] for f in fields}}
            want = _outcome(lambda v: message.encode(v, strict=False, scaling=True), given)
            pack = fc.packer(fields, rest=with_rest)
            args = [values[f] for f in fields] + [rest] * with_rest
            got = _outcome(lambda v, p=pack, a=args: p(*a), given)
            if got != want:
                bad.append((fields, with_rest, given, want, got))
    return bad


def test_the_codec_sends_and_receives_what_the_cantools_codec_does():
    fast, ref, rng = Codec(), Codec(generated=False), random.Random(17)
    rx_fast, rx_ref = Receiver(Codec()), Receiver(Codec(generated=False))
    for name, spec in fast.frames.items():
        for _ in range(300):
            values = _values(spec.message, rng, skip="E2E_")
            values.pop(rng.choice(list(values)), None)  # a signal left out is sent as 0
            want = _outcome(partial(ref.encode, name), values)
            got = _outcome(partial(fast.encode, name), values)
            assert got == want, (name, values)
            if got[1] is not None:
                msg = fast.encode(name, values, counter=rng.randrange(COUNTER_MODULUS))
                msg.data[rng.randrange(spec.length)] ^= rng.choice([0, 0, 1 << rng.randrange(8)])  # some corrupted
                a, b = rx_fast.receive(msg), rx_ref.receive(msg)
                assert (a and (a[0], _typed(a[1]), a[2])) == (b and (b[0], _typed(b[1]), b[2])), name
                assert _typed(fast.decode_raw(spec.frame_id, msg.data)) == _typed(ref.decode_raw(spec.frame_id, msg.data))
    assert rx_fast.summary() == rx_ref.summary()


@pytest.mark.parametrize("mode", list(DataIdMode))
def test_the_precomputed_crc_is_frame_crc(mode):
    rng = random.Random(int(mode))
    for data_id in (0x000, 0x110, 0x310, 0xFFFF, rng.randrange(0x10000)):
        for length in (2, 3, 8):
            crc = FrameCrc(data_id, mode, length)
            for _ in range(2000):
                data = bytearray(rng.randbytes(length))
                assert crc.crc(data) == frame_crc(data_id, data, mode)
                if rng.random() < 0.5:  # a valid frame half of the time
                    data[0] = frame_crc(data_id, data, mode)
                assert crc.valid(data) == p01_valid(data_id, data, mode)
                ours, plain = bytearray(data), bytearray(data)
                crc.protect(ours)
                PlainFrameCrc(data_id, mode).protect(plain)
                assert ours == plain and crc.valid(ours) == (ours[1] & 0x0F < COUNTER_MODULUS)
            longer = rng.randbytes(length + 2)  # another length: the plain walk
            assert crc.crc(longer) == frame_crc(data_id, longer, mode)


def test_a_packer_refuses_a_signal_the_frame_does_not_have():
    fc = fastcodec.build(_db().get_message_by_name("EHA_LVDT"))
    with pytest.raises(FrameError, match="packer fields"):
        fc.packer(("Sample", "NoSuchSignal"))
    with pytest.raises(FrameError, match="packer fields"):
        fc.packer(("Sample", "Sample"))
