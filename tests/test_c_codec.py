"""The firmware side: cantools' generated C for the DBC compiles warning-free and agrees with the
Python codec in both directions, for every frame of the DBC.

The generated C packs signals only (no E2E): C-packed bytes are protected with autosar-e2e, an
independent AUTOSAR E2E Profile 1 implementation, before the bench's receiver checks them.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import can
import pytest
from cantools.database.can.c_source import camel_to_snake_case

from protocols.codec import DBC_PATH, Codec, Receiver
from protocols.e2e import Verdict

p01 = pytest.importorskip("e2e.p01", reason="autosar-e2e is a dev dependency (pip install -e .[dev])")
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc (.ci/run installs it)")

DB = "eha"  # --database-name: the prefix of every generated identifier
P01_HEADER = DBC_PATH.parent / "c" / "e2e_p01.h"  # the P01 routine docs/protocol.md gives firmware engineers
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def _values(codec: Codec, name: str, k: int) -> dict[str, float]:
    """Distinct in-range physical values for every non-E2E signal of a frame, on its raw grid;
    the sample counter follows k."""
    out: dict[str, float] = {}
    for i, sig in enumerate(codec.spec(name).message.signals):
        if sig.name.startswith("E2E_"):
            continue
        lo = sig.minimum if sig.minimum is not None else 0.0
        hi = sig.maximum if sig.maximum is not None else 0.0
        frac = ((k * 7 + i * 3) % 11) / 10.0 if hi > lo else 0.0
        raw = k if sig.name == "Sample" else round((lo + frac * (hi - lo) - sig.offset) / sig.scale)  # a sender's counter
        out[sig.name] = raw * sig.scale + sig.offset
    return out


def _c_program(codec: Codec, cases: list[tuple[str, dict[str, float]]]) -> str:
    """`pack`: pack each case with the generated encoders and print `NAME HEX`; `protect`: the same
    with protocols/c/e2e_p01.h's P01 applied; `unpack`: read
    `NAME HEX` lines from stdin and print every signal the generated decoders give."""
    lines = ["#include <stdio.h>", "#include <string.h>", f'#include "{DB}.h"', '#include "e2e_p01.h"', "",
             "static void put(const char *name, const uint8_t *d, int n) {",
             '    printf("%s ", name);', '    for (int i = 0; i < n; i++) printf("%02X", d[i]);', '    printf("\\n");', "}",
             "", "static int pack(int protect) {", "    uint8_t buf[8];",
             f"    uint8_t counters[{len(codec.frames)}] = {{0}};"]
    index = {name: i for i, name in enumerate(codec.frames)}
    for name, values in cases:
        msg = f"{DB}_{camel_to_snake_case(name)}"
        lines += ["    {", f"        struct {msg}_t m;", f"        {msg}_init(&m);"]
        for sig, v in values.items():
            field = camel_to_snake_case(sig)
            lines.append(f"        m.{field} = {msg}_{field}_encode({v!r});")
        n, data_id = codec.spec(name).length, codec.spec(name).data_id
        lines += [f"        if ({msg}_pack(buf, &m, sizeof buf) != {n}) return 1;",
                  f"        if (protect) eha_p01_protect(buf, {n}, 0x{data_id:X}u, &counters[{index[name]}]);",
                  f'        put("{name}", buf, {codec.spec(name).length});', "    }"]
    lines += ["    return 0;", "}", "", "static int unpack(void) {", "    char name[64], hex[17];", "    uint8_t d[8];",
              '    while (scanf("%63s %16s", name, hex) == 2) {',
              "        for (int i = 0; i < 8; i++) { unsigned b; sscanf(hex + 2 * i, \"%2x\", &b); d[i] = (uint8_t)b; }"]
    for name in codec.frames:
        msg = f"{DB}_{camel_to_snake_case(name)}"
        lines += [f'        if (strcmp(name, "{name}") == 0) {{', f"            struct {msg}_t m;",
                  f"            if ({msg}_unpack(&m, d, 8) != 0) return 1;", f'            printf("{name}");']
        for sig in codec.spec(name).signals:
            field = camel_to_snake_case(sig)
            lines.append(f'            printf(" {sig}=%.17g", {msg}_{field}_decode(m.{field}));')
        lines += ['            printf("\\n");', "        }"]
    lines += ["    }", "    return 0;", "}", "",
              "int main(int argc, char **argv) {",
              '    if (argc == 2 && strcmp(argv[1], "pack") == 0) return pack(0);',
              '    if (argc == 2 && strcmp(argv[1], "protect") == 0) return pack(1);',
              '    if (argc == 2 && strcmp(argv[1], "unpack") == 0) return unpack();',
              '    fprintf(stderr, "usage: %s pack|unpack\\n", argv[0]);', "    return 2;", "}", ""]
    return "\n".join(lines)


@pytest.fixture(scope="module")
def c_codec(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, dict[str, float]]]]:
    out = tmp_path_factory.mktemp("c_codec")
    gen = subprocess.run([sys.executable, "-m", "cantools", "generate_c_source", "--database-name", DB,
                          "--use-round", "-o", str(out), str(DBC_PATH)], capture_output=True, text=True, timeout=60)
    assert gen.returncode == 0, gen.stderr
    codec = Codec()
    cases = [(name, _values(codec, name, k)) for k in range(3) for name in codec.frames]
    (out / "check.c").write_text(_c_program(codec, cases))
    shutil.copy(P01_HEADER, out / P01_HEADER.name)
    exe = out / "check"
    cc = subprocess.run(["gcc", *CFLAGS, "-o", str(exe), str(out / "check.c"), str(out / f"{DB}.c"), "-lm"],
                        capture_output=True, text=True, timeout=120)
    assert cc.returncode == 0, cc.stderr  # -Wall -Wextra -Werror: no warning at all
    return exe, cases


def test_c_packed_frames_protected_by_autosar_e2e_decode_identically_in_python(c_codec):
    exe, cases = c_codec
    run = subprocess.run([str(exe), "pack"], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stderr
    rows = [line.split() for line in run.stdout.splitlines()]
    assert [r[0] for r in rows] == [name for name, _ in cases]
    codec, rx = Codec(), Receiver(Codec())
    counters: dict[str, int] = {}
    for (name, values), (_, hexdata) in zip(cases, rows):
        spec = codec.spec(name)
        data = bytearray.fromhex(hexdata)
        data[1] = (data[1] & 0xF0) | counters.get(name, 14)  # autosar-e2e advances it: 0, 1, 2 ...
        p01.e2e_p01_protect(data, spec.data_id, data_id_mode=getattr(p01, f"E2E_P01_DATAID_{spec.data_id_mode.name}"),
                            length=spec.length)
        counters[name] = data[1] & 0x0F
        got = rx.receive(can.Message(arbitration_id=spec.frame_id, data=bytes(data), is_extended_id=False))
        assert got is not None and got[2] in (Verdict.OK, Verdict.LOST), (name, hexdata, rx.summary()["frames"][name])
        for sig, v in values.items():
            assert got[1][sig] == pytest.approx(v, rel=1e-12, abs=1e-12), (name, sig)
        # and byte for byte what the Python codec packs for the same values and counter
        assert bytes(data) == bytes(codec.encode(name, values, counter=counters[name]).data), name
    assert rx.rejected() == 0


def test_python_encoded_frames_decode_identically_in_c(c_codec):
    exe, cases = c_codec
    codec = Codec()
    frames = [(name, codec.encode(name, values)) for name, values in cases]
    stdin = "".join(f"{name} {bytes(msg.data).hex().upper()}\n" for name, msg in frames)
    run = subprocess.run([str(exe), "unpack"], input=stdin, capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stderr
    rows = run.stdout.splitlines()
    assert len(rows) == len(frames)
    for (name, msg), row in zip(frames, rows):
        head, *fields = row.split()
        assert head == name
        from_c = {k: float(v) for k, v in (f.split("=") for f in fields)}
        expected = codec.decode_raw(msg.arbitration_id, msg.data)
        assert set(from_c) == set(expected), name
        for sig, v in expected.items():
            assert from_c[sig] == pytest.approx(float(v), rel=1e-15, abs=0.0), (name, sig)


def test_the_documented_c_p01_routine_is_accepted_by_autosar_e2e(c_codec):
    """protocols/c/e2e_p01.h (shown in docs/protocol.md) protects what the generated C packs."""
    exe, cases = c_codec
    run = subprocess.run([str(exe), "protect"], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stderr
    codec, seen = Codec(), {}
    for line in run.stdout.splitlines():
        name, hexdata = line.split()
        spec, data = codec.spec(name), bytearray.fromhex(hexdata)
        assert data[1] & 0x0F == seen.get(name, 0), name  # counters 0, 1, 2 ... per frame
        seen[name] = (data[1] & 0x0F) + 1
        assert p01.e2e_p01_check(data, spec.data_id, data_id_mode=p01.E2E_P01_DATAID_BOTH, length=spec.length), name
    assert set(seen) == set(codec.frames)


def test_the_docs_c_example_compiles_against_the_generated_code(c_codec):
    """The send example in docs/protocol.md, as a firmware engineer would paste it."""
    import re

    from protocols import docgen

    exe, _ = c_codec
    blocks = re.findall(r"```c\n(.*?)```", docgen.render(), flags=re.S)
    example = next(b for b in blocks if "send_speed_command" in b)
    src = exe.parent / "example.c"
    src.write_text("#include <stddef.h>\n#include <stdint.h>\nvoid can_send(uint32_t id, const uint8_t *data, size_t len);\n"
                   + example)
    cc = subprocess.run(["gcc", *CFLAGS, "-I", str(exe.parent), "-c", "-o", str(exe.parent / "example.o"), str(src)],
                        capture_output=True, text=True, timeout=60)
    assert cc.returncode == 0, cc.stderr
