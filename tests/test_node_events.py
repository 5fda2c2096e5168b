"""Node events as a contract: the code table, its mirror in eha.xml, and EHA_EVENT on the wire as
pymavlink alone decodes it (a module mavgen makes from the XML now, a raw socket: no project code
at the receiving end)."""

from __future__ import annotations

import importlib.util
import os
import socket
import sys
import time
import xml.etree.ElementTree as ET

import pytest

from protocols.dialect import XML, generate
from protocols.nodeevents import MAX_TEXT, N_VALUES, NO_SAMPLE, SPECS, EventCode, NodeEvent
from protocols.runtime.mavlink import CONTROLLER_SYSID, ComponentLink, ParamTable, mavutil

os.environ.setdefault("MAVLINK20", "1")


def _xml() -> ET.Element:
    return ET.parse(XML).getroot()  # noqa: S314 (our own committed file)


def test_the_code_table_and_the_xml_enum_agree_entry_by_entry():
    (enum,) = [e for e in _xml().iter("enum") if e.get("name") == "EHA_EVENT_CODE"]
    xml = {e.get("name"): int(e.get("value", "-1")) for e in enum.iter("entry")}
    assert xml == {f"EHA_EVENT_CODE_{c.name}": c.value for c in EventCode}
    assert set(SPECS) == set(EventCode)
    (msg,) = [m for m in _xml().iter("message") if m.get("name") == "EHA_EVENT"]
    types = {f.get("name"): f.get("type") for f in msg.iter("field")}
    assert types == {"sample": "uint64_t", "code": "uint8_t", "values": f"float[{N_VALUES}]", "text": f"char[{MAX_TEXT}]"}
    assert all(len(s.fields) <= N_VALUES and s.level in ("INFO", "WARN", "ERROR") for s in SPECS.values())


def test_an_event_round_trips_its_fields_and_refuses_unknown_ones():
    ev = NodeEvent(EventCode.WATCHDOG_TRIPPED, "watchdog tripped at sample 7", 7, {"silent_s": 0.0625})
    assert NodeEvent.decode(ev.code, ev.wire_sample(), ev.values(), ev.text) == ev
    none = NodeEvent(EventCode.STOPPED, "plant stopped: duration reached")
    back = NodeEvent.decode(none.code, none.wire_sample(), none.values(), none.text)
    assert none.wire_sample() == NO_SAMPLE and back.sample is None and back.fields == {}
    with pytest.raises(ValueError, match="expected fields from"):
        NodeEvent(EventCode.STALL, "x", 1, {"silent_s": 1.0})
    with pytest.raises(ValueError):
        NodeEvent.decode(200, 1, [0.0] * N_VALUES, "from a newer table")


def _mavgen_module(tmp_path):
    """pymavlink's mavgen output for eha.xml, made now and imported from a file of its own."""
    path = tmp_path / "eha_fresh.py"
    path.write_text(generate.generate())
    spec = importlib.util.spec_from_file_location("eha_fresh", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["eha_fresh"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_pymavlink_alone_decodes_the_eha_event_a_component_sends_and_its_statustext(tmp_path):
    mavutil()
    from pymavlink.dialects.v20 import common

    eha = _mavgen_module(tmp_path)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    link = ComponentLink(f"127.0.0.1:{sock.getsockname()[1]}", CONTROLLER_SYSID, ParamTable())
    link.event(NodeEvent(EventCode.DISARMED, "disarmed: soft_limit at sample 4242", 4242, {"reason": 2}))
    link.start()
    full, plain = eha.MAVLink(None), common.MAVLink(None)
    got: list[object] = []
    texts: list[str] = []
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (got and texts):
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            for m in full.parse_buffer(data) or []:
                if m.get_type() == "EHA_EVENT":
                    got.append(m)
            for m in plain.parse_buffer(data) or []:  # common.xml only: EHA_EVENT is unknown, STATUSTEXT is not
                if m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
    finally:
        link.stop()
        sock.close()
    (m,) = got
    assert m.get_srcSystem() == CONTROLLER_SYSID
    assert m.code == eha.EHA_EVENT_CODE_DISARMED and m.sample == 4242
    assert list(m.values) == [2.0] + [0.0] * (N_VALUES - 1)  # the reason, then padding
    assert m.text == "disarmed: soft_limit at sample 4242" and texts == [m.text]


def test_the_recording_places_events_by_their_sample_and_levels_them_by_their_code(tmp_path):
    """Nothing read from the text: a WARN code whose text names no sample, an INFO code whose text
    says "fault", read back from the file by Rerun's own reader."""
    from types import SimpleNamespace

    from rerun.chunk import RrdReader

    from bench.core.events import RunEvent
    from bench.rundata.rrd.writer import RerunWriter

    trip = NodeEvent(EventCode.WATCHDOG_TRIPPED, "the motor is zeroed", 1234, {"silent_s": 0.06})
    done = NodeEvent(EventCode.COMMAND_DONE, "fault cleared at sample 99", None, {"command": 400})
    events = (RunEvent.from_node_event(1.0, "plant", trip), RunEvent.from_node_event(1.0, "controller", done))
    record = SimpleNamespace(events=events, verdict="PASS", error="", judgements=(), metrics={}, plan={},
                             transport="virtual", run_id="r", started_utc="")
    w = RerunWriter(tmp_path / "r.rrd", "r", 1e-3)
    w.log_run(record, [], 2000)
    w.close()
    got = {}
    for chunk in RrdReader(str(tmp_path / "r.rrd")).stream():
        b = chunk.to_record_batch()
        cols = {n.rsplit(":", 1)[-1]: n for n in b.schema.names}
        if "text" in cols and "level" in cols and "sample" in b.schema.names:
            for k, t, lv in zip(b.column("sample").to_pylist(), b.column(cols["text"]).to_pylist(),
                                b.column(cols["level"]).to_pylist()):
                got[t[0] if isinstance(t, list) else t] = (int(k), lv[0] if isinstance(lv, list) else lv)
    assert got["[plant] the motor is zeroed"] == (1234, "WARN")
    assert got["[controller] fault cleared at sample 99"] == (0, "INFO")  # no sample: at its arrival (none here)


def test_a_plain_mavlink_devices_statustext_is_kept_and_a_speakers_is_not_kept_twice():
    """A sender with pymavlink's common.xml module only (a real board's plain MAVLink): its STATUSTEXT
    is an event; once a system sends EHA_EVENT, its STATUSTEXT only repeats it."""
    mavutil()
    from pymavlink.dialects.v20 import common

    from protocols.runtime.mavlink import PLANT_SYSID, GroundStation, free_udp_port

    port = free_udp_port()
    gcs = GroundStation(port, {CONTROLLER_SYSID, PLANT_SYSID})
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    board = common.MAVLink(None, srcSystem=CONTROLLER_SYSID, srcComponent=1)
    try:
        sock.sendto(board.statustext_encode(4, b"LVDT timeout after sample 12").pack(board), ("127.0.0.1", port))
        assert gcs.wait_for(lambda: len(gcs.events) == 1, 5.0), gcs.events
        (_, sysid, text, level) = gcs.events[0]
        assert (sysid, text, level) == (CONTROLLER_SYSID, "LVDT timeout after sample 12", "WARN")
        link = ComponentLink(f"127.0.0.1:{port}", PLANT_SYSID, ParamTable())
        link.event(NodeEvent(EventCode.STALL, "bench fault at sample 9: stall, 20 swallowed", 9, {"swallowed": 20}))
        link.start()
        assert gcs.wait_for(lambda: len(gcs.node_events) == 1, 5.0)
        link.stop()
        time.sleep(0.3)
        (_, sysid, ev) = gcs.node_events[0]
        assert (sysid, ev.code, ev.sample, ev.fields) == (PLANT_SYSID, EventCode.STALL, 9, {"swallowed": 20.0})
        assert [e[1] for e in gcs.events] == [CONTROLLER_SYSID]  # the plant's STATUSTEXT came too, not kept
    finally:
        sock.close()
        gcs.close(drain_s=0.2)
