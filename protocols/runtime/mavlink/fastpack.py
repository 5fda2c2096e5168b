"""EHA_TELEMETRY messages for a whole ring's worth of rows at once, packed as pymavlink would pack
them and read back the same way, numpy doing the per-row work at both ends.

pymavlink packs one message at a time through Python: 11 us of CPU per telemetry row here,
on the node's link thread, while the real-time loop waits for the same GIL. This
packer fills one numpy array shaped like the message's payload for all the rows, then adds
each message's header and CRC: 4.2-4.9 us a row (`python -m bench.tools.measure.wire`).
The ground station's reader (`TelemetryReader`) is the mirror image: it splits each datagram
into its MAVLink 2 frames, checks each EHA_TELEMETRY frame's CRC as pymavlink's decode does,
and decodes the payloads of a whole drain with one `np.frombuffer`; every other frame goes,
whole, to pymavlink.

Nothing here defines the message: the payload's layout, the message id and CRC_EXTRA come from
pymavlink's class generated from `protocols/dialect/eha.xml`, and the CRC from the dialect's own
x25crc. tests/test_fastpack.py checks every byte against pymavlink's `pack` and reads the
output back with pymavlink's parser; tests/test_telemetry_fastpath.py feeds pymavlink's parser
and the reader the same datagrams. MAVLink 2 only, unsigned, no send callback; anything else is
`supported()` False and goes through pymavlink.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocols.runtime.mavlink.link import dialect
from protocols.runtime.mavlink.stream import ROWS_PER_MESSAGE, STREAM_NAMES, VALUES_PER_MESSAGE, rows_per_message

MAGIC_V2 = 253
MAGIC_V1 = 254
IFLAG_SIGNED = 0x01  # MAVLINK_IFLAG_SIGNED: a 13-byte signature follows the CRC
SIGNATURE_LEN = 13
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


@dataclass
class Block:
    """The rows of one stream of one system that a drain read, in arrival order."""

    sysid: int
    stream: str
    seq: np.ndarray  # the batch number (EHA_TELEMETRY.seq) each row came in, uint16
    rows: np.ndarray  # [sample, values...] as float64, as protocols.runtime.mavlink.stream.decode gives them


def _crc_function(m: Any) -> Callable[[bytes], int]:
    fast = getattr(m, "mcrf4xx", None)  # fastcrc's, when the dialect found it
    if fast is not None:
        return lambda b: int(fast(b, 0xFFFF))
    return lambda b: int(m.x25crc(b).crc)


class TelemetryReader:
    """Splits datagrams into MAVLink frames: EHA_TELEMETRY payloads are kept for one numpy decode
    per drain (`take`), every other frame is handed on whole, in its place, for pymavlink to parse.

    A datagram is whole on UDP: a frame cut short at its end is counted (`truncated`) and dropped,
    never joined to the next datagram. A telemetry frame whose CRC does not match is counted
    (`bad_crc`) and dropped, as pymavlink's parser drops it (BAD_DATA). A signed frame is checked
    here only while `mav` has no signing key (pymavlink then ignores the signature too); with one
    it goes to pymavlink, which checks it. `last_seq` is mavutil's per-(system, component) MAVLink
    sequence map, kept current so its loss count (`lost`) still holds with the frames read here."""

    def __init__(self, mav: Any, last_seq: dict[tuple[int, int], int] | None = None) -> None:
        packer = TelemetryPacker()
        self.mav = mav
        self.dtype = packer.dtype
        self.size = packer.dtype.itemsize
        self._msgid = bytes([packer.msgid & 0xFF, (packer.msgid >> 8) & 0xFF, packer.msgid >> 16])
        self._extra = packer.crc_extra
        self._crc = _crc_function(packer._m)
        self.last_seq = {} if last_seq is None else last_seq
        self._payloads: list[bytes] = []
        self._sysids: list[int] = []
        self.last: dict[int, bytes] = {}  # each system's last telemetry frame since `take`
        self.frames = 0  # telemetry frames kept
        self.bad_crc = 0
        self.truncated = 0
        self.bad_bytes = 0  # bytes between frames that start none (skipped to the next magic byte)
        self.malformed = 0  # frames whose stream, rows or cols cannot be decoded (stream.decode's None)
        self.lost = 0  # MAVLink sequence numbers skipped by telemetry frames (mavutil's mav_loss)
        self.counted = 0  # telemetry frames in that sequence count (mavutil's mav_count)
        self.keep_telemetry = True  # `split` lists the telemetry frames among those to keep (a full tlog)

    def split(self, data: bytes, other: Callable[[bytes], bool]) -> list[bytes]:
        """The frames worth keeping in the tlog, in order (the telemetry among them while
        `keep_telemetry`). Each frame that is not EHA_TELEMETRY
        (or is signed while `mav` has a key) goes to `other` as it comes, which says whether to keep it."""
        kept: list[bytes] = []
        n = len(data)
        i = 0
        verify = self.mav.signing.secret_key is not None
        msgid, crc, extra = self._msgid, self._crc, self._extra
        tele = 0
        while i < n:
            magic = data[i]
            if magic == MAGIC_V2 and i + 3 <= n:
                length, flags = data[i + 1], data[i + 2]
                end = i + 12 + length + (SIGNATURE_LEN if flags & IFLAG_SIGNED else 0)
            elif magic == MAGIC_V1 and i + 2 <= n:
                length, flags = data[i + 1], 0
                end = i + 8 + length
            elif magic in (MAGIC_V1, MAGIC_V2):
                end = n + 1  # not even the length byte
            else:
                nxt = [j for j in (data.find(b"\xfd", i + 1), data.find(b"\xfe", i + 1)) if j >= 0]
                j = min(nxt) if nxt else n
                self.bad_bytes += j - i
                i = j
                continue
            if end > n:
                self.truncated += 1
                self.mav.total_receive_errors += 1
                break
            frame = data[i:end]
            i = end
            if magic != MAGIC_V2 or frame[7:10] != msgid or flags & ~IFLAG_SIGNED or (verify and flags):
                if other(frame):
                    kept.append(frame)
                continue
            if crc(frame[1:10 + length] + extra) != frame[10 + length] | frame[11 + length] << 8:
                self.bad_crc += 1
                self.mav.total_receive_errors += 1
                continue
            self.keep(frame)
            if self.keep_telemetry:
                kept.append(frame)
            tele += 1
            src = (frame[5], frame[6])
            last = self.last_seq.get(src)
            if last is not None and frame[4] != (last + 1) & 0xFF:
                self.lost += (frame[4] - last - 1) & 0xFF
            self.last_seq[src] = frame[4]
        self.counted += tele
        self.mav.total_packets_received += tele
        return kept

    def keep(self, frame: bytes) -> None:
        """Queue one EHA_TELEMETRY frame (checked already) for the next `take`."""
        self._payloads.append(frame[10:10 + min(frame[1], self.size)].ljust(self.size, b"\0"))  # MAVLink 2 trims zeros
        self._sysids.append(frame[5])
        self.last[frame[5]] = frame
        self.frames += 1

    @property
    def pending(self) -> int:
        return len(self._payloads)

    def take(self) -> list[Block]:
        """The queued frames' rows, one block per (system, stream, width), in order of first arrival
        (`last` is cleared: read it first)."""
        if not self._payloads:
            return []
        a = np.frombuffer(b"".join(self._payloads), dtype=self.dtype)
        sysid = np.asarray(self._sysids, dtype=np.int64)
        self._payloads, self._sysids = [], []
        self.last = {}
        nrows, cols = a["rows"].astype(np.int64), a["cols"].astype(np.int64)
        known = np.isin(a["stream"], np.fromiter(STREAM_NAMES, dtype=np.int64))
        ok = known & (nrows > 0) & (nrows <= ROWS_PER_MESSAGE) & (cols > 0) & (nrows * cols <= VALUES_PER_MESSAGE)
        self.malformed += int((~ok).sum())
        key = (sysid << 16) | (a["stream"].astype(np.int64) << 8) | cols
        keys, first = np.unique(key[ok], return_index=True)
        out = []
        for k in keys[np.argsort(first)]:
            sel = ok & (key == k)
            out.append(self._block(int(k >> 16), STREAM_NAMES[int(k >> 8) & 0xFF], int(k & 0xFF), a[sel]))
        return out

    @staticmethod
    def _block(sysid: int, name: str, cols: int, a: np.ndarray) -> Block:
        n = a["rows"].astype(np.int64)
        per = int(n.max())
        full = np.empty((a.shape[0], per, cols + 1))
        full[:, :, 0] = a["sample"][:, :per]
        full[:, :, 1:] = a["values"][:, : per * cols].reshape(-1, per, cols)
        there = np.arange(per) < n[:, None]
        return Block(sysid, name, np.repeat(a["seq"], n), full[there])
