"""The controller laws' registry and the parameter layout, apart from the compiled kernels.

A law is one `Law` entry: its name (the plan's `controller.kind`, the `--controller` choice), the
code it travels as (MAVLink CTRL_KIND, EHA_ControllerStatus.ControllerType), the fields of
ControllerConfig it reads, a line for the docs and where its step kernel is. The CLI choices, the
CTRL_KIND bounds, the config's check and DESIGN.md's table are derived from here. The bench
validates a plan's controller through this module without importing numba (124 MB of a supervisor
that must stay small); the kernel is imported only when a node starts (`Law.step_kernel`).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from controller_target.errors import ConfigError

PARAM_NAMES = (
    "kind", "period", "k1", "k2", "k3", "gamma", "area", "cp", "mass", "beta", "v0a", "v0b",
    "leak", "omega_max", "kp", "ki", "kd", "kr", "kri", "dob_on", "ff_velocity", "x_soft",
    "fgamma_max",
)  # fmt: skip


@dataclass(frozen=True)
class Law:
    """One control law. kernel: "module:function" of its step, `(state, params, gains, y, ref, out) -> u`
    (controller_target/laws.py documents the arrays); a module-level `@njit(cache=True)` function."""

    name: str
    code: int
    summary: str
    fields: tuple[str, ...]  # the ControllerConfig fields its law reads (besides the estimator's)
    kernel: str

    def step_kernel(self) -> Callable[..., float]:
        """The compiled step (numba compiles it, or loads it from its disk cache, on the first call)."""
        module, _, function = self.kernel.partition(":")
        return getattr(importlib.import_module(module), function)


LAWS: dict[str, Law] = {}
KIND_NAMES: dict[str, int] = {}  # name -> code, kept with LAWS


def register(law: Law) -> Law:
    """Add a law; its name and code must be new."""
    if law.name in LAWS or law.code in KIND_NAMES.values():
        raise ConfigError(f"law {law.name!r} (code {law.code}): expected a new name and code, got one in use "
                          f"({sorted(KIND_NAMES.items(), key=lambda kv: kv[1])})")
    LAWS[law.name] = law
    KIND_NAMES[law.name] = law.code
    return law


def unregister(name: str) -> None:
    """Remove a law (tests that register their own)."""
    LAWS.pop(name)
    KIND_NAMES.pop(name)


def law(name: str) -> Law:
    if name not in LAWS:
        raise ConfigError(f"controller.kind: expected one of {sorted(LAWS)}, got {name!r}")
    return LAWS[name]


def law_of_code(code: float) -> Law:
    for entry in LAWS.values():
        if entry.code == int(code):
            return entry
    raise ConfigError(f"CTRL_KIND: expected one of {sorted(KIND_NAMES.values())}, got {code!r}")


def code_bounds() -> tuple[int, int]:
    """The range CTRL_KIND may take."""
    return min(KIND_NAMES.values()), max(KIND_NAMES.values())


def docs_table() -> str:
    """The laws as a Markdown table (DESIGN.md carries it; a test keeps the two equal)."""
    rows = [f"| `{e.name}` | {e.code} | {e.summary} | {', '.join(f'`{f}`' for f in e.fields)} |"
            for e in sorted(LAWS.values(), key=lambda e: e.code)]
    return "\n".join(["| kind | code | law | its fields |", "|---|---|---|---|", *rows])


def _builtin(name: str, code: int, summary: str, fields: tuple[str, ...]) -> Any:
    return register(Law(name, code, summary, fields, f"controller_target.laws:step_{name}"))


_builtin("bsc", 0, "back-stepping on the jerk-level model, eq. (31)", ("k1", "k2", "k3"))
_builtin("absc", 1, "adaptive back-stepping: observer and gamma-law, eq. (33)",
         ("k1", "k2", "k3", "gamma", "dob", "fgamma_max"))
_builtin("rbsc", 2, "reduced back-stepping, the pump as a velocity source (the 1 kHz design)", ("kr", "kri"))
_builtin("pid", 3, "PID with velocity feed-forward and conditional integration", ("kp", "ki", "kd", "ff_velocity"))
