"""The per-channel lock of bench/session/busguard.py, which needs no CAN kernel (the listening half runs
in the SocketCAN lane: tests/test_socketcan_lane.py)."""

from __future__ import annotations

import pytest

from bench.errors import BusInUse
from bench.session import busguard
from protocols.codec import Codec
from protocols.runtime.transport import TransportSpec


def test_a_second_claim_on_one_channel_is_refused_until_the_first_is_released(monkeypatch, tmp_path):
    monkeypatch.setattr(busguard, "LOCK_DIRS", (tmp_path,))
    monkeypatch.setattr(busguard, "vcan_channels", lambda: ["vcan0", "vcan1", "vcan7"])
    spec = TransportSpec("socketcan", channel="vcan7")
    first = busguard.claim([spec], frozenset())
    held = busguard.claim([TransportSpec("socketcan", channel="vcan1")], frozenset())
    with pytest.raises(BusInUse, match=r"socketcan:vcan7 is in use by another session \(pid \d+\).*"
                                       r"free: --transport socketcan:vcan0$"):
        busguard.claim([spec], frozenset())
    first.release()
    busguard.claim([spec], frozenset()).release()
    held.release()


def test_other_transports_need_no_claim():
    got = busguard.claim([TransportSpec("isolated"), TransportSpec("virtual", channel="x")], frozenset({0x110}))
    assert got.channels == []


def test_an_external_devices_ids_are_not_the_sessions_own():
    codec = Codec()
    assert busguard.session_ids("") == codec.ids_sent_by("Plant") | codec.ids_sent_by("Controller")
    assert busguard.session_ids("controller") == codec.ids_sent_by("Plant")
    assert busguard.session_ids("plant") == codec.ids_sent_by("Controller")
