"""The frames' per-step work as numba kernels, generated from the DBC into protocols/generated_frames.py.

One compiled call per frame: an encoder packs every signal, the E2E P01 counter and CRC into the
8 bytes; a checker tests P01 (counter range, data-ID nibble, CRC) and decodes every signal. numba
keeps a compiled function in its disk cache only when it is defined in a module file, never when
it was built by `exec` as protocols/codegen.py builds its encoders: a node that compiled its frames
at every start would pay about a second natively and a minute in the emulated guest. So this
module writes source (`python -m protocols.codegen_numba` rewrites the file) and
tests/test_generated_frames.py checks that the file is what this module makes of the DBC today.

The reference stays protocols/codec.py (cantools' layout through protocols/codegen.py and the P01
of protocols/e2e.py): a kernel takes only the values it reproduces bit for bit (an int for an
integer signal, a float for a scaled one, every raw value inside its field) and answers None for
anything else, which its caller then hands to the reference, so errors stay the reference's own.
Messages the generator does not express are listed in UNSUPPORTED with the reason.
"""

from __future__ import annotations

import keyword
import re
import sys
from pathlib import Path
from typing import Any

from cantools.database.conversion import IdentityConversion, LinearConversion, NamedSignalConversion

from protocols.codec import DBC_PATH, Codec
from protocols.e2e import DataIdMode, crc8_j1850

GENERATED_PATH = Path(__file__).with_name("generated_frames.py")
_LOCALS = frozenset({"buf", "counter", "crc", "data", "got", "ok", "np", "njit", "round", "isinstance", "int", "float"})
MAX_BITS = 32  # every raw value then fits an int64, and a rounded float too


def crc_table() -> list[int]:
    """CRC-8 SAE J1850 (polynomial 0x1D), one entry per byte value: the register after one byte from 0."""
    return [crc8_j1850(bytes([b]), crc=0x00) ^ 0xFF for b in range(256)]  # undo the catalogue's final XOR


def _conversion(sig: Any) -> Any:
    conv = sig.conversion
    if isinstance(conv, NamedSignalConversion):
        conv = conv._conversion  # choices decode as their numbers (decode_choices=False)
    return conv if isinstance(conv, IdentityConversion | LinearConversion) else None


def unsupported(spec: Any) -> str:
    """Why this frame (a Codec's spec) gets no kernel ("" when it does): a subset of what
    protocols/codegen.py generates (its layout checks: byte order, floats, overlaps, the frame's bounds)."""
    message = spec.message
    if spec.fast.fallback:
        return spec.fast.fallback
    if message.length != 8:
        return f"{message.length} bytes, not 8"
    names = {s.name: s for s in message.signals}
    crc, ctr = names.get("E2E_CRC"), names.get("E2E_Counter")
    if crc is None or ctr is None or (crc.start, crc.length, ctr.start, ctr.length) != (0, 8, 8, 4):
        return "no P01 layout (E2E_CRC in bits 0-7, E2E_Counter in bits 8-11)"
    for s in message.signals:
        if not s.name.isidentifier() or keyword.iskeyword(s.name) or s.name in _LOCALS or re.fullmatch(r"b\d|[rx]_.*", s.name):
            return f"signal {s.name}: not a name the generated code can take as a parameter"
        if _conversion(s) is None:
            return f"signal {s.name}: conversion {type(s.conversion).__name__} (integer scaling is the reference's)"
        if s.length > MAX_BITS:
            return f"signal {s.name}: {s.length} bits, over {MAX_BITS}"
    return ""


def _p01(spec: Any, table: list[int]) -> tuple[str, int]:
    """(the CRC register's start as an expression of b1, the data-ID nibble or -1) of P01 for this frame."""
    data_id, mode = spec.data_id, spec.data_id_mode
    lo, hi = data_id & 0xFF, (data_id >> 8) & 0xFF
    if mode is DataIdMode.BOTH:
        return str(table[table[lo] ^ hi]), -1
    if mode is DataIdMode.LOW:
        return str(table[lo]), -1
    if mode is DataIdMode.ALT:
        return f"({table[hi]} if b1 & 1 else {table[lo]})", -1
    return str(table[table[lo]]), hi & 0x0F  # NIBBLE


def _name(message: Any) -> str:
    return "".join(c if c.isalnum() else "_" for c in message.name)


def _encoder(spec: Any, table: list[int]) -> list[str]:
    message = spec.message
    name, (start, nibble) = _name(message), _p01(spec, table)
    sigs = [s for s in message.signals if s.name not in ("E2E_CRC", "E2E_Counter")]
    args = ", ".join(s.name for s in sigs)
    lines = ["@njit(cache=True)", f"def _encode_{name}(buf, counter, {args}):  # noqa: ANN001",
             f'    """{message.name} into buf: 0, or 1 where a value is not the kernel\'s to encode."""']
    raws = {"E2E_Counter": "counter"}
    for s in sigs:
        conv = _conversion(s)
        n, r = s.length, f"r_{s.name}"
        if isinstance(conv, IdentityConversion):
            lines.append(f"    {r} = {s.name}")
        else:
            x = f"({s.name} - {conv.offset!r})" if conv.offset != 0 else s.name
            lines += [f"    x_{s.name} = {x} / {conv.scale!r}",
                      f"    if not -9.2e18 < x_{s.name} < 9.2e18:",
                      "        return 1",
                      f"    {r} = round(x_{s.name})"]
        fits = f"({r} + {1 << (n - 1)}) >> {n}" if s.is_signed else f"{r} >> {n}"
        lines += [f"    if {fits}:", "        return 1"]
        raws[s.name] = f"({r} & {(1 << n) - 1})" if s.is_signed else r
    by_sig = {s.name: s for s in message.signals}
    for b in range(1, 8):
        terms = [] if b != 1 or nibble < 0 else [str(nibble << 4)]
        for sname, raw in raws.items():
            s = by_sig[sname]
            lo, hi = max(s.start, 8 * b), min(s.start + s.length, 8 * b + 8)
            if lo >= hi:
                continue
            part = f"({raw} >> {lo - s.start})" if lo > s.start else raw
            part = f"({part} & {(1 << (hi - lo)) - 1})"
            terms.append(f"({part} << {lo - 8 * b})" if lo > 8 * b else part)
        lines.append(f"    b{b} = {' | '.join(terms) or '0'}")
    lines.append(f"    _store(buf, _crc({start}, b1, b2, b3, b4, b5, b6, b7), b1, b2, b3, b4, b5, b6, b7)")
    lines.append("    return 0")
    return lines


def _checker(spec: Any, table: list[int]) -> list[str]:
    message = spec.message
    name, (start, nibble) = _name(message), _p01(spec, table)
    lines = ["@njit(cache=True)", f"def _check_{name}(data):  # noqa: ANN001",
             f'    """{message.name}: (P01 holds, then every signal in the DBC\'s order)."""']
    lines.append("    b0, b1, b2, b3, b4, b5, b6, b7 = _load(data)")
    lines.append(f"    crc = _crc({start}, b1, b2, b3, b4, b5, b6, b7)")
    ok = "b1 & 15 < 15 and crc == b0" + (f" and b1 >> 4 == {nibble}" if nibble >= 0 else "")
    lines.append(f"    ok = {ok}")
    values = []
    for s in message.signals:
        terms = []
        for b in range(8):
            lo, hi = max(s.start, 8 * b), min(s.start + s.length, 8 * b + 8)
            if lo >= hi:
                continue
            part = f"(b{b} >> {lo - 8 * b})" if lo > 8 * b else f"b{b}"
            if hi - lo < 8:
                part = f"({part} & {(1 << (hi - lo)) - 1})"
            terms.append(f"({part} << {lo - s.start})" if lo > s.start else part)
        r = f"r_{s.name}"
        lines.append(f"    {r} = {' | '.join(terms)}")
        if s.is_signed:
            half = 1 << (s.length - 1)
            lines.append(f"    {r} = ({r} ^ {half}) - {half}")
        conv = _conversion(s)
        if isinstance(conv, IdentityConversion):
            values.append(r)
        elif conv.offset == 0 and conv.scale > 0:  # as protocols/codegen.py: never -0.0, + 0 left out
            values.append(f"{r} * {conv.scale!r}")
        else:
            values.append(f"{r} * {conv.scale!r} + {conv.offset!r}")
    lines.append(f"    return ok, {', '.join(values)}")
    return lines


def _wrappers(message: Any) -> list[str]:
    """The plain-Python gate of each kernel: the argument types the kernel reproduces, a dict out."""
    name = _name(message)
    sigs = [s for s in message.signals if s.name not in ("E2E_CRC", "E2E_Counter")]
    args = ", ".join(s.name for s in sigs)
    gate = " and ".join(f"{s.name}.__class__ is int" if isinstance(_conversion(s), IdentityConversion)
                        else f"isinstance({s.name}, float)" for s in sigs) or "True"
    keys = ", ".join(f"{s.name!r}: got[{i + 1}]" for i, s in enumerate(message.signals))
    return [f"def encode_{name}(counter: int, {', '.join(f'{s.name}: Any' for s in sigs)}) -> bytearray | None:",
            f'    """The {message.name} payload (counter 0-14 given), or None: the reference encodes those values."""',
            f"    if {gate}:",
            "        buf = bytearray(8)",
            "        try:",
            f"            if _encode_{name}(buf, counter, {args}) == 0:",
            "                return buf",
            "        except OverflowError:  # an int beyond int64",
            "            return None",
            "    return None",
            "", "",
            f"def decode_{name}(data: bytes | bytearray) -> dict[str, Any] | None:",
            f'    """The signals of an 8-byte {message.name} frame, or None where P01 rejects it."""',
            f"    got = _check_{name}(data)",
            "    if not got[0]:",
            "        return None",
            f"    return {{{keys}}}"]


def source(path: Path = DBC_PATH) -> str:
    """The text of protocols/generated_frames.py for the DBC at `path`."""
    codec = Codec(path)  # the DBC's E2EDataID and E2EDataIDMode, read as the nodes read them
    table = crc_table()
    out = ["# ruff: noqa: E501", '"""GENERATED by protocols/codegen_numba.py from protocols/eha.dbc: do not edit.',
           "",
           "Regenerate: python -m protocols.codegen_numba (tests/test_generated_frames.py fails while stale).",
           "Per frame: _encode_X and _check_X (numba kernels), encode_X and decode_X (their Python gates).",
           '"""',
           "",
           "from __future__ import annotations",
           "",
           "from typing import Any",
           "",
           "import numpy as np",
           "from numba import njit",
           "",
           "_CRC = np.array([  # CRC-8 SAE J1850, polynomial 0x1D",
           *(f"    {', '.join(map(str, table[i:i + 16]))}," for i in range(0, 256, 16)),
           "], dtype=np.int64)",
           "", "",
           "@njit(cache=True)",
           "def _crc(start, b1, b2, b3, b4, b5, b6, b7):  # noqa: ANN001",
           '    """The P01 CRC register over bytes 1-7 from its data-ID start."""',
           "    crc = start",
           *(f"    crc = _CRC[crc ^ b{b}]" for b in range(1, 8)),
           "    return crc",
           "", "",
           "@njit(cache=True)",
           "def _store(buf, b0, b1, b2, b3, b4, b5, b6, b7):  # noqa: ANN001",
           *(f"    buf[{b}] = b{b}" for b in range(8)),
           "", "",
           "@njit(cache=True)",
           "def _load(data):  # noqa: ANN001",
           "    return (" + ", ".join(f"np.int64(data[{b}])" for b in range(8)) + ")"]
    encoders, decoders, examples, skipped = [], [], [], {}
    for spec in codec.frames.values():
        m = spec.message
        reason = unsupported(spec)
        if reason:
            skipped[m.name] = reason
            continue
        out += ["", "", *_encoder(spec, table), "", "", *_checker(spec, table), "", "", *_wrappers(m)]
        encoders.append(f"    {m.name!r}: encode_{_name(m)},")
        decoders.append(f"    {m.name!r}: decode_{_name(m)},")
        example = ", ".join("0" if isinstance(_conversion(s), IdentityConversion) else "0.0"
                            for s in m.signals if s.name not in ("E2E_CRC", "E2E_Counter"))
        examples.append(f"    {m.name!r}: ({example},),")
    out += ["", "", "ENCODERS = {", *encoders, "}", "DECODERS = {", *decoders, "}",
            "EXAMPLES = {  # signal values of the types each encoder is compiled for (a warm-up call)",
            *examples, "}",
            f"UNSUPPORTED = {skipped!r}"]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write protocols/generated_frames.py (or the path given)."""
    args = sys.argv[1:] if argv is None else argv
    target = Path(args[0]) if args else GENERATED_PATH
    target.write_text(source())
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
