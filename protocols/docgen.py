"""Generate docs/protocol.md from the DBC, so the paper protocol can never drift from the code.

`python -m protocols.docgen` rewrites the file; `--check` exits 1 when it is out of date
(tests/test_protocol.py runs the check).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from protocols.busload import bus_load, default_rates, frame_bits
from protocols.codec import DBC_PATH, Codec
from protocols.e2e import frame_crc

DOC_PATH = Path(__file__).resolve().parent.parent / "docs" / "protocol.md"

_HEADER = """# EHA bench CAN protocol

Generated from `protocols/eha.dbc` by `python -m protocols.docgen`; do not edit by hand
(`tests/test_protocol.py` fails when this file is out of date). The DBC is the only definition of
every frame; load it into any DBC-aware tool (cantools, SavvyCAN, CANoe, PCAN-View).

- Classic CAN 2.0A, 11-bit identifiers, 8 data bytes, little-endian (Intel) signals.
- Physical value = raw * scale + offset. Ranges are the DBC's physical minimum and maximum.
- Bit numbering: bit 0 is the least significant bit of byte 0; a signal's start bit is its LSB.
"""

_E2E = """## End-to-end protection (AUTOSAR E2E profile 1 style)

Every frame carries, in byte 0, `E2E_CRC` and, in the low nibble of byte 1, `E2E_Counter`.

- **CRC**: CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection
  (catalogue check value: CRC of ASCII `123456789` = 0x4B). Computed over the data ID (the CAN ID
  as two bytes, low byte then high byte) followed by payload bytes 1..7 (byte 0, the CRC slot, is
  excluded).
- **Alive counter**: +1 per transmitted frame of that ID, 0..15, wrapping to 0.
- **Sample counter**: frames with a `Sample` (or `EchoSample`) signal carry the plant's 16-bit
  sample counter, +1 per I/O period. For frames sent every period (DBC attribute
  `E2ESequenceSignal` = `Sample`) receivers use it, not the 4-bit counter, to size a gap: the
  4-bit counter wraps during a 16 ms stall, which this class of host produces. Slower frames
  are sequence-checked on their alive counter.
- **Receiver checks**, counted per frame and reason: wrong length, bad CRC, duplicate (same
  counter again), reordered (counter went back), lost (gap before an accepted frame). A frame
  that fails a check is never acted on. Unknown IDs are ignored and counted.
- **Lockstep**: `EHA_MotorSpeedCmd.EchoSample` echoes the `EHA_LVDT.Sample` it answers; the plant
  advances one period only when that echo arrives, and the echo gap measures
  sensor-to-command latency.

"""


_GENERIC = {"E2E_CRC": "CRC-8 SAE J1850, see End-to-end protection.",
            "E2E_Counter": "Alive counter, +1 per frame of this ID, wraps at 15."}


def _fmt_num(v: float | None) -> str:
    if v is None:
        return ""
    return f"{v:g}"


def _worked_example(codec: Codec) -> str:
    values = {"SensorOK": 1, "Sample": 42, "Position": 0.0123456}
    msg = codec.encode("EHA_LVDT", values, counter=3)
    data = bytes(msg.data)
    fid = msg.arbitration_id
    covered = bytes([fid & 0xFF, (fid >> 8) & 0xFF]) + data[1:]
    assert frame_crc(fid, data) == data[0]
    raw_pos = int.from_bytes(data[4:8], "little", signed=True)
    return f"""### Worked example: `EHA_LVDT`

Position 0.0123456 m, sample 42, sensor OK, alive counter 3:

| byte | 0 | 1 | 2 | 3 | 4 | 5 | 6 | 7 |
|---|---|---|---|---|---|---|---|---|
| value | {" | ".join(f"0x{b:02X}" for b in data)} |

- byte 1 = 0x{data[1]:02X}: counter 3 in bits 0-3, SensorOK in bit 4.
- bytes 2-3 = sample 42 (0x002A), little-endian.
- bytes 4-7 = Position raw {raw_pos} (0.0123456 m / 1e-8 m), signed 32-bit little-endian.
- CRC input (data ID 0x{fid:03X} low, high, then bytes 1..7): `{covered.hex(" ").upper()}`
- CRC-8 SAE J1850 of that = 0x{data[0]:02X}, stored in byte 0.

"""


def render(codec: Codec | None = None) -> str:
    codec = codec or Codec(DBC_PATH)
    out = [_HEADER, "\n## Frames\n\n| ID | name | sender | receivers | cycle | length | description |\n"
           "|---|---|---|---|---|---|---|\n"]
    specs = sorted(codec.frames.values(), key=lambda s: s.frame_id)
    for s in specs:
        m = s.message
        receivers = sorted({r for sig in m.signals for r in sig.receivers})
        cycle = f"{s.cycle_ms} ms" if s.cycle_ms else "event"
        out.append(f"| 0x{s.frame_id:03X} | `{s.name}` | {s.sender} | {', '.join(receivers)} | {cycle} | "
                   f"{s.length} | {m.comment or ''} |\n")
    for s in specs:
        m = s.message
        out.append(f"\n### 0x{s.frame_id:03X} `{s.name}`\n\n{m.comment or ''}\n\n"
                   f"Sender {s.sender}; cycle {s.cycle_ms or 'event'} ms; {s.length} bytes; "
                   f"worst-case {frame_bits(s.length)} bits on the wire; receivers check sequence on "
                   f"`{s.sequence_signal}`.\n\n"
                   "| signal | start bit | length | signed | scale | offset | min | max | unit | meaning |\n"
                   "|---|---|---|---|---|---|---|---|---|---|\n")
        for sig in sorted(m.signals, key=lambda g: g.start):
            meaning = sig.comment or _GENERIC.get(sig.name, "")
            if sig.choices:
                meaning += (" " if meaning else "") + ", ".join(f"{k} = {v}" for k, v in sorted(sig.choices.items()))
            out.append(f"| `{sig.name}` | {sig.start} | {sig.length} | {'yes' if sig.is_signed else 'no'} | "
                       f"{_fmt_num(sig.scale)} | {_fmt_num(sig.offset)} | {_fmt_num(sig.minimum)} | "
                       f"{_fmt_num(sig.maximum)} | {sig.unit or ''} | {meaning} |\n")
    out.append("\n" + _E2E)
    out.append(_worked_example(codec))
    out.append("## Bus load\n\nWorst-case bit stuffing, 3-bit interframe space, rates as the bench's nodes send "
               "them (LVDT and command at the loop rate, motor speed and pressures at 100 Hz, statuses at 10 Hz):\n\n"
               "| loop rate | demand streamed | 1 Mbit/s | 500 kbit/s |\n|---|---|---|---|\n")
    for hz in (1000.0, 2000.0):
        for stream in (False, True):
            loads = [100 * bus_load(default_rates(hz, stream), br) for br in (1_000_000, 500_000)]
            out.append(f"| {hz / 1000:g} kHz | {'yes' if stream else 'no'} | {loads[0]:.1f}% | {loads[1]:.1f}% |\n")
    return "".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m protocols.docgen", description=__doc__)
    ap.add_argument("--check", action="store_true", help="exit 1 if the file differs from what the DBC gives")
    ap.add_argument("--out", type=Path, default=DOC_PATH, help=f"output file (default {DOC_PATH})")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        current = args.out.read_text() if args.out.exists() else ""
        if current != text:
            print(f"{args.out} is out of date with {DBC_PATH}; run: python -m protocols.docgen", file=sys.stderr)
            return 1
        print(f"{args.out} is up to date")
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
