"""The compiled frame kernels (protocols/generated_frames.py) against the reference, protocols/codec.py.

The same inputs to both: random values in and out of range, the fields' edges, rounding ties, other
types, counter wraps, corrupted frames. The compiled side must give the reference's bytes (or its
exception type), its decoded values (same types and reprs) and its verdicts and counters, and it
must take the common values itself (a kernel that handed everything to the reference would pass
the comparisons and speed nothing up). autosar-e2e, an independent P01, accepts the kernels' frames,
and the kernels accept its frames. The file is what protocols/codegen_numba.py makes of the DBC.
"""

from __future__ import annotations

import importlib.util
import math
import random
import sys
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from protocols import codegen_numba, generated_frames
from protocols.codec import DBC_PATH, Codec, Receiver
from protocols.compiled_frames import FrameSender, decoders
from protocols.e2e import COUNTER_MODULUS, DataIdMode, Verdict
from protocols.errors import FrameError

DRAWS = 2000  # value sets per frame


def _field(sig: Any) -> tuple[int, int]:
    n = sig.length
    return (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)


def _draw(sig: Any, rng: random.Random, common: bool) -> Any:
    """A value for one signal: `common`, what a node sends; else any kind the reference treats apart."""
    lo, hi = _field(sig)
    integer = sig.scale == 1 and sig.offset == 0

    def phys(raw: float) -> Any:
        return raw * sig.scale + sig.offset if not integer else raw

    kind = rng.randrange(5 if common else 12)
    if kind < 5:  # the common case: a raw step, or between two (ties too) for a scaled signal
        raw = rng.randint(lo, hi)
        if integer:
            return raw
        return phys(raw + rng.choice([0.0, 0.0, 0.5, -0.5, 0.49999, 0.50001, 0.25]))
    if kind == 5:
        return phys(rng.choice([lo, hi]))  # the field's own edges
    if kind == 6:
        return phys(rng.choice([lo - 1, hi + 1]))  # just outside the field
    if kind == 7:
        return rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300, -0.0, 1e-300])
    if kind == 8:
        return rng.choice([True, False, np.float64(phys(rng.randint(lo, hi))), np.int64(rng.randint(0, 1))])
    if kind == 9:
        return rng.choice([2**64, -(2**64), 2**63, rng.randint(lo, hi)])  # ints beyond int64 too
    if kind == 10:
        return float(rng.randint(lo, hi)) if integer else rng.randint(lo, hi)  # the other numeric type
    return phys(rng.randint(lo, hi)) * rng.choice([1.0, -1.0])


def _typed(values: dict[str, Any] | None) -> list[tuple[str, str, str]] | None:
    return None if values is None else [(k, type(v).__name__, repr(v)) for k, v in values.items()]


def _outcome(sender: FrameSender, values: tuple[Any, ...]) -> tuple[str, bytes | None]:
    try:
        return "ok", bytes(sender.frame(*values).data)
    except Exception as exc:  # the exception's type is the result
        return type(exc).__name__, None


def _load(source: str, path: Path) -> Any:
    """A generated module written to `path`, imported (numba caches only module files)."""
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = mod
    spec.loader.exec_module(mod)
    return mod


def test_the_generated_file_is_what_the_generator_makes_of_the_dbc():
    assert generated_frames.__file__ == str(codegen_numba.GENERATED_PATH)
    assert codegen_numba.source() == codegen_numba.GENERATED_PATH.read_text(), \
        "stale: run python -m protocols.codegen_numba"


def test_every_frame_of_the_dbc_has_kernels_or_a_reason():
    names = {m.name for m in cantools.database.load_file(str(DBC_PATH)).messages}
    assert set(generated_frames.ENCODERS) | set(generated_frames.UNSUPPORTED) == names
    assert {"EHA_LVDT", "EHA_MotorSpeedCmd"} <= set(generated_frames.ENCODERS) & set(generated_frames.DECODERS)
    assert all(generated_frames.UNSUPPORTED.values())


def test_the_kernels_are_cached_on_disk():
    for name in ("EHA_LVDT", "EHA_MotorSpeedCmd"):
        for kind in ("_encode_", "_check_"):
            k = getattr(generated_frames, kind + name)
            assert type(k._cache).__name__ != "NullCache", k  # a module-level cache=True function, not exec'd


@pytest.mark.parametrize("name", sorted(generated_frames.ENCODERS))
def test_encoding_gives_the_references_bytes_for_every_value(name: str):
    codec = Codec()
    fields = FrameSender(codec, name, tuple(s for s in codec.spec(name).signals if not s.startswith("E2E_"))).fields
    fast = FrameSender(Codec(), name, fields)
    ref = FrameSender(Codec(generated=False), name, fields, compiled=False)  # cantools, plain P01
    sigs = [codec.spec(name).message.get_signal_by_name(f) for f in fields]
    rng = random.Random(name)
    taken = 0
    for i in range(DRAWS):
        values = tuple(_draw(s, rng, i % 2 == 0) for s in sigs)  # every other set: values a node sends
        taken += generated_frames.ENCODERS[name](i % COUNTER_MODULUS, *values) is not None
        assert _outcome(fast, values) == _outcome(ref, values), values
        assert fast.counter == ref.counter  # the alive counter wraps 14 -> 0, a refused value consumes one as well
    assert taken > 0.4 * DRAWS, f"the kernel took {taken} of {DRAWS} value sets"


@pytest.mark.parametrize("name", sorted(generated_frames.DECODERS))
def test_check_and_decode_give_the_references_verdict_and_values(name: str):
    ref = Codec(generated=False)
    spec = ref.spec(name)
    sender = FrameSender(Codec(generated=False), name, tuple(s for s in spec.signals if not s.startswith("E2E_")),
                         compiled=False)
    sigs = [spec.message.get_signal_by_name(f) for f in sender.fields]
    rng = random.Random(name)
    decode = generated_frames.DECODERS[name]
    accepted = 0
    for i in range(DRAWS):
        if i % 4 == 0:
            data = bytearray(rng.randbytes(8))  # mostly rejected by P01
        else:
            values = tuple(rng.randint(*_field(s)) * s.scale + s.offset if s.scale != 1 else rng.randint(*_field(s))
                           for s in sigs)
            data = bytearray(sender.frame(*values).data)
            if i % 4 == 1:
                data[rng.randrange(8)] ^= 1 << rng.randrange(8)  # a flipped bit
            elif i % 4 == 2 and rng.random() < 0.3:
                data[1] |= 0x0F  # counter 15: invalid in P01 whatever the CRC
                data[0] = 0
        want = ref.decode_raw(spec.frame_id, data) if spec.p01.valid(data) else None
        got = decode(data)
        accepted += got is not None
        assert _typed(got) == _typed(want), data.hex()
    assert DRAWS // 3 < accepted < DRAWS


def _frames(codec: Codec, rng: random.Random, n: int) -> list[can.Message]:
    """An LVDT stream as a faulty bus delivers it: losses, duplicates, re-sends, corruption, bad lengths."""
    sender = FrameSender(codec, "EHA_LVDT", ("SensorOK", "Repeat", "Sample", "Position"), compiled=False)
    out, k = [], 65500
    for _ in range(n):
        k = (k + rng.choice([1, 1, 1, 2, 0, 40, 2000])) & 0xFFFF
        msg = sender.frame(1, int(rng.random() < 0.1), k, rng.uniform(-0.1, 0.1))
        roll = rng.random()
        if roll < 0.05:
            msg.data[3] ^= 0x10
        elif roll < 0.08:
            msg = can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:7], is_extended_id=False)
        out.append(msg)
        if rng.random() < 0.05:
            out.append(msg)
    return out


def test_a_receiver_with_the_kernels_gives_the_references_verdicts_and_counters():
    codec = Codec()
    fast = Receiver(codec, accept=frozenset({"EHA_LVDT"}), decoders=decoders(codec, ("EHA_LVDT",)))
    ref = Receiver(Codec(generated=False), accept=frozenset({"EHA_LVDT"}))
    assert set(fast.decoders) == {codec.spec("EHA_LVDT").frame_id}
    verdicts = set()
    for i, msg in enumerate(_frames(codec, random.Random(3), 4000)):
        got, want = fast.receive(msg), ref.receive(msg)
        assert got == want, i
        verdicts.add(None if got is None else got[2])
        if i % 50 == 0:
            fast.mark(i)
            ref.mark(i)
    assert fast.summary() == ref.summary()
    assert {None, Verdict.OK, Verdict.LOST, Verdict.REPEAT} <= verdicts
    st = fast.stats["EHA_LVDT"]
    assert st.bad_crc and st.bad_length and st.duplicate and st.out_of_window and st.repeated


def test_a_sender_takes_its_fields_in_the_dbcs_order_only():
    with pytest.raises(FrameError, match="in this order"):
        FrameSender(Codec(), "EHA_LVDT", ("Sample", "SensorOK", "Repeat", "Position"))


def test_autosar_e2e_accepts_the_kernels_frames_and_the_kernels_accept_its_frames():
    p01 = pytest.importorskip("e2e.p01", reason="autosar-e2e is a dev dependency (pip install -e .[dev])")
    db = cantools.database.load_file(str(DBC_PATH))
    rng = random.Random(5)
    for name, encode in generated_frames.ENCODERS.items():
        m = db.get_message_by_name(name)
        sigs = [s for s in m.signals if not s.name.startswith("E2E_")]
        for counter in range(2 * COUNTER_MODULUS):
            raws = {s.name: rng.randint(*_field(s)) for s in sigs}
            values = [raws[s.name] * s.scale + s.offset if s.scale != 1 else raws[s.name] for s in sigs]
            ours = encode(counter % COUNTER_MODULUS, *values)
            assert ours is not None
            assert p01.e2e_p01_check(bytearray(ours), m.frame_id, data_id_mode=p01.E2E_P01_DATAID_BOTH, length=8), name
            theirs = bytearray(m.encode({"E2E_CRC": 0, "E2E_Counter": counter % COUNTER_MODULUS, **dict(zip(raws, values))},
                                        strict=False))
            p01.e2e_p01_protect(theirs, m.frame_id, data_id_mode=p01.E2E_P01_DATAID_BOTH, length=8)  # counter + 1
            got = generated_frames.DECODERS[name](theirs)
            assert got is not None and got["E2E_Counter"] == (counter + 1) % COUNTER_MODULUS, name


def test_every_data_id_mode_is_generated_as_the_reference_checks_it(tmp_path):
    """The shipped DBC uses BOTH alone: a copy with the other modes and a data ID with a high byte."""
    text = DBC_PATH.read_text()
    modes = {272: DataIdMode.ALT, 288: DataIdMode.LOW, 512: DataIdMode.NIBBLE}  # NIBBLE: bits 12-15 free there
    for fid, mode in modes.items():
        text = text.replace(f'BA_ "E2EDataIDMode" BO_ {fid} 0;', f'BA_ "E2EDataIDMode" BO_ {fid} {int(mode)};')
        text = text.replace(f'BA_ "E2EDataID" BO_ {fid} {fid};', f'BA_ "E2EDataID" BO_ {fid} {0x0A00 + fid};')
    dbc = tmp_path / "modes.dbc"
    dbc.write_text(text)
    ref = Codec(dbc, generated=False)
    assert {ref.by_id[f].data_id_mode for f in modes} == set(modes.values())
    mod = _load(codegen_numba.source(dbc), tmp_path / "generated_modes.py")
    rng = random.Random(9)
    for fid in modes:
        spec = ref.by_id[fid]
        fields = tuple(s for s in spec.signals if not s.startswith("E2E_"))
        sigs = [spec.message.get_signal_by_name(f) for f in fields]
        want = FrameSender(ref, spec.name, fields, compiled=False)
        for i in range(300):
            values = tuple(rng.randint(*_field(s)) * s.scale if s.scale != 1 else rng.randint(*_field(s)) for s in sigs)
            data = mod.ENCODERS[spec.name](want.counter, *values)
            assert bytes(data) == bytes(want.frame(*values).data), (spec.name, i)
            if i % 2:
                data[rng.randrange(8)] ^= 1 << rng.randrange(8)
            expected = ref.decode_raw(fid, data) if spec.p01.valid(data) else None
            assert mod.DECODERS[spec.name](data) == expected, (spec.name, data.hex())
