"""The bench's CAN logs, read by outside tools: python-can's readers and logconvert, cantools decode.

The recorder writes the BLF through python-can's BLFWriter (checkpointed, rotated for long soaks);
the ASC and candump .log are made from it by `hil-bench export` (or live, when asked for).
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from bench.cli import main
from bench.rundata.recording import CHECKPOINT_S, CanRecorder, blf_readable_end, log_parts, read_can_log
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


def _export(run_dir: Path, suffix: str) -> Path:
    """`hil-bench export RUN --format asc|log`, as a user runs it (on a folder a run's record.json marks)."""
    if not (run_dir / "record.json").exists():
        (run_dir / "record.json").write_text("{}")
    assert main(["export", str(run_dir), "--format", suffix]) == 0
    return run_dir / f"can.{suffix}"


def _logconvert(src: Path, out: Path) -> Path:
    conv = subprocess.run([sys.executable, "-m", "can.logconvert", str(src), str(out)],
                          capture_output=True, text=True, timeout=60)
    assert conv.returncode == 0, conv.stderr
    return out


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """One plain and one rotated recording; their ASC and candump logs made by `hil-bench export`,
    the BLF and ASC converted by python-can's logconvert, and every candump log decoded by one
    `cantools decode` (its CLI takes seconds to start on a loaded machine)."""
    plain, rotated, live = (tmp_path_factory.mktemp(n) for n in ("plain", "rotated", "live"))
    sent = _frames(Codec(), 70)
    rec = _record(plain, sent)
    assert list(rec.writers) == ["blf"]  # the one capture written while the run goes
    time.sleep(CHECKPOINT_S + 0.3)  # a checkpoint: the BLF is readable before any stop (crash-safe)
    (live / "can.blf").write_bytes((plain / "can.blf").read_bytes())  # what a killed supervisor leaves
    rec.stop()
    assert not (plain / "can.asc").exists() and not (plain / "can.log").exists()  # made on demand only
    sources = {"live": _export(live, "log"), "log": _export(plain, "log"),
               "blf": _logconvert(plain / "can.blf", plain / "from_blf.log"),
               "asc": _logconvert(_export(plain, "asc"), plain / "from_asc.log")}
    sent_rotated = _frames(Codec(), 400)
    _record(rotated, sent_rotated, rotate_bytes=4096, formats=("blf", "asc", "log")).stop()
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


def test_an_unclosed_blf_exports_to_a_candump_log_cantools_decodes(logs):
    _check_decoded(logs["decoded"]["live"], logs["sent"])


@pytest.mark.parametrize("suffix", ["log", "blf", "asc"])
def test_the_exported_and_converted_logs_decode_with_cantools(logs, suffix):
    _check_decoded(logs["decoded"][suffix], logs["sent"])


@pytest.mark.parametrize("channel", [1, 2])
def test_the_logs_show_the_channel_they_were_given(tmp_path, channel):
    """python-can's ASCWriter and BLFWriter add 1 to a message's (0-based) channel; live or exported
    from the BLF, each log shows the recorder's channel."""
    live, exported = tmp_path / "live", tmp_path / "exported"
    for d, formats in ((live, ("blf", "asc", "log")), (exported, ("blf",))):
        d.mkdir()
        _record(d, _frames(Codec(), 7), channel=channel, formats=formats).stop()
        if d is exported:
            _export(d, "asc"), _export(d, "log")
        asc_channels = {line.split()[1] for line in (d / "can.asc").read_text().splitlines()
                        if re.match(r"^\s*[0-9.]+ \d+\s+[0-9A-F]+\s+Rx", line)}
        assert asc_channels == {str(channel)}, d
        assert {m.channel for m in can.BLFReader(str(d / "can.blf"))} == {channel - 1}  # stored as `channel`
        assert {line.split()[1] for line in (d / "can.log").read_text().splitlines()} == {f"can{channel - 1}"}


def test_the_export_writes_the_blfs_frames_as_python_cans_readers_give_them_back(tmp_path):
    """ASC and candump .log made from the BLF after the run: the same frames, channel and times
    (the ASC's relative to its first frame, to the us; the candump's absolute, to the us)."""
    sent = _frames(Codec(), 50)
    _record(tmp_path, sent).stop()
    blf = list(can.BLFReader(str(tmp_path / "can.blf")))
    asc = list(can.ASCReader(str(_export(tmp_path, "asc"))))
    log = list(can.CanutilsLogReader(str(_export(tmp_path, "log"))))
    assert len(asc) == len(log) == len(blf) == len(sent)
    for a, c, b, m in zip(asc, log, blf, sent):
        assert (b.arbitration_id, bytes(b.data)) == (m.arbitration_id, bytes(m.data))
        assert (a.arbitration_id, bytes(a.data), a.channel) == (b.arbitration_id, bytes(b.data), b.channel)
        assert (c.arbitration_id, bytes(c.data)) == (b.arbitration_id, bytes(b.data))
        assert abs(a.timestamp - (b.timestamp - blf[0].timestamp)) < 2e-6  # ASCReader: times from the first
        assert abs(c.timestamp - b.timestamp) < 2e-6


def test_rotated_logs_are_each_readable_and_together_complete(logs, tmp_path):
    rotated = logs["rotated"]
    for suffix in ("log", "asc", "blf"):
        assert len(log_parts(rotated, "can", suffix)) >= 3, suffix  # rotated several times
    _check_decoded(logs["decoded"]["rotated"], logs["sent_rotated"])
    assert len(read_can_log(rotated)) == len(logs["sent_rotated"])  # what replay and export read: every part, in order
    only_blf = tmp_path / "only_blf"
    only_blf.mkdir()
    for p in log_parts(rotated, "can", "blf"):
        (only_blf / p.name).write_bytes(p.read_bytes())
    exported = list(can.CanutilsLogReader(str(_export(only_blf, "log"))))  # every BLF part into one file
    assert [(m.arbitration_id, bytes(m.data)) for m in exported] == [
        (m.arbitration_id, bytes(m.data)) for m in logs["sent_rotated"]]


KILLED = """
import sys, time, can
from pathlib import Path
from bench.rundata.recording import CanRecorder
tx, rx = can.Bus(interface="virtual", channel="k"), can.Bus(interface="virtual", channel="k")
rec = CanRecorder(rx, Path(sys.argv[1]))
rec.start()
k = 0
while True:  # a frame every ~100 us until killed: several containers a second, one checkpoint
    for _ in range(50):
        tx.send(can.Message(arbitration_id=0x110, data=k.to_bytes(8, "little"), is_extended_id=False))
        k += 1
    print(k, flush=True)
    time.sleep(0.005)
"""


def test_a_sigkilled_recorders_blf_reads_up_to_its_last_whole_container(tmp_path):
    """SIGKILL mid-run: no stop, no header rewritten at the close, a container maybe half written.
    What is read is the frames in order from the first, past the last checkpoint, and the same that
    python-can's BLFReader gives on the file cut after its last whole container; cut anywhere in the
    last container (a torn write), it reads what comes before it."""
    proc = subprocess.Popen([sys.executable, "-c", KILLED, str(tmp_path)], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parent.parent)
    try:
        sent = 0
        while sent < 15_000:  # past a checkpoint and several full containers
            sent = int(proc.stdout.readline())
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    blf = tmp_path / "can.blf"
    end = blf_readable_end(blf)
    assert end is not None and end > 144
    got = read_can_log(tmp_path)
    assert len(got) > 10_000
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(len(got)))  # in order, none missing
    cut = tmp_path / "cut" / "can.blf"
    cut.parent.mkdir()
    cut.write_bytes(blf.read_bytes()[:end])
    theirs = list(can.BLFReader(str(cut)))
    assert [(m.timestamp, bytes(m.data)) for m in theirs] == [(m.timestamp, bytes(m.data)) for m in got]
    assert abs(got[0].timestamp - time.time()) < 60  # the header the first frame's checkpoint wrote: real times
    last = _last_container(cut)
    for at in (last + 5, last + 40, end - 1):  # within the last container's header, its data, its last byte
        cut.write_bytes(blf.read_bytes()[:at])
        fewer = read_can_log(cut.parent)
        assert 0 < len(fewer) < len(got) and [bytes(m.data) for m in fewer] == [bytes(m.data) for m in got[:len(fewer)]]


def _last_container(path: Path) -> int:
    """Where the last object of a whole BLF starts (python-can's layout: a 144-byte header, then objects)."""
    data, pos, last = path.read_bytes(), 144, 144
    while pos < len(data):
        size = int.from_bytes(data[pos + 8:pos + 12], "little")
        last, pos = pos, pos + size + size % 4
    return last


def _queued(run_dir: Path, n: int) -> tuple[can.BusABC, CanRecorder]:
    """A recorder whose bus already holds n frames (python-can's virtual bus queues without bound)."""
    channel = f"queued-{run_dir.name}"
    tx, rx = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    rec = CanRecorder(rx, run_dir)  # type: ignore[arg-type]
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
    assert sum(1 for _ in can.BLFReader(str(tmp_path / "can.blf"))) == 9_000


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
    assert sum(1 for _ in can.BLFReader(str(tmp_path / "can.blf"))) == rec.frames  # what was taken, closed whole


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
