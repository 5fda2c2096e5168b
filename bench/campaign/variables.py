"""The `[vary]` table: what a campaign may vary, how, and a check that every value builds a runnable plan.

Sections: plant (PlantParams: Table 1, friction, leakage, bulk modulus, mass, motor lag...),
sensors (SensorParams: noise, quantisation, delay), perturbation (factors on the preset),
controller (gains, observer; not the rate, which the plan's plant.io_hz fixes), reference.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from statistics import NormalDist
from typing import TYPE_CHECKING, Any

from bench.campaign.errors import CampaignError
from bench.errors import PlanError
from controller_target.config import TUNABLE, ControllerConfig
from controller_target.errors import ControllerError
from controller_target.references import Reference, make_reference
from plant_emulator.params import PlantParams, SensorParams

if TYPE_CHECKING:
    from bench.plans import plan as plan_mod
DISTRIBUTIONS = ("uniform", "normal", "log-uniform")
_PLANT_FIELDS = {f.name for f in fields(PlantParams)} - {"sensors"}
_SENSOR_FIELDS = {f.name for f in fields(SensorParams)}
_POSITIVE = {"v0a", "v0b", "area", "mass", "beta", "cp", "omega_max", "vs"}  # zero or below is not a plant
_SECTIONS = {
    "plant": _PLANT_FIELDS, "sensors": _SENSOR_FIELDS, "perturbation": _PLANT_FIELDS,
    "controller": set(TUNABLE) - {"rate_hz"},  # the rate is tied to the plan's plant.io_hz
    "reference": None,  # keys depend on the reference kind; checked by building each reference
}  # fmt: skip
_VAR = {"dist": str, "low": float, "high": float, "mean": float, "sd": float, "grid": list, "relative": bool}


@dataclass(frozen=True)
class Variable:
    """One thing that varies: `section.key`, drawn from a distribution or stepped over a grid."""

    name: str  # "plant.fc", "sensors.lvdt_noise_m", "controller.k1", "reference.amplitude_m", ...
    dist: str  # one of DISTRIBUTIONS, or "grid"
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    sd: float | None = None
    grid: tuple[Any, ...] = ()
    relative: bool = False  # the value multiplies the case's plan value instead of replacing it

    @property
    def section(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def key(self) -> str:
        return self.name.split(".", 1)[1]

    def extremes(self) -> tuple[Any, ...]:
        """The values validation tries: the bounds of a distribution, every point of a grid."""
        return self.grid if self.dist == "grid" else (self.low, self.high)



def check_table(data: Any, schema: dict[str, type], where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise CampaignError(f"{where}: expected a table, got {data!r}")
    for key, value in data.items():
        if key not in schema:
            raise CampaignError(f"{where}.{key}: unknown key; expected one of {sorted(schema)}")
        want = schema[key]
        if want is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        else:
            ok = isinstance(value, want) and not (want is int and isinstance(value, bool))
        if not ok:
            raise CampaignError(f"{where}.{key}: expected {want.__name__}, got {type(value).__name__} {value!r}")
    return data

def _variable(name: str, data: Any) -> Variable:
    where = f"vary.{name}"
    d = check_table(data, _VAR, where)
    if ("dist" in d) == ("grid" in d):
        raise CampaignError(f"{where}: expected exactly one of dist (a distribution) or grid (a list of values), got {sorted(d)}")
    rel = bool(d.get("relative", False))
    if "grid" in d:
        grid = d["grid"]
        extra = set(d) - {"grid", "relative"}
        if extra:
            raise CampaignError(f"{where}: a grid takes no {sorted(extra)}")
        if not grid:
            raise CampaignError(f"{where}.grid: expected at least one value, got []")
        strings = name == "reference.kind"
        for i, g in enumerate(grid):
            ok = isinstance(g, str) if strings else isinstance(g, int | float) and not isinstance(g, bool) and math.isfinite(g)
            if not ok:
                want = "a reference kind" if strings else "a finite number"
                raise CampaignError(f"{where}.grid[{i}]: expected {want}, got {g!r}")
        return Variable(name, "grid", grid=tuple(grid), relative=rel)
    dist = d["dist"]
    if dist not in DISTRIBUTIONS:
        raise CampaignError(f"{where}.dist: expected one of {list(DISTRIBUTIONS)}, got {dist!r}")
    if "low" not in d or "high" not in d:
        raise CampaignError(f"{where}: expected bounds low and high for a {dist} distribution, got {sorted(d)}")
    lo, hi = float(d["low"]), float(d["high"])
    if not lo < hi:
        raise CampaignError(f"{where}: expected low < high, got low {lo!r}, high {hi!r}")
    if dist == "log-uniform" and lo <= 0:
        raise CampaignError(f"{where}.low: expected > 0 for a log-uniform distribution, got {lo!r}")
    mean = sd = None
    if dist == "normal":
        if "mean" not in d or "sd" not in d:
            raise CampaignError(f"{where}: expected mean and sd for a normal distribution, got {sorted(d)}")
        mean, sd = float(d["mean"]), float(d["sd"])
        if not sd > 0:
            raise CampaignError(f"{where}.sd: expected > 0, got {sd!r}")
        nd = NormalDist(mean, sd)
        if nd.cdf(hi) - nd.cdf(lo) < 1e-6:
            raise CampaignError(f"{where}: expected bounds holding some of the normal's mass, got [{lo:g}, {hi:g}] "
                                f"around mean {mean:g}, sd {sd:g}")
    elif set(d) & {"mean", "sd"}:
        raise CampaignError(f"{where}: mean and sd belong to a normal distribution, not {dist!r}")
    return Variable(name, dist, low=lo, high=hi, mean=mean, sd=sd, relative=rel)


def parse_vary(vary: Any) -> tuple[Variable, ...]:
    out = []
    for section, table in check_table(vary, dict.fromkeys(_SECTIONS, dict), "vary").items():
        known = _SECTIONS[section]
        for key, spec in table.items():
            if known is not None and key not in known:
                raise CampaignError(f"vary.{section}.{key}: unknown parameter; expected one of {sorted(known)}")
            var = _variable(f"{section}.{key}", spec)
            if var.relative and section == "perturbation":
                raise CampaignError(f"vary.{var.name}.relative: a perturbation is already a factor on the preset")
            if var.relative and var.key == "kind":
                raise CampaignError(f"vary.{var.name}.relative: expected false for the reference kind")
            out.append(var)
    if not out:
        raise CampaignError("vary: expected at least one parameter to vary")
    return tuple(out)

def check_values(case_name: str, plan: plan_mod.Plan, variables: tuple[Variable, ...]) -> None:
    """Every bound or grid value must give a plant, a controller and a reference that can be built
    (by `apply`, the code the runs use)."""

    kinds = next((v.grid for v in variables if v.name == "reference.kind"), (plan.reference.get("kind", "seed"),))
    for kind in kinds:
        if kind not in Reference._registry or kind in ("stream", "file"):
            raise CampaignError(f"vary.reference.kind: expected a generated reference kind in-process, got {kind!r}")
    for var in variables:
        for value in var.extremes():
            if var.name == "reference.kind":
                continue
            where = f"vary.{var.name} = {value!r} in case {case_name}"
            if var.section in ("plant", "sensors", "perturbation"):
                base = _plant_value(plan, var)
                if isinstance(base, int) and not isinstance(base, bool) and (var.dist != "grid" or value != int(value)):
                    raise CampaignError(f"vary.{var.name}: expected a grid of integers (an integer parameter), got {value!r}")
                v = value * base if var.relative else value
                if var.section == "perturbation" and value < 0:
                    raise CampaignError(f"{where}: expected a factor >= 0")
                if var.key in _POSITIVE and var.section != "perturbation" and not v > 0:
                    raise CampaignError(f"{where}: expected a value giving {var.key} > 0, got {v!r}")
                if var.section != "perturbation" and base >= 0 and v < 0:
                    raise CampaignError(f"{where}: expected a value giving {var.key} >= 0, got {v!r}")
            for kind in kinds:
                try:
                    _, _, ref = apply(plan, {var.name: value, "reference.kind": kind}, variables)
                    make_reference(ref)
                except (ControllerError, PlanError, ValueError, TypeError) as exc:
                    raise CampaignError(f"{where}: {exc}") from exc


def _plant_value(plan: plan_mod.Plan, var: Variable) -> Any:
    if var.section == "perturbation":
        return 1.0
    params = plan.plant.params()
    return getattr(params.sensors if var.section == "sensors" else params, var.key)


def apply(plan: plan_mod.Plan, values: dict[str, Any], variables: tuple[Variable, ...]) -> tuple[PlantParams, ControllerConfig,
                                                                                      dict[str, Any]]:
    """The plant, controller and reference of `plan` with `values` set (relative ones multiply the plan's)."""
    rel = {v.name: v.relative for v in variables}
    by = {s: {k.split(".", 1)[1]: x for k, x in values.items() if k.startswith(s + ".")}
          for s in ("plant", "sensors", "perturbation", "controller", "reference")}
    pert = {**plan.plant.perturbation, **by["perturbation"]}
    plant = dataclasses.replace(plan.plant, perturbation=pert).params()

    def resolved(section: str, base: Any) -> dict[str, Any]:
        out = {}
        for k, x in by[section].items():
            old = getattr(base, k)
            x = x * old if rel.get(f"{section}.{k}") else x
            out[k] = int(round(x)) if isinstance(old, int) and not isinstance(old, bool) else float(x)
        return out

    sensors = dataclasses.replace(plant.sensors, **resolved("sensors", plant.sensors))
    plant = dataclasses.replace(plant, **resolved("plant", plant), sensors=sensors)
    cfg = plan.controller_config()
    cfg = cfg.replace(**resolved("controller", cfg))
    ref = dict(plan.reference)
    kind = by["reference"].get("kind", ref.get("kind", "seed"))
    if kind != ref.get("kind", "seed"):
        ref = {"kind": kind, **{k: v for k, v in ref.items() if k == "amplitude_m"}}
    for k, x in by["reference"].items():
        if k != "kind":
            old = ref.get(k)
            ref[k] = x * old if rel.get(f"reference.{k}") and isinstance(old, int | float) else x
    return plant, cfg, ref
