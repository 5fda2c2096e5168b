"""EHA_TELEMETRY messages for a whole ring's worth of rows at once, as pymavlink would pack them.

pymavlink packs one message at a time through Python: 11 us of CPU per telemetry row here,
on the node's link thread, while the real-time loop waits for the same GIL. This
packer fills one numpy array shaped like the message's payload for all the rows, then adds
each message's header and CRC: 4.2-4.9 us a row (`python -m bench.tools.measure.wire`).

Nothing here defines the message: the payload's layout, the message id and CRC_EXTRA come from
pymavlink's class generated from `protocols/dialect/eha.xml`, and the CRC from the dialect's own
x25crc. tests/test_fastpack.py checks every byte against pymavlink's `pack` and reads the
output back with pymavlink's parser. MAVLink 2 only, unsigned, no send callback; anything else is
`supported()` False and goes through pymavlink.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from protocols.runtime.mavlink.link import dialect
from protocols.runtime.mavlink.stream import ROWS_PER_MESSAGE, VALUES_PER_MESSAGE, rows_per_message

MAGIC_V2 = 253
HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid low 16, high 8


class TelemetryPacker:
    def __init__(self) -> None:
        m = dialect()
        cls = m.MAVLink_eha_telemetry_message
        self._m = m
        self.msgid = int(cls.id)
        self.crc_extra = bytes([cls.crc_extra])
        # the wire order pymavlink packs: fields by size, arrays in place (cls.unpacker "<4Q52fHBBB")
        self.dtype = np.dtype([("sample", "<u8", (ROWS_PER_MESSAGE,)), ("values", "<f4", (VALUES_PER_MESSAGE,)),
                               ("seq", "<u2"), ("stream", "u1"), ("rows", "u1"), ("cols", "u1")])
        if cls.unpacker.format != "<4Q52fHBBB" or cls.unpacker.size != self.dtype.itemsize:
            raise RuntimeError(f"EHA_TELEMETRY: expected the payload <4Q52fHBBB, the dialect has {cls.unpacker.format}")

    def supported(self, mav: Any) -> bool:
        return (float(self._m.WIRE_PROTOCOL_VERSION) == 2.0 and not mav.signing.sign_outgoing
                and mav.send_callback is None)

    def pack(self, mav: Any, stream_id: int, seq: int, rows: np.ndarray) -> tuple[list[bytes], int]:
        """(messages, next batch seq) for `rows` ([sample, values...] each), `per` rows a message
        in arrival order; mav.seq and its counters advance as pymavlink's send advances them."""
        n, ncols = rows.shape
        index_f = rows[:, 0]
        fits = np.isfinite(index_f) & (index_f >= 0) & (index_f < 2.0**64)
        if not fits.all():
            raise ValueError(f"EHA_TELEMETRY.sample: expected sample indices 0 <= k < 2**64, got {index_f[~fits][:3].tolist()}")
        per = rows_per_message(ncols)
        count = -(-n // per)
        width = ncols - 1
        pad = count * per - n
        a = np.zeros(count, dtype=self.dtype)
        index = np.zeros(count * per, dtype=np.uint64)
        index[:n] = index_f
        a["sample"][:, :per] = index.reshape(count, per)
        values = np.zeros((count * per, width), dtype=np.float32)
        values[:n] = rows[:, 1:]
        a["values"][:, : per * width] = values.reshape(count, per * width)
        a["seq"] = (seq + np.arange(count)) & 0xFFFF
        a["stream"] = stream_id
        a["rows"] = per
        a["rows"][-1] = per - pad
        a["cols"] = width
        payloads = a.tobytes()
        size = self.dtype.itemsize
        crc = self._m.x25crc
        out = []
        mseq = mav.seq
        lo, hi = self.msgid & 0xFFFF, self.msgid >> 16
        for i in range(count):
            p = payloads[i * size:(i + 1) * size].rstrip(b"\0") or b"\0"  # MAVLink 2 drops trailing zeros, keeps one byte
            head = HEADER_V2.pack(MAGIC_V2, len(p), 0, 0, mseq, mav.srcSystem, mav.srcComponent, lo, hi)
            c = crc(head[1:] + p + self.crc_extra).crc
            out.append(head + p + struct.pack("<H", c))
            mseq = (mseq + 1) % 256
        mav.seq = mseq
        mav.total_packets_sent += count
        mav.total_bytes_sent += sum(len(b) for b in out)
        return out, (seq + count) & 0xFFFF
