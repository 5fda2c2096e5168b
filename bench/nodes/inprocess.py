"""In-process simulation: plant and controller in one compiled loop, no bus.

The same kernels as the processes, the same quantisation as the DBC, zero transport delay:
a lockstep run over a bus reproduces it. Used by `hil-bench reproduce`, tuning and tests.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from controller_target import laws
from controller_target.config import ControllerConfig
from controller_target.references import reference_table
from plant_emulator import model, sensors
from plant_emulator.model import P_MOTOR_TAU, P_WMAX
from plant_emulator.params import PlantParams
from plant_emulator.sensors import S_NOISE, S_OFFSET, S_RANGE, S_RESOLUTION

COLUMNS = (
    "t", "x", "v", "p_a", "p_b", "z", "friction", "motor_speed", "motor_cmd", "x_ref", "y_lvdt",
    "x_hat", "v_hat", "a_hat", "d_hat", "z1", "z2", "z3", "f_hat",
)  # fmt: skip
COL = {name: i for i, name in enumerate(COLUMNS)}

@functools.cache
def _quanta() -> tuple[float, float]:
    """The DBC's resolutions of the LVDT position (m) and of the speed command (rad/s)."""
    from protocols.codec import Codec

    codec = Codec()
    return codec.scale("EHA_LVDT", "Position"), codec.scale("EHA_MotorSpeedCmd", "SpeedCmd")


_REFERENCES: dict[tuple[Any, ...], np.ndarray] = {}
_REFERENCES_KEPT = 4


def _reference(reference: dict[str, Any], n: int, period: float) -> np.ndarray:
    """The reference table, built once per (reference, n, period): every run of a campaign's case
    shares it (a square wave's prefilter is a Python loop over the samples). The kernel only reads
    it. Keyed by repr and hex, so 1 and 1.0 or 0.0 and -0.0 are never taken for each other; a file
    reference is read afresh every time."""
    if reference.get("kind") == "file":
        return reference_table(reference, n, period)
    key = (tuple(sorted((k, repr(v)) for k, v in reference.items())), n, float(period).hex())
    table = _REFERENCES.get(key)
    if table is None:
        table = reference_table(reference, n, period)
        if len(_REFERENCES) >= _REFERENCES_KEPT:
            del _REFERENCES[next(iter(_REFERENCES))]
        _REFERENCES[key] = table
    return table


@njit(cache=True)
def _loop(n, nsub, h, s, pp, cst, cp, cg, ref, fex, noise, sp, delay, lsb_x, lsb_u, internals, rec):  # noqa: ANN001
    """The closed loop, one row of rec per control period. Module-level and free of captured values,
    so numba's disk cache keeps it between processes (campaign workers, test runs) like the kernels;
    every constant comes in as an argument, so a change of the DBC's scale cannot hide in a stale cache."""
    cmds = np.zeros(nsub)
    work = np.zeros((6, s.shape[0]))
    hist = np.zeros(delay + 1)
    n_int = internals.shape[0]
    period = nsub * h
    for k in range(n):
        t = k * period
        y = s[0] + sp[S_OFFSET] + sp[S_NOISE] * noise[k]
        if sp[S_RESOLUTION] > 0.0:
            y = math.floor(y / sp[S_RESOLUTION] + 0.5) * sp[S_RESOLUTION]
        y = min(max(y, -sp[S_RANGE]), sp[S_RANGE])
        y = math.floor(y / lsb_x + 0.5) * lsb_x
        for j in range(delay):
            hist[j] = hist[j + 1]
        hist[delay] = y
        if k >= delay:
            y = hist[0]
        u = laws.step(cst, cp, cg, y, ref[k], internals)
        u = math.floor(u / lsb_u + 0.5) * lsb_u
        ff, _ = model._friction(s[1], s[4], pp)
        rec[k, 0] = t
        rec[k, 1] = s[0]
        rec[k, 2] = s[1]
        rec[k, 3] = s[2]
        rec[k, 4] = s[3]
        rec[k, 5] = s[4]
        rec[k, 6] = ff
        rec[k, 7] = s[5] if pp[P_MOTOR_TAU] > 0.0 else min(max(u, -pp[P_WMAX]), pp[P_WMAX])
        rec[k, 8] = u
        rec[k, 9] = ref[k, 0]
        rec[k, 10] = y
        for j in range(n_int):
            rec[k, 11 + j] = internals[j]
        for j in range(nsub):
            cmds[j] = u
        model._rk4_substeps(t, s, cmds, fex[k], h, pp, work)


def compiled_loop() -> Any:
    """The compiled closed loop (numba compiles it, or loads it from its disk cache, on the first call)."""
    return _loop


@dataclass(frozen=True)
class SimResult:
    data: np.ndarray  # rows per control period, COLUMNS
    period: float

    def col(self, name: str) -> np.ndarray:
        return self.data[:, COL[name]]

    def tracking_rms(self, after_s: float = 0.0) -> float:
        m = self.col("t") >= after_s
        e = self.col("x")[m] - self.col("x_ref")[m]
        return float(np.sqrt(np.mean(e * e)))

    def tracking_max(self, after_s: float = 0.0) -> float:
        m = self.col("t") >= after_s
        return float(np.max(np.abs(self.col("x")[m] - self.col("x_ref")[m])))


def simulate(
    plant: PlantParams,
    controller: ControllerConfig,
    reference: dict[str, Any],
    duration_s: float,
    seed: int = 0,
    substeps: int = 10,
    external_force: np.ndarray | None = None,
) -> SimResult:
    """Run plant and controller in lockstep at the controller's rate, no transport delay."""
    period = controller.period
    n = int(round(duration_s / period))
    ref = _reference(reference, n, period)
    fex = np.zeros(n) if external_force is None else np.asarray(external_force, float)
    noise = sensors.NoiseSource(seed, sensors.STREAM_LVDT).take(n)
    s = model.initial_state(plant.p0)
    cst = np.zeros(laws.N_STATE)
    rec = np.zeros((n, len(COLUMNS)))
    compiled_loop()(
        n, substeps, period / substeps, s, plant.as_array(), cst, controller.params_array(),
        controller.gains_array(), ref, fex, noise, sensors.sensor_array(plant.sensors),
        int(plant.sensors.lvdt_delay_samples), *_quanta(), np.zeros(laws.N_INTERNALS), rec,
    )  # fmt: skip
    return SimResult(rec, period)
