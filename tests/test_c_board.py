"""The example controller board in C (examples/c-controller): built with its Makefile under
-Werror, its pure parts run through `--self-test` and checked with someone else's implementations
(cantools for the frames, autosar-e2e for P01, the project's own BSC kernel for the law), and, in
the SocketCAN lane, the board on vcan0 against the plant emulator: a PASS, and one run per fault
switch that the bench must not pass.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from bench.plans import plan as plan_mod
from bench.rundata.tables import Tables
from bench.session import Session
from controller_target.references import reference_table
from protocols.codec import DBC_PATH
from protocols.runtime import transport
from protocols.runtime.mavlink import free_udp_port
from protocols.runtime.transport import DEFAULT_GROUP
from protocols.telemetry import PLANT_COLUMNS
from tests import test_socketcan_lane as lane
from tests.conftest import needs_isolated

p01 = pytest.importorskip("e2e.p01", reason="autosar-e2e is a dev dependency (pip install -e .[dev])")

ROOT = Path(__file__).resolve().parent.parent
BOARD_DIR = ROOT / "examples" / "c-controller"
BOARD_BIN = BOARD_DIR / "build" / "eha-controller"  # where `make -C examples/c-controller` puts it
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                               reason="needs gcc and make (.ci/run installs gcc)")
DB = cantools.database.load_file(str(DBC_PATH))
CMD, LVDT, STATUS = (DB.get_message_by_name(n) for n in ("EHA_MotorSpeedCmd", "EHA_LVDT", "EHA_ControllerStatus"))
DEMAND, BENCH = DB.get_message_by_name("EHA_PositionDemand"), DB.get_message_by_name("EHA_BenchCommand")
PLANT_STATUS = DB.get_message_by_name("EHA_PlantStatus")
REALTIME, LOCKSTEP = 1, 2  # EHA_PlantStatus.Mode's VAL_
ARM, DISARM, ESTOP = 1, 0, 2  # EHA_BenchCommand.Command's VAL_
ALL, CONTROLLER, PLANT = 0, 1, 2  # EHA_BenchCommand.Target's VAL_
GUEST_PLAN = ROOT / "plans" / "devices" / "guest-c-controller.toml"  # lockstep 1 kHz, 1 s: ~12 s of guest time
GUEST_RT_PLAN = ROOT / "plans" / "devices" / "guest-c-controller-realtime.toml"  # real time 10 Hz, 5 s
on_vcan0 = pytest.mark.skipif(not os.path.exists("/sys/class/net/vcan0"),
                              reason="no vcan0 here (scripts/socketcan-lane makes one in its guest; see docs/transports.md)")


def make_board(build: Path | None = None) -> subprocess.CompletedProcess[str]:
    """`make` in the board's folder with the venv's Python for cantools; BUILD elsewhere if given."""
    args = ["make", "-C", str(BOARD_DIR), f"PYTHON={sys.executable}"] + ([f"BUILD={build}"] if build else [])
    return subprocess.run(args, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    if shutil.which("gcc") is None or shutil.which("make") is None:
        pytest.skip("needs gcc and make (.ci/run installs gcc)")
    build = tmp_path_factory.mktemp("c_board")
    return build / "eha-controller", make_board(build)


@pytest.fixture(scope="module")
def exe(built: tuple[Path, subprocess.CompletedProcess[str]]) -> Path:
    path, made = built
    assert made.returncode == 0, made.stdout + made.stderr
    return path


# --- frames as another implementation makes them: cantools packs, autosar-e2e protects ---

def frame(msg: cantools.database.Message, counter: int, **signals: float) -> bytes:
    values = {s.name: 0 for s in msg.signals} | signals | {"E2E_Counter": counter % 15}
    data = bytearray(msg.encode(values, scaling=True, strict=False))
    p01.e2e_p01_protect(data, msg.frame_id, data_id_mode=p01.E2E_P01_DATAID_BOTH, length=8, increment_counter=False)
    return bytes(data)


def rx(t: float, msg: cantools.database.Message, data: bytes) -> str:
    return f"RX {t!r} {msg.frame_id:03X} {data.hex().upper()}"


def lvdt(t: float, sample: int, position: float = 0.0, counter: int | None = None, repeat: int = 0) -> str:
    return rx(t, LVDT, frame(LVDT, sample if counter is None else counter, Sample=sample, Position=position,
                             SensorOK=1, Repeat=repeat))


def demand(t: float, sample: int, value: float) -> str:
    return rx(t, DEMAND, frame(DEMAND, sample, Sample=sample, Demand=value))


def bench(t: float, command: int, sequence: int, target: int = CONTROLLER, counter: int = 0) -> list[str]:
    """One bench command as the bench sends it: three copies, one Sequence, fresh alive counters."""
    return [rx(t + 0.01 * i, BENCH, frame(BENCH, counter + i, Command=command, Target=target, Sequence=sequence))
            for i in range(3)]


def run_board(exe: Path, lines: list[str], *flags: str) -> tuple[list[tuple[int, bytes]], dict]:
    """--self-test frames: the frames the board sent, and its counters."""
    r = subprocess.run([str(exe), "--self-test", "frames", *flags], input="\n".join(lines) + "\n",
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    *tx, report = r.stdout.splitlines()
    out = [(int(i, 16), bytes.fromhex(h)) for _, i, h in (line.split() for line in tx)]
    return out, json.loads(report)


def commands(sent: list[tuple[int, bytes]], check_e2e: bool = True) -> list[dict]:
    got = []
    for fid, data in sent:
        if fid == CMD.frame_id:
            if check_e2e:
                assert p01.e2e_p01_check(bytearray(data), fid, length=8), data.hex()
            got.append(DB.decode_message(fid, data, decode_choices=False) | {"_counter": data[1] & 0x0F})
    return got


def statuses(sent: list[tuple[int, bytes]]) -> list[dict]:
    out = []
    for fid, data in sent:
        if fid == STATUS.frame_id:
            assert p01.e2e_p01_check(bytearray(data), fid, length=8), data.hex()
            out.append(DB.decode_message(fid, data, decode_choices=False))
    return out


# --- the normal suite ---

@needs_gcc
def test_make_builds_the_board_with_no_warning(built):
    """-std=c99 -Wall -Wextra -Werror -pedantic on the board and on cantools' generated codec."""
    path, made = built
    assert made.returncode == 0, made.stdout + made.stderr
    assert "warning" not in (made.stdout + made.stderr).lower(), made.stderr
    assert "-Werror" in made.stdout and "-std=c99" in made.stdout  # the flags a build cannot drop
    assert path.is_file() and os.access(path, os.X_OK)
    assert (path.parent / "eha.c").is_file()  # generated at build time, into the build folder


@needs_gcc
def test_each_lvdt_is_answered_echoing_its_sample_with_p01_and_a_status(exe):
    lines = [lvdt(0.001 * k, k, 0.001) for k in range(5)] + ["TICK 0.02", "TICK 0.2"]
    sent, report = run_board(exe, lines, "--armed-at-start")
    cmds = commands(sent)
    assert [c["EchoSample"] for c in cmds[:5]] == list(range(5))
    assert [c["_counter"] for c in cmds] == list(range(6))  # its own alive counter, +1 per frame
    assert all(c["Enable"] == 1 and c["SpeedCmd"] < 0 for c in cmds[:5])  # 1 mm out, demand 0: back toward it
    # no LVDT for 50 ms (5 periods, at least 50 ms): one zero command echoing the last sample
    assert (cmds[5]["EchoSample"], cmds[5]["Enable"], cmds[5]["SpeedCmd"]) == (4, 0, 0)
    before, after = statuses(sent)
    assert (before["Armed"], before["Reason"], before["ControllerType"], before["Mode"]) == (1, 0, 3, 1)  # PID, Running
    assert (after["Armed"], after["Reason"], after["Rejected"], after["EStop"]) == (1, 1, 0, 0)  # LvdtTimeout
    assert report["samples"] == 5 and report["rx"]["EHA_LVDT"]["accepted"] == 5


@needs_gcc
def test_the_board_obeys_the_bench_command_arm_disarm_and_a_latched_estop(exe):
    t = iter(0.05 * i for i in range(200))
    lines = [lvdt(next(t), 0, 0.001), "TICK 0.01"]                      # not armed: Enable 0, SpeedCmd 0
    lines += [*bench(next(t), ARM, 7, counter=0), lvdt(next(t), 1, 0.001)]  # three copies: armed once
    lines += [*bench(next(t), DISARM, 8, target=PLANT, counter=3), lvdt(next(t), 2, 0.001)]  # the plant's: ignored
    lines += [*bench(next(t), DISARM, 9, target=ALL, counter=6), lvdt(next(t), 3, 0.001), f"TICK {next(t)!r}"]
    lines += bench(next(t), ESTOP, 10, counter=9) + bench(next(t), ARM, 11, counter=12)  # Arm refused after EStop
    lines += [lvdt(next(t), 4, 0.001), f"TICK {next(t)!r}"]
    sent, report = run_board(exe, lines)
    cmds = commands(sent)
    assert [c["EchoSample"] for c in cmds] == [0, 1, 2, 3, 4]
    assert [c["Enable"] for c in cmds] == [0, 1, 1, 0, 0]
    assert cmds[0]["SpeedCmd"] == 0 and cmds[3]["SpeedCmd"] == 0 and cmds[4]["SpeedCmd"] == 0
    first, disarmed, stopped = statuses(sent)
    assert (first["Armed"], first["Reason"]) == (0, 5)  # Disarmed
    assert (disarmed["Armed"], disarmed["Reason"], disarmed["EStop"]) == (0, 5, 0)
    assert (stopped["Armed"], stopped["Reason"], stopped["EStop"], stopped["Mode"]) == (0, 4, 1, 3)  # EStop, Fault
    assert report["estop"] is True and report["rx"]["EHA_BenchCommand"]["accepted"] == 15


@needs_gcc
def test_a_lockstep_resend_is_answered_with_the_command_already_computed(exe):
    """Repeat = 1, the same sample, the next alive counter: the same signals again (3 times at most)."""
    lines = [demand(0.0, k, 1e-4) for k in range(20)] + [lvdt(0.001, 0), lvdt(0.002, 1)]
    lines += [lvdt(0.003 + 0.5 * i, 1, counter=2 + i, repeat=1) for i in range(4)]  # the fourth is one too many
    lines += [lvdt(2.1, 2, counter=6)]
    sent, report = run_board(exe, lines, "--armed-at-start")
    cmds = commands(sent)
    assert [c["EchoSample"] for c in cmds] == [0, 1, 1, 1, 1, 2]
    answer = cmds[1]
    assert 0 < answer["SpeedCmd"] < 178  # towards the 0.1 mm demand, unsaturated
    for again in cmds[2:5]:
        assert (again["SpeedCmd"], again["Enable"]) == (answer["SpeedCmd"], answer["Enable"])
    assert [c["_counter"] for c in cmds] == list(range(6))  # each re-sent answer with its next counter
    assert cmds[5]["SpeedCmd"] != answer["SpeedCmd"]  # the next sample is computed anew
    st = report["rx"]["EHA_LVDT"]
    assert (st["repeated"], st["duplicate"], st["accepted"]) == (3, 1, 3)
    assert report["answers_repeated"] == 3


@needs_gcc
def test_frames_failing_e2e_or_the_dbc_range_are_not_acted_on_and_are_counted_in_status(exe):
    bad_crc = bytearray(frame(LVDT, 1, Sample=1, Position=0.001, SensorOK=1))
    bad_crc[0] ^= 0x5A
    lines = [lvdt(0.001, 0), rx(0.002, LVDT, bytes(bad_crc)),
             lvdt(0.003, 1, 0.5),            # 0.5 m: beyond the DBC's +-0.1 m
             lvdt(0.004, 0, counter=3),      # sample 0 again, no Repeat: a duplicate
             lvdt(0.005, 1, counter=4), "TICK 0.02"]
    sent, report = run_board(exe, lines, "--armed-at-start")
    assert [c["EchoSample"] for c in commands(sent)] == [0, 1]
    assert statuses(sent)[-1]["Rejected"] == 3
    st = report["rx"]["EHA_LVDT"]
    assert (st["bad_crc"], st["out_of_range"], st["duplicate"], st["accepted"]) == (1, 1, 1, 2)
    assert report["rejected"] == 3


@needs_gcc
def test_a_board_that_outlives_a_run_follows_the_next_one_from_its_sample_0(exe):
    """A new session restarts every counter (sample 0, alive counter 0): after a bus idle for over
    SESSION_GAP_S (2.5 s) each sequence begins anew, instead of rejecting the new run as reordered."""
    first = [*bench(0.0, ARM, 7), *(demand(0.05, k, 0.002) for k in range(60)),
             rx(0.09, PLANT_STATUS, frame(PLANT_STATUS, 0, Mode=LOCKSTEP)),
             *(lvdt(0.1 + 0.001 * k, k) for k in range(60)), *bench(0.2, DISARM, 8, counter=3)]
    # each new bench's first Sequence the old one's last: still a new command
    second = [*bench(10.0, ARM, 8), *(demand(10.05, k, -0.002) for k in range(20)),
              *(lvdt(10.1 + 0.001 * k, k) for k in range(5)), *bench(10.2, DISARM, 9, counter=3)]
    third = [*bench(20.0, ARM, 9), *(lvdt(20.1 + 0.001 * k, k) for k in range(3))]  # conform: no demand, no plant
    sent, report = run_board(exe, first + second + third)
    cmds = commands(sent)
    assert [c["EchoSample"] for c in cmds[60:]] == [0, 1, 2, 3, 4, 0, 1, 2], [c["EchoSample"] for c in cmds]
    assert all(c["Enable"] == 1 and c["SpeedCmd"] > 0 for c in cmds[:60])
    assert all(c["Enable"] == 1 and c["SpeedCmd"] < 0 for c in cmds[60:65])  # the new run's demand, not the old
    assert all(c["Enable"] == 1 and c["SpeedCmd"] == 0 for c in cmds[65:])  # no stream: it holds 0, waits for none
    assert report["rejected"] == 0 and report["demand_late"] == 0, report
    assert {name: st["renewed"] for name, st in report["rx"].items()} == {
        "EHA_LVDT": 2, "EHA_PositionDemand": 1, "EHA_BenchCommand": 2, "EHA_PlantStatus": 0}


@needs_gcc
@pytest.mark.parametrize("mode", [LOCKSTEP, REALTIME])
def test_in_lockstep_an_lvdt_waits_for_its_late_demand_in_real_time_it_does_not(exe, mode):
    """EHA_PlantStatus.Mode tells the board the plant waits for it: then an LVDT whose streamed demand
    has not come is answered when the demand comes, or after 1 s with the last demand held (the
    plant's re-send of it meanwhile gets that one answer)."""
    lines = [rx(0.0, PLANT_STATUS, frame(PLANT_STATUS, 0, Mode=mode)), demand(0.0, 0, 0.001), lvdt(0.001, 0),
             lvdt(0.002, 1), "TICK 0.1", demand(0.15, 1, 0.002),  # sample 1's demand, late
             lvdt(0.2, 2), "TICK 0.5", lvdt(0.7, 2, counter=3, repeat=1), "TICK 1.21"]  # sample 2's never comes
    # lockstep: a held LVDT is no LVDT timeout; real time: the timeout's own zero commands left out here
    flags = ("--armed-at-start",) if mode == LOCKSTEP else ("--armed-at-start", "--lvdt-timeout-s", "0")
    sent, report = run_board(exe, lines, *flags)
    out = []  # (the line after which each command came, its echo)
    for i in range(1, len(lines) + 1):
        got, _ = run_board(exe, lines[:i], *flags)
        out += [(i - 1, c["EchoSample"]) for c in commands(got)[len(out):]]
    if mode == LOCKSTEP:
        assert out == [(2, 0), (5, 1), (9, 2)], out  # sample 1 at its demand, sample 2 when 1 s had passed
        assert report["demand_late"] == 1
        first, second, _ = commands(sent)
        assert second["SpeedCmd"] > first["SpeedCmd"] > 0  # sample 1 computed with its own, higher demand
    else:
        assert out == [(2, 0), (3, 1), (6, 2), (8, 2)], out  # each at once, the demand held and counted late
        assert report["demand_late"] == 2


@needs_gcc
@pytest.mark.parametrize(("law", "rate"), [("pid", "1000"), ("bsc", "10000")])
def test_the_board_follows_the_streamed_demand_and_holds_zero_without_one(exe, law, rate):
    """Positive speed moves the piston positive (plant_emulator/MODEL.md): a demand above the piston
    gives a positive command; with no demand streamed the board holds 0 and commands nothing."""
    lvdts = [lvdt(0.001 * k, k) for k in range(10)]
    streamed, _ = run_board(exe, [demand(0.0, k, 0.002) for k in range(30)] + lvdts, "--armed-at-start",
                            "--law", law, "--rate-hz", rate)
    held, _ = run_board(exe, lvdts, "--armed-at-start", "--law", law, "--rate-hz", rate)
    assert all(c["SpeedCmd"] > 0 for c in commands(streamed)), commands(streamed)
    assert all(c["SpeedCmd"] == 0 for c in commands(held))


@needs_gcc
@pytest.mark.parametrize("fault", ["bad-crc", "wrong-echo", "silent-after=0.005"])
def test_each_fault_switch_breaks_exactly_its_clause(exe, fault):
    lines = [lvdt(0.001 * k, k, 0.001) for k in range(10)] + ["TICK 0.5"]  # 0.5 s on: the LVDT timeout's zero command
    sent, report = run_board(exe, lines, "--armed-at-start", "--fault", fault)
    cmds = commands(sent, check_e2e=False)
    ok = [p01.e2e_p01_check(bytearray(d), f, length=8) for f, d in sent if f == CMD.frame_id]
    if fault == "bad-crc":
        assert len(cmds) == 11 and not any(ok)  # every command, the zero command too, and only the commands
        assert statuses(sent)
        assert [c["EchoSample"] for c in cmds] == [*range(10), 9]
    elif fault == "wrong-echo":
        assert all(ok) and len(cmds) == 11
        assert [c["EchoSample"] for c in cmds] == [(k + 0x8000) & 0xFFFF for k in (*range(10), 9)]
    else:  # 5 ms at 1 kHz: five samples answered, then nothing at all, no status either
        assert all(ok) and [c["EchoSample"] for c in cmds] == list(range(5))
        assert not statuses(sent) and report["silent"] is True and report["samples"] == 10


@needs_gcc
def test_the_c_bsc_steps_as_the_projects_kernel(exe):
    """The chapter's BSC (eq. 31) on the Kalman estimator, Table 2's gains at 10 kHz: the C law and
    controller_target.laws' reference path, step by step on the same inputs."""
    from controller_target import laws
    from controller_target.config import ControllerConfig

    cfg = ControllerConfig(kind="bsc", rate_hz=10000.0, k1=50.0, k2=40.0, k3=50.0, est_q_d=1e14)
    p, g = cfg.params_array(), cfg.gains_array()
    st, internals = np.zeros(laws.N_STATE), np.zeros(laws.N_INTERNALS)
    rows, expected = [], []
    for k in range(400):
        t = k * cfg.period
        y = 1e-8 * round(0.002 * math.sin(40 * t) / 1e-8)  # on the LVDT's grid
        w = 0.25 * math.pi
        ref = np.array([0.01 * math.sin(w * t), 0.01 * w * math.cos(w * t), -0.01 * w * w * math.sin(w * t),
                        -0.01 * w**3 * math.cos(w * t)])
        rows.append(" ".join(repr(float(v)) for v in (y, *ref)))
        expected.append(laws.PY.step(st, p, g, y, ref, internals))
    r = subprocess.run([str(exe), "--self-test", "law", "--law", "bsc", "--rate-hz", "10000"],
                       input="\n".join(rows) + "\n", capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    head, *out = r.stdout.splitlines()
    assert [float(v) for v in head.split()[1:]] == pytest.approx(list(g[20:24]), rel=1e-9)  # the Kalman gain
    got = np.array([float(v) for v in out])
    assert got.shape == (400,) and np.max(np.abs(expected)) > 1.0  # the law did work
    assert np.max(np.abs(got - np.array(expected))) < 1e-6


@needs_gcc
@pytest.mark.parametrize(("args", "expected"), [
    (["--fault", "loud"], "--fault: expected none, bad-crc, silent-after=S (S >= 0) or wrong-echo, got loud"),
    (["--law", "lqr", "--iface", "vcan0"], "--law: expected bsc or pid, got lqr"),
    (["--rate-hz", "0", "--iface", "vcan0"], "--rate-hz: expected a rate > 0, got 0"),
    ([], "--iface: expected a SocketCAN interface such as vcan0, got nothing"),
])
def test_a_bad_command_line_names_what_was_expected_and_what_came(exe, args, expected):
    r = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and expected in r.stderr, r.stderr


@needs_gcc
def test_a_missing_can_interface_ends_the_board_with_1_saying_why(exe):
    """No vcan here (or no such interface on a kernel with CAN): exit 1, the reason on stderr."""
    r = subprocess.run([str(exe), "--iface", "nosuchcan0"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1 and r.stdout == "", r
    assert r.stderr.startswith("eha-controller: ") and ("PF_CAN" in r.stderr or "nosuchcan0" in r.stderr), r.stderr


# --- the SocketCAN lane: the board on vcan0 against the plant emulator ---

class BoardProcess:
    """eha-controller on vcan0, up once its first EHA_ControllerStatus is on the bus; its counters
    (the JSON line it prints at SIGTERM) in `report` after the block."""

    def __init__(self) -> None:
        self.report: dict = {}
        self.stderr = ""


@contextmanager
def board_on_vcan0(*flags: str) -> Iterator[BoardProcess]:
    made = make_board()  # nothing to do where scripts/socketcan-lane built it on the host
    assert made.returncode == 0, made.stdout + made.stderr
    board = BoardProcess()
    dev = subprocess.Popen([str(BOARD_BIN), "--iface", "vcan0", "--rate-hz", "1000", *flags],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert lane._first_frame("vcan0", STATUS.frame_id, 60.0), "the board never sent its EHA_ControllerStatus"
        yield board
    finally:
        dev.send_signal(signal.SIGTERM)
        out, board.stderr = dev.communicate(timeout=60)
        assert dev.returncode == 0, board.stderr
        board.report = json.loads(out.splitlines()[-1])


def demand_tracking(plan: plan_mod.Plan, run_dir: Path) -> tuple[float, float]:
    """(RMS of the plant's true position minus the streamed demand after transient_s, the demand's span
    there), from the plant's own telemetry: the bench's rebuilt reference for an external board is
    not used."""
    t = Tables(run_dir)
    rows = t.read("plant", 0, t.rows("plant"))
    k = rows[:, PLANT_COLUMNS.index("k")].astype(np.int64) - plan.first_sample
    x = rows[:, PLANT_COLUMNS.index("x")]
    demand = reference_table(plan.demand, int(k.max()) + 1, 1.0 / plan.plant.io_hz)[:, 0]
    after = k >= round(plan.transient_s * plan.plant.io_hz)
    return float(np.sqrt(np.mean((x[after] - demand[k[after]]) ** 2))), float(np.ptp(demand[k[after]]))


def passed_armed_on_the_bus(plan: plan_mod.Plan, rec: object, rep: dict) -> None:
    """The run PASSed with the board as its external controller: every sample the plant sent answered,
    nothing the board received rejected, armed (Arm x3) and disarmed (Disarm x3) on the bus; in
    lockstep, the demand followed (at 10 Hz in real time tracking is not judged)."""
    assert rec.error == "" and rec.verdict == "PASS", (rec.error, [j for j in rec.judgements if j["outcome"] != "PASS"])
    assert rec.exit_code == 0 and set(rec.processes) == {"plant"} and rec.metrics["external"] == "controller"
    sent = round(plan.duration_s * plan.plant.io_hz) - rec.metrics.get("lvdt_never_sent", 0)  # a stall's periods
    assert rep["samples"] >= sent and rep["rejected"] == 0, rep
    assert rep["rx"]["EHA_BenchCommand"]["accepted"] >= 6 and rep["armed"] is False, rep
    # in lockstep (EHA_PlantStatus.Mode) it waits for a demand the bench's streamer is late with
    assert rep["rx"]["EHA_PlantStatus"]["accepted"] > 0 and rep["demand_late"] == 0, rep
    if plan.mode == "lockstep":
        rms, span = demand_tracking(plan, rec.run_dir)
        assert span > 3e-3 and rms < 3e-4, (rms, span)  # moved 3 mm and more, within 0.3 mm of the demand


@contextmanager
def board_logic_on(exe: Path, transport_text: str, *flags: str) -> Iterator[BoardProcess]:
    """The board's logic (`--self-test frames`, a frame per line, a TICK every 5 ms) on a python-can
    bus: the board without SocketCAN, for the suite (main.c's socket loop is the lane's to test)."""
    bus = transport.open_bus(transport.parse(transport_text))
    board, stop, spoke = BoardProcess(), threading.Event(), threading.Event()
    listen = {LVDT.frame_id, DEMAND.frame_id, BENCH.frame_id, PLANT_STATUS.frame_id}
    proc = subprocess.Popen([str(exe), "--self-test", "frames", *flags], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
    assert proc.stdin is not None and proc.stdout is not None

    def to_board() -> None:
        next_tick = 0.0
        while not stop.is_set():
            msg, now = bus.recv(0.002), time.monotonic()
            if msg is not None and msg.arbitration_id in listen and not (msg.is_extended_id or msg.is_error_frame):
                proc.stdin.write(f"RX {now!r} {msg.arbitration_id:03X} {bytes(msg.data).hex()}\n")
            if now >= next_tick:
                proc.stdin.write(f"TICK {now!r}\n")
                next_tick = now + 0.005
            proc.stdin.flush()

    def from_board() -> None:
        for line in proc.stdout:
            if line.startswith("TX "):
                _, fid, data = line.split()
                bus.send(can.Message(arbitration_id=int(fid, 16), data=bytes.fromhex(data), is_extended_id=False))
                spoke.set()
            else:
                board.report = json.loads(line)

    threads = [threading.Thread(target=f, daemon=True) for f in (to_board, from_board)]
    for th in threads:
        th.start()
    try:
        assert spoke.wait(30), "the board's logic never sent a frame"  # up before the bench arms it
        yield board
    finally:
        stop.set()
        threads[0].join(10)
        proc.stdin.close()
        threads[1].join(30)
        proc.wait(30)
        bus.shutdown()
        assert proc.returncode == 0 and board.report, proc.stderr.read() if proc.stderr else ""


@needs_gcc
@needs_isolated
@pytest.mark.parametrize(("plan_path", "flags"), [
    (GUEST_PLAN, ("--rate-hz", "1000", "--demand-tau-s", "0.002")),
    (GUEST_RT_PLAN, ("--rate-hz", "10", "--demand-tau-s", "0.1")),
], ids=["lockstep-1khz", "realtime-10hz"])
def test_the_boards_logic_passes_the_guest_plans_over_udp_multicast(exe, runs_dir, plan_path, flags):
    """The guest plans' sessions on the suite's own bus (udp_multicast in its private namespace), the
    board's logic on it through --self-test: what the lane runs on vcan0, where there is no vcan."""
    text = f"can:udp_multicast:{DEFAULT_GROUP},port={free_udp_port()},hop_limit=1"
    plan = lane.plan_of(str(plan_path), None, text)
    with board_logic_on(exe, text, *flags) as board:
        rec = Session(plan, runs_dir, progress=False).run()
    passed_armed_on_the_bus(plan, rec, board.report)


@pytest.mark.socketcan
@on_vcan0
def test_the_c_board_on_vcan0_passes_the_guest_plan_armed_by_the_bench(runs_dir):
    """The board starts disarmed: the bench's EHA_BenchCommand Arm before sample 0 arms it, its Disarm
    at the end disarms it; it follows the sine the bench streams, every sample answered."""
    plan = lane.plan_of(str(GUEST_PLAN))
    with board_on_vcan0("--demand-tau-s", "0.002") as board:
        rec = Session(plan, runs_dir, progress=False).run()
    passed_armed_on_the_bus(plan, rec, board.report)


# the fault switch, the criterion that must fail, and the words the verdict line names it with
FAULTS = {"bad-crc": ("controller_bad_e2e", "failing the E2E check"),
          "silent-after=0.3": ("controller_silent_s", "went silent"),
          "wrong-echo": ("controller_wrong_echo", "echoing a sample the plant did not send")}


@pytest.mark.socketcan
@on_vcan0
@pytest.mark.parametrize("fault", FAULTS)
def test_a_faulty_c_board_fails_the_guest_plan_and_the_verdict_names_the_cause(runs_dir, fault):
    """The same plan, a board with a fault switch: the device's FAIL (exit 1, never INVALID), the
    cause in the verdict line and in a failing criterion."""
    metric, cause = FAULTS[fault]
    with board_on_vcan0("--demand-tau-s", "0.002", "--fault", fault):
        rec = Session(lane.plan_of(str(GUEST_PLAN)), runs_dir, progress=False).run()
    assert rec.verdict == "FAIL" and rec.exit_code == 1, (rec.verdict, rec.error)
    assert cause in rec.error, rec.error
    assert any(j["metric"] == metric and j["outcome"] == "FAIL" for j in rec.judgements), rec.judgements


@pytest.mark.socketcan
@on_vcan0
def test_the_conformance_suite_passes_the_c_board_on_vcan0(tmp_path):
    """`hil-bench conform --external controller` in this process (no second Python start in the guest);
    its junit.xml read by junitparser."""
    from junitparser import JUnitXml, Skipped, TestSuite

    from bench.tools import conform
    from bench.tools.conform import report

    def conform_a_fresh_board() -> conform.Conformance:  # a fresh process: the suite's EStop latches
        with board_on_vcan0():
            return conform.run("controller", transport.parse("socketcan:vcan0"), 60.0)

    result = conform_a_fresh_board()
    first = report.table(result.side, result.device, result.results)
    if {r.clause.id for r in result.results if r.outcome.value == "FAIL"} == {"status_cycle"}:
        # the emulated guest stalls for hundreds of ms at times (its kernel stamps stall with it):
        # a status gap alone is checked once more, the first table kept in the message
        result = conform_a_fresh_board()
    table = report.table(result.side, result.device, result.results)
    assert result.passed, f"{table}\n(first run:\n{first})"
    report.write(tmp_path, None, result.side, result.device, result.results, result.elapsed_s)
    xml = JUnitXml.fromfile(str(tmp_path / "junit.xml"))
    cases = [case for suite in ([xml] if isinstance(xml, TestSuite) else xml) for case in suite]
    assert len(cases) == len(result.results) and cases, table
    assert all(isinstance(r, Skipped) for case in cases for r in case.result), table  # no failure, no error
    assert {case.name for case in cases} >= {"first_answer", "e2e_crc", "echo", "resend_same", "arm", "estop"}, table
