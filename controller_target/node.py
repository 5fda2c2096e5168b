"""The controller as a CAN node: frames in, one law step, a command out; safety around it.

It behaves like an embedded board: it drives the motor only while armed and running, never
acts on a stale, repeated or corrupted LVDT frame, zeroes the command after an LVDT timeout,
and disarms on e-stop, soft-limit violation or loss of the supervisor's heartbeat.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import can
import numpy as np

from controller_target import laws, layout
from controller_target.config import ControllerConfig
from controller_target.references import Streamed, make_reference
from protocols import compiled_frames
from protocols.codec import Codec, Receiver
from protocols.compiled_frames import FrameSender
from protocols.e2e import SampleClock
from protocols.nodeevents import EventCode, NodeEvent, scheduled
from protocols.runtime.mavlink import INT32, REAL32, ParamTable, Safety
from protocols.schedule import Schedule, ScheduledEvent
from protocols.telemetry import CONTROLLER_COLUMNS

MODE_IDLE, MODE_RUNNING, MODE_LOCKSTEP, MODE_FAULT = range(4)
R_NONE, R_LVDT_TIMEOUT, R_SOFT_LIMIT, R_SUPERVISOR_LOST, R_ESTOP, R_DISARMED, R_BAD_INPUT = range(7)
REASONS = ("none", "lvdt_timeout", "soft_limit", "supervisor_lost", "estop", "disarmed", "bad_input")
BENCH_DISARM, BENCH_ARM, BENCH_ESTOP = range(3)  # EHA_BenchCommand.Command (VAL_ in the DBC)
TARGET_ALL, TARGET_CONTROLLER = 0, 1  # EHA_BenchCommand.Target this node obeys

TELEMETRY_COLUMNS = CONTROLLER_COLUMNS  # the shared schema, protocols/telemetry.py

# parameters exposed over MAVLink: name -> (config field, lo, hi); the enumerations travel as INT32
INT32_PARAMS = frozenset({"CTRL_KIND", "CTRL_DOB", "REF_KIND"})
PARAMS = {
    "CTRL_KIND": ("kind", *layout.code_bounds()), "CTRL_K1": ("k1", 0, 1e5), "CTRL_K2": ("k2", 0, 1e5),
    "CTRL_K3": ("k3", 0, 1e5), "CTRL_GAMMA": ("gamma", -1e9, 1e9), "CTRL_DOB": ("dob", 0, 1),
    "CTRL_KP": ("kp", 0, 1e9), "CTRL_KI": ("ki", 0, 1e12), "CTRL_KD": ("kd", 0, 1e9),
    "CTRL_FFV": ("ff_velocity", 0, 2), "CTRL_KR": ("kr", 0, 1e5), "CTRL_KRI": ("kri", 0, 1e8),
    "EST_QA": ("est_q_a", 0, 1e30), "EST_QD": ("est_q_d", 0, 1e30), "EST_DAMP": ("est_damping", 0, 1e5),
    "SAFE_XLIM": ("soft_limit_m", 0, 1.0),
}  # fmt: skip
REF_KINDS = ("seed", "sine", "square", "step", "trapezoid", "chirp", "stream")
REF_PARAMS = {"REF_KIND": (0, len(REF_KINDS) - 1), "REF_AMP": (0, 0.1), "REF_FREQ": (0, 100), "REF_TAU": (0, 10)}


def reference_spec_from_params(kind: int, amp: float, freq: float, tau: float) -> dict[str, Any]:
    name = REF_KINDS[int(kind)]
    if name == "seed":
        return {"kind": "seed", "amplitude_m": amp}
    if name in ("sine",):
        return {"kind": name, "amplitude_m": amp, "frequency_hz": freq}
    if name == "square":
        return {"kind": name, "amplitude_m": amp, "period_s": 1.0 / freq if freq > 0 else 8.0, "tau_s": tau or 0.05}
    if name == "chirp":
        return {"kind": name, "amplitude_m": amp}
    if name == "stream":
        return {"kind": name, "tau_s": tau or 0.02}
    return {"kind": name, "amplitude_m": amp, "tau_s": tau or 0.02}


class ControllerNode:
    def __init__(self, config: ControllerConfig, reference: dict[str, Any], lvdt_timeout_s: float | None = None,
                 schedule: Schedule | None = None, first_sample: int = 0) -> None:
        self.codec = Codec()
        listen = ("EHA_LVDT", "EHA_MotorSpeed", "EHA_Pressures", "EHA_PlantStatus", "EHA_PositionDemand",
                  "EHA_BenchCommand")
        self.receiver = Receiver(self.codec, accept=frozenset(listen),
                                 decoders=compiled_frames.decoders(self.codec, ("EHA_LVDT",)))
        self._cmd_tx = FrameSender(self.codec, "EHA_MotorSpeedCmd", ("Enable", "EchoSample", "SpeedCmd"))
        self.own_ids = self.codec.ids_sent_by("Controller")
        self.listen_ids = frozenset(self.codec.spec(n).frame_id for n in listen)
        # default: 50 ms, or 5 periods at a slow rate (50 ms is 2.5 periods at 50 Hz: one late frame trips it)
        self.lvdt_timeout_s = lvdt_timeout_s if lvdt_timeout_s is not None else max(0.05, 5.0 / config.rate_hz)
        position = self.codec.spec("EHA_LVDT").message.get_signal_by_name("Position")
        self.position_range = (float(position.minimum), float(position.maximum))  # the DBC's: a reading beyond is refused
        self.out_of_range = 0  # LVDT readings refused for lying outside position_range
        self._lock = threading.Lock()
        self.config = config
        self.reference_spec = dict(reference)
        self._apply(config, reference)
        self.state = np.zeros(laws.N_STATE)
        self.internals = np.zeros(laws.N_INTERNALS)
        self.armed = False
        self.estop = False
        self.mode = MODE_IDLE
        self.reason = R_DISARMED
        self.last_lvdt_time: float | None = None
        self.k0: int | None = None
        self.k = 0  # unwrapped plant sample
        self.clock = SampleClock(origin=first_sample)  # the plant's sample counter, unwrapped
        self.last_cmd = 0.0
        self.last_ref = 0.0
        self._answer: tuple[int, int, float] | None = None  # the last Enable, EchoSample, SpeedCmd (repeated, not recomputed)
        self.answers_repeated = 0
        self.saturated = False
        self.events: list[NodeEvent] = []  # rare: appended off the common path
        self.pressures = (0.0, 0.0)
        self.plant_status: dict[str, float] = {}
        self.commands_sent = 0
        self.params = self._param_table()
        self.schedule = schedule or Schedule([])
        self.silent = False  # scheduled fault: stop sending commands
        self.bench_sequence: int | None = None  # EHA_BenchCommand.Sequence last acted on (its re-sends keep it)
        # compile the law now, not on the first LVDT frame
        self.step(self.state.copy(), self.p, self.g, 0.0, np.zeros(4), self.internals.copy())

    # --- configuration (off the real-time path) ---
    def _apply(self, config: ControllerConfig, reference: dict[str, Any]) -> None:
        p = config.params_array()
        g = config.gains_array()
        ref = make_reference(reference)
        step = layout.law(config.kind).step_kernel()  # the law's kernel, chosen here, never per step
        with self._lock:
            self.config, self.p, self.g, self.step = config, p, g, step
            self.reference = ref
            self.reference_spec = dict(reference)
            self._ref_block = np.zeros((0, 4))
            self._ref_start = 0

    def _param_table(self) -> ParamTable:
        t = ParamTable()
        c = self.config
        for name, (fld, lo, hi) in PARAMS.items():
            value = laws.KIND_NAMES[c.kind] if fld == "kind" else getattr(c, fld)
            lo, hi = layout.code_bounds() if fld == "kind" else (lo, hi)  # laws registered since the import
            t.add(name, value, lo, hi, mav_type=INT32 if name in INT32_PARAMS else REAL32)
        ref = self.reference_spec
        kind = REF_KINDS.index(ref.get("kind", "seed")) if ref.get("kind", "seed") in REF_KINDS else 0
        t.add_enum("REF_KIND", kind, len(REF_KINDS))
        t.add("REF_AMP", ref.get("amplitude_m", 0.01), *REF_PARAMS["REF_AMP"])
        freq = ref.get("frequency_hz", 1.0 / ref["period_s"] if "period_s" in ref else 0.125)
        t.add("REF_FREQ", freq, *REF_PARAMS["REF_FREQ"])
        t.add("REF_TAU", ref.get("tau_s", 0.05), *REF_PARAMS["REF_TAU"])
        t.add("CTRL_LVDT_TO", self.lvdt_timeout_s, 0.001, 10.0)
        t.on_change = self._on_param
        return t

    def _on_param(self, name: str) -> None:
        t = self.params
        if name == "CTRL_LVDT_TO":
            self.lvdt_timeout_s = t.get(name)
            return
        if name.startswith("REF_"):
            spec = reference_spec_from_params(t.get("REF_KIND"), t.get("REF_AMP"), t.get("REF_FREQ"), t.get("REF_TAU"))
            self._apply(self.config, spec)
            return
        fld = PARAMS[name][0]
        value: Any = t.get(name)
        if fld == "kind":
            value = {v: k for k, v in laws.KIND_NAMES.items()}[int(value)]
        self._apply(self.config.replace(**{fld: value}), self.reference_spec)

    # --- commands from the supervisor ---
    def command(self, name: str, args: list[float]) -> tuple[bool, str]:
        if name == "arm":
            if args[0] >= 0.5:
                if self.estop:
                    return False, "arm refused: e-stop latched (reset first)"
                self.armed = True
                self.reason = R_NONE
                return True, "armed"
            self.disarm(R_DISARMED)
            return True, "disarmed"
        if name == "estop":
            self.estop = True
            self.disarm(R_ESTOP)
            return True, "emergency stop"
        if name == "reset":
            self.estop = False
            self.state[:] = 0.0
            self.k0 = None
            return True, "reset"
        if name == "start":
            self.mode = MODE_LOCKSTEP if args[0] >= 0.5 else MODE_RUNNING
            return True, "started"
        if name == "stop":
            self.mode = MODE_IDLE
            self.disarm(R_DISARMED)
            return True, "stopped"
        return False, f"unsupported command {name}"

    def heartbeat_status(self) -> Safety:
        """What the HEARTBEAT says (read on the link thread: plain attribute reads only)."""
        protected = self.reason not in (R_NONE, R_DISARMED)
        return Safety(armed=self.armed and not self.estop, active=self.armed and self.mode != MODE_IDLE,
                      fault=protected, emergency=self.estop, custom_mode=self.mode)

    def disarm(self, reason: int) -> None:
        if self.armed:
            self.events.append(NodeEvent(EventCode.DISARMED, f"disarmed: {REASONS[reason]} at sample {self.k}", self.k,
                                         {"reason": reason}))
        self.armed = False
        self.reason = R_ESTOP if self.estop else reason  # a latched E-stop stays the reason until reset

    # --- real-time path ---
    def _ref(self, n: int) -> np.ndarray:
        blk = self._ref_block
        if not self._ref_start <= n < self._ref_start + blk.shape[0]:
            start = self._ref_start + blk.shape[0] if blk.shape[0] else 0
            if n >= start + 4096 or n < start:  # a jump: restart generation there
                start = n
            count = n - start + 1024
            period = self.config.period
            self._ref_block = self.reference.block((start + np.arange(count)) * period)
            self._ref_start = start
            blk = self._ref_block
        return blk[n - self._ref_start]

    def on_lvdt(self, values: dict[str, float], now: float) -> can.Message:
        """One control step for an accepted LVDT frame; returns the command frame."""
        raw = int(values["Sample"])
        self.k = self.clock.update(raw)
        self.last_lvdt_time = now
        y = float(values["Position"])
        lo, hi = self.position_range
        if not lo <= y <= hi:  # no physical reading: answered (echoed) without motion, never fed to the law
            self.out_of_range += 1
            self.last_cmd = 0.0
            self.commands_sent += 1
            self._answer = (0, raw, 0.0)
            return self._cmd_tx.frame(0, raw, 0.0)
        if self.k0 is None:
            self.k0 = self.k
        n = self.k - self.clock.origin  # events are keyed to the run's own samples
        if 0 <= self.schedule.next_sample <= n:
            for ev in self.schedule.due(n):
                self.apply_event(ev)
        with self._lock:
            p, g, step = self.p, self.g, self.step
            if isinstance(self.reference, Streamed):
                self.reference.at(self.k)
                ref = self.reference.block(np.array([(self.k - self.k0) * self.config.period]))[0]
            else:
                ref = self._ref(self.k - self.k0)
        self.last_ref = float(ref[0])
        u = step(self.state, p, g, y, ref, self.internals)
        self.saturated = self.state[laws.S_SAT] > 0.0
        if abs(self.internals[0]) > self.config.soft_limit_m and self.armed:
            self.disarm(R_SOFT_LIMIT)
        drive = self.armed and self.mode != MODE_IDLE and not self.estop and values.get("SensorOK", 1) == 1
        if not drive or not math.isfinite(u):
            u = 0.0
        self.last_cmd = u
        self.commands_sent += 1
        self._answer = (1 if drive else 0, raw, u)
        return self._cmd_tx.frame(*self._answer)

    def repeat_answer(self) -> can.Message | None:
        """The command already computed for the last sample, for the plant's re-send of it (a
        lockstep recovery): the same signals, the next alive counter; nothing is computed again."""
        if self._answer is None:
            return None
        self.answers_repeated += 1
        return self._cmd_tx.frame(*self._answer)

    def apply_event(self, ev: ScheduledEvent) -> None:
        """A scheduled parameter change or fault, at the LVDT sample it names."""
        if ev.action == "set_param":
            error = self.params.set(ev.name, ev.value)
            if error is not None:
                self.events.append(scheduled(EventCode.EVENT_REFUSED, ev, f"event refused: {error}"))
                return
        elif ev.name == "silence":
            self.silent = ev.action == "fault"
        self.events.append(scheduled(EventCode.EVENT_APPLIED, ev, ev.tag()))

    def zero_command(self) -> can.Message:
        """Sent after an LVDT timeout: nothing fresh to act on, so the motor is told to stop."""
        return self._cmd_tx.frame(0, self.clock.last_raw or 0, 0.0)

    def check_lvdt_timeout(self, now: float) -> bool:
        if self.armed and self.mode == MODE_RUNNING and self.last_lvdt_time is not None:
            if now - self.last_lvdt_time > self.lvdt_timeout_s:
                if self.reason != R_LVDT_TIMEOUT:
                    self.events.append(NodeEvent(EventCode.LVDT_TIMEOUT, f"LVDT timeout after sample {self.k}", self.k,
                                                 {"timeout_s": self.lvdt_timeout_s}))
                self.reason = R_LVDT_TIMEOUT
                return True
        if self.reason == R_LVDT_TIMEOUT and self.last_lvdt_time is not None and now - self.last_lvdt_time <= self.lvdt_timeout_s:
            self.reason = R_NONE
        return False

    def on_bench_command(self, values: dict[str, float]) -> None:
        """EHA_BenchCommand: the bus's arm, disarm and E-stop, acted on once per Sequence. Arm also
        starts a node nobody started (a board without MAVLink); EStop latches (a later Arm is refused)."""
        sequence, command = int(values["Sequence"]), int(values["Command"])
        if int(values["Target"]) not in (TARGET_ALL, TARGET_CONTROLLER) or sequence == self.bench_sequence:
            return
        self.bench_sequence = sequence
        if command == BENCH_ARM:
            ok, text = self.command("arm", [1.0])
            if ok and self.mode == MODE_IDLE:
                self.mode = MODE_RUNNING
            if not ok:
                self.events.append(NodeEvent(EventCode.COMMAND_REFUSED, f"EHA_BenchCommand {text}", self.k))
        elif command == BENCH_DISARM:
            self.command("arm", [0.0])
        elif command == BENCH_ESTOP:
            self.command("estop", [])

    def on_other(self, name: str, values: dict[str, float]) -> None:
        if name == "EHA_BenchCommand":
            self.on_bench_command(values)
            return
        if name == "EHA_PositionDemand":
            if isinstance(self.reference, Streamed):
                # demands come ahead of the last LVDT sample (before the first, the plant counts from 0)
                self.reference.feed(self.clock.nearest(int(values["Sample"])), float(values["Demand"]))
            return
        if name == "EHA_Pressures":
            self.pressures = (values["PressureA"], values["PressureB"])
        elif name == "EHA_PlantStatus":
            self.plant_status = values

    def status_frame(self) -> can.Message:
        rejected = self.receiver.rejected()
        return self.codec.encode("EHA_ControllerStatus", {
            "Mode": self.mode, "Armed": int(self.armed), "Saturated": int(self.saturated),
            "EstimatorHealthy": int(self.state[laws.S_NAN] == 0), "EStop": int(self.estop),
            "Reason": self.reason, "ControllerType": laws.KIND_NAMES[self.config.kind],
            "Rejected": rejected & 0xFFFF,
        })

    def counters(self) -> dict[str, Any]:
        demand = ({"received": self.reference.received, "late": self.reference.late}
                  if isinstance(self.reference, Streamed) else None)
        return {"rx": self.receiver.summary(), "commands_sent": self.commands_sent, "demand": demand,
                "answers_repeated": self.answers_repeated, "lvdt_out_of_range": self.out_of_range,
                "nonfinite_commands": int(self.state[laws.S_NAN]), "reason": REASONS[self.reason],
                "armed": self.armed, "estop": self.estop, "samples": self.k}
