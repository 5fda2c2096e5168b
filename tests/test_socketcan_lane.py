"""The bench on a real kernel's SocketCAN: what runs in the guest of scripts/socketcan-lane.

Every test here needs vcan0 and vcan1 (vcan2, a 50 kbit/s bus with a 10-frame queue, for the
ENOBUFS ones); scripts/vcan-guest makes all three. Under emulation the lane is functional:
no timing is judged, sessions are short. On a machine with vcan run `pytest -m socketcan`.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can
import pytest

from bench.errors import BusInUse
from bench.plans import plan as plan_mod
from bench.session import Session, busguard, forkserver
from protocols.codec import Codec
from protocols.runtime import transport
from protocols.runtime.transport import TransportSpec
from tests.test_protocol import SAMPLE_VALUES

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(not (os.path.exists("/sys/class/net/vcan0") and os.path.exists("/sys/class/net/vcan1")),
                       reason="no vcan0/vcan1 here (run scripts/vcan-guest, or make them: see docs/transports.md)"),
]
# upper bounds, never reached on a native vcan: under TCG imports take a minute, reports seconds, and
# beside the suite in CI (the host shared) a bring-up step in one process took over 60 s
GUEST_HEARTBEAT_S, GUEST_STOP_GRACE_S, GUEST_MAVLINK_S = 600.0, 120.0, 300.0
QUEUE10 = "vcan2"  # scripts/guest-init: 50 kbit/s, queue of 10 frames
needs_queue10 = pytest.mark.skipif(not os.path.exists(f"/sys/class/net/{QUEUE10}"),
                                   reason=f"no {QUEUE10} (a rate-limited vcan, 10-frame queue, as scripts/guest-init makes)")


@pytest.fixture(autouse=True)
def _fork_server_early():
    """The fork server's imports (minutes under emulation) under way from the first test on, beside it:
    every later session forks its nodes from it instead of importing the bench once per node."""
    forkserver.warm()


def plan_of(plan_name: str, duration: float | None = None, transport_text: str | None = None,
            **changes: object) -> plan_mod.Plan:
    """The named plan with its duration, transport and any other key changed in one step (a short
    duration with a shorter transient is valid only together)."""
    d = plan_mod.load(plan_name).to_dict()
    d.pop("resolved")
    if duration is not None:
        d["duration_s"] = duration
    if transport_text is not None:
        d["transport"] = transport_text
    d.update({"heartbeat_timeout_s": GUEST_HEARTBEAT_S, "stop_grace_s": GUEST_STOP_GRACE_S,
              "mavlink_timeout_s": GUEST_MAVLINK_S})
    d.update(changes)
    return plan_mod.from_dict(d)


def frames_clean(rec: object) -> None:
    """Every frame each node received passed its E2E check: nothing duplicated or corrupt, and
    nothing lost on the wire. A sample the plant never sent (a period an emulator stall swallowed,
    counted by the plant) shows as a sequence gap at the controller: those are taken out, and what
    remains (`lvdt_lost_on_wire`) must be 0. A lockstep re-send is a recovery, counted apart."""
    m = rec.metrics
    for node, frames in m["frames"].items():
        for name, st in frames.items():
            bad = {k: v for k, v in st.items() if k not in ("received", "accepted", "repeated") and v}
            if (node, name) == ("controller", "EHA_LVDT") and "lost" in bad:
                assert bad.pop("lost") <= m.get("lvdt_never_sent", 0), m
            assert not bad, f"{node} {name}: {bad}"
    assert m.get("lvdt_lost_on_wire", 0) == 0 and m.get("commands_lost_on_wire", 0) == 0, m


def warm_numba_cache(runs_dir: Path | None = None) -> None:
    """Every kernel a session uses, compiled (or loaded) in this process by a 20 ms in-process session.
    scripts/socketcan-lane calls it on the host, natively, with NUMBA_CPU_NAME=generic and the
    guest's NUMBA_CACHE_DIR: generic code carries no host-only instruction, so the guest's fork
    server loads it (the guest's supervisor itself imports no numba)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        rec = Session(plan_of("seed-sine", 0.02, "virtual", transient_s=0.0, criteria=[]), runs_dir or Path(tmp),
                      progress=False).run()
    assert rec.error == "", rec.error


# what each node's loop calls: the model, the law and the per-step frames (protocols/generated_frames.py)
NODE_KERNELS = {"plant_emulator.model._rk4_substeps", "controller_target.laws.step_rbsc",
                *(f"protocols.generated_frames._{op}_{frame}" for op in ("encode", "check")
                  for frame in ("EHA_LVDT", "EHA_MotorSpeedCmd"))}


def test_the_fork_server_loads_every_node_kernel_from_the_cache():
    """First: every later session forks its nodes from this server. Where the lane warmed the cache on
    the host (HIL_LANE_NUMBA_WARMED=1, NUMBA_CPU_NAME=generic) every kernel must load from it: one that
    does not is compiled by every node, minutes under emulation. Natively the cache is filled first."""
    if os.environ.get("HIL_LANE_NUMBA_WARMED") != "1":
        warm_numba_cache()
        forkserver.shutdown()  # one started before the cache was filled would have found nothing
    srv = forkserver.server_for(forkserver.launch_env())
    srv.wait_ready()
    assert NODE_KERNELS <= set(srv.kernels), (f"expected {sorted(NODE_KERNELS)} from {os.environ.get('NUMBA_CACHE_DIR')} "
                                              f"(NUMBA_CPU_NAME={os.environ.get('NUMBA_CPU_NAME')}); loaded {srv.kernels}")


def test_auto_chooses_vcan0():
    spec, why = transport.resolve_auto(transport.parse("auto"))
    assert str(spec) == "socketcan:vcan0" and why == "vcan0 exists"


def _inject_error_frames(channel: str, stop: threading.Event, sent: list[int], can_id: str = "20000004") -> None:
    """can-utils' cansend with the error flag (CAN_ERR_FLAG 0x20000000); 0x004: controller problems.
    Every 0.5 s: each cansend is a process start, which costs the emulated guest tens of ms."""
    while not stop.wait(0.5):
        r = subprocess.run(["cansend", channel, f"{can_id}#0000000000000000"], capture_output=True, timeout=20)
        assert r.returncode == 0, r.stderr
        sent[0] += 1


def _session_with_error_frames(plan: str, runs_dir: Path, channel: str,
                               can_id: str = "20000004") -> tuple[Any, int]:
    """A session of `plan` with error frames sent on `channel` throughout: its record and the frames sent."""
    stop, sent = threading.Event(), [0]
    inj = threading.Thread(target=_inject_error_frames, args=(channel, stop, sent, can_id), daemon=True)
    inj.start()
    try:
        rec = Session(plan_mod.load(plan), runs_dir, progress=False).run()
    finally:
        stop.set()
        inj.join(30)
    return rec, sent[0]


def test_realtime_10hz_with_error_frames_injected(runs_dir):
    """The real-time runner and watchdog on SocketCAN at a rate the guest holds; error frames on the
    bus throughout are counted by every node and never stop a loop."""
    rec, sent = _session_with_error_frames("guest-realtime-10hz", runs_dir, "vcan0")
    assert rec.transport == "socketcan:vcan0"
    # a function check, not a timing one: beside the suite in CI the emulated plant stalled over
    # 27% of the samples once (max_fraction 25%), and the bench rightly said INVALID, naming its own
    # stalls; every criterion (frames both ways) must pass either way
    bench_only = rec.verdict == "INVALID" and rec.error.startswith("bench faults covered")
    assert rec.verdict == "PASS" or bench_only, (rec.error, rec.judgements)
    assert rec.judgements and all(j["outcome"] == "PASS" for j in rec.judgements), rec.judgements
    assert sent > 0
    for node in ("plant", "controller"):
        rep = rec.processes[node]["report"]
        assert rep["rx_bus"]["error_frames"] > 0, (node, rep["rx_bus"])
        assert rec.processes[node]["exit_code"] == 0
    frames = rec.metrics["frames"]
    assert frames["plant"]["EHA_MotorSpeedCmd"]["accepted"] > 40 and frames["controller"]["EHA_LVDT"]["accepted"] > 40
    frames_clean(rec)
    plant = rec.processes["plant"]["report"]
    assert plant["watchdog"] == "ok" and plant["fault_flags"] == 0, plant


def test_bus_fault_plan_through_the_gateway_on_vcan0_vcan1(runs_dir):
    """With error frames on the controller's bus whose class bits read as a motor command's ID
    (CAN_ERR_RESTARTED, 0x100): the controller counts them, the gateway never forwards them."""
    rec, sent = _session_with_error_frames("guest-fault-bus", runs_dir, "vcan1", "20000100")
    assert sent > 0
    assert rec.processes["controller"]["report"]["rx_bus"]["error_frames"] > 0
    assert rec.processes["plant"]["report"]["rx_bus"]["error_frames"] == 0
    assert rec.transport == "socketcan:vcan0"
    assert any("gateway joins plant bus socketcan:vcan0 and controller bus socketcan:vcan1" in ev.text for ev in rec.events)
    assert rec.error == "" and rec.verdict == "PASS", (rec.error, [j for j in rec.judgements if j["outcome"] != "PASS"])
    assert rec.metrics["samples_missing"] == 0


def _first_frame(channel: str, frame_id: int, timeout: float) -> bool:
    bus = can.Bus(interface="socketcan", channel=channel, can_filters=[{"can_id": frame_id, "can_mask": 0x7FF}])
    try:
        return bus.recv(timeout) is not None
    finally:
        bus.shutdown()


def test_external_controller_started_by_hand_on_vcan0(runs_dir):
    """A standalone controller the bench did not start (no MAVLink), judged from the bus log."""
    codec = Codec()
    device = subprocess.Popen([sys.executable, "-m", "controller_target", "run", "--controller", "rbsc", "--preset",
                               "tuned", "--arm", "--supervisor-timeout", "0", "--lvdt-timeout", "10",
                               "--transport", "socketcan:vcan0"],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:  # it is up once it sends its status (it answers LVDT frames from then on)
        assert _first_frame("vcan0", codec.spec("EHA_ControllerStatus").frame_id, 300.0), "controller never spoke"
        plan = plan_of("seed-sine", 0.5, "socketcan:vcan0", name="external-controller", external="controller",
                       transient_s=0.2, criteria=[{"metric": "tracking_rms_after_transient_m", "max": 5e-3,
                                                   "description": "tracks at all"}])
        rec = Session(plan, runs_dir, progress=False).run()
    finally:
        device.terminate()
        device.wait(30)
    assert rec.error == "", rec.error
    assert set(rec.processes) == {"plant"}
    assert rec.verdict == "PASS", rec.judgements
    assert rec.metrics["external"] == "controller"


@needs_queue10
def test_a_full_transmit_queue_gives_enobufs_that_are_retried_and_counted():
    """A burst into a 10-frame queue at 50 kbit/s: the kernel says ENOBUFS; NodeBus retries it in
    bounds and counts what it could not send. How many is not deterministic: the behaviour is.
    What arrived is counted by can-utils' candump in a process of its own, reading as the burst goes
    with room for all of it (-r): a reader after the burst lost frames to its socket's 208 KiB, and
    a reader thread beside the sender slowed it below the bus's rate, so the queue never filled."""
    codec = Codec()
    lvdt, probe_id = codec.spec("EHA_LVDT").frame_id, 0x7FE  # the probe: an ID the DBC leaves free
    dump = subprocess.Popen(["candump", "-L", "-T", "3000", "-r", str(1 << 22),
                             f"{QUEUE10},{lvdt:03X}:7FF,{probe_id:03X}:7FF"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    raw = can.Bus(interface="socketcan", channel=QUEUE10)
    na = transport.open_node_bus(TransportSpec("socketcan", channel=QUEUE10), codec.ids_sent_by("Plant"))
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and dump.poll() is None:  # candump is up once it prints a probe
            raw.send(can.Message(arbitration_id=probe_id, data=b"", is_extended_id=False))
            if _seen_by(dump):
                break
        assert dump.poll() is None and time.monotonic() < deadline, dump.stderr.read() if dump.stderr else ""
        msg = codec.encode("EHA_LVDT", SAMPLE_VALUES["EHA_LVDT"])
        ok = sum(na.send(msg) for _ in range(300))
        assert na.tx.retried + na.tx.dropped > 0, na.tx  # the queue really filled
        assert ok == na.tx.sent == 300 - na.tx.dropped
        out, err = dump.communicate(timeout=120)  # it ends after 3 s without a frame
        got = sum(1 for line in out.splitlines() if f" {QUEUE10} {lvdt:03X}#" in line)
        assert got == na.tx.sent, (got, na.tx, err)  # what was reported sent arrived; the rest was counted
    finally:
        if dump.poll() is None:
            dump.kill()
        raw.shutdown()
        na.shutdown()


def _seen_by(dump: subprocess.Popen) -> bool:
    """Whether candump has printed a line within half a second."""
    assert dump.stdout is not None
    if not select.select([dump.stdout], [], [], 0.5)[0]:
        return False
    dump.stdout.readline()
    return True


@needs_queue10
def test_lockstep_on_a_10_frame_queue_loses_no_sample(runs_dir):
    rec = Session(plan_of("seed-sine", 0.5, f"socketcan:{QUEUE10}", transient_s=0.2, criteria=[
        {"metric": "samples_missing", "max": 0, "description": "every sample recorded"}]), runs_dir, progress=False).run()
    assert rec.error == "" and rec.verdict == "PASS", (rec.error, rec.judgements)
    for node in ("plant", "controller"):
        tx = rec.metrics["frames_sent"][node]
        assert set(tx) >= {"sent", "retried", "dropped"} and tx["sent"] > 0, tx  # reported, whatever the count
        assert rec.processes[node]["exit_code"] == 0
    # forked from the warm server, not imported anew: what makes the lane's sessions fit its budget
    assert {e.fields["launch"] for e in rec.events if e.code == "launched"} == {"fork"}, rec.events
    print(f"ENOBUFS on {QUEUE10} in lockstep: " + json.dumps(rec.metrics["frames_sent"]))


def test_two_sessions_at_once_on_vcan0_one_runs_seed_sine_by_auto_the_other_refuses(runs_dir):
    """Two sessions started at once on one vcan0 (two users, two CI jobs): exactly one runs: seed-sine
    in lockstep, put on vcan0 by `auto`, passing its criteria; the other refuses before it starts
    anything, naming a free channel, and leaves no run folder. Both run in this process, each in a
    thread: the channel lock is an flock, held per open file, so it excludes a thread as it does a
    process, and no second Python has to import the bench under emulation."""
    results: list[object] = [None, None]

    def one(i: int) -> None:
        try:
            # 0.5 s is 500 lockstep steps, still 8x inside seed-sine's 1 um after a 0.25 s transient
            results[i] = Session(plan_of("seed-sine", 0.5, None, transient_s=0.25), runs_dir / f"user{i}",
                                 progress=False).run()
        except BusInUse as exc:
            results[i] = exc

    threads = [threading.Thread(target=one, args=(i,)) for i in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(900)
    refused = [r for r in results if isinstance(r, BusInUse)]
    ran = [r for r in results if r is not None and not isinstance(r, BusInUse)]
    assert len(refused) == 1 and len(ran) == 1, results
    assert "--transport socketcan:vcan1" in str(refused[0]) or "--transport socketcan:vcan2" in str(refused[0])
    rec = ran[0]
    assert rec.transport == "socketcan:vcan0" and rec.transport_reason == "vcan0 exists"
    assert rec.error == "" and rec.verdict == "PASS", (rec.error, rec.judgements)
    assert rec.metrics["samples_missing"] == 0
    frames_clean(rec)
    loser = results.index(refused[0])
    assert not (runs_dir / f"user{loser}").exists() or not any((runs_dir / f"user{loser}").iterdir())


def test_a_foreign_sender_of_our_frames_is_detected_before_the_session_starts():
    codec = Codec()
    other = can.Bus(interface="socketcan", channel="vcan0")
    stop = threading.Event()

    def babble() -> None:
        msg = codec.encode("EHA_LVDT", SAMPLE_VALUES["EHA_LVDT"])
        while not stop.wait(0.02):
            other.send(msg)

    th = threading.Thread(target=babble, daemon=True)
    th.start()
    try:
        with pytest.raises(BusInUse, match=r"already carries frame 0x110 \(EHA_LVDT\).*free: --transport socketcan:vcan1"):
            busguard.claim([TransportSpec("socketcan", channel="vcan0")], busguard.session_ids(""), listen_s=2.0)
        # an external controller's own frames are expected there; only the plant's side is ours then
        assert codec.spec("EHA_LVDT").frame_id in busguard.session_ids("controller")
        assert codec.spec("EHA_MotorSpeedCmd").frame_id not in busguard.session_ids("controller")
    finally:
        stop.set()
        th.join(5)
        other.shutdown()


def test_figures_vcan_against_udp_multicast(tmp_path):
    """Round trip and lockstep step period on vcan0 and on udp_multicast in a private namespace of
    the same guest, as ratios (the guest's absolute times mean nothing). Measured, never judged.
    vcan0's side runs in this process (everything is imported already); udp_multicast's in a
    process of its own, in a namespace made for it."""
    from bench.tools.measure import suite

    guest = {"heartbeat_timeout_s": GUEST_HEARTBEAT_S, "stop_grace_s": GUEST_STOP_GRACE_S,
             "mavlink_timeout_s": GUEST_MAVLINK_S}
    out = os.environ.get("HIL_LANE_FIGURES")
    s = suite.Settings(spec=transport.parse("socketcan:vcan0"), round_trips=200, runs_dir=tmp_path / "vcan")
    ls = suite._session(s, "lockstep", 0.2, extra=guest)
    figs = {"vcan": {"round_trip": suite.bare_pingpong(s), "lockstep_step_us": ls["step_us"],
                     "lockstep_error": ls["error"]}}
    code = ("import json,sys; from pathlib import Path; from bench.tools.measure import suite; "
            "from protocols.runtime import transport; spec = transport.parse(sys.argv[1]); "
            "s = suite.Settings(spec=spec, round_trips=200, runs_dir=Path(sys.argv[2])); "
            "rt = suite.bare_pingpong(s); ls = suite._session(s, 'lockstep', 0.2, extra=json.loads(sys.argv[3])); "
            "print(json.dumps({'round_trip': rt, 'lockstep_step_us': ls['step_us'], 'lockstep_error': ls['error']}))")
    argv = [sys.executable, "-c", code, "isolated", str(tmp_path / "udp"), json.dumps(guest)]
    r = transport.netns.run_in_private_namespace(argv, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    figs["udp_multicast"] = json.loads(r.stdout.strip().splitlines()[-1])
    for name, f in figs.items():
        assert f["lockstep_error"] == "", (name, f)
    rt = {k: v["round_trip"]["rtt"].get("p50_us") for k, v in figs.items()}
    result = {"round_trip_p50_us": rt, "lockstep_step_us": {k: v["lockstep_step_us"] for k, v in figs.items()},
              "raw": figs}
    if rt["vcan"] and rt["udp_multicast"]:
        result["round_trip_ratio_vcan_over_udp"] = rt["vcan"] / rt["udp_multicast"]
    step = result["lockstep_step_us"]
    if step["vcan"] and step["udp_multicast"]:
        result["lockstep_step_ratio_vcan_over_udp"] = step["vcan"] / step["udp_multicast"]
    print(json.dumps(result, indent=1))
    if out:
        Path(out).write_text(json.dumps(result, indent=1))
    assert step["vcan"] > 0 and step["udp_multicast"] > 0
