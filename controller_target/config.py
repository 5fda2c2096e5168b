"""Controller configuration: one frozen dataclass per run, gain presets, kernel arrays."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from controller_target import layout
from controller_target.errors import ConfigError
from controller_target.estimator import EstimatorDesign


@dataclass(frozen=True)
class NominalModel:
    """What the controller believes about the plant (Table 1 nominal values)."""

    area: float = 5.58e-3
    cp: float = 1.591e-6
    mass: float = 5.0
    beta: float = 1.7e9
    v0a: float = 3.712e-4
    v0b: float = 3.712e-4
    leak: float = 3.16e-16
    omega_max: float = 178.0


@dataclass(frozen=True)
class ControllerConfig:
    """Everything that fixes a controller's behaviour; frozen into each run record."""

    kind: str = "absc"
    rate_hz: float = 1000.0
    k1: float = 60.0
    k2: float = 60.0
    k3: float = 60.0
    gamma: float = 0.0  # gamma-law of eq. (38), 1/s per (m/s^2)
    dob: float = 1.0  # 1 = use the disturbance observer's estimate in the ABSC
    fgamma_max: float = 1e7  # clamp of the gamma-law integral, m/s^3
    kp: float = 2000.0  # PID, rad/s per m
    ki: float = 0.0
    kd: float = 0.0
    ff_velocity: float = 1.0  # PID velocity feed-forward (area/cp * x_d')
    kr: float = 60.0  # reduced back-stepping, 1/s
    kri: float = 0.0  # reduced back-stepping integral, 1/s^2
    est_damping: float = 0.0  # estimator model damping c, 1/s
    est_q_a: float = 1e6  # jerk noise density on a, (m/s^3)^2 s
    est_q_d: float = 1e12  # disturbance noise density on d
    est_r: float = 0.0  # measurement variance; 0 = from the sensor resolution below
    sensor_resolution_m: float = 1e-8
    sensor_noise_m: float = 0.0
    soft_limit_m: float = 0.06  # soft position limits: disarm outside +-
    model: NominalModel = field(default_factory=NominalModel)

    def __post_init__(self) -> None:
        layout.law(self.kind)  # a registered law, or the error naming them
        if not self.rate_hz > 0:
            raise ConfigError(f"controller.rate_hz: expected > 0, got {self.rate_hz!r}")

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def params_array(self) -> np.ndarray:
        m = self.model
        values = {
            "kind": float(layout.KIND_NAMES[self.kind]), "period": self.period, "k1": self.k1,
            "k2": self.k2, "k3": self.k3, "gamma": self.gamma, "area": m.area, "cp": m.cp,
            "mass": m.mass, "beta": m.beta, "v0a": m.v0a, "v0b": m.v0b, "leak": m.leak,
            "omega_max": m.omega_max, "kp": self.kp, "ki": self.ki, "kd": self.kd, "kr": self.kr,
            "kri": self.kri, "dob_on": self.dob, "ff_velocity": self.ff_velocity,
            "x_soft": self.soft_limit_m, "fgamma_max": self.fgamma_max,
        }  # fmt: skip
        return np.array([values[name] for name in layout.PARAM_NAMES], dtype=np.float64)

    def estimator(self) -> EstimatorDesign:
        m = self.model
        s = 1.0 / m.v0a + 1.0 / m.v0b
        r = self.est_r or max(self.sensor_noise_m**2 + self.sensor_resolution_m**2 / 12.0, 1e-20)
        return EstimatorDesign(
            kappa0=m.beta * m.area**2 * s / m.mass,
            b0=m.beta * m.area * m.cp * s / m.mass,
            damping=self.est_damping,
            period=self.period,
            q_a=self.est_q_a,
            q_d=self.est_q_d,
            r=r,
        )

    def gains_array(self) -> np.ndarray:
        return self.estimator().matrices()

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> ControllerConfig:
        return dataclasses.replace(self, **changes)


TUNABLE = tuple(f.name for f in fields(ControllerConfig) if f.name not in ("model", "kind"))


def from_dict(data: dict[str, Any], where: str = "controller") -> ControllerConfig:
    """Build a config from a plan table, naming any bad key or value."""
    base = ControllerConfig()
    kwargs: dict[str, Any] = {}
    preset = data.get("preset")
    if preset is not None:
        if preset not in GAIN_PRESETS:
            raise ConfigError(f"{where}.preset: expected one of {sorted(GAIN_PRESETS)}, got {preset!r}")
        kwargs.update(GAIN_PRESETS[preset].get(data.get("kind", "absc"), {}))
    for key, value in data.items():
        if key in ("preset", "reference"):
            continue
        if key == "kind":
            if not isinstance(value, str):
                raise ConfigError(f"{where}.kind: expected a string, got {value!r}")
            kwargs[key] = value
        elif key == "model":
            if not isinstance(value, dict):
                raise ConfigError(f"{where}.model: expected a table, got {value!r}")
            known = {f.name for f in fields(NominalModel)}
            for k, v in value.items():
                if k not in known:
                    raise ConfigError(f"{where}.model.{k}: unknown; expected one of {sorted(known)}")
                if not isinstance(v, int | float) or isinstance(v, bool):
                    raise ConfigError(f"{where}.model.{k}: expected a number, got {v!r}")
            kwargs[key] = NominalModel(**{k: float(v) for k, v in value.items()})
        elif key in TUNABLE:
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ConfigError(f"{where}.{key}: expected a number, got {value!r}")
            kwargs[key] = float(value)
        else:
            raise ConfigError(
                f"{where}.{key}: unknown; expected one of {sorted((*TUNABLE, 'kind', 'model', 'preset', 'reference'))}"
            )
    return dataclasses.replace(base, **kwargs)


# Gain presets: see controller_target/DESIGN.md for how each was chosen.
_SEED_TABLE2 = {"rate_hz": 10000.0, "k1": 50.0, "k2": 40.0, "k3": 50.0, "est_q_d": 1e14}
GAIN_PRESETS: dict[str, dict[str, dict[str, float]]] = {
    # Table 2 of the chapter: same gains for both laws; the jerk-level design needs the
    # hydraulic mode (1.2 kHz) resolved, so the loop runs at 10 kHz (DESIGN.md).
    "seed-table2": {"bsc": _SEED_TABLE2, "absc": _SEED_TABLE2},
    # The realistic 1 kHz bench (LVDT 1 um / 0.3 um noise, 4 ms motor lag): pump as a
    # velocity source plus integral action; scanned with bench.nodes.inprocess (DESIGN.md).
    "tuned": {
        "rbsc": {"kr": 40.0, "kri": 1600.0, "est_q_a": 1e6, "est_q_d": 0.0,
                 "sensor_resolution_m": 1e-6, "sensor_noise_m": 3e-7},
    },
}
