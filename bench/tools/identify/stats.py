"""The statistics of the fit, free of the plant: the LVDT's expected reading, a residual's
autocorrelation time, the Newey-West sandwich covariance."""

from __future__ import annotations

import math

import numpy as np


def expected_reading(x: np.ndarray, noise: float, step: float) -> np.ndarray:
    """E[Q(x + n)], n ~ N(0, noise^2), Q rounding to `step`: x less the quantiser's ripple that the
    noise does not wash out, (step/pi) sum (-1)^(k+1) exp(-2 pi^2 k^2 noise^2/step^2) sin(2 pi k x/step)/k.
    With the realistic LVDT (0.3 um on 1 um) the ripple is 0.05 um, the size of a 1% change of the
    oil compliance's deflection: fitting the plain x would bias the bulk modulus by about that."""
    if step <= 0.0:
        return x
    out = x.copy()
    for k in range(1, 4):
        a = math.exp(-2.0 * (math.pi * k * noise / step) ** 2)
        if a < 1e-6:
            break
        out -= (-1) ** (k + 1) * step / (math.pi * k) * a * np.sin(2.0 * math.pi * k * x / step)
    return out


def autocorrelation_time(r: np.ndarray, max_lag: int = 200) -> float:
    """1 + 2 sum of the residual's autocorrelation up to its first non-positive lag (Geyer's
    initial positive sequence): the factor by which the samples overstate the information."""
    r = r - r.mean()
    var = float(np.dot(r, r))
    if var <= 0.0 or r.size < 10:
        return 1.0
    tau = 1.0
    for lag in range(1, min(max_lag, r.size // 4)):
        rho = float(np.dot(r[:-lag], r[lag:])) / var
        if rho <= 0.0:
            break
        tau += 2.0 * rho
    return tau


def hac_covariance(jac: np.ndarray, r: np.ndarray, blocks: list[int], lags: int) -> np.ndarray:
    """Newey-West sandwich covariance of a least-squares estimate: (J'J)^-1 S (J'J)^-1, S the
    Bartlett-weighted sum of each channel's score autocovariances g_i g_(i-l)' (g_i = J_i r_i) up to
    `lags`. Unlike sd^2 (J'J)^-1, it holds when the residual is autocorrelated or a model error
    correlates with the sensitivities (a stand-in that does not quite fit, a quantiser's pattern)."""
    a_inv = np.linalg.pinv(jac.T @ jac)
    s = np.zeros_like(a_inv)
    start = 0
    for n in blocks:
        g = jac[start : start + n] * r[start : start + n, None]
        start += n
        s += g.T @ g
        for lag in range(1, min(lags, n - 1) + 1):
            c = g[lag:].T @ g[:-lag]
            s += (1.0 - lag / (lags + 1.0)) * (c + c.T)
    return a_inv @ s @ a_inv


HAC_LAGS = 50  # samples: past the autocorrelation of a stand-in's error at 1 kHz (a few tens)
