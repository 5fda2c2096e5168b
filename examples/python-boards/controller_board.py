"""An example controller board: answers every EHA_LVDT with an EHA_MotorSpeedCmd echoing its sample.

A proportional law with velocity feed-forward on the piston (motor speed to piston speed is
cp / area = 1.591e-6 / 5.58e-3 m per rad), following EHA_PositionDemand when the bench streams
it, else the plan's `reference.kind = "seed"`: x_d = 0.01 (sin(pi t / 4) + sin(pi t / 20)) m,
t = (sample - first sample seen) / io_hz. Sends EHA_ControllerStatus every 10 ms and obeys
EHA_BenchCommand (arm, disarm, E-stop) when the DBC has it.

    python controller_board.py --channel 239.74.163.2 --port 43113 [--fault bad-crc|silent-after=3|...]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import can
from eha_board import INT32_MIN, Fault, Frames, add_bus_options, open_bus, parse_fault, stop_on_signals

FAULTS = ("bad-crc", "silent-after", "wrong-echo", "stuck-counter", "nan", "out-of-range")
GAIN = 1.591e-6 / 5.58e-3  # piston m/s per motor rad/s (Table 1: cp / area)
OMEGA_MAX = 178.0  # rad/s


def seed(t: float) -> tuple[float, float]:
    """The seed reference and its rate at t seconds."""
    x = v = 0.0
    for w in (0.25 * math.pi, 0.05 * math.pi):
        x += 0.01 * math.sin(w * t)
        v += 0.01 * w * math.cos(w * t)
    return x, v


class Board:
    def __init__(self, args: argparse.Namespace) -> None:
        self.frames = Frames(args.dbc)
        self.io_hz, self.kp, self.fault = args.io_hz, args.kp, args.fault
        self.armed, self.estop = not args.wait_arm, False
        self.k0: int | None = None
        self.demand: tuple[int, float] | None = None
        self.last: tuple[int, float] | None = None  # (sample, command) answered last: a re-send gets it again

    def on_frame(self, name: str, v: dict[str, float]) -> list[can.Message]:
        if name == "EHA_BenchCommand" and int(v["Target"]) in (0, 1):
            cmd = int(v["Command"])
            self.estop = self.estop or cmd == 2
            self.armed = cmd == 1 and not self.estop
        elif name == "EHA_PositionDemand":
            self.demand = (int(v["Sample"]), float(v["Demand"]))
        elif name == "EHA_LVDT":
            return [self.answer(int(v["Sample"]), float(v["Position"]))]
        return []

    def answer(self, sample: int, y: float) -> can.Message:
        if self.last is not None and self.last[0] == sample:
            omega = self.last[1]  # a lockstep re-send: the command already computed
        else:
            self.k0 = sample if self.k0 is None else self.k0
            if self.demand is not None:
                x_ref, v_ref = self.demand[1], 0.0
            else:
                x_ref, v_ref = seed(((sample - self.k0) % 65536) / self.io_hz)
            omega = max(-OMEGA_MAX, min(OMEGA_MAX, (v_ref + self.kp * (x_ref - y)) / GAIN))
            self.last = (sample, omega)
        done = (sample - (self.k0 or 0)) % 65536
        f = self.fault if self.fault.active(done, self.io_hz) else Fault()
        enable = self.armed and not self.estop
        echo = (sample + 1000) % 65536 if f.name == "wrong-echo" else sample
        raw = {"SpeedCmd": INT32_MIN} if f.name == "nan" else {"SpeedCmd": 500_00000} if f.name == "out-of-range" else None
        return self.frames.encode("EHA_MotorSpeedCmd", {"Enable": int(enable), "EchoSample": echo,
                                                        "SpeedCmd": omega if enable else 0.0},
                                  raw=raw, bad_crc=f.name == "bad-crc", stuck_counter=f.name == "stuck-counter")

    def status(self) -> can.Message:
        return self.frames.encode("EHA_ControllerStatus", {
            "Mode": 1, "Armed": int(self.armed and not self.estop), "Saturated": 0, "EstimatorHealthy": 1,
            "EStop": int(self.estop), "Reason": 4 if self.estop else 0 if self.armed else 5, "ControllerType": 3,
            "Rejected": 0})

    def silent(self) -> bool:
        done = 0 if self.last is None or self.k0 is None else (self.last[0] - self.k0) % 65536
        return self.fault.name == "silent-after" and self.fault.active(done, self.io_hz)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_bus_options(p)
    p.add_argument("--fault", type=lambda s: parse_fault(s, FAULTS), default=Fault(),
                   help=f"misbehave: {', '.join(FAULTS)}; NAME=S from S seconds of samples on")
    p.add_argument("--kp", type=float, default=60.0, help="position gain, 1/s")
    p.add_argument("--wait-arm", action="store_true", help="start disarmed: Enable=0 until EHA_BenchCommand Arm")
    args = p.parse_args(argv)
    board, stop = Board(args), stop_on_signals()
    bus = open_bus(args)
    print("ready", flush=True)  # the bus is open: a bench may start
    end = time.monotonic() + args.duration_s if args.duration_s > 0 else math.inf
    next_status = 0.0
    try:
        while not stop[0] and time.monotonic() < end:
            frame = bus.recv(0.01)
            got = board.frames.decode(frame) if frame is not None else None
            out = board.on_frame(*got) if got else []
            if time.monotonic() >= next_status:
                out.append(board.status())
                next_status = time.monotonic() + 0.01
            for msg in out if not board.silent() else []:
                bus.send(msg)
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
