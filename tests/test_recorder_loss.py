"""Frames the CAN recorder had no room for are counted, not silently missing: the kernel's drop
count of the recorder's own socket, read at its stop. On the isolated bus (udp_multicast in a
private network namespace), a recorder that reads nothing while a burst fills its small buffer."""

from __future__ import annotations

import socket

import can
import pytest

from bench.rundata.recording import CanRecorder, socket_drops
from protocols.codec import Codec
from protocols.runtime import transport
from protocols.runtime.mavlink import free_udp_port
from protocols.runtime.transport import TransportSpec
from tests.conftest import needs_isolated


@needs_isolated
@pytest.mark.isolated
def test_frames_the_recorders_socket_dropped_are_counted_and_the_rest_logged(tmp_path):
    spec = TransportSpec("isolated", port=free_udp_port())
    rx, tx = transport.open_bus(spec, allow_lan=False), transport.open_bus(spec, allow_lan=False)
    rec = CanRecorder(rx, tmp_path)
    assert socket_drops(rx) == 0
    with socket.socket(fileno=rx.fileno()) as s:  # the recorder fallen behind: a buffer of a few frames
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.detach()
    codec = Codec()
    sent = 500
    for i in range(sent):
        tx.send(codec.encode("EHA_LVDT", {"Sample": i, "Position": 0.0}))
    tx.shutdown()
    rec.start()
    rec.stop()  # the last drain takes what the socket held
    assert rec.kernel_drops is not None and rec.kernel_drops > 0
    assert rec.frames + rec.kernel_drops == sent, (rec.frames, rec.kernel_drops)
    assert len(list(can.BLFReader(str(tmp_path / "can.blf")))) == rec.frames


def test_a_bus_without_a_udp_socket_has_no_drop_count():
    bus = can.Bus(interface="virtual", channel="recorder-loss")
    try:
        assert socket_drops(bus) is None
    finally:
        bus.shutdown()


@pytest.mark.parametrize("lost", [0, 1654])
def test_a_device_check_failing_on_a_bus_log_the_recorder_lost_frames_of_is_not_the_devices(tmp_path, monkeypatch,
                                                                                             lost):
    """The bus log's checks found commands echoing samples missing from the log: the device's
    fault when the log is whole, INVALID (the loss named) when the recorder lost frames."""
    from bench.core.events import RunEvent
    from bench.core.outcomes import RunOutcome
    from bench.session import verdict
    from tests.test_telemetry_loss import _lockstep_run, _plan

    store = _lockstep_run(tmp_path / "run", {})
    monkeypatch.setattr(verdict, "device_metrics", lambda *a: {"controller_wrong_echo": 2})
    events = [RunEvent(0.0, "bench", verdict.CAN_LOG_LOST, "lost", fields={"frames": lost})] if lost else []
    ev = verdict.Evidence(_plan(), tmp_path / "run", store, {}, {}, {}, 0, 0.0)
    outcome, judgements, _, _, error = verdict.judge(ev, None, events)
    (echo,) = [j for j in judgements if j["metric"] == "controller_wrong_echo"]
    assert echo["outcome"] == "FAIL"  # shown as it came out either way
    if lost:
        assert outcome is RunOutcome.INVALID
        assert "the CAN recorder lost 1654 frames" in error and "controller_wrong_echo" in error, error
    else:
        assert outcome is RunOutcome.FAIL and "echoing" in error, error
