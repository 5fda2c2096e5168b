"""Small-signal analysis of the model: damping of the hydraulic mode during steady sliding.

Why: with constant bristle damping sigma1, LuGre's sigma1*dz/dt term acts, in the sliding
regime, as a negative viscous term on the hydraulic mode at some speeds (the bristle state
responds with the negative slope of the Stribeck curve). This module measures it: it
linearises f(t, x, u, p) at steady sliding and reports the mode's damping ratio per speed.

    python -m plant_emulator damping [--preset P] [--sigma1-vd VD]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant_emulator import model
from plant_emulator.params import PlantParams

# states of the linearisation: x, v, P_A, P_B, z (an ideal motor has no state of its own)
_IDX = (model.X, model.V, model.PA, model.PB, model.Z)


@dataclass(frozen=True)
class ModePoint:
    speed: float  # m/s
    motor_speed: float  # rad/s that holds it
    frequency_hz: float
    damping_ratio: float


def sliding_state(v: float, p: np.ndarray, p0: float) -> tuple[np.ndarray, float]:
    """(state, motor speed) of steady sliding at speed v: dz/dt = 0, dv/dt = 0, flows balanced."""
    sigma0, area = p[6], p[2]
    g = p[8] + p[9] * math.exp(-((v / p[10]) ** 2))
    z = math.copysign(g / sigma0, v)
    ff = sigma0 * z + p[11] * v  # dz/dt = 0 at steady sliding
    pl = ff / area
    s = np.zeros(model.N_STATE)
    s[model.X], s[model.V], s[model.PA], s[model.PB], s[model.Z] = 0.0, v, p0 + pl / 2, p0 - pl / 2, z
    w = (area * v + p[5] * pl) / p[12]  # pump flow = piston flow + leakage
    return s, w


def jacobian(s: np.ndarray, w: float, p: np.ndarray) -> np.ndarray:
    """Central differences of f over the states in _IDX, scaled per state."""
    n = len(_IDX)
    jac = np.zeros((n, n))
    u = np.array([w, 0.0])
    for j, i in enumerate(_IDX):
        h = 1e-6 * max(abs(s[i]), {model.X: 1e-3, model.V: 1e-3, model.PA: 1e5, model.PB: 1e5, model.Z: 1e-6}[i])
        sp, sm = s.copy(), s.copy()
        sp[i] += h
        sm[i] -= h
        d = (model.derivatives(0.0, sp, u, p) - model.derivatives(0.0, sm, u, p)) / (2 * h)
        jac[:, j] = d[list(_IDX)]
    return jac


def hydraulic_mode(v: float, params: PlantParams) -> ModePoint:
    """The oscillatory pair with the highest frequency, at steady sliding speed v."""
    p = params.as_array()
    s, w = sliding_state(v, p, params.p0)
    eig = np.linalg.eigvals(jacobian(s, w, p))
    pair = max(eig, key=lambda lam: abs(lam.imag))
    wn = abs(pair)
    return ModePoint(v, w, abs(pair.imag) / (2 * math.pi), -pair.real / wn if wn else 0.0)


def damping_table(params: PlantParams, speeds: np.ndarray | None = None) -> list[ModePoint]:
    speeds = np.geomspace(1e-4, 0.2, 25) if speeds is None else speeds
    return [hydraulic_mode(float(v), params) for v in speeds]


def format_table(points: list[ModePoint]) -> str:
    lines = ["| speed [m/s] | motor [rad/s] | mode [Hz] | damping ratio |", "|---|---|---|---|"]
    lines += [f"| {m.speed:.4g} | {m.motor_speed:.4g} | {m.frequency_hz:.1f} | {m.damping_ratio:+.4f} |" for m in points]
    return "\n".join(lines)
