"""EHA dynamics as pure functions f(t, x, u, p), and a fixed-step RK4 integrator.

State x = [position, velocity, P_A, P_B, bristle z, motor speed]; input u = [motor speed
command, external force]; p = PlantParams.as_array(). Sign conventions: MODEL.md.

The kernels are module-level `@njit(cache=True)` functions: numba compiles each once and keeps
the machine code on disk (`__pycache__`), so a child process loads it instead of recompiling;
the cache is keyed to this file, which is why the parameter indices live here. `PY` holds the
same functions as plain Python (`.py_func`), the reference the compiled path must match to
rounding (tests check 1e-9 relative).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from numba import njit

from protocols.runtime.kernels import twins

N_STATE = 6
X, V, PA, PB, Z, W = range(N_STATE)


# the kernels' parameter layout, by name (plant_emulator/params.py builds the array in this order; a
# test checks the two agree): defined here so that numba's disk cache is invalidated with it
KERNEL_FIELDS = (
    "v0a", "v0b", "area", "mass", "beta", "leak", "sigma0", "sigma1", "fc", "fs", "vs", "mu",
    "cp", "omega_max", "motor_tau", "motor_rate_limit", "sigma1_vd", "stop_x", "stop_k",
    "stop_c", "relief_p", "relief_k", "cavitation_p", "cavitation_k",
)  # fmt: skip
(P_V0A, P_V0B, P_AREA, P_MASS, P_BETA, P_LEAK, P_SIGMA0, P_SIGMA1,
 P_FC, P_FS, P_VS, P_MU, P_CP, P_WMAX, P_MOTOR_TAU, P_MOTOR_RATE,
 P_SIGMA1_VD, P_STOP_X, P_STOP_K, P_STOP_C, P_RELIEF_P, P_RELIEF_K, P_CAV_P, P_CAV_K) = range(len(KERNEL_FIELDS))


@njit(cache=True)
def _friction(v: float, z: float, p: np.ndarray) -> tuple[float, float]:
    """LuGre: returns (friction force, dz/dt), Stribeck curve as printed (eq. 9)."""
    sigma0 = p[P_SIGMA0]
    g = max(p[P_FC] + p[P_FS] * math.exp(-((v / p[P_VS]) ** 2)), 1e-9)  # no division by zero
    zdot = v - sigma0 * abs(v) * z / g
    sigma1 = p[P_SIGMA1]
    if p[P_SIGMA1_VD] > 0.0:
        sigma1 = sigma1 * math.exp(-((v / p[P_SIGMA1_VD]) ** 2))
    return sigma0 * z + sigma1 * zdot + p[P_MU] * v, zdot


@njit(cache=True)
def _motor_speed(w_state: float, w_cmd: float, p: np.ndarray) -> float:
    """Speed the pump turns at: the command itself for an ideal motor, else the lag state."""
    if p[P_MOTOR_TAU] > 0.0:
        return w_state
    wmax = p[P_WMAX]
    return min(max(w_cmd, -wmax), wmax)


@njit(cache=True)
def _derivatives(t: float, s: np.ndarray, w_cmd: float, f_ex: float, p: np.ndarray,
                 out: np.ndarray) -> None:
    x = s[0]
    v = s[1]
    pa = s[2]
    pb = s[3]
    area = p[P_AREA]
    beta = p[P_BETA]
    vmin_a = 1e-3 * p[P_V0A]
    vmin_b = 1e-3 * p[P_V0B]
    va = max(p[P_V0A] + area * x, vmin_a)
    vb = max(p[P_V0B] - area * x, vmin_b)
    w = _motor_speed(s[5], w_cmd, p)
    ff, zdot = _friction(v, s[4], p)
    # end stops: stiff spring-damper outside +-stop_x, pushing only
    f_stop = 0.0
    if p[P_STOP_X] > 0.0:
        if x > p[P_STOP_X]:
            f_stop = max(p[P_STOP_K] * (x - p[P_STOP_X]) + p[P_STOP_C] * v, 0.0)
        elif x < -p[P_STOP_X]:
            f_stop = min(p[P_STOP_K] * (x + p[P_STOP_X]) + p[P_STOP_C] * v, 0.0)
    pl = pa - pb
    q = p[P_CP] * w - p[P_LEAK] * pl  # pump flow into A (out of B), less leakage across the pump
    if p[P_RELIEF_P] > 0.0:
        if pl > p[P_RELIEF_P]:
            q -= p[P_RELIEF_K] * (pl - p[P_RELIEF_P])
        elif pl < -p[P_RELIEF_P]:
            q -= p[P_RELIEF_K] * (pl + p[P_RELIEF_P])
    qa = q - area * v
    qb = -q + area * v
    if pa < p[P_CAV_P]:
        qa += p[P_CAV_K] * (p[P_CAV_P] - pa)
    if pb < p[P_CAV_P]:
        qb += p[P_CAV_K] * (p[P_CAV_P] - pb)
    out[0] = v
    out[1] = (area * pl - ff - f_ex - f_stop) / p[P_MASS]
    out[2] = beta / va * qa
    out[3] = beta / vb * qb
    out[4] = zdot
    if p[P_MOTOR_TAU] > 0.0:
        wmax = p[P_WMAX]
        target = min(max(w_cmd, -wmax), wmax)
        wd = (target - s[5]) / p[P_MOTOR_TAU]
        if p[P_MOTOR_RATE] > 0.0:
            wd = min(max(wd, -p[P_MOTOR_RATE]), p[P_MOTOR_RATE])
        out[5] = wd
    else:
        out[5] = 0.0


@njit(cache=True)
def _rk4_substeps(t0: float, s: np.ndarray, w_cmds: np.ndarray, f_ex: float, h: float,
                  p: np.ndarray, work: np.ndarray) -> None:
    """Advance s in place by len(w_cmds) RK4 steps of h, command w_cmds[i] held in step i.

    Returns how many substeps were rejected as non-finite (work needs 6 rows)."""
    n = s.shape[0]
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    tmp = work[4]
    t = t0
    rejected = 0
    save = work[5]
    for i in range(w_cmds.shape[0]):
        u = w_cmds[i]
        for j in range(n):
            save[j] = s[j]
        _derivatives(t, s, u, f_ex, p, k1)
        for j in range(n):
            tmp[j] = s[j] + 0.5 * h * k1[j]
        _derivatives(t + 0.5 * h, tmp, u, f_ex, p, k2)
        for j in range(n):
            tmp[j] = s[j] + 0.5 * h * k2[j]
        _derivatives(t + 0.5 * h, tmp, u, f_ex, p, k3)
        for j in range(n):
            tmp[j] = s[j] + h * k3[j]
        _derivatives(t + h, tmp, u, f_ex, p, k4)
        for j in range(n):
            s[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        if p[P_MOTOR_TAU] <= 0.0:
            s[5] = _motor_speed(s[5], u, p)
        finite = abs(s[0]) < 1.0 and abs(s[2]) < 1e10 and abs(s[3]) < 1e10  # diverging counts too
        for j in range(n):
            if not math.isfinite(s[j]):
                finite = False
        if not finite:  # never let NaN out: hold the last finite state, piston stopped
            for j in range(n):
                s[j] = save[j]
            s[1] = 0.0
            rejected += 1
        t += h
    return rejected


KERNELS = {"friction": _friction, "motor_speed": _motor_speed, "derivatives": _derivatives,
           "rk4_substeps": _rk4_substeps}


PY, _COMPILED = twins(KERNELS, globals())


def jit_kernels() -> SimpleNamespace:
    """The compiled kernels (numba compiles, or loads from its disk cache, on the first call)."""
    return _COMPILED


def derivatives(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """f(t, x, u, p) in the python-control style: returns dx/dt, no side effects."""
    out = np.empty(N_STATE)
    PY.derivatives(t, np.asarray(x, dtype=np.float64), float(u[0]), float(u[1]), p, out)
    return out


def friction_force(v: float, z: float, p: np.ndarray) -> float:
    return PY.friction(v, z, p)[0]


def steady_friction(v: float, p: np.ndarray) -> float:
    """Steady-state LuGre friction at constant sliding speed v (dz/dt = 0)."""
    g = p[P_FC] + p[P_FS] * math.exp(-((v / p[P_VS]) ** 2))
    return math.copysign(g, v) + p[P_MU] * v


def initial_state(p0: float) -> np.ndarray:
    s = np.zeros(N_STATE)
    s[PA] = p0
    s[PB] = p0
    return s


def new_work() -> np.ndarray:
    return np.zeros((6, N_STATE))


def step_python(t0: float, s: np.ndarray, w_cmds: np.ndarray, f_ex: float, h: float,
                p: np.ndarray, work: np.ndarray) -> None:
    """The pure-Python twin of the compiled step (reference for tests)."""
    PY.rk4_substeps(t0, s, w_cmds, f_ex, h, p, work)
