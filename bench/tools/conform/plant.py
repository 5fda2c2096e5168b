"""The counterpart of a plant board (or a rig): conform plays the controller, answering each
EHA_LVDT with an EHA_MotorSpeedCmd that echoes it, one command per phase, and watches what the
piston does. Whether the plant runs in real time or lockstep is seen on the bus (a plant left
unanswered streams new samples, or re-sends the one it waits for).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

from bench.tools.conform.clauses import PLANT, Clause, Result, clause
from bench.tools.conform.controller import common
from bench.tools.conform.link import Heard, Link

SPEED_RAD_S = 20.0  # the probing motor speed: millimetres in a few tenths of a second on the chapter's pump
MOVED_M = 2e-4  # a response: more than this in a phase
SENSE_S = 0.8  # how long the plant is left unanswered to see its mode: over the 0.5 s after which the
# bench's own lockstep plant re-sends (lockstep_timeout_s 2.0 / (lockstep_repeats 3 + 1))


@dataclass
class PlantProbe:
    link: Link
    io_hz: float = 1000.0  # the plant's sample rate: a phase lasts its seconds in samples
    lvdt: list[Heard] = field(default_factory=list)  # every accepted LVDT, in order
    enable: int = 1
    speed: float = 0.0
    answer: bool = True
    corrupt_first: bool = False  # send a broken-CRC copy of each command (carrying `speed`) before a zero one

    def step(self, seconds: float) -> list[Heard]:
        """Answer every new LVDT sample as configured for `seconds` of the plant's own time (its
        samples: a lockstep plant runs as fast as it is answered), or three times that of wall time
        when samples stop coming; unanswered (a silence), `seconds` of wall time. The samples seen."""
        out: list[Heard] = []
        n = round(seconds * self.io_hz) if self.answer else None
        end = time.monotonic() + (3 * seconds + 1.0 if self.answer else seconds)
        first: int | None = None
        while (left := end - time.monotonic()) > 0:
            h = self.link.poll(left)
            if h is None or h.values is None or h.name != "EHA_LVDT":
                continue
            self.lvdt.append(h)
            out.append(h)
            if not self.answer:
                continue
            echo = int(h.values["Sample"])
            first = echo if first is None else first
            if self.corrupt_first:
                self.link.send("EHA_MotorSpeedCmd", {"EchoSample": echo, "Enable": 1, "SpeedCmd": self.speed}, True)
                self.link.send("EHA_MotorSpeedCmd", {"EchoSample": echo, "Enable": 1, "SpeedCmd": 0.0})
            else:
                self.link.send("EHA_MotorSpeedCmd", {"EchoSample": echo, "Enable": self.enable, "SpeedCmd": self.speed})
            if n is not None and (echo - first) % 65536 >= n:
                break
        return out

    def phase(self, seconds: float, enable: int = 1, speed: float = 0.0, answer: bool = True,
              corrupt_first: bool = False) -> float | None:
        """Position change over the phase (None: no LVDT in it)."""
        self.enable, self.speed, self.answer, self.corrupt_first = enable, speed, answer, corrupt_first
        seen = self.step(seconds)
        if not seen:
            return None
        before = self.lvdt[-len(seen) - 1] if len(self.lvdt) > len(seen) else seen[0]
        return seen[-1].values["Position"] - before.values["Position"]  # type: ignore[index]


def _sample_anomalies(lvdt: list[Heard], overruns: int) -> tuple[int, str]:
    """Stuck (same Sample, no Repeat), backwards and skipped samples; skips the plant itself
    reported as overruns (EHA_PlantStatus.Overruns rose by as many) are its stalls, not a fault."""
    stuck = back = skipped = 0
    for a, b in zip(lvdt, lvdt[1:], strict=False):
        d = (int(b.values["Sample"]) - int(a.values["Sample"])) % 65536  # type: ignore[index]
        if d == 0 and not b.values["Repeat"]:  # type: ignore[index]
            stuck += 1
        elif d > 32768:
            back += 1
        elif d > 1:
            skipped += d - 1
    unexcused = max(0, skipped - overruns)
    return stuck + back + unexcused, (f"{stuck} stuck, {back} backwards, {skipped} skipped "
                                      f"({overruns} overruns reported by the plant)")


def probe(link: Link, wait_s: float, io_hz: float) -> list[Result]:
    c = lambda cid: clause("plant", cid)  # noqa: E731 - a short name for the table below
    p = PlantProbe(link, io_hz)
    results: list[Result] = []
    first = None
    end = time.monotonic() + wait_s
    while first is None and (left := end - time.monotonic()) > 0:
        h = link.poll(left)
        first = h if h is not None and h.name == "EHA_LVDT" else None
    results.append(c("heard").judge(0 if first is None else 1,
                                    f"first EHA_LVDT after {first.t - link.t0:.2f} s" if first
                                    else f"no EHA_LVDT within {wait_s:g} s"))
    if first is None:
        return results + [x.judge(None, "the plant was never heard") for x in PLANT if x.id != "heard"]
    p.lvdt.append(first)
    _answer(p, first)  # a lockstep plant's answer window runs from its sample: answered at once
    t_hold = time.monotonic()
    p.phase(0.5)
    intervals = [b.t - a.t for a, b in zip(p.lvdt, p.lvdt[1:], strict=False) if b.t >= t_hold]
    seen = _sense(p)  # a sample just published, so a lockstep plant is far from giving up on it
    samples = {int(h.values["Sample"]) for h in seen}  # type: ignore[index]
    realtime = len(samples) > 3
    repeats = sum(1 for h in seen if h.values["Repeat"])  # type: ignore[index]
    mode = "real time" if realtime else "lockstep"
    if seen:
        _answer(p, seen[-1])
    t_run = time.monotonic()
    plus = p.phase(0.3, speed=SPEED_RAD_S)
    minus = p.phase(0.3, speed=-SPEED_RAD_S)
    p.phase(0.3)  # settle
    held = p.phase(0.3, enable=0, speed=SPEED_RAD_S)
    p.phase(0.2)
    crc = p.phase(0.3, speed=SPEED_RAD_S, corrupt_first=True)
    signs = int(plus is not None and plus > MOVED_M) + int(minus is not None and minus < -MOVED_M)
    results.append(c("responds").judge(signs, f"+{SPEED_RAD_S:g} rad/s for 0.3 s moved {_mm(plus)}, "
                                       f"-{SPEED_RAD_S:g} rad/s moved {_mm(minus)}"))
    results.append(c("enable_0_holds").judge(None if held is None else abs(held),
                                             f"Enable = 0 with +{SPEED_RAD_S:g} rad/s for 0.3 s moved {_mm(held)}"))
    results.append(c("bad_crc_ignored").judge(None if crc is None else abs(crc),
                                              f"broken-CRC commands of +{SPEED_RAD_S:g} rad/s (each followed by an "
                                              f"intact zero) for 0.3 s moved {_mm(crc)}"))
    if realtime:
        period = statistics.median(intervals) if intervals else None
        hz = 1.0 / period if period else 0.0
        results.append(c("lvdt_cycle").judge(_rel(period, intervals, io_hz), f"median interval "
                                             f"{period * 1000:.3f} ms ({hz:.0f} Hz, plan {io_hz:g} Hz) over "
                                             f"{len(intervals)} frames" if period else "no frames"))
        results.append(_watchdog(p, c("watchdog")))
        results.append(c("resends").skip("a real-time plant streams: nothing is re-sent"))
    else:
        results.append(c("lvdt_cycle").skip("lockstep: the plant is paced by the answers"))
        results.append(c("watchdog").skip("lockstep: a silent controller ends the plant's run (its answer timeout)"))
        results.append(c("resends").judge(repeats, f"{repeats} re-sends (Repeat = 1) of sample "
                                          f"{sorted(samples)} while unanswered for {SENSE_S:g} s"))
    overruns = [int(h.values["Overruns"]) for h in link.of("EHA_PlantStatus")]  # type: ignore[index]
    n, why = _sample_anomalies(p.lvdt, (overruns[-1] - overruns[0]) if overruns else 0)
    results.append(c("sample_counter").judge(n, f"{len(p.lvdt)} LVDT frames ({mode}): {why}"))
    bad = [(h.name, x) for h in link.heard for x in h.out_of_range]
    results.append(c("range").judge(len(bad), f"out of range: {bad[:4]}" if bad else
                                    f"{len(link.heard)} frames, every signal within its DBC range"))
    return results + common(link, "plant", "EHA_PlantStatus", t_run)  # lockstep: no status while unanswered


def _answer(p: PlantProbe, h: Heard) -> None:
    """The current command for one LVDT frame already taken from the bus."""
    p.link.send("EHA_MotorSpeedCmd", {"EchoSample": int(h.values["Sample"]), "Enable": p.enable,  # type: ignore[index]
                                      "SpeedCmd": p.speed})


def _sense(p: PlantProbe) -> list[Heard]:
    """Leave the plant unanswered for SENSE_S: a real-time one streams on, a lockstep one re-sends."""
    p.answer = False
    seen = p.step(SENSE_S)
    p.answer = True
    return seen


def _watchdog(p: PlantProbe, clause_: Clause) -> Result:
    """Drive, then go silent: the plant must report WatchdogState 2 and the piston must stop."""
    link = p.link
    p.phase(0.2, speed=SPEED_RAD_S)
    t_silent = time.monotonic()
    p.phase(0.6, answer=False)
    tail = p.phase(0.3, answer=False)
    trips = [h.t - t_silent for h in link.of("EHA_PlantStatus", t_silent) if h.values["WatchdogState"] == 2]  # type: ignore[index]
    p.phase(0.3)  # answered again: a plant with an automatic recovery resumes
    trip = trips[0] if trips else None
    moving = tail is None or abs(tail) > MOVED_M
    evidence = (f"WatchdogState 2 {trip:.2f} s after the last command" if trip is not None else
                "WatchdogState 2 never reported in 0.9 s of silence") + f"; piston moved {_mm(tail)} in its last 0.3 s"
    return clause_.judge(None if moving else trip, evidence)


def _rel(period: float | None, intervals: list[float], io_hz: float) -> float | None:
    """|median interval - 1/io_hz| * io_hz (io_hz is the plan's: it is not on the bus)."""
    if not period or len(intervals) < 10:
        return None
    return abs(period * io_hz - 1.0)


def _mm(x: float | None) -> str:
    return "n/a (no LVDT)" if x is None else f"{x * 1000:+.3f} mm"
