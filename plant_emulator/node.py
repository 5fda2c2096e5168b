"""The plant as a CAN node: command checks, watchdog, sensors, frames. No clock, no loop.

The runner (runner.py) owns time; this class turns frames into a held command and the
simulated state into frames, and is the same in real time and in lockstep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
import numpy as np

from plant_emulator import model, sensors
from plant_emulator.errors import PlantError
from plant_emulator.params import PlantParams
from protocols import compiled_frames, faults
from protocols.codec import Codec, Receiver
from protocols.compiled_frames import FrameSender
from protocols.nodeevents import EventCode, NodeEvent, scheduled
from protocols.runtime.mavlink.component import Safety
from protocols.schedule import Schedule, ScheduledEvent
from protocols.telemetry import PLANT_COLUMNS

# FaultFlags bits (protocols/eha.dbc)
F_WATCHDOG, F_END_STOP, F_RELIEF, F_CAVITATION, F_BAD_COMMAND, F_SENSOR, F_OVERRUN = (1 << i for i in range(7))
MODE_IDLE, MODE_REALTIME, MODE_LOCKSTEP, MODE_FAULT = range(4)
WD_OK, WD_WAITING, WD_TRIPPED = range(3)

TELEMETRY_COLUMNS = PLANT_COLUMNS  # the shared schema, protocols/telemetry.py
CMD_LIMIT = 200.0  # rad/s, the DBC's declared range


@dataclass
class PlantRates:
    io_hz: float = 1000.0
    substeps: int = 10
    speed_hz: float = 100.0
    pressure_hz: float = 100.0
    status_hz: float = 10.0

    def every(self, hz: float) -> int:
        """Publish every N samples (0 = never)."""
        return 0 if hz <= 0 else max(1, round(self.io_hz / hz))


@dataclass
class CommandStats:
    accepted: int = 0
    rejected_range: int = 0
    rejected_echo: int = 0  # echoes a sample not yet published or too old
    clamped: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class WatchdogConfig:
    timeout_s: float = 0.05  # this VM stalls ~21 ms every ~30 s; 20 ms would trip falsely
    recovery: str = "auto"  # "auto": resume on valid commands; "latch": stay zero until reset


class PlantNode:
    def __init__(self, params: PlantParams, rates: PlantRates, seed: int = 0,
                 watchdog: WatchdogConfig | None = None, echo_window: int = 64,
                 schedule: Schedule | None = None, first_sample: int = 0) -> None:
        self.params = params
        self.p = params.as_array()
        self.rates = rates
        self.codec = Codec()
        self.receiver = Receiver(self.codec, accept=frozenset({"EHA_MotorSpeedCmd", "EHA_ControllerStatus"}),
                                 decoders=compiled_frames.decoders(self.codec, ("EHA_MotorSpeedCmd",)))
        self._lvdt_tx = FrameSender(self.codec, "EHA_LVDT", ("SensorOK", "Repeat", "Sample", "Position"))
        self.own_ids = self.codec.ids_sent_by("Plant")
        self.listen_ids = frozenset(self.codec.spec(n).frame_id for n in ("EHA_MotorSpeedCmd", "EHA_ControllerStatus"))
        self.watchdog = watchdog or WatchdogConfig()
        self.state = model.initial_state(params.p0)
        self.work = model.new_work()
        self.h = 1.0 / rates.io_hz / rates.substeps
        self.kernels = model.jit_kernels()
        self.cmds = np.zeros(rates.substeps)
        if not 0 <= first_sample < 2**48:  # telemetry carries the index as float64 in memory: exact below 2**53
            raise PlantError(f"--first-sample: expected 0 to 2**48 - 1, got {first_sample}")
        self.first_sample = first_sample
        self.sample = first_sample  # unwrapped sample counter (the frame carries it mod 65536)
        self.t = 0.0  # the run's own time: from the first sample, whatever its index
        self.held_cmd = 0.0
        self.last_echo = -1
        self.last_valid_cmd_time: float | None = None
        self.wd_state = WD_WAITING
        self.fault_flags = 0
        self.mode = MODE_IDLE
        self.cmd_stats = CommandStats()
        self.nonfinite_rejected = 0
        self.echo_window = echo_window
        self.f_ex = 0.0
        self.overruns = 0
        self.periods_swallowed = 0  # real time: periods a stall swallowed, integrated but never sent
        self.events: list[NodeEvent] = []  # rare: appended off the common path
        sp = params.sensors
        self._sp = tuple(sensors.sensor_array(sp).tolist())  # Python floats: the same IEEE arithmetic, no numpy scalars
        self._noise_lvdt = sensors.NoiseSource(seed, sensors.STREAM_LVDT)
        self._noise_pa = sensors.NoiseSource(seed, sensors.STREAM_PA)
        self._noise_pb = sensors.NoiseSource(seed, sensors.STREAM_PB)
        self._noise_enc = sensors.NoiseSource(seed, sensors.STREAM_ENC)
        self._lvdt_hist = [0.0] * sp.lvdt_delay_samples  # delay line; empty = no delay
        self.lvdt_published = 0
        self.lvdt_repeats = 0  # lockstep re-sends of a sample whose answer did not come in time
        self.recoveries = 0  # samples answered after a re-send
        self._lvdt_values: tuple[int, int, float] = (0, 0, 0)  # the last LVDT frame's SensorOK, Sample, Position
        self.overrides: dict[str, float] = {}  # fault injection: lvdt_stuck, lvdt_offset, speed_limit, ...
        self.schedule = schedule or Schedule([])
        self._noise_fault = sensors.NoiseSource(seed, sensors.STREAM_FAULT)
        self.last_lvdt = 0.0
        self._every_speed = rates.every(rates.speed_hz)
        self._every_pressure = rates.every(rates.pressure_hz)
        self._every_status = rates.every(rates.status_hz)
        # compile the kernels now, not on the first real-time period
        self.kernels.rk4_substeps(0.0, self.state.copy(), self.cmds.copy(), 0.0, self.h, self.p, self.work.copy())
        self.kernels.friction(0.0, 0.0, self.p)

    # --- commands ---
    def on_frame(self, msg: can.Message, now: float) -> float | None:
        """Returns the accepted command (rad/s), or None. Never raises on bad input."""
        got = self.receiver.receive(msg)
        if got is None:
            return None
        name, values, verdict = got
        if name != "EHA_MotorSpeedCmd":
            return None
        echo = int(values["EchoSample"])
        # the echo must answer a sample already published, within the window
        age = (self.sample - echo) % 65536
        if age > self.echo_window:
            self.cmd_stats.rejected_echo += 1
            self.fault_flags |= F_BAD_COMMAND
            return None
        w = float(values["SpeedCmd"])
        if not math.isfinite(w):
            self.cmd_stats.rejected_range += 1
            self.fault_flags |= F_BAD_COMMAND
            return None
        if abs(w) > CMD_LIMIT:
            self.cmd_stats.clamped += 1
            self.fault_flags |= F_BAD_COMMAND
            w = math.copysign(CMD_LIMIT, w)
        if not values["Enable"]:
            w = 0.0
        self.cmd_stats.accepted += 1
        self.last_echo = (self.sample - age)
        self.last_valid_cmd_time = now
        if self.wd_state == WD_TRIPPED and self.watchdog.recovery == "latch":
            return None
        if self.wd_state != WD_OK:
            if self.wd_state == WD_TRIPPED:
                self.events.append(NodeEvent(EventCode.WATCHDOG_RECOVERED, f"watchdog recovered at sample {self.sample}",
                                             self.sample))
            self.wd_state = WD_OK
            self.fault_flags &= ~F_WATCHDOG
        self.held_cmd = w
        return w

    def check_watchdog(self, now: float) -> bool:
        """True when the watchdog trips now: the held command is forced to zero."""
        if self.wd_state == WD_TRIPPED or self.last_valid_cmd_time is None:
            return False
        if now - self.last_valid_cmd_time > self.watchdog.timeout_s:
            self.wd_state = WD_TRIPPED
            self.fault_flags |= F_WATCHDOG
            self.held_cmd = 0.0
            silent = now - self.last_valid_cmd_time
            self.events.append(NodeEvent(EventCode.WATCHDOG_TRIPPED, f"watchdog tripped at sample {self.sample}: no "
                                         f"valid command for {silent:.3f} s", self.sample, {"silent_s": silent}))
            return True
        return False

    def reset_watchdog(self) -> None:
        self.wd_state = WD_WAITING
        self.fault_flags &= ~F_WATCHDOG
        self.last_valid_cmd_time = None

    # --- dynamics ---
    def advance(self, cmds: np.ndarray) -> None:
        """Integrate one I/O period with the per-substep commands."""
        limit = self.overrides.get("speed_limit")
        if limit is not None:
            np.clip(cmds, -limit, limit, out=cmds)
        dead = self.overrides.get("dead_zone")
        if dead is not None:
            cmds[np.abs(cmds) < dead] = 0.0
        if self.overrides.get("stall"):
            cmds[:] = 0.0
        self.nonfinite_rejected += self.kernels.rk4_substeps(self.t, self.state, cmds, self.f_ex, self.h, self.p, self.work)
        self.sample += 1
        n = self.sample - self.first_sample
        self.t = n / self.rates.io_hz
        self._update_flags()
        if 0 <= self.schedule.next_sample <= n:
            for ev in self.schedule.due(n):
                self.apply_event(ev)

    def apply_event(self, ev: ScheduledEvent) -> None:
        """A scheduled fault takes effect (or clears) at its sample; reported as an event.
        What each fault does is its class's (protocols/faults.py)."""
        fault = faults.lookup("plant", ev.name)
        if ev.action == "fault":
            fault.apply(self, ev)
        elif ev.action == "clear":
            fault.clear(self, ev)
        if any(faults.lookup("plant", n).sensor for n in self.overrides if ("plant", n) in faults.FAULTS):
            self.fault_flags |= F_SENSOR
        else:
            self.fault_flags &= ~F_SENSOR
        self.events.append(scheduled(EventCode.EVENT_APPLIED, ev, ev.tag()))

    def _update_flags(self) -> None:
        p = self.params
        x, _, pa, pb = self.state.tolist()[:4]  # Python floats: the same comparisons, no numpy scalar per test
        if p.stop_x > 0 and abs(x) > p.stop_x:
            self.fault_flags |= F_END_STOP
        if p.relief_p > 0 and abs(pa - pb) > p.relief_p:
            self.fault_flags |= F_RELIEF
        if min(pa, pb) < p.cavitation_p:
            self.fault_flags |= F_CAVITATION

    def motor_speed(self) -> float:
        if self.p[model.P_MOTOR_TAU] > 0.0:
            return float(self.state[5])
        return max(-self.params.omega_max, min(self.params.omega_max, self.held_cmd))

    def friction(self) -> float:
        return float(self.kernels.friction(self.state[1], self.state[4], self.p)[0])

    # --- sensors and frames ---
    def lvdt(self) -> float:
        y = sensors.lvdt(float(self.state[0]), self._noise_lvdt.next(), self._sp)
        o = self.overrides
        if o:
            y += o.get("lvdt_offset", 0.0) + o.get("lvdt_drift", 0.0) * (self.t - o.get("lvdt_drift_t0", 0.0))
            if "lvdt_noise" in o:
                y += o["lvdt_noise"] * self._noise_fault.next()
            if "lvdt_stuck" in o:
                y = o["lvdt_stuck"]
        self.last_lvdt = y
        hist = self._lvdt_hist
        hist.append(y)
        return hist.pop(0)

    def frames(self) -> list[can.Message]:
        """The frames due at the current sample (LVDT every sample, the others at their rates)."""
        return [self.lvdt_frame(), *self.other_frames()]

    def lvdt_frame(self) -> can.Message:
        """The current sample's LVDT frame: the one the controller waits for, so sent first."""
        self.lvdt_published += 1
        lvdt_ok = 0 if "lvdt_fail" in self.overrides else 1
        sample = self.sample & 0xFFFF
        y = self.lvdt()
        self._lvdt_values = (lvdt_ok, sample, y)
        return self._lvdt_tx.frame(lvdt_ok, 0, sample, y)

    def other_frames(self) -> list[can.Message]:
        """The current sample's other frames at their rates (often none); after lvdt_frame."""
        k = self.sample
        n = k - self.first_sample  # frame rates keep their phase to the run's start
        sensor_ok = "pressure_fail" not in self.overrides
        out: list[can.Message] = []
        if self._every_speed and n % self._every_speed == 0:
            sp = self.params.sensors
            w = self.motor_speed() + sp.encoder_noise_rad_s * self._noise_enc.next()
            w = sensors.quantise(w, sp.encoder_resolution_rad_s)
            out.append(self.codec.encode("EHA_MotorSpeed", {"Sample": k & 0xFFFF, "Speed": w}))
        if self._every_pressure and n % self._every_pressure == 0 and sensor_ok:
            sp = self.params.sensors
            pa = sensors.quantise(self.state[2] + sp.pressure_noise_pa * self._noise_pa.next(), sp.pressure_resolution_pa)
            pb = sensors.quantise(self.state[3] + sp.pressure_noise_pa * self._noise_pb.next(), sp.pressure_resolution_pa)
            lim = 8.0e7
            out.append(self.codec.encode("EHA_Pressures", {"PressureA": min(max(pa, -1e6), lim),
                                                           "PressureB": min(max(pb, -1e6), lim)}))
        if self._every_status and n % self._every_status == 0:
            out.append(self.status_frame())
        return out

    def repeat_lvdt(self) -> can.Message:
        """The current sample's LVDT frame again, marked as a repeat (lockstep recovery): the same
        sample and position (no new noise drawn), the next alive counter."""
        self.lvdt_repeats += 1
        lvdt_ok, sample, y = self._lvdt_values
        return self._lvdt_tx.frame(lvdt_ok, 1, sample, y)

    def status_frame(self) -> can.Message:
        rejected = self.receiver.rejected()
        rejected += self.cmd_stats.rejected_echo + self.cmd_stats.rejected_range
        return self.codec.encode("EHA_PlantStatus", {
            "Mode": self.mode, "FaultFlags": self.fault_flags & 0xFFFF, "WatchdogState": self.wd_state,
            "CmdRejected": rejected & 0xFFFF, "Overruns": min(self.overruns, 255),
        })

    def heartbeat_status(self) -> Safety:
        """What the HEARTBEAT says: active while integrating, critical once the watchdog tripped."""
        fault = self.mode == MODE_FAULT or self.wd_state == WD_TRIPPED
        return Safety(active=self.mode not in (MODE_IDLE, MODE_FAULT), fault=fault, custom_mode=self.mode)

    def counters(self) -> dict[str, object]:
        return {
            "rx": self.receiver.summary(),
            "lvdt_published": self.lvdt_published,
            "lockstep": {"repeats_sent": self.lvdt_repeats, "recoveries": self.recoveries},
            "commands": self.cmd_stats.as_dict(),
            "nonfinite_substeps": self.nonfinite_rejected,
            "overruns": self.overruns,
            "periods_swallowed": self.periods_swallowed,
            "fault_flags": self.fault_flags,
            "watchdog": ["ok", "waiting", "tripped"][self.wd_state],
            "samples": self.sample - self.first_sample,
            "first_sample": self.first_sample,
        }

