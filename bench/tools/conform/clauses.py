"""The contract of docs/devices.md as data: one clause per obligation, with its limit and unit.

The probes (bench/tools/conform/controller.py, bench/tools/conform/plant.py) measure; `judge` compares the
measurement with the clause's limit here, so a limit is stated once and printed with the result.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

ANSWER_TIMEOUT_S = 2.0  # the plant's lockstep answer timeout (plan key lockstep_timeout_s)
RESENDS = 3  # re-sends of an unanswered sample within it (plan key lockstep_repeats)
STATUS_GAP_FACTOR = 2.5  # a status frame may come this many cycles after the last one at most


class Outcome(str, Enum):
    PASS = "PASS"
    FAIL = "FAIL"
    SKIP = "SKIP"  # the clause does not apply to this device's mode (the evidence says why)


@dataclass(frozen=True)
class Clause:
    id: str
    side: str  # the device's side: controller or plant
    title: str
    limit: float  # the bound the measurement is held to
    unit: str
    bound: str  # "max": measured <= limit passes; "min": measured >= limit passes
    key: str = ""  # the plan key or DBC attribute the limit comes from ("" when fixed by the contract)

    def judge(self, measured: float | None, evidence: str) -> Result:
        if measured is None:
            return Result(self, Outcome.FAIL, None, evidence or "not measured: the device gave nothing to measure")
        ok = measured <= self.limit if self.bound == "max" else measured >= self.limit
        return Result(self, Outcome.PASS if ok else Outcome.FAIL, measured, evidence)

    def skip(self, why: str) -> Result:
        return Result(self, Outcome.SKIP, None, why)

    def wants(self) -> str:
        return f"{'<=' if self.bound == 'max' else '>='} {self.limit:g} {self.unit}".strip()


@dataclass(frozen=True)
class Result:
    clause: Clause
    outcome: Outcome
    measured: float | None
    evidence: str

    def as_dict(self) -> dict[str, object]:
        c = self.clause
        return {"clause": c.id, "title": c.title, "outcome": self.outcome.value, "measured": self.measured,
                "limit": c.limit, "bound": c.bound, "unit": c.unit, "key": c.key, "evidence": self.evidence}


def _c(side: str, cid: str, title: str, limit: float, unit: str, bound: str = "max", key: str = "") -> Clause:
    return Clause(cid, side, title, limit, unit, bound, key)


CONTROLLER = (
    _c("controller", "heard", "on the bus before the bench starts: a frame within the wait", 1.0, "frames", "min",
       "conform --wait-s"),
    _c("controller", "first_answer", "answers the first EHA_LVDT within the lockstep answer timeout", ANSWER_TIMEOUT_S,
       "s", key="lockstep_timeout_s"),
    _c("controller", "answer_window", "every sample answered within the answer timeout (re-sends included)", 0,
       "unanswered samples", key="lockstep_timeout_s, lockstep_repeats"),
    _c("controller", "e2e_crc", "every frame passes the AUTOSAR E2E P01 check (CRC, counter 0..14)", 0, "frames"),
    _c("controller", "e2e_counter", "alive counter +1 per frame of each ID (no repeat, skip or step back)", 0,
       "anomalies"),
    _c("controller", "echo", "a driving command echoes the sample it answers", 0, "wrong echoes"),
    _c("controller", "resend_same", "a re-sent sample (Repeat = 1) is answered with the same command", 0,
       "differing answers", key="lockstep_repeats"),
    _c("controller", "status_cycle", "EHA_ControllerStatus at least every 100 ms (no gap over 2.5 cycles)",
       0.1 * STATUS_GAP_FACTOR, "s", key="DBC GenMsgCycleTime 784"),
    _c("controller", "unarmed_safe", "not armed: answers with Enable = 0, SpeedCmd = 0, Armed = 0", 0,
       "driving answers"),
    _c("controller", "arm", "EHA_BenchCommand Arm: answers with Enable = 1, Armed = 1", 1, "armed answers", "min"),
    _c("controller", "range_refused", "an LVDT Position beyond the DBC range (0.5 m, INT32_MIN) commands no motion", 0,
       "driving answers", key="DBC EHA_LVDT.Position [-0.1, 0.1] m"),
    _c("controller", "sensor_fault_refused", "an LVDT with SensorOK = 0 commands no motion", 0, "driving answers"),
    _c("controller", "bad_crc_ignored", "an LVDT failing its CRC is never answered", 0, "answers"),
    _c("controller", "lost_frame_recovery", "after a lost sample the next one is answered", 0, "unanswered samples"),
    _c("controller", "disarm", "EHA_BenchCommand Disarm: Enable = 0, SpeedCmd = 0, Armed = 0", 0, "driving answers"),
    _c("controller", "estop", "EHA_BenchCommand EStop: no motion, EStop = 1, a later Arm refused", 0,
       "driving answers"),
)

PLANT = (
    _c("plant", "heard", "EHA_LVDT on the bus within the wait (a rig streams from power-up)", 1.0, "frames", "min",
       "conform --wait-s"),
    _c("plant", "lvdt_cycle", "real time: EHA_LVDT every I/O period (median interval within 20%)", 0.2,
       "relative error", key="plant.io_hz"),
    _c("plant", "sample_counter", "EHA_LVDT.Sample +1 per frame (no stuck, jumping or stepping-back counter)", 0,
       "anomalies"),
    _c("plant", "e2e_crc", "every frame passes the AUTOSAR E2E P01 check (CRC, counter 0..14)", 0, "frames"),
    _c("plant", "e2e_counter", "alive counter +1 per frame of each ID", 0, "anomalies"),
    _c("plant", "range", "every signal within its DBC range (Position +-0.1 m, speeds, pressures)", 0,
       "out-of-range values", key="DBC"),
    _c("plant", "status_cycle", "EHA_PlantStatus at least every 100 ms (no gap over 2.5 cycles)",
       0.1 * STATUS_GAP_FACTOR, "s", key="DBC GenMsgCycleTime 768"),
    _c("plant", "responds", "a positive SpeedCmd moves the piston positive, a negative one back", 2, "correct signs",
       "min"),
    _c("plant", "enable_0_holds", "Enable = 0 with a SpeedCmd: the piston stays (motion under 0.2 mm)", 2e-4, "m"),
    _c("plant", "bad_crc_ignored", "commands failing their CRC move nothing (motion under 0.2 mm)", 2e-4, "m"),
    _c("plant", "watchdog", "real time, commands stop: watchdog trips (WatchdogState 2) within 0.5 s, piston stops",
       0.5, "s", key="plant.watchdog_s"),
    _c("plant", "resends", "lockstep: an unanswered sample is re-sent (Repeat = 1, same Sample)", 1, "re-sends", "min",
       key="lockstep_timeout_s, lockstep_repeats"),
)

BY_SIDE = {"controller": CONTROLLER, "plant": PLANT}


def clause(side: str, cid: str) -> Clause:
    for c in BY_SIDE[side]:
        if c.id == cid:
            return c
    raise KeyError(f"conform clause: expected one of {[c.id for c in BY_SIDE[side]]}, got {cid!r}")
