"""The controller's parameter layout and kinds, apart from the compiled kernels: the bench
validates a plan's controller without importing numba (124 MB of a supervisor that must stay
under 300 MB for any run length). controller_target/laws.py asserts its kernel constants agree."""

from __future__ import annotations

KIND_NAMES = {"bsc": 0, "absc": 1, "rbsc": 2, "pid": 3}

PARAM_NAMES = (
    "kind", "period", "k1", "k2", "k3", "gamma", "area", "cp", "mass", "beta", "v0a", "v0b",
    "leak", "omega_max", "kp", "ki", "kd", "kr", "kri", "dob_on", "ff_velocity", "x_soft",
    "fgamma_max",
)  # fmt: skip
