"""EHA dynamics as pure functions f(t, x, u, p), and a fixed-step RK4 integrator.

State x = [position, velocity, P_A, P_B, bristle z, motor speed]; input u = [motor speed
command, external force]; p = PlantParams.as_array(). Sign conventions: MODEL.md.

The same Python source is compiled by numba (`*_jit`) and kept callable as plain Python,
so the two paths agree to rounding (tests check 1e-9 relative).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from types import SimpleNamespace

import numpy as np
from numba import njit

N_STATE = 6
X, V, PA, PB, Z, W = range(N_STATE)


def build_kernels(jit: Callable) -> SimpleNamespace:
    """Define the kernels with `jit` applied: numba.njit for the hot loop, identity for
    the pure-Python reference path. One source, two compilers."""

    @jit
    def _friction(v: float, z: float, p: np.ndarray) -> tuple[float, float]:
        """LuGre: returns (friction force, dz/dt), Stribeck curve as printed (eq. 9)."""
        sigma0 = p[6]
        g = max(p[8] + p[9] * math.exp(-((v / p[10]) ** 2)), 1e-9)  # no division by zero
        zdot = v - sigma0 * abs(v) * z / g
        sigma1 = p[7]
        if p[16] > 0.0:
            sigma1 = sigma1 * math.exp(-((v / p[16]) ** 2))
        return sigma0 * z + sigma1 * zdot + p[11] * v, zdot


    @jit
    def _motor_speed(w_state: float, w_cmd: float, p: np.ndarray) -> float:
        """Speed the pump turns at: the command itself for an ideal motor, else the lag state."""
        if p[14] > 0.0:
            return w_state
        wmax = p[13]
        return min(max(w_cmd, -wmax), wmax)


    @jit
    def _derivatives(t: float, s: np.ndarray, w_cmd: float, f_ex: float, p: np.ndarray,
                     out: np.ndarray) -> None:
        x = s[0]
        v = s[1]
        pa = s[2]
        pb = s[3]
        area = p[2]
        beta = p[4]
        vmin_a = 1e-3 * p[0]
        vmin_b = 1e-3 * p[1]
        va = max(p[0] + area * x, vmin_a)
        vb = max(p[1] - area * x, vmin_b)
        w = _motor_speed(s[5], w_cmd, p)
        ff, zdot = _friction(v, s[4], p)
        # end stops: stiff spring-damper outside +-stop_x, pushing only
        f_stop = 0.0
        if p[17] > 0.0:
            if x > p[17]:
                f_stop = max(p[18] * (x - p[17]) + p[19] * v, 0.0)
            elif x < -p[17]:
                f_stop = min(p[18] * (x + p[17]) + p[19] * v, 0.0)
        pl = pa - pb
        q = p[12] * w - p[5] * pl  # pump flow into A (out of B), less leakage across the pump
        if p[20] > 0.0:
            if pl > p[20]:
                q -= p[21] * (pl - p[20])
            elif pl < -p[20]:
                q -= p[21] * (pl + p[20])
        qa = q - area * v
        qb = -q + area * v
        if pa < p[22]:
            qa += p[23] * (p[22] - pa)
        if pb < p[22]:
            qb += p[23] * (p[22] - pb)
        out[0] = v
        out[1] = (area * pl - ff - f_ex - f_stop) / p[3]
        out[2] = beta / va * qa
        out[3] = beta / vb * qb
        out[4] = zdot
        if p[14] > 0.0:
            wmax = p[13]
            target = min(max(w_cmd, -wmax), wmax)
            wd = (target - s[5]) / p[14]
            if p[15] > 0.0:
                wd = min(max(wd, -p[15]), p[15])
            out[5] = wd
        else:
            out[5] = 0.0


    @jit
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
            if p[14] <= 0.0:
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


    return SimpleNamespace(friction=_friction, motor_speed=_motor_speed,
                           derivatives=_derivatives, rk4_substeps=_rk4_substeps)


def _identity(fn: Callable) -> Callable:
    return fn


PY = build_kernels(_identity)
_JIT: SimpleNamespace | None = None


def jit_kernels() -> SimpleNamespace:
    """The compiled kernels, built on first use (never at import)."""
    global _JIT
    if _JIT is None:
        _JIT = build_kernels(partial(njit, cache=True))  # cached: a guest compiles them once (minutes under emulation)
    return _JIT


def derivatives(t: float, x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """f(t, x, u, p) in the python-control style: returns dx/dt, no side effects."""
    out = np.empty(N_STATE)
    PY.derivatives(t, np.asarray(x, dtype=np.float64), float(u[0]), float(u[1]), p, out)
    return out


def friction_force(v: float, z: float, p: np.ndarray) -> float:
    return PY.friction(v, z, p)[0]


def steady_friction(v: float, p: np.ndarray) -> float:
    """Steady-state LuGre friction at constant sliding speed v (dz/dt = 0)."""
    g = p[8] + p[9] * math.exp(-((v / p[10]) ** 2))
    return math.copysign(g, v) + p[11] * v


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
