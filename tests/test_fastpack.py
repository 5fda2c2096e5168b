"""The batch packer against pymavlink: the same bytes as its `pack`, message for message, and its parser reads them."""

from __future__ import annotations

import os

import numpy as np
import pytest

from protocols.runtime.mavlink import stream
from protocols.runtime.mavlink.fastpack import TelemetryPacker
from protocols.runtime.mavlink.link import dialect

os.environ.setdefault("MAVLINK20", "1")


def _rows(n: int, ncols: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = rng.normal(scale=1e3, size=(n, ncols))
    rows[:, 0] = 2**40 + np.arange(n)  # an index beyond float32, exact in float64
    if ncols > 3:
        rows[0, 1:4] = (0.0, np.inf, 1e39)  # zeros in the payload, and values float32 cannot hold
    return rows


def _pymavlink(rows: np.ndarray, sid: int, seq: int, mav_seq: int) -> tuple[list[bytes], object]:
    """What ComponentLink sent before the packer: stream.batches, then pymavlink's encode and pack."""
    m = dialect()
    mav = m.MAVLink(None, srcSystem=2, srcComponent=1)
    mav.seq = mav_seq
    ring = stream.TelemetryRing(rows.shape[1])
    for r in rows:
        ring.row()[:] = r
        ring.commit()
    out = []
    for sample, n, values in stream.batches(ring):
        msg = mav.eha_telemetry_encode(sample, seq, sid, n, rows.shape[1] - 1, values)
        out.append(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        seq = (seq + 1) & 0xFFFF
    return out, mav


@pytest.mark.parametrize(("n", "ncols"), [(1, 2), (3, 12), (4, 12), (41, 12), (5, 14), (9, 53), (300, 14)])
def test_every_byte_is_what_pymavlink_packs(n, ncols):
    rows = _rows(n, ncols, n * 100 + ncols)
    expected, ref = _pymavlink(rows, 1, 65533, 250)  # both counters wrap within the larger cases
    m = dialect()
    mav = m.MAVLink(None, srcSystem=2, srcComponent=1)
    mav.seq = 250
    got, next_seq = TelemetryPacker().pack(mav, 1, 65533, rows)
    assert got == expected
    assert mav.seq == ref.seq and next_seq == (65533 + len(expected)) & 0xFFFF
    assert mav.total_packets_sent == len(expected) and mav.total_bytes_sent == sum(map(len, expected))


def test_pymavlinks_parser_reads_every_row_back():
    rows = _rows(10, 14, 7)
    mav = dialect().MAVLink(None, srcSystem=2, srcComponent=1)
    got, _ = TelemetryPacker().pack(mav, 0, 0, rows)
    parser = dialect().MAVLink(None)
    msgs = parser.parse_buffer(b"".join(got))
    assert [m.get_type() for m in msgs] == ["EHA_TELEMETRY"] * 3 and [m.rows for m in msgs] == [4, 4, 2]
    back = np.concatenate([stream.decode(m)[1] for m in msgs])
    assert [int(k) for k in back[:, 0]] == [int(k) for k in rows[:, 0]]
    assert np.array_equal(back[:, 1:], rows[:, 1:].astype(np.float32))


def test_a_signing_link_or_one_with_a_send_callback_goes_through_pymavlink():
    packer = TelemetryPacker()
    mav = dialect().MAVLink(None, srcSystem=2, srcComponent=1)
    assert packer.supported(mav)
    mav.signing.sign_outgoing = True
    assert not packer.supported(mav)
    mav = dialect().MAVLink(None, srcSystem=2, srcComponent=1)
    mav.set_send_callback(lambda msg: None)
    assert not packer.supported(mav)


@pytest.mark.parametrize("bad", [np.nan, -1.0, 2.0**64])
def test_a_sample_index_pymavlink_refuses_is_refused_too(bad):
    rows = _rows(3, 12, 1)
    rows[1, 0] = bad
    mav = dialect().MAVLink(None, srcSystem=2, srcComponent=1)
    with pytest.raises(ValueError, match="EHA_TELEMETRY.sample"):
        TelemetryPacker().pack(mav, 0, 0, rows)
    assert mav.seq == 0  # nothing was counted as sent


def test_take_gives_the_waiting_rows_in_order_across_the_wrap():
    ring = stream.TelemetryRing(3, rows=8)
    for i in range(13):  # rows 0-4 overwritten, 5-12 wait, the last five wrapped to the front
        ring.row()[:] = i
        ring.commit()
    assert [int(v) for v in ring.take(3)[:, 0]] == [5, 6, 7]
    assert [int(v) for v in ring.take()[:, 0]] == list(range(8, 13)) and ring.overflow == 5
    assert ring.take() is None
