"""Test plans: TOML files validated completely before anything starts.

Every error names the field path, what was expected and what came. A plan resolves into a
frozen `Plan` whose `to_dict` is what record.json stores; `hil-bench run record.json` reads
that back, so a run is repeatable from its record alone.
"""

from __future__ import annotations

import functools
import json
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from bench import resources
from bench.criteria import Criterion
from bench.errors import PlanError
from controller_target.config import ControllerConfig
from controller_target.config import from_dict as controller_from_dict
from controller_target.errors import ControllerError
from controller_target.references import make_reference
from plant_emulator.errors import PlantError
from plant_emulator.params import PlantParams, load_preset
from protocols import transport
from protocols.errors import ProtocolError
from protocols.schedule import Event, validate

PLAN_DIR = resources.plan_dir()
# The children's first HEARTBEAT comes after their imports and numba's cached kernels load:
# about 2.5 s CPU each (it was 9.4 s when every child compiled its kernels; the default was 60 s).
# 30 s leaves room for a heavily shared 2-core machine; the SocketCAN QEMU guest imports at
# emulated speed and needs minutes: set the plan key heartbeat_timeout_s there.
HEARTBEAT_TIMEOUT_S = 30.0

_TOP = {
    "name": str, "description": str, "duration_s": float, "mode": str, "transport": str, "seed": int,
    "transient_s": float, "plant": dict, "controller": dict, "reference": dict, "criteria": list,
    "timeout_s": float, "events": list, "external": str, "demand": dict, "gateway": bool, "realtime": dict,
    "heartbeat_timeout_s": float,
}  # fmt: skip
_REALTIME = {"fifo": int, "mlock": bool}
_PLANT = {"preset": str, "perturbation": dict, "io_hz": float, "substeps": int, "speed_hz": float,
          "pressure_hz": float, "status_hz": float, "watchdog_s": float}
_PLANT_RANGES = (("io_hz", 1.0, 20000.0), ("substeps", 1, 1000), ("speed_hz", 0.0, 20000.0),
                 ("pressure_hz", 0.0, 20000.0), ("status_hz", 0.0, 1000.0), ("watchdog_s", 1e-3, 10.0))
_EVENT = {"at_s": float, "at_sample": int, "target": str, "action": str, "name": str, "value": float,
          "duration_s": float, "description": str, "frame": str, "direction": str, "jitter_s": float,
          "burst": int, "frame_id": int}
_CRITERION = {"metric": str, "min": float, "max": float, "marginal": float, "units": str, "description": str}


@dataclass(frozen=True)
class PlantSection:
    preset: str = "seed-table1"
    perturbation: dict[str, float] = field(default_factory=dict)
    io_hz: float = 1000.0
    substeps: int = 10
    speed_hz: float = 100.0
    pressure_hz: float = 100.0
    status_hz: float = 10.0
    watchdog_s: float = 0.05

    def params(self) -> PlantParams:
        return load_preset(self.preset).perturbed(self.perturbation)


@dataclass(frozen=True)
class Plan:
    name: str
    description: str
    duration_s: float
    mode: str
    transport: str
    seed: int
    transient_s: float
    plant: PlantSection
    controller: dict[str, Any]  # as given (preset names kept); `controller_config` resolves it
    reference: dict[str, Any]
    criteria: tuple[Criterion, ...]
    timeout_s: float = 0.0  # wall-clock limit; 0 = derived from the duration
    events: tuple[dict[str, Any], ...] = ()  # as given; `scheduled_events` resolves them to samples
    external: str = ""  # "controller" or "plant": a real device on the bus; the bench starts only the other side
    demand: dict[str, Any] = field(default_factory=dict)  # reference the bench streams (reference.kind = "stream")
    gateway: bool = False  # force the gateway into the path without bus faults (to measure it)
    realtime: dict[str, Any] = field(default_factory=dict)  # {fifo = priority, mlock = true}: off by default
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S  # wait this long for the children's first HEARTBEAT

    def scheduled_events(self) -> list[Event]:
        return [_event(e, self.plant.io_hz, f"events[{i}]") for i, e in enumerate(self.events)]

    @property
    def needs_gateway(self) -> bool:
        """Bus faults (or `gateway = true`) put the bench's gateway between two buses."""
        return self.gateway or any(e.get("target") == "bus" for e in self.events)

    def controller_config(self) -> ControllerConfig:
        return controller_from_dict(dict(self.controller))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["criteria"] = [asdict(c) for c in self.criteria]
        d["events"] = [dict(e) for e in self.events]
        d["resolved"] = {"plant_params": self.plant.params().to_dict(),
                         "controller_config": self.controller_config().to_dict()}
        return d

    def with_overrides(self, duration_s: float | None = None, transport_text: str | None = None) -> Plan:
        d = self.to_dict()
        d.pop("resolved")
        if duration_s is not None:
            d["duration_s"] = duration_s
        if transport_text is not None:
            d["transport"] = transport_text
        return from_dict(d, source="override")


def _check_table(data: dict[str, Any], schema: dict[str, type], where: str) -> None:
    for key, value in data.items():
        if key not in schema:
            raise PlanError(f"{where}{key}: unknown key; expected one of {sorted(schema)}")
        want = schema[key]
        ok = isinstance(value, want) and not (want is int and isinstance(value, bool))
        if want is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok:
            raise PlanError(f"{where}{key}: expected {want.__name__}, got {type(value).__name__} {value!r}")


@functools.cache
def _frame_names() -> frozenset[str]:
    """The DBC's frame names, parsed once (every scheduled_events() call validates events again)."""
    from protocols.codec import Codec

    return frozenset(Codec().frames)


def _event(e: dict[str, Any], io_hz: float, where: str) -> Event:
    if ("at_s" in e) == ("at_sample" in e):
        raise PlanError(f"{where}: expected exactly one of at_s or at_sample, got {sorted(e)}")
    for req in ("target", "action"):
        if req not in e:
            raise PlanError(f"{where}.{req}: missing; expected a string")
    sample = int(e["at_sample"]) if "at_sample" in e else round(float(e["at_s"]) * io_hz)
    ev = Event(sample=sample, target=e["target"], action=e["action"], name=e.get("name", ""),
               value=float(e.get("value", 0.0)), duration_samples=round(float(e.get("duration_s", 0.0)) * io_hz),
               frame=e.get("frame", ""), direction=e.get("direction", "both"), jitter_s=float(e.get("jitter_s", 0.0)),
               burst=int(e.get("burst", 1)), frame_id=int(e.get("frame_id", 0)))
    if ev.frame and ev.frame not in _frame_names():
        raise PlanError(f"{where}.frame: expected a frame of the DBC, one of {sorted(_frame_names())}, got {ev.frame!r}")
    try:
        return validate(ev, where)
    except ProtocolError as exc:
        raise PlanError(str(exc)) from exc


def from_dict(data: dict[str, Any], source: str = "<plan>") -> Plan:
    if not isinstance(data, dict):
        raise PlanError(f"{source}: expected a table at the top level")
    data = {k: v for k, v in data.items() if k != "resolved"}
    _check_table(data, _TOP, "")
    for req in ("name", "duration_s"):
        if req not in data:
            raise PlanError(f"{req}: missing; expected a {_TOP[req].__name__}")
    if not 0 < data["duration_s"] <= 24 * 3600:
        raise PlanError(f"duration_s: expected > 0 and at most a day (86400 s), got {data['duration_s']!r}")
    if data.get("timeout_s", 0) < 0 or data.get("transient_s", 0) < 0:
        raise PlanError(f"timeout_s, transient_s: expected >= 0, got {data.get('timeout_s')!r}, {data.get('transient_s')!r}")
    mode = data.get("mode", "lockstep")
    if mode not in ("realtime", "lockstep"):
        raise PlanError(f"mode: expected 'realtime' or 'lockstep', got {mode!r}")
    tr = data.get("transport", "auto")
    try:
        transport.parse(tr)
    except ProtocolError as exc:
        raise PlanError(f"transport: {exc}") from exc
    plant_data = data.get("plant", {})
    _check_table(plant_data, _PLANT, "plant.")
    pert = plant_data.get("perturbation", {})
    for key, lo, hi in _PLANT_RANGES:
        if key in plant_data and not lo <= plant_data[key] <= hi:
            raise PlanError(f"plant.{key}: expected {lo:g} to {hi:g}, got {plant_data[key]!r}")
    plant = PlantSection(**{k: (float(v) if _PLANT[k] is float else v) for k, v in plant_data.items()})
    try:
        plant.params()
    except PlantError as exc:
        raise PlanError(f"plant: {exc}") from exc
    for k, v in pert.items():
        if not isinstance(v, int | float) or isinstance(v, bool):
            raise PlanError(f"plant.perturbation.{k}: expected a number, got {v!r}")
    ctrl = dict(data.get("controller", {}))
    try:
        config = controller_from_dict(ctrl)
    except ControllerError as exc:
        raise PlanError(str(exc)) from exc
    if abs(config.rate_hz - plant.io_hz) > 1e-9:
        raise PlanError(
            f"plant.io_hz: expected the controller's rate {config.rate_hz:g} Hz (the controller steps on each "
            f"LVDT frame), got {plant.io_hz:g}"
        )
    reference = data.get("reference", {"kind": "seed"})
    try:
        make_reference(reference)
    except ControllerError as exc:
        raise PlanError(str(exc)) from exc
    demand = data.get("demand", {})
    if (reference.get("kind") == "stream") != bool(demand):
        raise PlanError("demand: expected a reference table for the bench to stream exactly when reference.kind = "
                        f"'stream'; got reference.kind {reference.get('kind')!r} and demand {demand!r}")
    if demand:
        if demand.get("kind") == "stream":
            raise PlanError("demand.kind: expected a reference the bench can generate, got 'stream'")
        try:
            make_reference(demand)
        except ControllerError as exc:
            raise PlanError(f"demand: {exc}") from exc
    rt = data.get("realtime", {})
    _check_table(rt, _REALTIME, "realtime.")
    if not 0 <= rt.get("fifo", 0) <= 99:
        raise PlanError(f"realtime.fifo: expected a SCHED_FIFO priority 0 (off) to 99, got {rt['fifo']!r}")
    external = data.get("external", "")
    if external not in ("", "controller", "plant"):
        raise PlanError(f"external: expected 'controller', 'plant' or '' (none), got {external!r}")
    if external and transport.parse(tr).kind == "virtual":
        raise PlanError("transport: expected a bus a real device can be on (socketcan, can:..., isolated) "
                        f"with external = {external!r}, got {tr!r}")
    events = []
    for i, e in enumerate(data.get("events", [])):
        if not isinstance(e, dict):
            raise PlanError(f"events[{i}]: expected a table, got {e!r}")
        e = {k: v for k, v in e.items() if v is not None}
        _check_table(e, _EVENT, f"events[{i}].")
        ev = _event(e, plant.io_hz, f"events[{i}]")
        if ev.sample >= round(float(data["duration_s"]) * plant.io_hz):
            raise PlanError(f"events[{i}].at_s: expected within the run (< duration_s {data['duration_s']:g} s), "
                            f"got sample {ev.sample}")
        events.append(e)
    criteria = []
    for i, c in enumerate(data.get("criteria", [])):
        if not isinstance(c, dict):
            raise PlanError(f"criteria[{i}]: expected a table, got {c!r}")
        c = {k: v for k, v in c.items() if v is not None}  # a record stores absent limits as null
        _check_table(c, _CRITERION, f"criteria[{i}].")
        if "metric" not in c:
            raise PlanError(f"criteria[{i}].metric: missing; expected a metric name")
        if "min" not in c and "max" not in c:
            raise PlanError(f"criteria[{i}]: expected a min or a max limit")
        criteria.append(Criterion(**{k: (float(v) if _CRITERION[k] is float else v) for k, v in c.items()}))
    return Plan(
        name=data["name"], description=data.get("description", ""), duration_s=float(data["duration_s"]),
        mode=mode, transport=tr, seed=int(data.get("seed", 0)), transient_s=float(data.get("transient_s", 2.0)),
        plant=plant, controller=ctrl, reference=dict(reference), criteria=tuple(criteria),
        timeout_s=float(data.get("timeout_s", 0.0)), events=tuple(events), external=external, demand=dict(demand),
        gateway=bool(data.get("gateway", False)), realtime=dict(rt),
        heartbeat_timeout_s=_positive(data, "heartbeat_timeout_s", HEARTBEAT_TIMEOUT_S),
    )  # fmt: skip


def _positive(data: dict[str, Any], key: str, default: float) -> float:
    value = float(data.get(key, default))
    if not value > 0:
        raise PlanError(f"{key}: expected a number of seconds > 0, got {data.get(key)!r}")
    return value


def load(path: str | Path) -> Plan:
    """A plan from TOML, from a run's record.json, or by name from plans/."""
    p = Path(path)
    if not p.exists() and not p.suffix:
        p = PLAN_DIR / f"{path}.toml"
    if not p.is_file():
        raise PlanError(f"plan: expected a .toml file, a record.json or a name in {PLAN_DIR}, got {str(path)!r}")
    text = p.read_text()
    try:
        if p.suffix == ".json":
            record = json.loads(text)
            return from_dict(record.get("plan", record), source=str(p))
        return from_dict(tomllib.loads(text), source=str(p))
    except tomllib.TOMLDecodeError as exc:
        raise PlanError(f"{p}: invalid TOML: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise PlanError(f"{p}: invalid JSON: {exc}") from exc


def plan_files() -> list[Path]:
    return sorted(PLAN_DIR.glob("*.toml"))
