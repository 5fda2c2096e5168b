"""What the plan's open tables mean: each reference kind's fields, each perturbation name, each
controller key, with its unit and bounds, and their JSON Schema built from the live registries
(controller_target.references, plant_emulator.params, controller_target.config), so the schema
cannot name a field the code lacks; a field without its meaning here is an error at build.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from bench.errors import PlanError


@dataclasses.dataclass(frozen=True)
class Field:
    unit: str
    meaning: str
    positive: bool = False  # > 0; else >= 0 when `nonnegative`
    nonnegative: bool = False


REFERENCE_KINDS = {
    "seed": "the chapter's eq. (44): x_d = A (sin(0.25 pi t) + sin(0.05 pi t)); its peak is 2 A",
    "sine": "x_d = offset + A sin(2 pi f t), starting at the offset and rising",
    "chirp": "x_d = A sin(phase), the frequency swept linearly from f0 to f1 over sweep_s, then held at f1",
    "square": "+A for the first half of each period, -A for the second (about the offset), starting at +A "
              "(no edge at t = 0), through the 4th-order prefilter 1/(tau s + 1)^4",
    "step": "0 until at_s, then A, through the 4th-order prefilter",
    "trapezoid": "ramp 0 to A over ramp_s, hold hold_s, ramp back to 0, hold; repeats; through the prefilter",
    "file": "a CSV file with columns t (s) and x_d (m), interpolated linearly, through the prefilter",
    "stream": "the bench streams the [demand] table's reference as EHA_PositionDemand frames; the controller "
              "follows them through the prefilter (for a device that cannot generate references)",
}
_AMPLITUDE = {
    "seed": "amplitude of each of the two sines, m (the peak is twice this)",
    "square": "the peak: the wave is +-A about the offset, starting at +A",
    "step": "the height of the step",
    "trapezoid": "the plateau's height (the low plateau is 0)",
}
REFERENCE_FIELDS = {
    "amplitude_m": Field("m", "amplitude: the peak excursion from the offset"),
    "offset_m": Field("m", "the centre the reference moves about"),
    "frequency_hz": Field("Hz", "frequency", positive=True),
    "f0_hz": Field("Hz", "the sweep's start frequency", nonnegative=True),
    "f1_hz": Field("Hz", "the sweep's end frequency", positive=True),
    "sweep_s": Field("s", "the sweep's length", positive=True),
    "period_s": Field("s", "one full period: a high and a low plateau", positive=True),
    "tau_s": Field("s", "time constant of each of the prefilter's four lags (its step response reaches 90% "
                   "at about 6.7 tau)", positive=True),
    "at_s": Field("s", "when the step comes, from the run's start", nonnegative=True),
    "ramp_s": Field("s", "each ramp's length", positive=True),
    "hold_s": Field("s", "each plateau's length", nonnegative=True),
    "path": Field("", "the CSV file (columns t, x_d)"),
}

PLANT_PARAMETERS = {
    "v0a": Field("m^3", "chamber A's volume with the piston centred"),
    "v0b": Field("m^3", "chamber B's volume with the piston centred"),
    "area": Field("m^2", "piston area"),
    "mass": Field("kg", "moving mass"),
    "beta": Field("Pa", "the oil's bulk modulus"),
    "leak": Field("m^3/(s Pa)", "pump leakage factor Lf"),
    "sigma0": Field("N/m", "LuGre bristle stiffness"),
    "sigma1": Field("N s/m", "LuGre bristle damping"),
    "fc": Field("N", "Coulomb friction"),
    "fs": Field("N", "static friction (added to fc in g(v): break-away is fc + fs)"),
    "vs": Field("m/s", "Stribeck velocity"),
    "mu": Field("N s/m", "viscous friction"),
    "cp": Field("m^3/rad", "pump displacement"),
    "omega_max": Field("rad/s", "the motor's speed limit"),
    "motor_tau": Field("s", "first-order motor lag; 0 = ideal"),
    "motor_rate_limit": Field("rad/s^2", "motor acceleration limit; 0 = none"),
    "sigma1_vd": Field("m/s", "> 0: sigma1 * exp(-(v/vd)^2), velocity-dependent damping; 0 = off"),
    "stop_x": Field("m", "> 0: end stops at +-stop_x; 0 = none"),
    "stop_k": Field("N/m", "end-stop stiffness"),
    "stop_c": Field("N s/m", "end-stop damping"),
    "relief_p": Field("Pa", "> 0: crossover relief valves open at |P_A - P_B| > relief_p; 0 = none"),
    "relief_k": Field("m^3/(s Pa)", "relief valve flow gain"),
    "cavitation_p": Field("Pa", "pressure below which make-up flow enters a chamber"),
    "cavitation_k": Field("m^3/(s Pa)", "make-up flow gain"),
    "p0": Field("Pa", "initial pressure in both chambers"),
}

CONTROLLER_KEYS = {
    "rate_hz": Field("Hz", "the controller's step rate; must equal plant.io_hz (it steps on each LVDT frame)",
                     positive=True),
    "k1": Field("1/s", "back-stepping gain of the position error"),
    "k2": Field("1/s", "back-stepping gain of the velocity error"),
    "k3": Field("1/s", "back-stepping gain of the acceleration error"),
    "gamma": Field("1/s per (m/s^2)", "adaptation gain of the gamma-law, eq. (38); 0 = off"),
    "dob": Field("", "1 = the ABSC uses the disturbance observer's estimate, 0 = not"),
    "fgamma_max": Field("m/s^3", "clamp of the gamma-law integral"),
    "kp": Field("rad/s per m", "PID proportional gain"),
    "ki": Field("rad/s per m s", "PID integral gain"),
    "kd": Field("rad/s per m/s", "PID derivative gain"),
    "ff_velocity": Field("", "PID velocity feed-forward factor on area/cp * x_d'"),
    "kr": Field("1/s", "reduced back-stepping gain"),
    "kri": Field("1/s^2", "reduced back-stepping integral gain"),
    "est_damping": Field("1/s", "the estimator model's damping c"),
    "est_q_a": Field("(m/s^3)^2 s", "the estimator's jerk noise density"),
    "est_q_d": Field("", "the estimator's disturbance noise density"),
    "est_r": Field("m^2", "measurement variance; 0 = from the sensor resolution and noise"),
    "sensor_resolution_m": Field("m", "the LVDT resolution the estimator assumes"),
    "sensor_noise_m": Field("m", "the LVDT noise the estimator assumes"),
    "soft_limit_m": Field("m", "soft position limits: the controller disarms outside +-this", positive=True),
}
CONTROLLER_KINDS = {"bsc": "back-stepping control (the chapter's BSC)", "absc": "adaptive back-stepping (ABSC, with "
                    "the disturbance observer)", "rbsc": "reduced back-stepping: the pump as a velocity source with "
                    "integral action", "pid": "PID with velocity feed-forward"}


def _prop(f: Field, default: Any = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "string" if f.unit == "" and isinstance(default, str) else "number",
                           "description": f.meaning}
    if f.unit:
        out["x-unit"] = f.unit
    if default is not None:
        out["default"] = default
    if f.positive:
        out["exclusiveMinimum"] = 0
    elif f.nonnegative:
        out["minimum"] = 0
    return out


def _described(table: dict[str, Field], name: str, where: str) -> Field:
    if name not in table:
        raise PlanError(f"{where}.{name}: the plan schema has no meaning for it; add it to bench/plans/fields.py")
    return table[name]


def reference_schema() -> dict[str, dict[str, Any]]:
    """$defs: Reference (oneOf the kinds) and Reference_<kind> for every registered kind."""
    from controller_target.references import Reference

    defs: dict[str, dict[str, Any]] = {}
    for kind, cls in sorted(Reference._registry.items()):
        props: dict[str, Any] = {"kind": {"const": kind, "description": "the reference's kind"}}
        for f in dataclasses.fields(cls):
            meta = _described(REFERENCE_FIELDS, f.name, f"reference (kind {kind})")
            if kind in _AMPLITUDE and f.name == "amplitude_m":
                meta = dataclasses.replace(meta, meaning=_AMPLITUDE[kind])
            props[f.name] = _prop(meta, f.default)
        defs[f"Reference_{kind}"] = {"type": "object", "title": kind, "additionalProperties": False,
                                     "description": _described_kind(kind), "properties": props,
                                     "required": ["kind"] if kind != "seed" else []}
    defs["Reference"] = {"description": "the position reference the controller follows; kind picks the shape",
                         "oneOf": [{"$ref": f"#/$defs/Reference_{k}"} for k in sorted(Reference._registry)]}
    return defs


def _described_kind(kind: str) -> str:
    if kind not in REFERENCE_KINDS:
        raise PlanError(f"reference.kind {kind!r}: the plan schema has no meaning for it; add it to bench/plans/fields.py")
    return REFERENCE_KINDS[kind]


def perturbation_schema() -> dict[str, Any]:
    from plant_emulator.params import PlantParams

    props = {}
    for f in dataclasses.fields(PlantParams):
        if f.name == "sensors":
            continue
        meta = _described(PLANT_PARAMETERS, f.name, "plant.perturbation")
        props[f.name] = {"type": "number", "description": f"factor on the preset's {f.name}: {meta.meaning} "
                         f"(the preset's value is in {meta.unit or 'no unit'}; the factor has none)",
                         "x-unit": meta.unit, "default": 1.0}
    return {"type": "object", "additionalProperties": False, "properties": props,
            "description": "factors on the preset's parameters, e.g. {fc = 1.3} is Coulomb friction +30%"}


def controller_schema() -> dict[str, Any]:
    from controller_target.config import GAIN_PRESETS, TUNABLE, ControllerConfig, NominalModel

    base = ControllerConfig()
    props: dict[str, Any] = {
        "kind": {"enum": sorted(CONTROLLER_KINDS), "default": base.kind,
                 "description": "the control law: " + "; ".join(f"{k}: {v}" for k, v in sorted(CONTROLLER_KINDS.items()))},
        "preset": {"enum": sorted(GAIN_PRESETS), "description": "a gain preset for the kind (kind must be given "
                   "beside it); keys given here override the preset's", "x-preset-kinds":
                   {p: sorted(kinds) for p, kinds in sorted(GAIN_PRESETS.items())}},
    }
    for name in TUNABLE:
        props[name] = _prop(_described(CONTROLLER_KEYS, name, "controller"), getattr(base, name))
    model = {f.name: {"type": "number", "default": f.default, "x-unit": PLANT_PARAMETERS[f.name].unit,
                      "description": f"the controller's belief of the plant's {f.name}: "
                      f"{PLANT_PARAMETERS[f.name].meaning}"} for f in dataclasses.fields(NominalModel)}
    props["model"] = {"type": "object", "additionalProperties": False, "properties": model,
                      "description": "the nominal plant model the law is designed on (Table 1's values)"}
    return {"type": "object", "additionalProperties": False, "properties": props, "dependentRequired": {"preset": ["kind"]},
            "description": "the controller the bench starts (unless external = \"controller\")"}


def bounds_error(where: str, name: str, value: float) -> str | None:
    """The bound a reference field breaks, as an error text, or None."""
    f = REFERENCE_FIELDS.get(name)
    if f is None or isinstance(value, str):
        return None
    if f.positive and not value > 0:
        return f"{where}.{name}: expected > 0 {f.unit} ({f.meaning}), got {value!r}"
    if f.nonnegative and not value >= 0:
        return f"{where}.{name}: expected >= 0 {f.unit} ({f.meaning}), got {value!r}"
    return None
