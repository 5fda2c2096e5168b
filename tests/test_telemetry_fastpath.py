"""The ground station's telemetry fast path against pymavlink's own parser.

Every datagram here is made by pymavlink's encoder (the dialect generated from
protocols/dialect/eha.xml): the same bytes go to pymavlink's `parse_buffer` (and
protocols.runtime.mavlink.stream.decode, what the ground station ran per message before) and to
the fast path, and the rows, batch numbers and other messages must be the same, a frame with a
corrupted CRC and a truncated one included. Over UDP the tlog the ground station writes is read
back by mavutil.
"""

from __future__ import annotations

import os
import socket
import time

import numpy as np
import pytest

from bench.rundata import stream as telemetry_stream
from bench.rundata.stream import TelemetryStore
from protocols.runtime.mavlink import GroundStation, free_udp_port, mavutil
from protocols.runtime.mavlink import stream as mstream
from protocols.runtime.mavlink.fastpack import TelemetryReader
from protocols.runtime.mavlink.link import dialect

os.environ.setdefault("MAVLINK20", "1")
KEY = bytes(range(32))


def _sender(sysid: int, key: bytes | None = None):
    m = dialect()
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    return mav


def _telemetry(mav, stream_id: int, seq: int, k0: int, n: int, cols: int, rng) -> bytes:
    sample = [k0 + i for i in range(n)] + [0] * (4 - n)
    values = np.zeros(52, dtype=np.float32)
    values[: n * cols] = rng.normal(scale=1e3, size=n * cols).astype(np.float32)
    msg = mav.eha_telemetry_encode(sample, seq, stream_id, n, cols, values.tolist())
    return bytes(msg.pack(mav))


def _datagrams(seed: int = 1) -> list[bytes]:
    """Two nodes' telemetry (plant 12 values a row, controller 13), partial batches, a malformed
    batch, HEARTBEAT, STATUSTEXT and EHA_EVENT among them, five or so messages a datagram; then
    a corrupted CRC inside a datagram, junk between frames, and a truncated frame ending the last."""
    m = dialect()
    rng = np.random.default_rng(seed)
    plant, ctrl = _sender(2), _sender(1)
    seq = {0: 0, 1: 0}
    frames: list[bytes] = []
    k = 2**40
    for i in range(60):
        n = 4 if i % 7 else 1 + i % 3
        frames.append(_telemetry(plant, 0, seq[0], k, n, 12, rng))
        frames.append(_telemetry(ctrl, 1, seq[1], k, n, 13, rng))
        seq[0] = (seq[0] + 1 + (i == 30)) & 0xFFFF  # batch 31 of the plant never sent: a gap
        seq[1] = (seq[1] + 1) & 0xFFFF
        k += n
        if i % 10 == 0:
            frames.append(bytes(ctrl.heartbeat_encode(m.MAV_TYPE_GENERIC, m.MAV_AUTOPILOT_INVALID, 0, 0, 3).pack(ctrl)))
            frames.append(bytes(plant.statustext_encode(6, f"note {i}".encode()).pack(plant)))
            frames.append(bytes(plant.eha_event_encode(k, 1, [0.0] * 4, b"x").pack(plant)))
    frames.append(bytes(plant.eha_telemetry_encode([k] + [0] * 3, 999, 7, 1, 12, [0.0] * 52).pack(plant)))  # no such stream
    dgrams = [b"".join(frames[i:i + 5]) for i in range(0, len(frames), 5)]
    bad = bytearray(_telemetry(plant, 0, seq[0], k, 4, 12, rng))
    bad[-1] ^= 0xFF  # the CRC's high byte
    good_after = _telemetry(plant, 0, seq[0] + 1, k + 4, 4, 12, rng)
    dgrams.append(_telemetry(ctrl, 1, seq[1], k, 4, 13, rng) + bytes(bad) + b"\x00junk" + good_after)
    cut = _telemetry(ctrl, 1, seq[1] + 1, k + 4, 4, 13, rng)
    dgrams.append(_telemetry(ctrl, 1, seq[1] + 2, k + 8, 4, 13, rng) + cut[:-40])
    return dgrams


def _by_pymavlink(dgrams: list[bytes]) -> tuple[dict[tuple[int, str], tuple[np.ndarray, np.ndarray]], list, int]:
    """({(sysid, stream): (rows, seq of each row)}, the other messages, BAD_DATA count) by pymavlink."""
    mav = dialect().MAVLink(None)
    mav.robust_parsing = True
    rows: dict[tuple[int, str], list[np.ndarray]] = {}
    seqs: dict[tuple[int, str], list[np.ndarray]] = {}
    others, bad = [], 0
    for d in dgrams:
        for msg in mav.parse_buffer(d) or []:
            if msg.get_type() == "BAD_DATA":
                bad += 1
            elif msg.get_type() != "EHA_TELEMETRY":
                others.append(msg.to_dict())
            elif (decoded := mstream.decode(msg)) is not None:
                key = (msg.get_srcSystem(), decoded[0])
                rows.setdefault(key, []).append(decoded[1])
                seqs.setdefault(key, []).append(np.full(decoded[1].shape[0], msg.seq))
    return {k: (np.concatenate(rows[k]), np.concatenate(seqs[k])) for k in rows}, others, bad


def _by_fast_path(dgrams: list[bytes], reader_mav=None):
    mav = reader_mav or dialect().MAVLink(None)
    reader = TelemetryReader(mav)
    parser = dialect().MAVLink(None)
    parser.robust_parsing = True
    others: list = []

    def other(frame: bytes) -> bool:
        for msg in parser.parse_buffer(frame) or []:
            if msg.get_type() == "EHA_TELEMETRY":
                reader.keep(frame)
            elif msg.get_type() != "BAD_DATA":
                others.append(msg.to_dict())
        return True

    kept = [reader.split(d, other) for d in dgrams]
    blocks = reader.take()
    return {(b.sysid, b.stream): (b.rows, b.seq) for b in blocks}, others, reader, kept


def _same(got: dict, want: dict) -> None:
    assert set(got) == set(want)
    for key, (rows, seq) in want.items():
        assert got[key][0].dtype == rows.dtype and np.array_equal(got[key][0], rows), key
        assert got[key][1].tolist() == seq.tolist(), key


def test_the_fast_path_gives_pymavlinks_rows_and_messages_with_a_bad_crc_and_a_truncated_frame():
    dgrams = _datagrams()
    want, want_others, bad = _by_pymavlink(dgrams)
    got, others, reader, kept = _by_fast_path(dgrams)
    _same(got, want)
    assert others == want_others and len(others) == 18  # 6 x HEARTBEAT, STATUSTEXT, EHA_EVENT
    assert (reader.bad_crc, reader.truncated, reader.malformed) == (1, 1, 1) and bad >= 1
    assert reader.bad_bytes == len(b"\x00junk")
    assert want[(2, "plant")][0].shape[0] > 200 and int(want[(2, "plant")][0][0, 0]) == 2**40  # exact beyond 2**24
    # the tlog keeps the frames pymavlink parsed, byte for byte: not the corrupted one, nor the cut one
    assert [f for k in kept for f in k] == [bytes(m.get_msgbuf()) for m in _parsed(dgrams) if m.get_type() != "BAD_DATA"]


def _parsed(dgrams: list[bytes]) -> list:
    mav = dialect().MAVLink(None)
    mav.robust_parsing = True
    return [m for d in dgrams for m in mav.parse_buffer(d) or []]


def test_a_datagram_cut_short_loses_its_last_frame_only_never_the_next_datagrams():
    """pymavlink joins a datagram's cut tail to the next datagram (a byte stream); on UDP each is
    whole: the fast path loses the cut frame alone, as pymavlink fed one datagram at a time does."""
    dgrams = _datagrams(2)
    mid = len(dgrams) // 2
    dgrams[mid] = dgrams[mid][:-30]
    want: dict = {}
    for d in dgrams:
        for key, (rows, seq) in _by_pymavlink([d])[0].items():
            r, s = want.get(key, (np.zeros((0, rows.shape[1])), np.zeros(0, dtype=np.int64)))
            want[key] = (np.concatenate((r, rows)), np.concatenate((s, seq)))
    got, _, reader, _ = _by_fast_path(dgrams)
    _same(got, want)
    assert reader.truncated == 2
    streamed, _, _ = _by_pymavlink(dgrams)
    assert sum(r.shape[0] for r, _ in streamed.values()) < sum(r.shape[0] for r, _ in got.values())


@pytest.mark.parametrize("receiver_key", [None, KEY, b"\x01" * 32], ids=["no key", "its key", "another key"])
def test_signed_telemetry_is_checked_by_pymavlink_when_the_ground_station_holds_a_key(receiver_key):
    rng = np.random.default_rng(3)
    mav = _sender(2, key=KEY)
    dgrams = [b"".join(_telemetry(mav, 0, s, 4 * s, 4, 12, rng) for s in range(i, i + 5)) for i in range(0, 20, 5)]
    ref = dialect().MAVLink(None)
    ref.robust_parsing = True
    if receiver_key is not None:
        ref.signing.secret_key = receiver_key
    want = [m for d in dgrams for m in ref.parse_buffer(d) or [] if m.get_type() == "EHA_TELEMETRY"]
    reader_mav = dialect().MAVLink(None)
    reader_mav.robust_parsing = True
    if receiver_key is not None:
        reader_mav.signing.secret_key = receiver_key
    got = {}
    reader = TelemetryReader(reader_mav)
    parser = reader_mav  # pymavlink with the key checks what the reader hands on

    def other(frame: bytes) -> bool:
        for msg in parser.parse_buffer(frame) or []:
            if msg.get_type() == "EHA_TELEMETRY":
                reader.keep(frame)
        return True

    for d in dgrams:
        reader.split(d, other)
    got = reader.take()
    assert len(want) == (0 if receiver_key == b"\x01" * 32 else 20)
    assert sum(b.rows.shape[0] for b in got) == 4 * len(want)
    if want:
        assert np.array_equal(got[0].rows, np.concatenate([mstream.decode(m)[1] for m in want]))


def test_the_ground_station_over_udp_stores_every_row_keeps_the_control_plane_tlog_and_answers_the_sender(tmp_path):
    dgrams = _datagrams(4)
    want, _, _ = _by_pymavlink(dgrams)
    port = free_udp_port()
    store = TelemetryStore(0, tmp_path / telemetry_stream.FILE_NAME)
    gcs = GroundStation(port, {1, 2}, telemetry_sink=store.sink, tlog=tmp_path / "mavlink.tlog")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.settimeout(3.0)
    try:
        for d in dgrams:
            tx.sendto(d, ("127.0.0.1", port))
        assert gcs.wait_for(lambda: store.batches["controller"] >= 60, 10.0)
        reply = tx.recv(65536)  # the heartbeat the ground station greets a new component with
        assert gcs.wait_for(lambda: {1, 2} <= set(gcs.components), 5.0)
    finally:
        gcs.close()
        store.close()
        tx.close()
    assert [m.get_type() for m in dialect().MAVLink(None).parse_buffer(reply)] == ["HEARTBEAT"]
    assert gcs.kernel_drops == 0 and gcs.reader.bad_crc == 1 and gcs.reader.truncated == 1
    assert gcs.components[1].last_heartbeat > 0  # the controller's HEARTBEAT went through pymavlink
    assert len(gcs.node_events) + gcs.bad_events == 6 and gcs.speaks_events == {2}
    tables, _ = telemetry_stream.read(store.stream)
    for (_, name), (rows, _) in want.items():
        assert np.array_equal(tables[name], rows), name
    assert store.batch_gaps == {"plant": 2, "controller": 1}  # the skipped and the corrupted batch; the cut one
    log = mavutil().mavlink_connection(str(tmp_path / "mavlink.tlog"))
    log.mav = dialect().MAVLink(log)  # mavutil reads the file; the bench's dialect names its messages
    types, stamps = [], []
    while (msg := log.recv_match()) is not None:
        types.append(msg.get_type())
        stamps.append(msg._timestamp)
    theirs = [m.get_type() for m in _parsed(dgrams)]  # the corrupted frame BAD_DATA, the cut one nothing
    # the control plane only: the telemetry is the stream's (`hil-bench export --format tlog` packs it back in)
    assert "EHA_TELEMETRY" not in types and theirs.count("EHA_TELEMETRY") > 60 and "BAD_DATA" not in types
    assert types.count("EHA_EVENT") == theirs.count("EHA_EVENT") and types.count("STATUSTEXT") == theirs.count("STATUSTEXT")
    assert types.count("HEARTBEAT") >= 6 + 1  # theirs and ours
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60
    assert gcs.tlog is not None and gcs.tlog.writes < len(dgrams)  # written per drain, not per message
