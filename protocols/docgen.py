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
P01_HEADER = DBC_PATH.parent / "c" / "e2e_p01.h"

_HEADER = """# EHA bench CAN protocol

Generated from `protocols/eha.dbc` by `python -m protocols.docgen`; do not edit by hand
(`tests/test_protocol.py` fails when this file is out of date). The DBC is the only definition of
every frame; load it into any DBC-aware tool (cantools, SavvyCAN, CANoe, PCAN-View).

- Classic CAN 2.0A, 11-bit identifiers, 8 data bytes, little-endian (Intel) signals.
- Physical value = raw * scale + offset. Ranges are the DBC's physical minimum and maximum.
- Bit numbering: bit 0 is the least significant bit of byte 0; a signal's start bit is its LSB.
- Standard attributes for CAN tools: `BusType` CAN, `Baudrate` 1 Mbit/s, per frame
  `GenMsgSendType` and `GenMsgCycleTime` (stated for the nominal 1 kHz loop; the frames at 1 ms
  follow the plan's `io_hz`), per signal `GenSigStartValue` (raw value before the first frame),
  and per frame the E2E data ID and mode (`E2EDataID`, `E2EDataIDMode`).
"""

_E2E = """## End-to-end protection: AUTOSAR E2E Profile 1

Every frame is protected by AUTOSAR E2E Profile 1 (P01) exactly: `E2E_CRC` in byte 0,
`E2E_Counter` in the low nibble of byte 1. Each frame's data ID and data-ID mode are DBC
attributes (`E2EDataID`, `E2EDataIDMode`); on this bus every frame uses **DATAID_BOTH** with the
data ID equal to its CAN ID (the NIBBLE mode would overwrite the signals in bits 12..15).
Checked in the tests against the independent implementation in PyPI's `autosar-e2e` 1.0.0
(`e2e.p01`), both ways, for every frame of the DBC.

- **CRC**: CRC-8 SAE J1850 (polynomial 0x1D, no reflection) chained as P01 chains AUTOSAR's
  `Crc_CalculateCRC8`: over the data ID's low byte, then its high byte, then payload bytes 1..7
  (byte 0, the CRC slot, is excluded). The effective register starts at 0x00 and the result has
  no final XOR (not the catalogue's 0xFF/0xFF, whose check value for ASCII `123456789` is 0x4B).
- **Alive counter**: +1 per transmitted frame of that ID, 0..14, wrapping to 0; 15 is invalid
  and fails the check.
- **Sample counter**: frames with a `Sample` (or `EchoSample`) signal carry the plant's 16-bit
  sample counter, +1 per I/O period. For frames sent every period (DBC attribute
  `E2ESequenceSignal` = `Sample`) receivers use it, not the alive counter, to size a gap: the
  alive counter wraps during a 15 ms stall, which this class of host produces. Slower frames
  are sequence-checked on their alive counter.
- **Receiver checks**, counted per frame and reason: wrong length, failed P01 check (CRC or
  counter 15, counted as bad CRC), duplicate (same counter again), reordered (counter went
  back), lost (gap before an accepted frame). A frame that fails a check is never acted on.
  Unknown IDs are ignored and counted.
- **Lockstep**: `EHA_MotorSpeedCmd.EchoSample` echoes the `EHA_LVDT.Sample` it answers; the plant
  advances one period only when that echo arrives, and the echo gap measures
  sensor-to-command latency.
- **Lockstep recovery**: when the answer to sample k does not come within the lockstep timeout
  / (repeats + 1), the plant re-sends k's `EHA_LVDT` (same sample and data, next alive counter,
  `Repeat` = 1), up to 3 times, then declares the controller silent. A receiver that already has
  sample k classifies the re-send REPEAT (counted as `repeated`, not rejected; at most 3 per
  sample, then duplicates), and the controller answers it with the command it already computed;
  one that missed k's original takes the re-send as k and counts the original lost. A copy with
  `Repeat` = 0 and a fresh counter (the gateway's `freeze`) stays a duplicate.

## Arming: `EHA_BenchCommand`

The bench arms, disarms and emergency-stops a node on the bus it already speaks (a board needs no
MAVLink). Each new command goes out 3 times 10 ms apart with the same `Sequence` (and a fresh
alive counter each): `Arm` with `Target` = Controller at bring-up, before the plant's sample 0;
`Disarm` at a normal stop; `EStop` at an abort. A controller acts once per `Sequence` and
ignores a command whose `Target` is the other node.

- Not armed (at power-up, after `Disarm`, after `EStop`): the controller still answers every
  `EHA_LVDT` with `EHA_MotorSpeedCmd` echoing its `Sample`, with `Enable` = 0 and `SpeedCmd` = 0,
  and reports `Armed` = 0 in `EHA_ControllerStatus`.
- Armed: `Enable` = 1 and the law's command; `Armed` = 1.
- `EStop` latches until the process restarts: `Armed` = 0, `EStop` = 1, a later `Arm` is refused.

"""

_FIRMWARE = """## Firmware: the C codec

The DBC generates the C a firmware engineer links into a node; `tests/test_c_codec.py` compiles
exactly this with `gcc -std=c99 -Wall -Wextra -Werror -pedantic` and checks it against the
Python codec both ways, for every frame.

```sh
python -m cantools generate_c_source --database-name eha --use-round -o firmware/ protocols/eha.dbc
cp protocols/c/e2e_p01.h firmware/     # P01 protection; cantools' C packs signals only
gcc -std=c99 -Wall -Wextra -Werror -c firmware/eha.c   # link with -lm (--use-round calls round())
```

Per frame `NAME` the generated `eha.h` has `struct eha_<name>_t` (raw values as on the bus),
`eha_<name>_pack()`/`_unpack()`, and per signal `eha_<name>_<signal>_encode(double)`/`_decode()`
and `_is_in_range()`; names are cantools' snake case (`EHA_MotorSpeedCmd` ->
`eha_eha_motor_speed_cmd`, `E2E_Counter` -> `e2_e_counter`). Send a command:

```c
#include "eha.h"
#include "e2e_p01.h"

static uint8_t cmd_counter;                 /* P01 sender state of this frame, from 0 */

void send_speed_command(double rad_s, uint16_t echo_sample, int enable)
{
    struct eha_eha_motor_speed_cmd_t m;
    uint8_t buf[8];
    eha_eha_motor_speed_cmd_init(&m);
    m.speed_cmd = eha_eha_motor_speed_cmd_speed_cmd_encode(rad_s);
    m.echo_sample = echo_sample;            /* the EHA_LVDT.Sample this answers */
    m.enable = (uint8_t)(enable != 0);
    eha_eha_motor_speed_cmd_pack(buf, &m, sizeof buf);
    eha_p01_protect(buf, sizeof buf, EHA_EHA_MOTOR_SPEED_CMD_FRAME_ID, &cmd_counter);  /* data ID = CAN ID */
    can_send(EHA_EHA_MOTOR_SPEED_CMD_FRAME_ID, buf, sizeof buf);                        /* your driver */
}
```

On receipt, check `eha_p01_valid(data, 8, frame_id)` before `_unpack()`, then the sequence
(alive counter, or `Sample` where the frame's `E2ESequenceSignal` says so) as described above.
`protocols/c/e2e_p01.h`:

```c
{p01_header}```

"""


_GENERIC = {"E2E_CRC": "AUTOSAR E2E P01 CRC-8, see End-to-end protection.",
            "E2E_Counter": "AUTOSAR E2E P01 alive counter, +1 per frame of this ID, 0..14."}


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
- P01's CRC-8 (register from 0x00, no final XOR) of that = 0x{data[0]:02X}, stored in byte 0.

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
                   f"Sender {s.sender}; {f'cycle {s.cycle_ms} ms' if s.cycle_ms else 'sent on an event (no cycle)'}; "
                   f"{s.length} bytes; "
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
    out.append(_FIRMWARE.replace("{p01_header}", P01_HEADER.read_text()))
    out.append("## Bus load\n\nWorst-case bit stuffing, 3-bit interframe space, rates as the bench's nodes send "
               "them: each frame's `GenMsgCycleTime` from the DBC, the frames cycling at 1 ms (the nominal I/O period) "
               "at the loop rate:\n\n"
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
