"""Per-message encoders and decoders generated from the DBC's own signal definitions.

cantools costs about 12 us to encode and 8 us to decode one 8-byte frame, a large part of a
lockstep step. This module reads cantools' definition of each message (start bit,
length, byte order, signedness, scale, offset, float-ness, choices) and writes straight-line
Python for it: one precomputed struct format per frame (a signal on whole bytes is a field of its
own, the others are shifted and masked out of the bytes between), the rounding cantools'
conversions apply (`numeric_scaled_to_raw`, strict=False, scaling=True) and the range check its
bit packer does (a raw value that does not fit its field raises OverflowError; nothing is
clamped). The DBC stays the only definition: nothing here names a signal. tests/test_fastcodec.py
checks every message against cantools frame by frame.

A message whose layout the generator does not express (a big-endian or float signal, a
multiplexer, a container, overlapping signals, one that leaves the frame) keeps cantools, and
`FrameCodec.fallback` says why. Built when called (by Codec), never at import.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from types import CodeType
from typing import Any

from cantools.database.conversion import IdentityConversion, LinearConversion, LinearIntegerConversion, NamedSignalConversion
from cantools.database.errors import DecodeError, EncodeError

from protocols.errors import FrameError

Encoder = Callable[..., bytearray]


@dataclass(frozen=True)
class FrameCodec:
    """One message's encoder and decoder, generated or cantools' own (see `fallback`)."""

    name: str
    length: int
    signals: tuple[str, ...]  # the DBC's order: the order `decode` returns them in
    encode: Callable[[Mapping[str, Any]], bytearray]  # every signal present, as cantools' encode(strict=False)
    decode: Callable[[bytes | bytearray], dict[str, Any]]  # as cantools' decode(decode_choices=False, scaling=True)
    fallback: str  # why cantools is used for this message; "" when generated
    source: str  # the generated Python ("" on fallback), for reading what runs
    _message: Any  # cantools Message

    def packer(self, fields: Sequence[str], rest: bool = False) -> Encoder:
        """An encoder taking the named signals positionally, in the order given (Codec passes the
        E2E counter and CRC so); every other signal is 0 or, with `rest`, read from a mapping passed
        last (0 where it has none). The names are checked here, once."""
        unknown = [f for f in fields if f not in self.signals]
        if unknown or len(set(fields)) != len(fields):
            raise FrameError(f"{self.name}: packer fields: expected distinct signals of {list(self.signals)}, "
                             f"got {list(fields)}")
        if self.fallback:
            message, names, n = self._message, tuple(fields), len(fields)
            zeros = dict.fromkeys(self.signals, 0)

            def pack(*values: Any) -> bytearray:
                if len(values) != n + rest:
                    raise TypeError(f"{self.name}: expected {n + rest} values ({list(names)}{' and a mapping' * rest}), "
                                    f"got {len(values)}")
                given = {**zeros, **(values[n] if rest else {}), **dict(zip(names, values, strict=False))}
                return bytearray(message.encode(given, strict=False, scaling=True))

            return pack
        source, namespace = _encoder_source(self._message, tuple(fields), rest)
        return _compile(source, namespace, "pack")


def build(message: Any, generate: bool = True) -> FrameCodec:
    """The codec of one cantools Message: generated where its layout allows, else cantools'
    (generate False: cantools' always, the reference the tests and the benchmark compare with)."""
    names = tuple(s.name for s in message.signals)
    reason = _unsupported(message) if generate else "cantools asked for (generate=False)"
    if reason:
        def encode(values: Mapping[str, Any]) -> bytearray:
            return bytearray(message.encode(values, strict=False, scaling=True))

        def decode(data: bytes | bytearray) -> dict[str, Any]:
            return dict(message.decode(bytes(data), decode_choices=False, scaling=True))

        return FrameCodec(message.name, message.length, names, encode, decode, reason, "", message)
    enc_src, enc_ns = _encoder_source(message, None)
    dec_src, dec_ns = _decoder_source(message)
    return FrameCodec(message.name, message.length, names, _compile(enc_src, enc_ns, "encode"),
                      _compile(dec_src, dec_ns, "decode"), "", enc_src + "\n" + dec_src, message)


def _unsupported(message: Any) -> str:
    """Why the generator cannot express this message exactly ("" if it can)."""
    if message.is_container:
        return "a container message"
    if message.is_multiplexed():
        return "multiplexed"
    used = 0
    for s in message.signals:
        if s.byte_order != "little_endian":
            return f"signal {s.name} is big-endian"
        if s.conversion.is_float:
            return f"signal {s.name} is a float"
        if _base_conversion(s.conversion) is None:
            return f"signal {s.name}: conversion {type(s.conversion).__name__} not known to the generator"
        if s.length < 1 or s.start < 0 or s.start + s.length > 8 * message.length:
            return f"signal {s.name} (bits {s.start}..{s.start + s.length - 1}) leaves the {message.length}-byte frame"
        bits = ((1 << s.length) - 1) << s.start
        if used & bits:
            return f"signal {s.name} overlaps another signal"
        used |= bits
    return ""


def _base_conversion(conv: Any) -> Any:
    """The numeric conversion cantools applies (a NamedSignalConversion delegates to an inner one)."""
    if isinstance(conv, NamedSignalConversion):
        conv = conv._conversion
    return conv if isinstance(conv, IdentityConversion | LinearIntegerConversion | LinearConversion) else None


def _slow_raw(signal: Any) -> Callable[[Any], Any]:
    """cantools' own conversion of one signal's value to raw, for any value the inlined fast path
    does not take (a bool, a choice name, a NamedSignalValue, another number type)."""
    conv = signal.conversion
    numeric = conv.numeric_scaled_to_raw

    def raw(value: Any) -> Any:  # as cantools' _encode_signal_values with scaling=True
        if isinstance(value, int | float):
            return numeric(value)
        if isinstance(value, str):
            return conv.choice_to_number(value)
        if value != conv.raw_to_scaled(value.value, decode_choices=True):
            raise EncodeError(f"Invalid 'NamedSignalValue' name/value pair not found! Name {value.name}, value {value.value}")
        return value.value

    return raw


def _overflow(message: str, signal: str, raw: Any, length: int, signed: bool) -> OverflowError:
    lo, hi = (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)
    return OverflowError(f"{message}.{signal}: expected a raw value {lo}..{hi} ({length} bits), got {raw}")


def _fast_raw(i: int, conv: Any) -> tuple[str, list[str]]:
    """(test, lines): for a value `v` passing the test, lines that give its raw integer `r` with the
    operations cantools' conversion applies (the same constants, so the same rounding); a zero
    offset is left out (v - 0 is v for every int and float)."""
    if isinstance(conv, IdentityConversion):
        return "v.__class__ is int", ["r = v"]  # round() of an int is that int
    x = f"(v - o{i})" if conv.offset != 0 else "v"
    if isinstance(conv, LinearIntegerConversion):  # cantools tries to avoid a loss of precision
        return "isinstance(v, float)", [f"q, m = divmod({x}, s{i})", f"r = round(q) if m == 0 else round({x} / s{i})"]
    return "isinstance(v, float)", [f"r = round({x} / s{i})"]


_WHOLE = {8: "b", 16: "h", 32: "i", 64: "q"}  # struct codes of the signed whole-byte fields (upper case: unsigned)
_PIECES = ((8, "Q"), (4, "I"), (2, "H"), (1, "B"))


@dataclass(frozen=True)
class _Layout:
    """The frame as one little-endian struct format: a signal that starts on a byte and is 1, 2, 4 or
    8 bytes long is a field of its own; the bytes between such signals are read as unsigned pieces
    (8, 4, 2, 1 bytes) and joined into one integer per run of bytes, from which the other signals
    are shifted and masked."""

    fmt: str
    items: tuple[tuple[str, int], ...]  # per struct field in byte order: ("s", signal index) or ("u", run index)
    runs: tuple[tuple[int, tuple[tuple[int, int], ...]], ...]  # per run: first byte, its pieces (byte offset, size)
    run_of: dict[int, int]  # signal index -> its run, for the signals that are not a field of their own

    @classmethod
    def of(cls, message: Any) -> _Layout:
        own: dict[int, int] = {}  # first byte -> signal index
        covered = [False] * message.length
        for i, s in enumerate(message.signals):
            if s.start % 8 == 0 and s.length in _WHOLE:
                own[s.start // 8] = i
                for b in range(s.start // 8, (s.start + s.length) // 8):
                    covered[b] = True
        codes, items, runs = [], [], []
        b = 0
        while b < message.length:
            if b in own:
                i = own[b]
                sig = message.signals[i]
                codes.append(_WHOLE[sig.length] if sig.is_signed else _WHOLE[sig.length].upper())
                items.append(("s", i))
                b += sig.length // 8
                continue
            first, pieces = b, []
            while b < message.length and not covered[b]:
                size, code = next((n, c) for n, c in _PIECES
                                  if b + n <= message.length and not any(covered[b:b + n]))
                pieces.append((b - first, size))
                codes.append(code)
                items.append(("u", len(runs)))
                b += size
            runs.append((first, tuple(pieces)))
        run_of = {}
        for i, s in enumerate(message.signals):
            if i not in own.values():
                run_of[i] = next(r for r, (first, pieces) in enumerate(runs)
                                 if 8 * first <= s.start and s.start + s.length <= 8 * (first + sum(n for _, n in pieces)))
        return cls("<" + "".join(codes), tuple(items), tuple(runs), run_of)


def _encoder_source(message: Any, fields: tuple[str, ...] | None, rest: bool = False) -> tuple[str, dict[str, Any]]:
    """Source and namespace of `encode(values)` (fields None: a mapping holding every signal) or of
    `pack(a0, a1, ...)` (the named fields positionally, the others 0; `rest`: `pack(a0, ..., values)`,
    the others from the mapping, 0 where it has none)."""
    ns: dict[str, Any] = {"_overflow": _overflow}
    if fields is None:
        head = "def encode(values):"
    else:
        head = f"def pack({', '.join([f'a{k}' for k in range(len(fields))] + ['values'] * rest)}):"
    lines, checks = [head], []
    for i, s in enumerate(message.signals):  # as cantools: every value converted first, then packed
        conv = _base_conversion(s.conversion)
        ns[f"s{i}"], ns[f"o{i}"], ns[f"raw{i}"] = conv.scale, conv.offset, _slow_raw(s)
        if fields is None:
            value = f"values[{s.name!r}]"
        elif s.name in fields:
            value = f"a{fields.index(s.name)}"
        else:
            value = f"values.get({s.name!r}, 0)" if rest else "0"
        test, fast = _fast_raw(i, conv)
        lines.append(f"    v = {value}")
        lines.append(f"    if {test}:")
        lines += [f"        {line}" for line in fast]
        lines.append("    else:")
        lines.append(f"        r = raw{i}(v)")
        lines.append(f"    r{i} = r")
        n = s.length
        fits = f"(r{i} + {1 << (n - 1)}) >> {n}" if s.is_signed else f"r{i} >> {n}"
        checks.append(f"    if {fits}:")
        checks.append(f"        raise _overflow({message.name!r}, {s.name!r}, r{i}, {n}, {s.is_signed})")
    lines.append("    # what cantools' bit packer refuses: strict=False clamps nothing")
    lines += checks
    layout = _Layout.of(message)
    ns["_pack"] = struct.Struct(layout.fmt).pack
    for r, (first, pieces) in enumerate(layout.runs):  # each run's signals joined into one integer
        terms = []
        for i, k in layout.run_of.items():
            if k == r:
                sig, shift = message.signals[i], message.signals[i].start - 8 * first
                field = f"(r{i} & {(1 << sig.length) - 1})" if sig.is_signed else f"r{i}"
                terms.append(f"{field} << {shift}" if shift else field)
        lines.append(f"    g{r} = {' | '.join(terms) or '0'}")
    args, piece = [], dict.fromkeys(range(len(layout.runs)), 0)
    for kind, k in layout.items:
        if kind == "s":
            args.append(f"r{k}")
            continue
        offset, size = layout.runs[k][1][piece[k]]
        piece[k] += 1
        whole = len(layout.runs[k][1]) == 1
        shifted = f"g{k} >> {8 * offset}" if offset else f"g{k}"
        args.append(f"g{k}" if whole else f"{shifted} & {(1 << (8 * size)) - 1}")
    lines.append(f"    return bytearray(_pack({', '.join(args)}))")
    return "\n".join(lines) + "\n", ns


def _decoder_source(message: Any) -> tuple[str, dict[str, Any]]:
    """Source and namespace of `decode(data)`: as cantools, excess bytes are ignored and a short
    frame raises DecodeError."""
    layout = _Layout.of(message)
    ns: dict[str, Any] = {"_DecodeError": DecodeError, "_unpack": struct.Struct(layout.fmt).unpack_from}
    n_bytes = message.length
    lines = ["def decode(data):",
             f"    if len(data) < {n_bytes}:",
             f"        raise _DecodeError(f'Wrong data size: {{len(data)}} instead of {n_bytes} bytes')"]
    names, piece = [], dict.fromkeys(range(len(layout.runs)), 0)
    for kind, k in layout.items:
        if kind == "s":
            names.append(f"x{k}")
        else:
            names.append(f"u{k}_{piece[k]}")
            piece[k] += 1
    if names:  # a 0-byte frame has none
        lines.append(f"    {', '.join(names)}, = _unpack(data)")
    for r, (_, pieces) in enumerate(layout.runs):
        parts = [f"u{r}_{j}" + (f" << {8 * offset}" if offset else "") for j, (offset, _) in enumerate(pieces)]
        lines.append(f"    g{r} = {' | '.join(parts)}")
    items = []
    for i, s in enumerate(message.signals):
        conv = _base_conversion(s.conversion)
        ns[f"s{i}"], ns[f"o{i}"] = conv.scale, conv.offset
        if i in layout.run_of:
            r = layout.run_of[i]
            shift = s.start - 8 * layout.runs[r][0]
            raw = f"g{r} >> {shift} & {(1 << s.length) - 1}" if shift else f"g{r} & {(1 << s.length) - 1}"
            if s.is_signed:
                half = 1 << (s.length - 1)
                raw = f"(({raw}) ^ {half}) - {half}"
        else:
            raw = f"x{i}"  # a field of its own: struct gives it signed or not
        if isinstance(conv, IdentityConversion):
            value = raw
        elif conv.offset == 0 and conv.scale > 0:  # raw * scale is never -0.0 then: + 0 changes nothing
            value = f"({raw}) * s{i}"
        else:
            value = f"({raw}) * s{i} + o{i}"
        items.append(f"{s.name!r}: {value}")
    lines.append("    return {" + ", ".join(items) + "}")
    return "\n".join(lines) + "\n", ns


@lru_cache(maxsize=1024)
def _code(source: str, name: str) -> CodeType:
    """Compiled once per process: compile() is most of a Codec's construction, and every node,
    test and benchmark makes Codecs of the same DBC (the same source is the same code)."""
    return compile(source, f"<fastcodec {name}>", "exec")


def _compile(source: str, namespace: dict[str, Any], name: str) -> Any:
    exec(_code(source, name), namespace)  # noqa: S102 - source generated above from the DBC
    return namespace[name]
