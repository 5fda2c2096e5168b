"""The plant's own kernel open loop against a logged command sequence: one compiled call per
simulation. The command echoing sample k drives the plant from sample k + delay on, each sample's
command held over its substeps as the plant node holds it."""

from __future__ import annotations

import numpy as np
from numba import njit

from plant_emulator import model
from plant_emulator.model import P_MOTOR_TAU, P_WMAX

OUT_COLUMNS = ("x", "p_a", "p_b", "w")


@njit(cache=True)
def _open_loop(nsub, h, s, pp, u, delay, out):  # noqa: ANN001
    """out[k] = (x, p_a, p_b, motor speed) at sample k, before the period's integration."""
    cmds = np.zeros(nsub)
    work = np.zeros((6, s.shape[0]))
    period = nsub * h
    held = 0.0
    for k in range(out.shape[0]):
        out[k, 0] = s[0]
        out[k, 1] = s[2]
        out[k, 2] = s[3]
        out[k, 3] = s[5] if pp[P_MOTOR_TAU] > 0.0 else min(max(held, -pp[P_WMAX]), pp[P_WMAX])
        j = k - delay
        held = u[j] if j >= 0 else 0.0
        for i in range(nsub):
            cmds[i] = held
        model._rk4_substeps(k * period, s, cmds, 0.0, h, pp, work)


def simulate(pp: np.ndarray, u: np.ndarray, period: float, substeps: int, delay: int,
             x0: float, p0a: float, p0b: float) -> np.ndarray:
    """(n, 4) rows of OUT_COLUMNS for the command sequence u, from rest at x0 with the given pressures."""
    s = np.zeros(model.N_STATE)
    s[model.X], s[model.PA], s[model.PB] = x0, p0a, p0b
    out = np.empty((u.size, len(OUT_COLUMNS)))
    _open_loop(substeps, period / substeps, s, pp, np.ascontiguousarray(u, dtype=np.float64), int(delay), out)
    return out
