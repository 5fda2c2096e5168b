"""The counterpart of a controller board: conform plays the plant (EHA_LVDT, paced by the
answers as in lockstep) and the bench (EHA_BenchCommand), one phase per group of clauses.

A phase sends samples and keeps what came back; the clauses are judged at the end from what the
link kept, so a board that fails one clause still gets measured on the others.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from bench.nodes.arming import BenchCommander
from bench.tools.conform.clauses import ANSWER_TIMEOUT_S, RESENDS, Outcome, Result, clause
from bench.tools.conform.link import Heard, Link

POSITION_M = -0.002  # the reading sent: off the reference, so an armed law commands motion
FAR_M = 0.5  # beyond the DBC's +-0.1 m
INT32_MIN_M = -(2**31) * 1e-8  # the raw extreme of EHA_LVDT.Position
REFUSAL_WAIT_S = 0.3  # how long a frame that must not be answered is watched
GIVE_UP_AFTER = 3  # samples unanswered in a row: the board is taken as silent, later samples get one short try
SILENT_WAIT_S = 0.05


@dataclass
class Answer:
    sample: int
    values: dict[str, float] | None  # the command echoing the sample, None: unanswered
    latency_s: float
    tries: int

    @property
    def drives(self) -> bool:
        return self.values is not None and self.values["Enable"] == 1 and self.values["SpeedCmd"] != 0.0


@dataclass
class ControllerProbe:
    link: Link
    commander: BenchCommander
    answer_timeout_s: float = ANSWER_TIMEOUT_S
    resends: int = RESENDS
    k: int = 0  # the next sample
    sent_raw: set[int] = field(default_factory=set)
    current: int = -1  # the raw sample whose answer is awaited
    answers: dict[str, list[Answer]] = field(default_factory=dict)  # per phase
    wrong_echo: list[str] = field(default_factory=list)
    unanswered_run: int = 0  # samples unanswered in a row

    def lvdt(self, sample: int, position: float = POSITION_M, ok: int = 1, repeat: int = 0,
             corrupt: bool = False) -> None:
        raw = sample & 0xFFFF
        self.sent_raw.add(raw)
        self.current = raw
        self.link.send("EHA_LVDT", {"Sample": raw, "SensorOK": ok, "Repeat": repeat, "Position": position}, corrupt)

    def _await(self, raw: int, timeout: float) -> Heard | None:
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            h = self.link.poll(left)
            if h is None or h.values is None or h.name != "EHA_MotorSpeedCmd":
                continue
            echo = int(h.values["EchoSample"])
            safe = h.values["Enable"] == 0 and h.values["SpeedCmd"] == 0.0
            if echo not in self.sent_raw or (not safe and echo != self.current):
                self.wrong_echo.append(f"sent {self.current}, got echo {echo} (Enable {int(h.values['Enable'])})")
            if echo == raw:
                return h
        return None

    def ask(self, phase: str, position: float = POSITION_M, ok: int = 1, tries: int | None = None,
            wait: float | None = None) -> Answer:
        """One new sample, re-sent (Repeat = 1) as the plant does until answered or out of tries."""
        tries = self.resends + 1 if tries is None else tries
        wait = self.answer_timeout_s / (self.resends + 1) if wait is None else wait
        if self.unanswered_run >= GIVE_UP_AFTER:  # a silent board: the suite still ends in seconds
            tries, wait = 1, min(wait, SILENT_WAIT_S)
        k, t0 = self.k, time.monotonic()
        self.k += 1
        got = None
        for attempt in range(tries):
            self.lvdt(k, position, ok, repeat=int(attempt > 0))
            got = self._await(k & 0xFFFF, wait)
            if got is not None:
                break
        a = Answer(k, got.values if got else None, time.monotonic() - t0, attempt + 1)
        self.unanswered_run = 0 if got is not None else self.unanswered_run + 1
        self.answers.setdefault(phase, []).append(a)
        return a

    def run_for(self, phase: str, n: int, seconds: float) -> None:
        """At least n samples and at least `seconds` (a status frame has time to come)."""
        end = time.monotonic() + seconds
        for _ in range(n):
            self.ask(phase)
        while time.monotonic() < end:
            self.ask(phase)

    def resend_same(self, count: int) -> tuple[int, list[str]]:
        """Answered samples re-sent with Repeat = 1: the answer must be the one already given."""
        bad: list[str] = []
        for _ in range(count):
            first = self.ask("armed")
            if first.values is None:
                bad.append(f"sample {first.sample}: not answered at all")
                continue
            self.lvdt(first.sample, repeat=1)
            again = self._await(first.sample & 0xFFFF, self.answer_timeout_s / (self.resends + 1))
            keys = ("Enable", "SpeedCmd", "EchoSample")
            if again is None or any(again.values[x] != first.values[x] for x in keys):  # type: ignore[index]
                got = "no answer" if again is None else {x: again.values[x] for x in keys}  # type: ignore[index]
                bad.append(f"sample {first.sample}: first {({x: first.values[x] for x in keys})}, re-send {got}")
        return len(bad), bad

    def refused(self, phase: str, **kw: float) -> int:
        """A sample that must command no motion: driving answers to it (unanswered is fine)."""
        a = self.ask(phase, tries=1, wait=REFUSAL_WAIT_S, **kw)
        self.ask("armed")  # a good sample after it: the board goes on
        return int(a.drives)

    def bad_crc(self) -> tuple[int, int]:
        """(answers to an LVDT with a broken CRC, whether its good copy then went unanswered)."""
        k = self.k
        self.k += 1
        self.lvdt(k, corrupt=True)
        answered = self._await(k & 0xFFFF, REFUSAL_WAIT_S) is not None
        self.k = k  # the same sample again, intact (a fresh alive counter)
        return int(answered), int(self.ask("armed").values is None)

    def lost(self) -> int:
        """A sample never sent (lost on the bus): the next one must be answered."""
        self.k += 1
        return int(self.ask("armed").values is None)


def _status(link: Link, since: float, signal: str) -> list[float]:
    return [h.values[signal] for h in link.of("EHA_ControllerStatus", since)]  # type: ignore[index]


def probe(link: Link, commander: BenchCommander, wait_s: float) -> list[Result]:
    """Every controller clause, in the order docs/devices.md states them."""
    c = lambda cid: clause("controller", cid)  # noqa: E731 - a short name for the table below
    p = ControllerProbe(link, commander)
    results: list[Result] = []
    first = link.poll(wait_s)
    heard = 0 if first is None else 1
    results.append(c("heard").judge(heard, f"first frame after {first.t - link.t0:.2f} s ({first.name})" if first
                                    else f"nothing from the controller within {wait_s:g} s; probing anyway"))
    t_unarmed = time.monotonic()
    a0 = p.ask("unarmed")
    results.append(c("first_answer").judge(
        a0.latency_s if a0.values is not None else None,
        f"sample 0 answered after {a0.latency_s * 1000:.1f} ms, {a0.tries} send(s)" if a0.values is not None
        else f"sample 0 not answered within {p.answer_timeout_s:g} s ({a0.tries} sends)"))
    p.run_for("unarmed", 20, 0.3)
    unarmed = p.answers["unarmed"]
    armed_status = sum(v == 1 for v in _status(link, t_unarmed, "Armed"))
    driving = sum(a.drives or (a.values is not None and a.values["Enable"] == 1) for a in unarmed)
    results.append(c("unarmed_safe").judge(driving + armed_status,
                                           f"{driving} of {len(unarmed)} answers before Arm had Enable = 1; "
                                           f"{armed_status} status frames said Armed = 1"))
    commander.send("arm")
    t_armed = time.monotonic()
    p.run_for("armed", 50, 0.4)
    armed = [a for a in p.answers["armed"] if a.values is not None]
    enabled = sum(a.values["Enable"] == 1 for a in armed)  # type: ignore[index]
    said = any(v == 1 for v in _status(link, t_armed, "Armed"))
    results.append(c("arm").judge(enabled if said else 0,
                                  f"{enabled} of {len(armed)} answers after Arm had Enable = 1; status Armed = 1 "
                                  f"{'seen' if said else 'never seen'}"))
    n_bad, why = p.resend_same(10)
    results.append(c("resend_same").judge(n_bad, "; ".join(why[:3]) or "10 re-sends, each answered as the first"))
    far = p.refused("range", position=FAR_M) + p.refused("range", position=INT32_MIN_M)
    results.append(c("range_refused").judge(far, f"{far} of 2 out-of-range readings ({FAR_M} m, {INT32_MIN_M:.8f} m) "
                                            "answered with Enable = 1 and a speed"))
    fault = sum(p.refused("sensor", ok=0) for _ in range(3))
    results.append(c("sensor_fault_refused").judge(fault, f"{fault} of 3 SensorOK = 0 readings answered with motion"))
    crc = [p.bad_crc() for _ in range(3)]
    results.append(c("bad_crc_ignored").judge(sum(x for x, _ in crc), f"{sum(x for x, _ in crc)} of 3 LVDT frames "
                                              "with a broken CRC answered"))
    lost = sum(p.lost() for _ in range(3))
    unanswered_good = sum(y for _, y in crc)
    results.append(c("lost_frame_recovery").judge(lost + unanswered_good,
                                                  f"{lost} of 3 samples after a lost one unanswered; {unanswered_good} "
                                                  "of 3 intact copies after a broken CRC unanswered"))
    commander.send("disarm")
    t_disarm = time.monotonic()
    p.run_for("disarmed", 20, 0.3)
    moving = sum(a.drives or (a.values is not None and a.values["Enable"] == 1) for a in p.answers["disarmed"])
    still = sum(v == 1 for v in _status(link, t_disarm + 0.15, "Armed"))
    results.append(c("disarm").judge(moving + still, f"{moving} answers after Disarm had Enable = 1; {still} status "
                                     "frames 150 ms on still said Armed = 1"))
    commander.send("arm")
    p.run_for("rearmed", 5, 0.0)
    commander.send("estop")
    t_estop = time.monotonic()
    p.run_for("estop", 10, 0.3)
    commander.send("arm")  # refused: the E-stop latches
    p.run_for("estop", 10, 0.3)
    moving = sum(a.drives or (a.values is not None and a.values["Enable"] == 1) for a in p.answers["estop"])
    latched = any(v == 1 for v in _status(link, t_estop, "EStop"))
    results.append(c("estop").judge(moving + (0 if latched else 1),
                                    f"{moving} answers after EStop (and an Arm after it) had Enable = 1; status "
                                    f"EStop = 1 {'seen' if latched else 'never seen'}"))
    every = [a for phase in ("unarmed", "armed", "disarmed", "rearmed", "estop") for a in p.answers.get(phase, [])]
    missing = [a.sample for a in every if a.values is None]
    worst = max((a.latency_s for a in every if a.values is not None), default=0.0)
    results.append(c("answer_window").judge(len(missing), f"{len(every) - len(missing)} of {len(every)} samples "
                                            f"answered, slowest {worst * 1000:.1f} ms"
                                            + (f"; unanswered e.g. {missing[:5]}" if missing else "")))
    results += common(link, "controller", "EHA_ControllerStatus")
    results.append(c("echo").judge(len(p.wrong_echo), "; ".join(p.wrong_echo[:3]) or
                                   f"{len(link.of('EHA_MotorSpeedCmd'))} commands, each echoing the sample it answers"))
    if not link.of("EHA_MotorSpeedCmd"):  # a board that never commanded passes no clause by saying nothing
        return [r if r.clause.id in ("heard", "status_cycle") or r.outcome is Outcome.FAIL else
                r.clause.judge(None, f"no valid EHA_MotorSpeedCmd at all: nothing to judge ({r.evidence})")
                for r in results]
    return results


def common(link: Link, side: str, status: str, since: float = 0.0) -> list[Result]:
    """The clauses every device has: E2E on each frame, the alive counter, the status cycle (from `since`)."""
    n_crc, by_crc = link.e2e_faults()
    n_ctr, by_ctr = link.counter_anomalies()
    gap, n_status = link.max_gap(status, since)
    total = len(link.heard)
    return [
        clause(side, "e2e_crc").judge(n_crc, f"{n_crc} of {total} frames failed: {by_crc}" if n_crc
                                      else f"{total} frames, all pass P01"),
        clause(side, "e2e_counter").judge(n_ctr, f"{n_ctr} counter steps other than +1: {by_ctr}" if n_ctr
                                          else "every ID's alive counter stepped +1"),
        clause(side, "status_cycle").judge(gap, f"{n_status} {status} frames, largest gap "
                                           + (f"{gap * 1000:.0f} ms" if gap is not None else "n/a")),
    ]
