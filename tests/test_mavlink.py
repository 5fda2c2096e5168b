"""The control plane as MAVLink tools read it: the dialect, telemetry, HEARTBEAT, parameters, .tlog.

Where a third party can be the other end it is: pymavlink's own common.xml module (what a
ground station without the bench's dialect decodes) and mavutil reading the .tlog back.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

from controller_target.config import from_dict
from controller_target.node import ControllerNode
from protocols.errors import MavlinkError
from protocols.nodeevents import EventCode, NodeEvent
from protocols.runtime.mavlink import (
    CONTROLLER_SYSID,
    INT32,
    REAL32,
    ComponentLink,
    GroundStation,
    ParamTable,
    Safety,
    free_udp_port,
    heartbeat_fields,
    mavutil,
)

os.environ.setdefault("MAVLINK20", "1")


def _common() -> object:
    """pymavlink's generated common.xml module: what a ground station with only common.xml speaks."""
    mavutil()
    from pymavlink.dialects.v20 import common

    return common


def _node() -> ControllerNode:
    return ControllerNode(from_dict({"kind": "rbsc", "preset": "tuned"}), {"kind": "seed"})


@contextmanager
def _closing(gcs: Any, link: ComponentLink) -> Iterator[None]:
    """Stop the link and close the ground station however the test ends."""
    try:
        yield
    finally:
        link.stop()
        gcs.close()


def _pair(node: ControllerNode, **gcs_kw: object) -> tuple[GroundStation, ComponentLink]:
    port = free_udp_port()
    gcs = GroundStation(port, {CONTROLLER_SYSID}, **gcs_kw)
    link = ComponentLink(f"127.0.0.1:{port}", CONTROLLER_SYSID, node.params, command_handler=node.command,
                         status=node.heartbeat_status)
    link.start()
    assert not gcs.wait_heartbeats({CONTROLLER_SYSID}, 10.0)
    return gcs, link


def test_the_committed_dialect_module_is_what_mavgen_makes_of_the_xml():
    from protocols.dialect import MODULE, generate

    assert MODULE.read_text() == generate.generate(), "stale: run python -m protocols.dialect.generate"


def test_telemetry_batches_carry_exact_uint64_samples_and_pymavlink_keeps_one_message_per_type():
    got: list[tuple[str, int, np.ndarray]] = []
    port = free_udp_port()
    gcs = GroundStation(port, {CONTROLLER_SYSID}, telemetry_sink=lambda sysid, name, seq, first, rows:
                        got.append((name, seq, rows)))
    link = ComponentLink(f"127.0.0.1:{port}", CONTROLLER_SYSID, ParamTable())
    ring = link.ring("controller", 14)
    k0 = 2**40 + 3  # far beyond float32's 2^24
    for i in range(10):
        r = ring.row()
        r[0] = k0 + i
        r[1:] = np.arange(13) + 0.5 * i
        ring.commit()
    link.start()
    with _closing(gcs, link):
        assert gcs.wait_for(lambda: sum(len(r) for _, _, r in got) >= 10, 5.0)
        rows = np.concatenate([r for _, _, r in got])
        assert [int(k) for k in rows[:, 0]] == [k0 + i for i in range(10)]
        assert np.array_equal(rows[:, 1:], np.stack([np.arange(13) + 0.5 * i for i in range(10)]).astype(np.float32))
        seqs = np.concatenate([np.broadcast_to(seq, r.shape[:1]) for _, seq, r in got])
        assert seqs.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2] and {name for name, _, _ in got} == {"controller"}
        kept = [k for k in gcs.conn.messages if k.startswith("EHA_TELEMETRY")]
        assert kept == ["EHA_TELEMETRY"]  # no instance field: one entry, not one per batch


def test_heartbeat_follows_the_safety_state():
    m = _common()
    armed = m.MAV_MODE_FLAG_SAFETY_ARMED
    assert heartbeat_fields(Safety())[0] & armed == 0 and heartbeat_fields(Safety())[2] == m.MAV_STATE_STANDBY
    assert heartbeat_fields(Safety(armed=True, active=True))[0] & armed
    assert heartbeat_fields(Safety(armed=True, active=True))[2] == m.MAV_STATE_ACTIVE
    assert heartbeat_fields(Safety(fault=True))[2] == m.MAV_STATE_CRITICAL
    assert heartbeat_fields(Safety(emergency=True, fault=True))[2] == m.MAV_STATE_EMERGENCY
    node = _node()
    assert heartbeat_fields(node.heartbeat_status())[2] == m.MAV_STATE_STANDBY
    node.command("arm", [1.0])
    node.command("start", [0.0])
    base, _, state = heartbeat_fields(node.heartbeat_status())
    assert base & armed and state == m.MAV_STATE_ACTIVE
    node.command("estop", [])
    base, _, state = heartbeat_fields(node.heartbeat_status())
    assert not base & armed and state == m.MAV_STATE_EMERGENCY


def test_a_common_xml_ground_station_sees_heartbeat_params_commands_and_statustext():
    """pymavlink's common module at the other end: the bench's extra message must not hide the rest."""
    m = _common()
    mu = mavutil()
    port = free_udp_port()
    gcs = mu.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    gcs.mav = m.MAVLink(gcs, srcSystem=255, srcComponent=190)
    node = _node()
    link = ComponentLink(f"127.0.0.1:{port}", CONTROLLER_SYSID, node.params, command_handler=node.command,
                         status=node.heartbeat_status)
    ring = link.ring("controller", 14)
    ring.row()[0] = 1
    ring.commit()
    link.start()
    seen: dict[str, list[object]] = {}
    with _closing(gcs, link):
        deadline = time.monotonic() + 10
        asked = False
        while time.monotonic() < deadline and not {"HEARTBEAT", "PARAM_VALUE", "COMMAND_ACK", "STATUSTEXT"} <= set(seen):
            msg = gcs.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                seen.setdefault(msg.get_type(), []).append(msg)
            if "HEARTBEAT" in seen and not asked:
                gcs.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                gcs.mav.param_request_read_send(CONTROLLER_SYSID, 1, b"CTRL_KIND", -1)
                gcs.mav.command_long_send(CONTROLLER_SYSID, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                asked = True
        assert {"HEARTBEAT", "PARAM_VALUE", "COMMAND_ACK", "STATUSTEXT"} <= set(seen), sorted(seen)
        kind = seen["PARAM_VALUE"][0]
        assert kind.param_id == "CTRL_KIND" and kind.param_type == m.MAV_PARAM_TYPE_INT32 and kind.param_value == 2.0
        assert seen["COMMAND_ACK"][0].result == m.MAV_RESULT_ACCEPTED
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:  # the next heartbeat says armed
            msg = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED:
                break
        else:
            pytest.fail("no HEARTBEAT with MAV_MODE_FLAG_SAFETY_ARMED after the arm command")


def test_enum_parameters_are_int32_and_refuse_fractions():
    node = _node()
    t = node.params
    enums = ("CTRL_KIND", "REF_KIND", "CTRL_DOB")
    assert {n: t.type_of(n) for n in enums} == dict.fromkeys(enums, INT32)
    assert t.type_of("CTRL_KR") == REAL32
    assert "whole number" in (t.set("CTRL_KIND", 1.5) or "")
    gcs, link = _pair(node)
    with _closing(gcs, link):
        assert gcs.set_param(CONTROLLER_SYSID, "CTRL_KIND", 1) == 1.0
        assert node.config.kind == "absc"
        assert gcs.components[CONTROLLER_SYSID].param_types["CTRL_KIND"] == INT32


def test_fetch_re_requests_the_indices_a_lossy_list_dropped():
    node = _node()
    gcs, link = _pair(node)
    sent = link._param_value
    dropped: list[int] = []

    def lossy(name: str, index: int | None = None) -> None:
        if index is not None and index % 3 == 1:  # only the list answer passes an index: lose every third
            dropped.append(index)
            return
        sent(name, index)

    link._param_value = lossy
    with _closing(gcs, link):
        listed = gcs.fetch_params(CONTROLLER_SYSID)
        assert dropped and set(listed) == set(node.params.names())
        assert listed["CTRL_KIND"] == 2.0


def test_fetch_raises_when_the_table_never_completes():
    node = _node()
    gcs, link = _pair(node)
    link._param_value = lambda name, index=None: None  # answers nothing
    with _closing(gcs, link):
        with pytest.raises(MavlinkError, match="params of system"):
            gcs.fetch_params(CONTROLLER_SYSID, timeout=0.8)


def test_the_control_plane_is_kept_as_a_tlog_that_mavutil_reads_back(tmp_path):
    path = tmp_path / "mavlink.tlog"
    node = _node()
    gcs, link = _pair(node, tlog=path)
    with _closing(gcs, link):
        gcs.set_param(CONTROLLER_SYSID, "CTRL_KR", 31.0)
        assert gcs.command(CONTROLLER_SYSID, "arm", 1.0)
    log = mavutil().mavlink_connection(str(path))
    types, stamps = [], []
    while (msg := log.recv_match()) is not None:
        types.append(msg.get_type())
        stamps.append(msg._timestamp)
    assert {"HEARTBEAT", "PARAM_SET", "PARAM_VALUE", "COMMAND_LONG", "COMMAND_ACK"} <= set(types)
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60


def _datagrams(sock: object) -> list[bytes]:
    """Every datagram that came, until the socket's timeout passes without one."""
    out = []
    while True:
        try:
            out.append(sock.recv(65536))  # type: ignore[attr-defined]
        except TimeoutError:
            return out


def test_telemetry_goes_several_messages_to_a_datagram_and_pymavlink_parses_every_one():
    """250 EHA_TELEMETRY messages a second per node went out as 250 datagrams; packed
    back to back, pymavlink's own parser (the generated dialect's parse_buffer) reads them all,
    in order, with consecutive MAVLink sequence numbers."""
    import socket

    from protocols.runtime.mavlink.component import DATAGRAM_BYTES
    from protocols.runtime.mavlink.link import dialect

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    link = ComponentLink(f"127.0.0.1:{sock.getsockname()[1]}", CONTROLLER_SYSID, ParamTable())
    ring = link.ring("controller", 14)
    for i in range(100):  # 25 full messages
        r = ring.row()
        r[0] = i
        r[1:] = i
        ring.commit()
    try:
        link.flush()
        datagrams = _datagrams(sock)
    finally:
        link.conn.close()
        sock.close()
    parser = dialect().MAVLink(None)
    msgs = [m for d in datagrams for m in (parser.parse_buffer(d) or [])]
    tele = [m for m in msgs if m.get_type() == "EHA_TELEMETRY"]
    assert len(tele) == 25 and [m.seq for m in tele] == list(range(25))  # the stream's own sequence
    assert [m.get_seq() for m in msgs] == list(range(msgs[0].get_seq(), msgs[0].get_seq() + len(msgs)))
    assert [int(m.sample[0]) for m in tele] == list(range(0, 100, 4))
    assert all(len(d) <= DATAGRAM_BYTES for d in datagrams)
    assert len(datagrams) <= len(msgs) // 4  # several messages each, not one


def test_the_loop_sends_its_own_telemetry_and_the_link_thread_only_what_piles_up_or_waits():
    """While the link thread packed rows it took the GIL from the loop at each of the
    loop's sends, and a lockstep trace showed bursts of 10-30 slow steps (controller send p90
    300-400 us, 54-77 us once the loop sent the rows itself)."""
    import socket

    from protocols.runtime.mavlink.component import LINK_FLUSH_ROWS, LINK_FLUSH_S
    from protocols.runtime.mavlink.link import dialect
    from protocols.runtime.runner import LOOP_FLUSH_ROWS

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.3)
    link = ComponentLink(f"127.0.0.1:{sock.getsockname()[1]}", CONTROLLER_SYSID, ParamTable())
    ring = link.ring("controller", 14)

    def rows(n: int) -> None:
        for _ in range(n):
            ring.row()[:] = ring.written
            ring.commit()

    try:
        now = link._last_telemetry
        rows(LOOP_FLUSH_ROWS)
        assert not link._flush_due(now)  # the loop's to send
        assert link._flush_due(now + 2 * LINK_FLUSH_S)  # unless it sits too long
        assert link.send_telemetry()  # the loop's call: no thread involved
        assert ring.read == ring.written and not link._flush_due(now + 10)
        rows(LINK_FLUSH_ROWS)
        assert link._flush_due(now)  # piled up: the link thread takes them
        link.flush()
        link.event(NodeEvent(EventCode.STOPPED, "stopped"))
        assert link._flush_due(now)  # events wait for nobody
        link.flush()
        with link._lock:  # the link thread holds the link: the loop does not wait for it
            assert link.send_telemetry() is False
        got = _datagrams(sock)
    finally:
        link.conn.close()
        sock.close()
    msgs = [m for d in got for m in (dialect().MAVLink(None).parse_buffer(d) or [])]
    tele = [m for m in msgs if m.get_type() == "EHA_TELEMETRY"]
    assert sum(m.rows for m in tele) == LOOP_FLUSH_ROWS + LINK_FLUSH_ROWS
    assert [m.seq for m in tele] == list(range(len(tele)))
    assert [m.get_type() for m in msgs][-2:] == ["EHA_EVENT", "STATUSTEXT"]


def _backlog(sink_s: float, rows: int) -> tuple[GroundStation, list[int]]:
    """A ground station whose telemetry sink takes sink_s per 4-row batch it is handed, sent `rows` rows at once."""
    got: list[int] = []

    def slow_sink(sysid, name, seq, first, batch):
        time.sleep(sink_s * len(np.unique(seq)))
        got.extend(int(k) for k in batch[:, 0])

    port = free_udp_port()
    gcs = GroundStation(port, {CONTROLLER_SYSID}, telemetry_sink=slow_sink)
    link = ComponentLink(f"127.0.0.1:{port}", CONTROLLER_SYSID, ParamTable())
    ring = link.ring("controller", 14)
    for k in range(rows):
        r = ring.row()
        r[0] = k
        r[1:] = 0.0
        ring.commit()
        if k % 20 == 19:
            assert link.send_telemetry()  # one datagram, five messages of four rows
    link.conn.close()
    return gcs, got


def test_at_close_the_ground_station_reads_every_batch_that_arrived_however_far_behind_it_was():
    """A starved supervisor falls seconds behind a fast lockstep run (the nodes poll under SCHED_FIFO):
    what reached its socket before the stop is still read, beyond the old 2 s bound."""
    gcs, got = _backlog(0.001, 12000)  # 3,000 batches: 3 s of sink time queued in the socket
    gcs.close()
    assert not gcs.cut and gcs.kernel_drops == 0
    assert got == list(range(12000))


def test_a_drain_that_runs_out_says_so_and_an_emptied_one_does_not():
    gcs, got = _backlog(0.001, 20000)  # 5,000 batches: 5 s of sink time, handed over 1,280 batches at a time
    gcs.close(drain_s=0.05)
    assert gcs.cut and len(got) < 20000
    gcs, got = _backlog(0.0, 0)  # nothing sent: even a zero drain empties the socket
    gcs.close(drain_s=0.0)
    assert not gcs.cut and got == []
