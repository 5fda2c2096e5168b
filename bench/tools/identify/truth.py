"""Logs of a plant whose parameters are known, made through the DBC from the in-process path.

The closed loop runs in bench/nodes/inprocess.py (the kernels a lockstep run reproduces); its samples
are encoded frame by frame with the bench's codec in the order the plant node sends them (the
LVDT frame, then the sample's motor speed and pressure frames at their rates, with the node's
sensor noise streams and quantisation, then the command echoing the sample) and written with
python-can's own writer (BLF, ASC or candump .log by suffix). A draw moves each uncertain
parameter away from the realistic preset, so the fit starts from the wrong plant.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import can
import numpy as np

from bench.nodes import inprocess as sim
from controller_target.config import from_dict as controller_from_dict
from plant_emulator import sensors
from plant_emulator.node import PlantRates
from plant_emulator.params import PlantParams, load_preset
from protocols.codec import Codec

DRAWN = {"fc": 0.3, "fs": 0.3, "vs": 0.25, "mu": 0.3, "sigma0": 0.3, "sigma1": 0.3, "beta": 0.3, "leak": 0.3,
         "motor_tau": 0.25}  # log-normal spread (sd of ln factor) of each drawn parameter
OFFSET_SPREAD_M = 5e-5
CONTROLLER = {"kind": "rbsc", "preset": "tuned"}
# a multisine: reversals at many speeds and accelerations (friction, Stribeck), content to 3 Hz (lag)
MULTISINE = ((0.006, 0.11, 0.0), (0.004, 0.37, 1.0), (0.0015, 1.3, 2.0), (0.0004, 3.1, 3.0))  # (m, Hz, rad)


def draw(seed: int, base: str = "realistic") -> PlantParams:
    """A plant drawn away from `base`: each DRAWN parameter times exp(N(0, sd)), an LVDT offset."""
    rng = np.random.default_rng([seed, 32])
    p = load_preset(base)
    factors = {name: float(math.exp(np.clip(rng.normal(0.0, sd), -2.5 * sd, 2.5 * sd))) for name, sd in DRAWN.items()}
    offset = float(rng.uniform(-OFFSET_SPREAD_M, OFFSET_SPREAD_M))
    return dataclasses.replace(p.perturbed(factors), sensors=dataclasses.replace(p.sensors, lvdt_offset_m=offset))


def reference_csv(path: Path, duration_s: float) -> dict[str, object]:
    """The multisine as a `file` reference (the bench's prefilter smooths its start)."""
    t = np.arange(0.0, duration_s + 0.01, 0.001)
    x = sum(a * np.sin(2 * math.pi * f * t + ph) for a, f, ph in MULTISINE) - sum(
        a * math.sin(ph) for a, _, ph in MULTISINE)
    np.savetxt(path, np.column_stack([t, x]), delimiter=",", header="t,x_d", comments="", fmt="%.9g")
    return {"kind": "file", "path": str(path), "tau_s": 0.02}


def record(plant: PlantParams, path: Path, duration_s: float, seed: int, pressures: bool = True,
           reference: dict[str, object] | None = None, rates: PlantRates | None = None) -> sim.SimResult:
    """Run the closed loop in process and write its bus log to `path`; the simulation's result."""
    rates = rates or PlantRates()
    ctrl = controller_from_dict({**CONTROLLER, "rate_hz": rates.io_hz})
    ref = reference or reference_csv(path.with_suffix(".ref.csv"), duration_s)
    res = sim.simulate(plant, ctrl, dict(ref), duration_s, seed=seed, substeps=rates.substeps)
    write_log(res, plant, path, seed, rates, pressures)
    return res


def write_log(res: sim.SimResult, plant: PlantParams, path: Path, seed: int, rates: PlantRates,
              pressures: bool) -> None:
    codec = Codec()
    sp = plant.sensors
    n = res.data.shape[0]
    every_speed, every_p = rates.every(rates.speed_hz), rates.every(rates.pressure_hz)
    enc = sensors.NoiseSource(seed, sensors.STREAM_ENC).take(n // every_speed + 1)
    na = sensors.NoiseSource(seed, sensors.STREAM_PA).take(n // every_p + 1)
    nb = sensors.NoiseSource(seed, sensors.STREAM_PB).take(n // every_p + 1)
    y, w, pa, pb, u = (res.col(c) for c in ("y_lvdt", "motor_speed", "p_a", "p_b", "motor_cmd"))
    period = 1.0 / rates.io_hz
    with can.Logger(str(path)) as log:
        def put(msg: can.Message, t: float) -> None:
            msg.timestamp = t
            log.on_message_received(msg)

        for k in range(n):
            t = k * period
            put(codec.encode("EHA_LVDT", {"Sample": k & 0xFFFF, "SensorOK": 1, "Position": y[k]}), t)
            if k % every_speed == 0:
                ws = sensors.quantise(w[k] + sp.encoder_noise_rad_s * enc[k // every_speed], sp.encoder_resolution_rad_s)
                put(codec.encode("EHA_MotorSpeed", {"Sample": k & 0xFFFF, "Speed": ws}), t + 2e-5)
            if pressures and k % every_p == 0:
                i = k // every_p
                qa = sensors.quantise(pa[k] + sp.pressure_noise_pa * na[i], sp.pressure_resolution_pa)
                qb = sensors.quantise(pb[k] + sp.pressure_noise_pa * nb[i], sp.pressure_resolution_pa)
                put(codec.encode("EHA_Pressures", {"PressureA": min(max(qa, -1e6), 8e7),
                                                   "PressureB": min(max(qb, -1e6), 8e7)}), t + 4e-5)
            put(codec.encode("EHA_MotorSpeedCmd", {"Enable": 1, "EchoSample": k & 0xFFFF, "SpeedCmd": u[k]}),
                t + 3e-4)
