"""What a plan cannot mean, refused at load: a reference beyond the plant's physical range or the
motor's speed, a field that must be positive, a criterion that could never be judged as written.

The limits come from the plant's (perturbed) parameters, the controller's configuration and the
DBC, never from literals here. A square, step or file reference is checked for its position only:
its edges pass through the prefilter and may meet the motor's limit for a moment (measured by
saturation_time_s), which is meant; a sine's, the seed's, a chirp's or a trapezoid's sustained
rate is checked against the motor's.
"""

from __future__ import annotations

import functools
import math
from dataclasses import fields
from typing import Any

from bench.errors import PlanError
from bench.judging.criteria import Criterion
from bench.judging.metrics import METRICS
from bench.plans.fields import bounds_error
from controller_target.config import GAIN_PRESETS, ControllerConfig
from plant_emulator.params import PlantParams


@functools.cache
def lvdt_range_m() -> float:
    """The largest position EHA_LVDT can carry, from the DBC."""
    from protocols.codec import load_database

    signal = load_database().get_message_by_name("EHA_LVDT").get_signal_by_name("Position")
    return float(min(abs(signal.minimum), abs(signal.maximum)))


def position_limits(params: PlantParams, config: ControllerConfig) -> list[tuple[float, str]]:
    """(limit, what sets it), each a bound on |x_d| in m."""
    out = [(params.stroke_limit, "the stroke (a chamber's volume reaches zero: min(v0a, v0b) / area)"),
           (params.sensors.lvdt_range_m, "the plant's LVDT range (sensors.lvdt_range_m)"),
           (lvdt_range_m(), "the DBC's EHA_LVDT Position range"),
           (config.soft_limit_m, "the controller's soft limit (controller.soft_limit_m, where it disarms)")]
    if params.stop_x > 0:
        out.append((params.stop_x, "the plant's end stops (stop_x)"))
    return out


def speed_limit_m_s(params: PlantParams) -> float:
    """The piston speed the motor reaches at its speed limit: omega_max * cp / area."""
    return params.omega_max * params.cp / params.area


def _given(spec: dict[str, Any]) -> dict[str, Any]:
    """The reference's fields with its kind's defaults filled in."""
    from controller_target.references import Reference

    cls = Reference._registry[spec.get("kind", "seed")]
    return {**{f.name: f.default for f in fields(cls)}, **spec}


def _peaks(spec: dict[str, Any]) -> tuple[float, float | None, str]:
    """(peak |x_d| in m, sustained peak |x_d'| in m/s or None when not checked, how the rate comes)."""
    r = _given(spec)
    kind, a = r.get("kind", "seed"), abs(float(r.get("amplitude_m", 0.0)))
    off = abs(float(r.get("offset_m", 0.0)))
    if kind == "seed":
        return 2 * a, a * 0.3 * math.pi, "A (0.25 pi + 0.05 pi)"
    if kind == "sine":
        return off + a, a * 2 * math.pi * r["frequency_hz"], "2 pi f A"
    if kind == "chirp":
        return a, a * 2 * math.pi * max(r["f0_hz"], r["f1_hz"]), "2 pi max(f0, f1) A"
    if kind == "trapezoid":
        return a, a / r["ramp_s"], "A / ramp_s"
    if kind == "file":
        from controller_target.references import make_reference

        return float(max(abs(make_reference(spec)._x))), None, ""  # type: ignore[attr-defined]
    return off + a, None, ""


def check_reference(spec: dict[str, Any], where: str, params: PlantParams, config: ControllerConfig) -> None:
    """A made reference (make_reference accepted it) within the plant's range and the motor's speed."""
    for key, value in spec.items():
        if (err := bounds_error(where, key, value)) is not None:
            raise PlanError(err)
    if spec.get("kind") == "stream":
        return
    peak, rate, how = _peaks(spec)
    limit, what = min(position_limits(params, config))
    if peak > limit:
        raise PlanError(f"{where}: expected a reference within +-{limit:.4g} m, {what}; got a peak |x_d| of "
                        f"{peak:.4g} m ({_shown(spec)})")
    v_max = speed_limit_m_s(params)
    if rate is not None and rate > v_max:
        raise PlanError(f"{where}: expected a rate within the motor's, {v_max:.4g} m/s (omega_max {params.omega_max:g} "
                        f"rad/s * cp / area); got {how} = {rate:.4g} m/s ({_shown(spec)})")


def _shown(spec: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in spec.items())


def check_preset(controller: dict[str, Any]) -> None:
    """A gain preset names gains per law: the law must be named beside it, and the preset must have it."""
    preset = controller.get("preset")
    if preset is None or preset not in GAIN_PRESETS:
        return  # unknown presets: controller_target.config names them
    kinds = sorted(GAIN_PRESETS[preset])
    if "kind" not in controller:
        raise PlanError(f"controller.kind: expected a kind beside preset {preset!r} (it has gains for "
                        f"{', '.join(kinds)}), got none")
    if controller["kind"] not in kinds:
        raise PlanError(f"controller.preset: expected a preset with gains for kind {controller['kind']!r}; "
                        f"{preset!r} has gains for {', '.join(kinds)} only")


SQUARE = "a square reference"  # the steady-state metrics' need (bench/judging/catalog.py)


def check_criterion(c: Criterion, where: str, mode: str, reference_kind: str = "square") -> Criterion:
    """The criterion with its metric's unit filled in; refused when it could never be judged as written
    (reference_kind: the reference the controller follows, the demand's when it is streamed)."""
    m = METRICS.get(c.metric)
    if m is None:
        raise PlanError(f"{where}.metric: expected a declared metric (hil-bench metrics), got {c.metric!r}; "
                        f"known: {', '.join(sorted(n for n, d in METRICS.items() if d.judgeable))}")
    if not m.judgeable:
        raise PlanError(f"{where}.metric: expected a metric that is a number, got {c.metric!r}, a {m.kind} "
                        f"({m.description})")
    if mode not in m.modes:
        raise PlanError(f"{where}.metric: expected a metric a {mode} run produces, got {c.metric!r}, which "
                        f"{' and '.join(m.modes)} runs produce only")
    if m.needs == SQUARE and reference_kind != "square":
        raise PlanError(f"{where}.metric: expected a metric a {reference_kind!r} reference produces, got {c.metric!r}, "
                        f"which needs {SQUARE} (see tracking_rms_settled_m for any reference)")
    if c.units and c.units != m.units:
        raise PlanError(f"{where}.units: expected {m.units!r}, the unit {c.metric} is declared in (limits are "
                        f"compared in it, units are not converted), or none; got {c.units!r}")
    if c.min is not None and c.max is not None and c.min > c.max:
        raise PlanError(f"{where}: expected min <= max, got min {c.min:g} > max {c.max:g} (no value could pass)")
    for key in ("min", "max", "marginal"):
        v = getattr(c, key)
        if v is not None and not math.isfinite(v):
            raise PlanError(f"{where}.{key}: expected a finite number, got {v!r}")
    if c.units:
        return c
    return Criterion(c.metric, c.min, c.max, c.marginal, m.units, c.description)



def check_integration_step(params: PlantParams, io_hz: float, substeps: int) -> None:
    if why := params.unstable_step(io_hz, substeps):
        raise PlanError(f"plant.substeps: {why}")
