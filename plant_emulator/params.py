"""Plant parameters: one frozen dataclass, presets, TOML loading and perturbations.

The numba kernels take parameters as a flat float64 array; `PlantParams.as_array`
is the only place that knows the layout (indices in `IDX`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from plant_emulator.errors import ParameterError

PRESET_DIR = Path(__file__).with_name("presets")


@dataclass(frozen=True)
class SensorParams:
    """Sensor models; all zeros means ideal (the chapter's simulation)."""

    lvdt_noise_m: float = 0.0  # white noise standard deviation
    lvdt_resolution_m: float = 0.0  # quantisation step; 0 = the DBC's own resolution only
    lvdt_offset_m: float = 0.0
    lvdt_delay_samples: int = 0
    lvdt_range_m: float = 0.1  # output saturates at +-range
    pressure_noise_pa: float = 0.0
    pressure_resolution_pa: float = 0.0
    encoder_resolution_rad_s: float = 0.0
    encoder_noise_rad_s: float = 0.0


@dataclass(frozen=True)
class PlantParams:
    """The EHA of the chapter's Table 1, in SI units (unit slips fixed, see MODEL.md)."""

    v0a: float = 3.712e-4  # m^3, chamber A volume with the piston centred
    v0b: float = 3.712e-4  # m^3
    area: float = 5.58e-3  # m^2
    mass: float = 5.0  # kg
    beta: float = 1.7e9  # Pa
    leak: float = 3.16e-16  # m^3/(s Pa), pump leakage factor Lf
    sigma0: float = 5.77e6  # N/m
    sigma1: float = 2.28e4  # N s/m
    fc: float = 370.0  # N, Coulomb
    fs: float = 217.0  # N, static (added to Fc in g(v), as printed)
    vs: float = 0.032  # m/s, Stribeck velocity
    mu: float = 2318.0  # N s/m, viscous
    cp: float = 1.591e-6  # m^3/rad
    omega_max: float = 178.0  # rad/s
    motor_tau: float = 0.0  # s, first-order motor lag; 0 = ideal
    motor_rate_limit: float = 0.0  # rad/s^2; 0 = none
    sigma1_vd: float = 0.0  # m/s; >0: sigma1 * exp(-(v/vd)^2) (velocity-dependent damping)
    stop_x: float = 0.0  # m; >0: end stops at +-stop_x
    stop_k: float = 5e7  # N/m
    stop_c: float = 2e4  # N s/m
    relief_p: float = 0.0  # Pa; >0: crossover relief valves at |P_L| > relief_p
    relief_k: float = 1e-11  # m^3/(s Pa)
    cavitation_p: float = -1e12  # Pa; a floor below which make-up flow enters (off by default)
    cavitation_k: float = 1e-11  # m^3/(s Pa)
    p0: float = 1.0e6  # Pa, initial pressure in both chambers
    sensors: SensorParams = field(default_factory=SensorParams)

    def as_array(self) -> np.ndarray:
        return np.array([getattr(self, name) for name in KERNEL_FIELDS], dtype=np.float64)

    def perturbed(self, factors: dict[str, float]) -> PlantParams:
        """Scale named parameters, e.g. {"fc": 1.5, "mu": 1.5, "leak": 1.5}."""
        known = {f.name for f in fields(self)} - {"sensors"}
        for name, factor in factors.items():
            if name not in known:
                raise ParameterError(
                    f"perturbation: expected one of {sorted(known)}, got {name!r}"
                )
            if not isinstance(factor, int | float):
                raise ParameterError(
                    f"perturbation.{name}: expected a number, got {type(factor).__name__}"
                )
        changes = {name: getattr(self, name) * float(f) for name, f in factors.items()}
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def stroke_limit(self) -> float:
        """Where a chamber volume would reach zero."""
        return min(self.v0a, self.v0b) / self.area

    def fastest_mode(self) -> tuple[float, str]:
        """(the fastest mode in rad/s, what it is), the bound on the integrator's step: the oil's
        hydraulic mode with the piston centred, the bristles' and end stops' stiffness, or the
        friction's damping on the mass."""
        m = self.mass
        return max((math.sqrt(self.beta * self.area**2 * (1 / self.v0a + 1 / self.v0b) / m),
                    "the hydraulic mode sqrt(beta A^2 (1/v0a + 1/v0b) / mass)"),
                   (math.sqrt((self.sigma0 + (self.stop_k if self.stop_x > 0 else 0.0)) / m),
                    "the bristles' (and end stops') stiffness sqrt(k / mass)"),
                   ((self.sigma1 + self.mu) / m, "the friction's damping (sigma1 + mu) / mass"))

    def unstable_step(self, io_hz: float, substeps: int) -> str:
        """Why an RK4 step of 1/(io_hz substeps) diverges on this plant (every frame would still pass
        its checks), or "" when it is within RK4's stability bound."""
        fastest, what = self.fastest_mode()
        h = 1.0 / (io_hz * substeps)
        if fastest * h < RK4_STABLE:
            return ""
        need = math.ceil(fastest / (RK4_STABLE * io_hz))
        return (f"expected at least {need} substeps at {io_hz:g} Hz (an RK4 step of at most "
                f"{1e6 * RK4_STABLE / fastest:.0f} us for {what}, {fastest:.0f} rad/s), got {substeps} "
                f"({1e6 * h:.0f} us: the plant would diverge)")


RK4_STABLE = 2.78  # |lambda| h within which RK4 is stable on the real and imaginary axes (2.785, 2.828)


KERNEL_FIELDS = (
    "v0a", "v0b", "area", "mass", "beta", "leak", "sigma0", "sigma1", "fc", "fs", "vs", "mu",
    "cp", "omega_max", "motor_tau", "motor_rate_limit", "sigma1_vd", "stop_x", "stop_k",
    "stop_c", "relief_p", "relief_k", "cavitation_p", "cavitation_k",
)  # fmt: skip
IDX = {name: i for i, name in enumerate(KERNEL_FIELDS)}


def from_dict(data: dict[str, Any], where: str = "plant") -> PlantParams:
    """Build parameters from a mapping, naming any bad key or value."""
    return _dataclass_from_dict(PlantParams, data, where)


def _dataclass_from_dict(cls: type, data: dict[str, Any], where: str) -> Any:
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ParameterError(f"{where}.{key}: unknown parameter; expected one of {sorted(known)}")
        if key == "sensors":
            if not isinstance(value, dict):
                raise ParameterError(f"{where}.sensors: expected a table, got {type(value).__name__}")
            kwargs[key] = _dataclass_from_dict(SensorParams, value, f"{where}.sensors")
            continue
        default = getattr(cls(), key)
        if isinstance(default, int) and not isinstance(default, bool):
            if not isinstance(value, int) or isinstance(value, bool):
                raise ParameterError(f"{where}.{key}: expected an integer, got {value!r}")
        elif not isinstance(value, int | float) or isinstance(value, bool):
            raise ParameterError(f"{where}.{key}: expected a number, got {value!r}")
        if not np.isfinite(value):
            raise ParameterError(f"{where}.{key}: expected a finite number, got {value!r}")
        kwargs[key] = type(default)(value)
    return cls(**kwargs)


def preset_names() -> list[str]:
    return ["seed-table1", *sorted(p.stem for p in PRESET_DIR.glob("*.toml"))]


def load_preset(name: str) -> PlantParams:
    """`seed-table1` is built in (the chapter as printed); others are TOML files."""
    if name == "seed-table1":
        return PlantParams()
    path = Path(name) if name.endswith(".toml") else PRESET_DIR / f"{name}.toml"
    if not path.is_file():
        raise ParameterError(f"plant preset: expected one of {preset_names()} or a .toml path, got {name!r}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"plant preset {path}: invalid TOML: {exc}") from exc
    base = data.pop("base", "seed-table1")
    merged = load_preset(base).to_dict() if base != name else PlantParams().to_dict()
    sensors = {**merged.pop("sensors"), **data.pop("sensors", {})}
    merged.update(data)
    merged["sensors"] = sensors
    return from_dict(merged, where=f"preset {name}")
