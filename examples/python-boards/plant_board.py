"""An example plant board: Table 1's pump and piston, every frame E2E-protected.

The piston moves at cp / area times the commanded motor speed (1.591e-6 m^3/rad over 5.58e-3 m^2,
clamped at 178 rad/s), integrated once per I/O period. Each period it sends EHA_LVDT (sample,
position) and EHA_MotorSpeed; EHA_PlantStatus every 100 ms.

- real time (`--mode realtime`, a rig): streams from power-up on its own clock, whatever the bench
  does; it holds the last command whose echo is a sample it sent. A `--fault` counts its seconds
  from the first command (the bench engaged), so a board started early misbehaves in the run.
- lockstep (`--mode lockstep`): starts when it sees the controller in lockstep (EHA_ControllerStatus
  Mode = 2), advances one period per answer echoing the sample, re-sends an unanswered sample
  (Repeat = 1) every timeout / 4 and gives up after `--answer-timeout-s` (exit 3).

    python plant_board.py --mode realtime --channel 239.74.163.2 --port 43113 [--fault silent-after=3|...]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import can
from eha_board import INT32_MIN, Fault, Frames, add_bus_options, open_bus, parse_fault, stop_on_signals

FAULTS = ("bad-crc", "silent-after", "stuck-counter", "sample-jump", "out-of-range", "nan")
GAIN = 1.591e-6 / 5.58e-3  # piston m/s per motor rad/s
OMEGA_MAX = 178.0
JUMP = 50  # samples skipped by `sample-jump`
SILENT_EXIT = 3


class Plant:
    def __init__(self, args: argparse.Namespace) -> None:
        self.frames, self.fault, self.period = Frames(args.dbc), args.fault, 1.0 / args.io_hz
        self.io_hz = args.io_hz
        self.x = 0.0
        self.done = 0  # periods integrated
        self.sample = 0
        self.omega = 0.0
        self.overruns = 0
        self.jumped = False
        self.engaged_at: int | None = None  # the period of the first command: faults count from there

    def _active(self, name: str) -> bool:
        since = 0 if self.engaged_at is None else self.done - self.engaged_at
        return self.fault.name == name and self.engaged_at is not None and self.fault.active(since, self.io_hz)

    def on_command(self, v: dict[str, float], sent: int) -> bool:
        """Take a command answering a sample sent no longer than 100 samples ago; True if it
        answers `sent` exactly (lockstep's step)."""
        age = (sent - int(v["EchoSample"])) % 65536
        if age > 100:
            return False
        self.engaged_at = self.done if self.engaged_at is None else self.engaged_at
        speed = float(v["SpeedCmd"]) if v["Enable"] else 0.0
        self.omega = max(-OMEGA_MAX, min(OMEGA_MAX, speed))
        return age == 0

    def step(self) -> None:
        self.x += GAIN * self.omega * self.period
        self.done += 1
        if self._active("stuck-counter"):
            return
        jump = JUMP if self._active("sample-jump") and not self.jumped else 0
        self.jumped = self.jumped or jump > 0
        self.sample = (self.sample + 1 + jump) % 65536

    def lvdt(self, repeat: bool = False) -> can.Message:
        raw = {"Position": INT32_MIN} if self._active("nan") else \
            {"Position": 50_000_000} if self._active("out-of-range") else None
        return self.frames.encode("EHA_LVDT", {"SensorOK": 1, "Repeat": int(repeat), "Sample": self.sample,
                                               "Position": self.x}, raw=raw, bad_crc=self._active("bad-crc"))

    def others(self) -> list[can.Message]:
        out = [self.frames.encode("EHA_MotorSpeed", {"Sample": self.sample, "Speed": self.omega})]
        if self.done % max(1, round(0.1 * self.io_hz)) == 0:
            out.append(self.frames.encode("EHA_PlantStatus", {"Mode": 1, "FaultFlags": 0, "WatchdogState": 0,
                                                              "CmdRejected": 0, "Overruns": min(255, self.overruns)}))
        return out

    def silent(self) -> bool:
        return self._active("silent-after")


def realtime(plant: Plant, bus: can.BusABC, stop: list[bool], end: float) -> int:
    next_tick = time.monotonic()
    while not stop[0] and time.monotonic() < end:
        if not plant.silent():
            for msg in (plant.lvdt(), *plant.others()):
                bus.send(msg)
        next_tick += plant.period
        while (left := next_tick - time.monotonic()) > 0:
            frame = bus.recv(left)
            got = plant.frames.decode(frame) if frame is not None else None
            if got and got[0] == "EHA_MotorSpeedCmd":
                plant.on_command(got[1], plant.sample)
        if -left > 2 * plant.period:  # periods missed: counted, the clock resynchronised
            plant.overruns += 1
            next_tick = time.monotonic()
        plant.step()
    return 0


def lockstep(plant: Plant, bus: can.BusABC, stop: list[bool], end: float, timeout_s: float) -> int:
    while not stop[0]:  # the controller is started in lockstep before sample 0
        frame = bus.recv(0.1)
        got = plant.frames.decode(frame) if frame is not None else None
        if got and got[0] == "EHA_ControllerStatus" and int(got[1]["Mode"]) == 2:
            break
    while not stop[0] and time.monotonic() < end:
        if plant.silent():
            time.sleep(0.01)
            continue
        answered, tries = False, 0
        while not answered and tries <= 3 and not stop[0]:
            bus.send(plant.lvdt(repeat=tries > 0))
            for msg in plant.others() if tries == 0 else ():
                bus.send(msg)
            deadline = time.monotonic() + timeout_s / 4
            while not answered and (left := deadline - time.monotonic()) > 0:
                frame = bus.recv(left)
                got = plant.frames.decode(frame) if frame is not None else None
                answered = bool(got and got[0] == "EHA_MotorSpeedCmd" and plant.on_command(got[1], plant.sample))
            tries += 1
        if not answered:
            return SILENT_EXIT if not stop[0] else 0
        plant.step()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_bus_options(p)
    p.add_argument("--mode", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--fault", type=lambda s: parse_fault(s, FAULTS), default=Fault(),
                   help=f"misbehave: {', '.join(FAULTS)}; NAME=S from S seconds of samples on")
    p.add_argument("--answer-timeout-s", type=float, default=2.0, help="lockstep: give up on an unanswered sample")
    args = p.parse_args(argv)
    plant, stop = Plant(args), stop_on_signals()
    bus = open_bus(args)
    print("ready", flush=True)  # the bus is open: a bench may start
    end = time.monotonic() + args.duration_s if args.duration_s > 0 else math.inf
    try:
        if args.mode == "realtime":
            return realtime(plant, bus, stop, end)
        return lockstep(plant, bus, stop, end, args.answer_timeout_s)
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main())
