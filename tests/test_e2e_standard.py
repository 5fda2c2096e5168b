"""The bench's E2E is AUTOSAR E2E Profile 1, checked against an independent implementation.

`autosar-e2e` (PyPI, a C extension written from the AUTOSAR specification) is a test-only
dependency; nothing of the bench's own E2E code is on its side of the check.
"""

from __future__ import annotations

import random

import can
import pytest

from protocols.codec import Codec, Receiver
from protocols.e2e import COUNTER_MODULUS, DataIdMode, Verdict

p01 = pytest.importorskip("e2e.p01", reason="autosar-e2e is a dev dependency (pip install -e .[dev])")

CYCLES = 2 * COUNTER_MODULUS + 3  # every counter value, the wrap twice


def _mode(mode: DataIdMode) -> int:
    return getattr(p01, f"E2E_P01_DATAID_{mode.name}")


def _values(codec: Codec, name: str, rng: random.Random, k: int = 0) -> dict[str, float]:
    """Random in-range values for the frame's own signals (not the E2E header); the sample counter
    follows k, as a sender's does."""
    out: dict[str, float] = {}
    for sig in codec.spec(name).message.signals:
        if sig.name.startswith("E2E_"):
            continue
        lo = sig.minimum if sig.minimum is not None else 0
        hi = sig.maximum if sig.maximum is not None else 0
        out[sig.name] = round(rng.uniform(lo, hi) / sig.scale) * sig.scale if sig.scale != 1 else rng.randint(int(lo), int(hi))
    if "Sample" in out:
        out["Sample"] = k
    if "Repeat" in out:  # a first send, as a sender's is; lockstep re-sends: tests/test_lockstep.py
        out["Repeat"] = 0
    return out


def test_the_dbc_states_p01_with_the_can_id_as_data_id_for_every_frame():
    codec = Codec()
    for spec in codec.frames.values():
        attrs = spec.message.dbc.attributes
        assert attrs["E2EDataID"].value == spec.frame_id == spec.data_id, spec.name
        assert spec.data_id_mode is DataIdMode.BOTH, spec.name  # NIBBLE would overwrite signals in byte 1
        counter = spec.message.get_signal_by_name("E2E_Counter")
        assert (counter.start, counter.length, counter.maximum) == (8, 4, COUNTER_MODULUS - 1), spec.name
        assert spec.message.get_signal_by_name("E2E_CRC").start == 0, spec.name


def test_every_frame_the_bench_protects_is_accepted_by_autosar_e2e():
    codec, rng = Codec(), random.Random(13)
    for name, spec in codec.frames.items():
        for k in range(CYCLES):
            data = bytearray(codec.encode(name, _values(codec, name, rng, k)).data)
            assert data[1] & 0x0F == k % COUNTER_MODULUS, (name, k)
            assert p01.e2e_p01_check(data, spec.data_id, data_id_mode=_mode(spec.data_id_mode), length=spec.length), \
                (name, k, data.hex())


def test_every_frame_autosar_e2e_protects_is_accepted_by_the_bench():
    codec, rng = Codec(), random.Random(31)
    rx = Receiver(Codec())
    for name, spec in codec.frames.items():
        data = bytearray(codec.encode(name, _values(codec, name, rng)).data)
        data[1] = (data[1] & 0xF0) | (COUNTER_MODULUS - 1)  # autosar-e2e increments first: starts at 0
        for k in range(CYCLES):
            fresh = bytearray(codec.encode(name, _values(codec, name, rng, k)).data)
            data[1:] = bytes([(fresh[1] & 0xF0) | (data[1] & 0x0F)]) + fresh[2:]
            p01.e2e_p01_protect(data, spec.data_id, data_id_mode=_mode(spec.data_id_mode), length=spec.length)
            assert data[1] & 0x0F == k % COUNTER_MODULUS
            got = rx.receive(can.Message(arbitration_id=spec.frame_id, data=bytes(data), is_extended_id=False))
            assert got is not None and got[2] is Verdict.OK, (name, k, data.hex(), rx.summary()["frames"][name])
            assert got[1] == codec.decode_raw(spec.frame_id, data)
    assert rx.rejected() == 0


def test_both_reject_what_p01_rejects():
    """A flipped bit, a wrong data ID, and the counter value 15 that P01 never sends."""
    codec = Codec()
    spec = codec.spec("EHA_LVDT")
    good = bytearray(codec.encode("EHA_LVDT", {"Sample": 7, "SensorOK": 1, "Position": 0.01}).data)
    mode = _mode(spec.data_id_mode)
    flipped = bytearray(good)
    flipped[5] ^= 0x10
    counter15 = bytearray(good)
    counter15[1] |= 0x0F
    p01.e2e_p01_protect(counter15, spec.data_id, data_id_mode=mode, length=8, increment_counter=False)
    cases = {"flipped bit": (flipped, spec.data_id), "other frame's data ID": (good, 0x100),
             "counter 15": (counter15, spec.data_id)}
    for what, (data, data_id) in cases.items():
        assert not p01.e2e_p01_check(bytearray(data), data_id, data_id_mode=mode, length=8), what
        rx = Receiver(Codec())
        frame_id = spec.frame_id if data_id == spec.data_id else data_id
        msg = can.Message(arbitration_id=frame_id, data=bytes(data), is_extended_id=False)
        assert rx.receive(msg) is None, what
        assert rx.rejected() == 1, what


@pytest.mark.parametrize("mode", list(DataIdMode))
def test_every_data_id_mode_matches_autosar_e2e(mode: DataIdMode):
    """The bench supports all four P01 modes, should a DBC ask for another one."""
    from protocols.e2e import frame_crc, p01_valid

    rng = random.Random(int(mode))
    for _ in range(500):
        data_id = rng.randrange(0x10000)
        data = bytearray(rng.randbytes(8))
        data[1] = (data[1] & 0xF0) | rng.randrange(COUNTER_MODULUS)
        if mode is DataIdMode.NIBBLE:
            data[1] = (data[1] & 0x0F) | (((data_id >> 8) & 0x0F) << 4)
        data[0] = frame_crc(data_id, data, mode)
        assert p01.e2e_p01_check(bytearray(data), data_id, data_id_mode=_mode(mode), length=8)
        theirs = bytearray(data)
        p01.e2e_p01_protect(theirs, data_id, data_id_mode=_mode(mode), length=8)
        assert p01_valid(data_id, theirs, mode)
