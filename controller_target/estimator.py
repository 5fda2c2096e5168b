"""Design of the position-only state estimator (a Kalman filter with a disturbance state).

Model, per control period T, states [x, v, a, d]:
    x' = v,  v' = a,  a' = -kappa0 v - c a + b0 u + d,  d' = w_d
kappa0 and b0 are the nominal hydraulic stiffness/mass and input gain at mid-stroke; d is
everything else in the jerk (friction rate, load, model error). The gain is the steady-state
Kalman gain, so the runtime kernel is a fixed 4x4 update (controller_target.laws.estimate).
d's correction per step, divided by T, is the jerk residual (x3(k) - x3_pred(k))/T the
disturbance observer needs; its process noise q_d sets the observer's bandwidth.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class EstimatorDesign:
    kappa0: float
    b0: float
    damping: float  # c, 1/s
    period: float
    q_a: float  # jerk noise density on a
    q_d: float  # noise density on d
    r: float  # measurement variance, m^2

    def matrices(self) -> np.ndarray:
        """Flat [phi (16), gam (4), kalman gain (4)] for the kernel: a fresh copy of the design's, which
        is computed once per design (every run of a campaign's case shares one; the Riccati
        iteration costs milliseconds)."""
        return _matrices(self, tuple(float(getattr(self, f.name)).hex() for f in fields(self))).copy()

    def _a(self) -> np.ndarray:
        return np.array(
            [[0, 1, 0, 0], [0, 0, 1, 0], [0, -self.kappa0, -self.damping, 1], [0, 0, 0, 0]], float
        )

    def _b(self) -> np.ndarray:
        return np.array([0, 0, self.b0, 0], float)


@functools.lru_cache(maxsize=256)
def _matrices(design: EstimatorDesign, bits: tuple[str, ...]) -> np.ndarray:
    """Keyed by the exact bits too: designs equal as numbers (0.0 and -0.0) may not give equal matrices."""
    phi, gam = discretise(design._a(), design._b(), design.period)
    q = np.diag([0.0, 0.0, design.q_a * design.period, design.q_d * design.period])
    k = steady_state_gain(phi, q, design.r)
    return np.concatenate([phi.ravel(), gam, k]).astype(np.float64)


def expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a Taylor series (small matrices)."""
    norm = np.linalg.norm(m, 1)
    squarings = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    a = m / (2**squarings)
    result = np.eye(m.shape[0])
    term = np.eye(m.shape[0])
    for i in range(1, 30):
        term = term @ a / i
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def discretise(a: np.ndarray, b: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of x' = a x + b u."""
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = a
    aug[:n, n] = b
    e = expm(aug * period)
    return e[:n, :n], e[:n, n]


def steady_state_gain(phi: np.ndarray, q: np.ndarray, r: float, iters: int = 20000) -> np.ndarray:
    """Iterate the Riccati recursion to the filter's steady-state gain for H = [1 0 0 0]."""
    n = phi.shape[0]
    p = np.eye(n) * 1e-6
    k = np.zeros(n)
    for _ in range(iters):
        pm = phi @ p @ phi.T + q
        s = pm[0, 0] + r
        k_new = pm[:, 0] / s
        p = pm - np.outer(k_new, pm[0, :])
        p = 0.5 * (p + p.T)
        if np.allclose(k_new, k, rtol=1e-12, atol=0.0):
            return k_new
        k = k_new
    return k
