"""Control laws and the state estimator as pure kernels over explicit state arrays.

Every law shares one interface, `step(state, params, gains, y, ref) -> command`, with no
I/O, so the same code runs in-process, in lockstep and in real time. Derivations and the
sign choices are in controller_target/DESIGN.md.

The kernels are module-level `@njit(cache=True)` functions, compiled once and loaded from
numba's disk cache afterwards (keyed to this file, so the indices live here); `PY` is the same
code as plain Python (`.py_func`), the reference the compiled path must match.

Layouts (indices below): params = [kind, T, ...]; state = estimator + law memory;
gains = the estimator's discrete model and steady-state Kalman gain (see estimator.py).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from numba import njit

from controller_target.layout import KIND_NAMES, PARAM_NAMES
from protocols.runtime.kernels import twins

# the shipped laws' codes, for `step`'s dispatch (numba's cache is keyed to this file; the registry
# is layout.py, which the bench imports without numba)
BSC, ABSC, RBSC, PID = (KIND_NAMES[name] for name in ("bsc", "absc", "rbsc", "pid"))

# params layout
P = {name: i for i, name in enumerate(PARAM_NAMES)}
N_PARAMS = len(PARAM_NAMES)

# state layout: estimator [x, v, a, d] then law memory
S_X, S_V, S_A, S_D, S_U, S_FG, S_INT, S_Z1, S_Z2, S_Z3, S_FHAT, S_SAT, S_NAN, S_INIT = range(14)
N_STATE = 14

# outputs of one step besides the command (for telemetry)
N_INTERNALS = 8  # x_hat, v_hat, a_hat, d_hat, z1, z2, z3, f_hat


# named indices into params (used by the kernels; numba's cache is keyed to this file)
P_KIND, P_PERIOD, P_K1, P_K2, P_K3, P_GAMMA = 0, 1, 2, 3, 4, 5
P_AREA, P_CP, P_MASS, P_BETA, P_V0A, P_V0B, P_LEAK, P_WMAX = 6, 7, 8, 9, 10, 11, 12, 13
P_KP, P_KI, P_KD, P_KR, P_KRI, P_DOB, P_FFV, P_XSOFT, P_FGMAX = 14, 15, 16, 17, 18, 19, 20, 21, 22
assert [P_KIND, P_FGMAX] == [P["kind"], P["fgamma_max"]]



@njit(cache=True)
def estimate(st: np.ndarray, g: np.ndarray, y: float) -> None:
    """Kalman predict (with the last command) + update on position y.

    g = [phi (16, row-major 4x4), gam (4), kgain (4)]."""
    u = st[S_U]
    x0 = st[S_X]
    x1 = st[S_V]
    x2 = st[S_A]
    x3 = st[S_D]
    p0 = g[0] * x0 + g[1] * x1 + g[2] * x2 + g[3] * x3 + g[16] * u
    p1 = g[4] * x0 + g[5] * x1 + g[6] * x2 + g[7] * x3 + g[17] * u
    p2 = g[8] * x0 + g[9] * x1 + g[10] * x2 + g[11] * x3 + g[18] * u
    p3 = g[12] * x0 + g[13] * x1 + g[14] * x2 + g[15] * x3 + g[19] * u
    innov = y - p0
    st[S_X] = p0 + g[20] * innov
    st[S_V] = p1 + g[21] * innov
    st[S_A] = p2 + g[22] * innov
    st[S_D] = p3 + g[23] * innov

@njit(cache=True)
def hydraulics(p: np.ndarray, x: float) -> tuple[float, float]:
    """(b, kappa): input gain and hydraulic stiffness/mass at position x (MODEL.md)."""
    area = p[P_AREA]
    va = max(p[P_V0A] + area * x, 1e-3 * p[P_V0A])
    vb = max(p[P_V0B] - area * x, 1e-3 * p[P_V0B])
    s = 1.0 / va + 1.0 / vb
    b = p[P_BETA] * area * p[P_CP] * s / p[P_MASS]
    kappa = p[P_BETA] * area * area * s / p[P_MASS]
    return b, kappa

@njit(cache=True)
def _observe(st: np.ndarray, g: np.ndarray, y: float) -> None:
    """The estimator's update for this period (the first sample initialises the position)."""
    if st[S_INIT] == 0.0:
        st[S_X] = y
        st[S_INIT] = 1.0
    if math.isfinite(y):
        estimate(st, g, y)


@njit(cache=True)
def _finish(st: np.ndarray, p: np.ndarray, u: float, z1: float, z2: float, z3: float, fhat: float,
            out: np.ndarray) -> float:
    """Saturate the command, keep it for the next prediction, write the internals; the command sent."""
    wmax = p[P_WMAX]
    if not math.isfinite(u):
        st[S_NAN] += 1.0
        u = 0.0
    if u > wmax:
        u = wmax
        st[S_SAT] = 1.0
    elif u < -wmax:
        u = -wmax
        st[S_SAT] = 1.0
    else:
        st[S_SAT] = 0.0
    st[S_U] = u
    st[S_Z1] = z1
    st[S_Z2] = z2
    st[S_Z3] = z3
    st[S_FHAT] = fhat
    out[0] = st[S_X]
    out[1] = st[S_V]
    out[2] = st[S_A]
    out[3] = st[S_D]
    out[4] = z1
    out[5] = z2
    out[6] = z3
    out[7] = fhat
    return u


@njit(cache=True)
def _backstepping(st: np.ndarray, p: np.ndarray, ref: np.ndarray, out: np.ndarray, adaptive: bool) -> float:
    """BSC (eq. 31) and, adaptive, ABSC (eq. 33): DESIGN.md."""
    x1 = st[S_X]
    x2 = st[S_V]
    x3 = st[S_A]
    z1 = x1 - ref[0]
    k1 = p[P_K1]
    k2 = p[P_K2]
    k3 = p[P_K3]
    alpha1 = -k1 * z1 + ref[1]
    z2 = x2 - alpha1
    alpha2 = -(k1 + k2) * z2 - (1.0 - k1 * k1) * z1 + ref[2]
    z3 = x3 - alpha2
    z1dot = z2 - k1 * z1
    z2dot = z3 - k2 * z2 - z1
    alpha2dot = (k1 * k1 - 1.0) * z1dot - (k1 + k2) * z2dot + ref[3]
    b, kappa = hydraulics(p, x1)
    # nominal f: hydraulic stiffness and pump leakage (P_L from the acceleration)
    pl = p[P_MASS] * x3 / p[P_AREA]
    fnom = -kappa * x2 - kappa / p[P_AREA] * p[P_LEAK] * pl
    fhat = fnom
    if adaptive:
        # adaptive part: disturbance observer (estimator's d) + gamma-law, eq. (38)
        fg = st[S_FG] + p[P_GAMMA] * z3 * p[P_PERIOD]
        lim = p[P_FGMAX]
        fg = min(max(fg, -lim), lim)
        st[S_FG] = fg
        fhat = fnom + p[P_DOB] * st[S_D] + fg
    u = (alpha2dot - k3 * z3 - z2 - fhat) / b
    return _finish(st, p, u, z1, z2, z3, fhat, out)


@njit(cache=True)
def step_bsc(st: np.ndarray, p: np.ndarray, g: np.ndarray, y: float, ref: np.ndarray, out: np.ndarray) -> float:
    """One control period of the BSC: estimate, then the law. Returns the saturated command.

    ref = [x_d, x_d', x_d'', x_d''']; out receives N_INTERNALS values."""
    _observe(st, g, y)
    return _backstepping(st, p, ref, out, False)


@njit(cache=True)
def step_absc(st: np.ndarray, p: np.ndarray, g: np.ndarray, y: float, ref: np.ndarray, out: np.ndarray) -> float:
    """One control period of the ABSC (as step_bsc)."""
    _observe(st, g, y)
    return _backstepping(st, p, ref, out, True)


@njit(cache=True)
def step_rbsc(st: np.ndarray, p: np.ndarray, g: np.ndarray, y: float, ref: np.ndarray, out: np.ndarray) -> float:
    """One control period of the reduced back-stepping: the pump as a velocity source, v = cp*u/area."""
    _observe(st, g, y)
    z1 = st[S_X] - ref[0]
    integ = st[S_INT] + z1 * p[P_PERIOD]
    st[S_INT] = integ
    vcmd = ref[1] - p[P_KR] * z1 - p[P_KRI] * integ
    u = p[P_AREA] / p[P_CP] * vcmd
    return _finish(st, p, u, z1, 0.0, 0.0, 0.0, out)


@njit(cache=True)
def step_pid(st: np.ndarray, p: np.ndarray, g: np.ndarray, y: float, ref: np.ndarray, out: np.ndarray) -> float:
    """One control period of the PID, with anti-windup by conditional integration."""
    _observe(st, g, y)
    z1 = st[S_X] - ref[0]
    e = -z1
    de = ref[1] - st[S_V]
    u_unsat = p[P_KP] * e + p[P_KI] * st[S_INT] + p[P_KD] * de
    u_unsat += p[P_FFV] * p[P_AREA] / p[P_CP] * ref[1]
    # integrate only while unsaturated or unwinding
    if (abs(u_unsat) < p[P_WMAX]) or (u_unsat * e < 0.0):
        st[S_INT] += e * p[P_PERIOD]
    return _finish(st, p, u_unsat, z1, 0.0, 0.0, 0.0, out)


@njit(cache=True)
def step(st: np.ndarray, p: np.ndarray, g: np.ndarray, y: float, ref: np.ndarray, out: np.ndarray) -> float:
    """Any shipped law by params[kind], for the bench's compiled in-process loop (bench/nodes/inprocess.py),
    which takes the law as data; a node calls its own law's step, chosen once (`Law.step_kernel`)."""
    kind = p[P_KIND]
    if kind == BSC:
        return step_bsc(st, p, g, y, ref, out)
    if kind == ABSC:
        return step_absc(st, p, g, y, ref, out)
    if kind == RBSC:
        return step_rbsc(st, p, g, y, ref, out)
    return step_pid(st, p, g, y, ref, out)


KERNELS = {"estimate": estimate, "hydraulics": hydraulics, "observe": _observe, "finish": _finish,
           "backstepping": _backstepping, "step_bsc": step_bsc, "step_absc": step_absc, "step_rbsc": step_rbsc,
           "step_pid": step_pid, "step": step}


PY, _COMPILED = twins(KERNELS, globals())


def jit_kernels() -> SimpleNamespace:
    """The compiled kernels (numba compiles, or loads from its disk cache, on the first call)."""
    return _COMPILED
