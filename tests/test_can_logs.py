"""The bench's CAN logs, read by outside tools: python-can's logconvert and cantools decode.

The recorder writes through python-can's Logger family (ASC, BLF, candump .log, rotated for
long soaks); nothing of the bench reads them back here.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from bench.rundata.recording import CanRecorder, log_parts, read_can_log
from protocols.codec import DBC_PATH, Codec
from tests.conftest import needs_isolated

LINE = re.compile(r"^\((?P<t>[0-9.]+)\) (?P<ch>\S+) (?P<id>[0-9A-F]+)#(?P<data>[0-9A-F]*).*?:: (?P<name>\w+)\((?P<sigs>.*)\)$")


def _frames(codec: Codec, n: int) -> list[can.Message]:
    """n frames cycling over every frame of the DBC."""
    names = list(codec.frames)
    return [codec.encode(names[k % len(names)], {"Sample": k // len(names)} if "Sample" in codec.frames[
        names[k % len(names)]].signals else {}) for k in range(n)]


def _record(run_dir: Path, msgs: list[can.Message], **kwargs: object) -> CanRecorder:
    channel = f"logs-{run_dir.name}"
    tx, rx = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    rec = CanRecorder(rx, run_dir, **kwargs)  # type: ignore[arg-type]
    rec.start()
    for m in msgs:
        tx.send(m)
    deadline = time.monotonic() + 10
    while rec.frames < len(msgs) and time.monotonic() < deadline:
        time.sleep(0.01)
    tx.shutdown()
    return rec


def _check_decoded(rows: list[re.Match[str]], sent: list[can.Message]) -> None:
    codec = Codec()
    assert len(rows) == len(sent)
    for row, msg in zip(rows, sent):
        assert int(row["id"], 16) == msg.arbitration_id and bytes.fromhex(row["data"]) == bytes(msg.data)
        spec = codec.by_id[msg.arbitration_id]
        assert row["name"] == spec.name
        expected = spec.message.decode(bytes(msg.data))
        got = dict(kv.split(": ", 1) for kv in row["sigs"].split(", "))
        assert set(got) == set(expected), spec.name
        for sig, v in expected.items():
            text = got[sig].split(" ")[0].strip("'")
            assert (text == str(v)) if isinstance(v, str) or not re.match(r"^-?[0-9.e+-]+$", text) \
                else float(text) == pytest.approx(float(v), rel=1e-9), (spec.name, sig, got[sig], v)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """One plain and one rotated recording, converted with logconvert, and every candump log
    decoded by one `cantools decode` (its CLI takes seconds to start on a loaded machine)."""
    plain, rotated = tmp_path_factory.mktemp("plain"), tmp_path_factory.mktemp("rotated")
    sent = _frames(Codec(), 70)
    rec = _record(plain, sent)
    time.sleep(0.1)  # a few drains: the .log is flushed after each, before any stop (crash-safe)
    live = plain / "live_copy.log"
    live.write_bytes((plain / "can.log").read_bytes())
    rec.stop()
    sources = {"live": live}
    for suffix in ("blf", "asc"):
        out = plain / f"from_{suffix}.log"
        conv = subprocess.run([sys.executable, "-m", "can.logconvert", str(plain / f"can.{suffix}"), str(out)],
                              capture_output=True, text=True, timeout=60)
        assert conv.returncode == 0, conv.stderr
        sources[suffix] = out
    sent_rotated = _frames(Codec(), 400)
    _record(rotated, sent_rotated, rotate_bytes=4096).stop()
    parts = log_parts(rotated, "can", "log")
    text = "".join(p.read_text() for p in [*sources.values(), *parts])
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
                         input=text, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    rows = [LINE.match(line) for line in out.stdout.splitlines()]
    assert all(rows), out.stdout[:500]
    decoded, at = {}, 0
    for key in sources:
        decoded[key], at = rows[at:at + len(sent)], at + len(sent)
    decoded["rotated"] = rows[at:]
    return {"plain": plain, "rotated": rotated, "sent": sent, "sent_rotated": sent_rotated, "decoded": decoded}


def test_candump_log_is_read_directly_by_cantools_decode_while_recording(logs):
    _check_decoded(logs["decoded"]["live"], logs["sent"])


@pytest.mark.parametrize("suffix", ["blf", "asc"])
def test_blf_and_asc_convert_with_logconvert_and_decode_with_cantools(logs, suffix):
    _check_decoded(logs["decoded"][suffix], logs["sent"])


@pytest.mark.parametrize("channel", [1, 2])
def test_the_logs_show_the_channel_they_were_given(tmp_path, channel):
    """python-can's ASCWriter and BLFWriter add 1 to a message's (0-based) channel."""
    _record(tmp_path, _frames(Codec(), 7), channel=channel).stop()
    asc_channels = {line.split()[1] for line in (tmp_path / "can.asc").read_text().splitlines()
                    if re.match(r"^\s*[0-9.]+ \d+\s+[0-9A-F]+\s+Rx", line)}
    assert asc_channels == {str(channel)}
    assert {m.channel for m in can.BLFReader(str(tmp_path / "can.blf"))} == {channel - 1}  # stored as `channel`
    assert {line.split()[1] for line in (tmp_path / "can.log").read_text().splitlines()} == {f"can{channel - 1}"}


def test_the_asc_is_written_from_the_blf_at_the_stop_frame_for_frame(tmp_path):
    """No ASC writer per frame while the run goes: at the stop, python-can's BLF reader gives the
    frames to its ASC writer; both logs then hold the same frames, at the same times."""
    sent = _frames(Codec(), 50)
    rec = _record(tmp_path, sent)
    assert not (tmp_path / "can.asc").exists() and "asc" not in rec.writers
    rec.stop()
    blf, asc = list(can.BLFReader(str(tmp_path / "can.blf"))), list(can.ASCReader(str(tmp_path / "can.asc")))
    assert len(asc) == len(blf) == len(sent) and rec.write_errors == 0
    assert rec.asc_after_s is not None and min(rec.asc_after_s) >= 0  # what the session reports apart
    for a, b in zip(asc, blf):
        assert (a.arbitration_id, bytes(a.data), a.channel) == (b.arbitration_id, bytes(b.data), b.channel)
        assert abs(a.timestamp - (b.timestamp - blf[0].timestamp)) < 2e-6  # ASCReader: times from the first, to the us
    without_blf = tmp_path / "without_blf"
    without_blf.mkdir()
    live = _record(without_blf, sent, write_blf=False)
    assert "asc" in live.writers  # without a BLF to make it from, the ASC is written as frames come
    live.stop()
    assert len(list(can.ASCReader(str(without_blf / "can.asc")))) == len(sent)


def test_rotated_logs_are_each_readable_and_together_complete(logs):
    rotated = logs["rotated"]
    for suffix in ("log", "asc", "blf"):
        assert len(log_parts(rotated, "can", suffix)) >= 3, suffix  # rotated several times
    _check_decoded(logs["decoded"]["rotated"], logs["sent_rotated"])
    assert len(read_can_log(rotated)) == len(logs["sent_rotated"])  # what replay and export read: every part, in order


def _queued(run_dir: Path, n: int) -> tuple[can.BusABC, CanRecorder]:
    """A recorder whose bus already holds n frames (python-can's virtual bus queues without bound)."""
    channel = f"queued-{run_dir.name}"
    tx, rx = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    rec = CanRecorder(rx, run_dir, formats=("log",))  # type: ignore[arg-type]
    msg = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False)
    for _ in range(n):
        tx.send(msg)
    return tx, rec


def test_a_stop_under_a_backlog_records_all_of_it_before_the_writers_close(tmp_path, monkeypatch):
    """The last drain used to get 3 s: a backlog left the thread writing into closed files
    ("I/O operation on closed file", `hil-bench bench` fuzz part, 2026-12-17) and lost the rest."""
    tx, rec = _queued(tmp_path, 9_000)  # more than two passes of PASS_FRAMES
    slow = rec.record
    monkeypatch.setattr(rec, "record", lambda m: (time.sleep(0.0004), slow(m)))  # 9,000 frames: about 4 s
    rec.start()
    rec.stop()
    tx.shutdown()
    assert not rec._thread.is_alive() and not rec.abandoned
    assert rec.frames == 9_000
    assert sum(1 for _ in open(tmp_path / "can.log")) == 9_000


def test_a_last_drain_that_runs_out_of_time_stops_and_says_so(tmp_path, monkeypatch):
    import bench.rundata.recording as recording

    monkeypatch.setattr(recording, "STOP_DRAIN_S", 0.3)
    tx, rec = _queued(tmp_path, 2_000)
    slow = rec.record
    monkeypatch.setattr(rec, "record", lambda m: (time.sleep(0.002), slow(m)))  # 2,000 frames: 4 s
    rec._stop.set()  # the first pass is the last: no frame is drained before the stop
    rec.start()
    t0 = time.monotonic()
    rec.stop()
    tx.shutdown()
    assert rec.abandoned and not rec._thread.is_alive()
    assert time.monotonic() - t0 < 2.0
    assert 0 < rec.frames < 2_000
    assert sum(1 for _ in open(tmp_path / "can.log")) == rec.frames  # what was taken was written, and closed whole


@needs_isolated
def test_an_unreadable_datagram_is_counted_and_the_drain_reads_what_follows(tmp_path):
    import socket

    from protocols.runtime import transport
    from protocols.runtime.mavlink import free_udp_port
    from protocols.runtime.transport import TransportSpec

    spec = TransportSpec("isolated", port=free_udp_port())
    rx, tx = transport.open_bus(spec), transport.open_bus(spec)
    rec = CanRecorder(rx, tmp_path, formats=("log",))
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        msg = can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False)
        tx.send(msg)
        junk.sendto(b"\xc1 not msgpack", (spec.group, spec.port))
        tx.send(msg)
        time.sleep(0.1)
        rec._stop.set()  # one pass, the last: the bad datagram sits between two frames
        rec.start()
        rec.stop()
    finally:
        junk.close()
        tx.shutdown()
    assert rec.frames == 2 and rec.read_errors == 1
