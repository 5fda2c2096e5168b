"""A control law defined in one file, as a new law would be: the kernel and its registry entry.

tests/test_registries.py imports it and checks the law shows up everywhere a law is listed."""

from __future__ import annotations

import numpy as np
from numba import njit

from controller_target import laws, layout


@njit
def step_hold(st: np.ndarray, p: np.ndarray, g: np.ndarray, y: float, ref: np.ndarray, out: np.ndarray) -> float:
    """Hold still: estimate, command nothing."""
    laws._observe(st, g, y)
    return laws._finish(st, p, 0.0, st[laws.S_X] - ref[0], 0.0, 0.0, 0.0, out)


LAW = layout.Law("hold", 9, "holds the motor still (a test's law)", (), f"{__name__}:step_hold")
