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


# --- the fixed-step integrator against a tight adaptive solver ---
def _open_loop_cmd(t: float, params: PlantParams) -> float:
    """The seed sine's pump feed-forward area/cp * x_d'(t), held per 1 ms period."""
    t = math.floor(t * 1000) / 1000
    xd1 = 0.01 * (0.25 * math.pi * math.cos(0.25 * math.pi * t) + 0.05 * math.pi * math.cos(0.05 * math.pi * t))
    return params.area / params.cp * xd1


def solver_comparison(params: PlantParams, duration_s: float, substeps: int = 10) -> dict[str, float]:
    """Max position and pressure error of the bench's RK4 (1 ms / substeps) against DOP853 at
    rtol 1e-10 on the seed scenario's open-loop feed-forward. Needs scipy (a dev dependency)."""
    from scipy.integrate import solve_ivp

    p = params.as_array()
    kern = model.jit_kernels()
    s = model.initial_state(params.p0)
    work = model.new_work()
    n = round(duration_s * 1000)
    fixed = np.zeros((n, model.N_STATE))
    for i in range(n):
        kern.rk4_substeps(i * 1e-3, s, np.full(substeps, _open_loop_cmd(i * 1e-3, params)), 0.0, 1e-3 / substeps, p, work)
        fixed[i] = s
    out = np.empty(model.N_STATE)

    def f(t: float, x: np.ndarray) -> np.ndarray:
        kern.derivatives(t, x, _open_loop_cmd(t, params), 0.0, p, out)
        return out.copy()

    ref = solve_ivp(f, (0, duration_s), model.initial_state(params.p0), method="DOP853", rtol=1e-10, atol=1e-12,
                    t_eval=np.arange(1, n + 1) * 1e-3, max_step=1e-4)
    return {"duration_s": duration_s, "substeps": substeps,
            "max_position_error_m": float(np.max(np.abs(fixed[:, model.X] - ref.y[model.X]))),
            "max_pressure_error_pa": float(np.max(np.abs(fixed[:, model.PA] - ref.y[model.PA]))),
            "reference_evaluations": int(ref.nfev)}
