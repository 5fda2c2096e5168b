"""Test plans: TOML files validated completely before anything starts.

The schema (bench/plans/schema.py, msgspec) checks structure, types and ranges; this module what
needs the project's own code. Every error names the field path, what was expected and what came. A plan resolves into a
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

import msgspec

from bench.core import names, resources
from bench.errors import PlanError
from bench.judging.criteria import Criterion
from bench.plans import placement
from bench.plans import refusals as plan_checks
from bench.plans import schema as planschema
from controller_target.config import ControllerConfig
from controller_target.config import from_dict as controller_from_dict
from controller_target.errors import ControllerError
from controller_target.references import make_reference
from plant_emulator.errors import PlantError
from plant_emulator.params import PlantParams, load_preset
from protocols.errors import ProtocolError
from protocols.runtime import transport
from protocols.schedule import ScheduledEvent, validate

PLAN_DIR = resources.plan_dir()
# The children's first HEARTBEAT comes after their imports and numba's cached kernels load:
# about 2.5 s CPU each (it was 9.4 s when every child compiled its kernels; the default was 60 s).
# 30 s leaves room for a heavily shared 2-core machine; the SocketCAN QEMU guest imports at
# emulated speed and needs minutes: set the plan key heartbeat_timeout_s there.
HEARTBEAT_TIMEOUT_S = planschema.HEARTBEAT_TIMEOUT_S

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
    lockstep_timeout_s: float = 2.0
    lockstep_repeats: int = 3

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
    cpus: dict[str, Any] = field(default_factory=dict)  # [cpus] placement of the nodes (bench/plans/placement.py)
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S  # wait this long for the children's first HEARTBEAT
    stop_grace_s: float = planschema.STOP_GRACE_S  # SIGTERM to SIGKILL at the end
    mavlink_timeout_s: float = planschema.MAVLINK_TIMEOUT_S  # each control-plane answer at bring-up
    bench_faults: dict[str, Any] = field(default_factory=dict)  # bench/judging/stalls.Tolerance, every key given
    first_sample: int = 0  # the plant's counter starts here; samples in events, metrics and telemetry stay run-relative
    outputs: dict[str, Any] = field(default_factory=dict)  # [outputs]: only what differs from the defaults

    @property
    def rrd_after(self) -> bool:
        """recording.rrd is built at the end of the run (else on demand, by `hil-bench view`)."""
        return self.outputs.get("rrd", "after") == "after"

    def scheduled_events(self) -> list[ScheduledEvent]:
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

    def with_overrides(self, duration_s: float | None = None, transport_text: str | None = None,
                       first_sample: int | None = None, realtime: dict[str, Any] | None = None) -> Plan:
        d = self.to_dict()
        d.pop("resolved")
        if realtime is not None:
            d["realtime"] = realtime
        if first_sample is not None:
            d["first_sample"] = first_sample
        if duration_s is not None:
            d["duration_s"] = duration_s
        if transport_text is not None:
            d["transport"] = transport_text
        return from_dict(d, source="override")


@functools.cache
def _frame_names() -> frozenset[str]:
    """The DBC's frame names, parsed once (every scheduled_events() call validates events again)."""
    from protocols.codec import Codec

    return frozenset(Codec().frames)


def _event(e: dict[str, Any], io_hz: float, where: str) -> ScheduledEvent:
    if ("at_s" in e) == ("at_sample" in e):
        raise PlanError(f"{where}: expected exactly one of at_s or at_sample, got {sorted(e)}")
    sample = int(e["at_sample"]) if "at_sample" in e else round(float(e["at_s"]) * io_hz)
    ev = ScheduledEvent(sample=sample, target=e["target"], action=e["action"], name=e.get("name", ""),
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
    """Structure, types and ranges by the schema (bench/plans/schema.py); then what only the
    project's own code can check: presets, the controller, references, events, metrics."""
    t = planschema.convert(data, source)
    try:
        transport.parse(t.transport)
    except ProtocolError as exc:
        raise PlanError(f"transport: {exc}") from exc
    plant = PlantSection(**msgspec.structs.asdict(t.plant))
    try:
        params = plant.params()
    except PlantError as exc:
        raise PlanError(f"plant: {exc}") from exc
    plan_checks.check_preset(t.controller)
    try:
        config = controller_from_dict(dict(t.controller))
    except ControllerError as exc:
        raise PlanError(str(exc)) from exc
    if abs(config.rate_hz - plant.io_hz) > 1e-9:
        raise PlanError(
            f"plant.io_hz: expected the controller's rate {config.rate_hz:g} Hz (the controller steps on each "
            f"LVDT frame), got {plant.io_hz:g}"
        )
    if t.external != "plant":
        plan_checks.check_integration_step(params, plant.io_hz, plant.substeps)
    _check_references(t.reference, t.demand)
    for where, spec in (("reference", t.reference), ("demand", t.demand)):
        if spec:
            plan_checks.check_reference(spec, where, params, config)
    if t.external and transport.parse(t.transport).kind == "virtual":
        raise PlanError("transport: expected a bus a real device can be on (socketcan, can:..., isolated) "
                        f"with external = {t.external!r}, got {t.transport!r}")
    events = []
    for i, e in enumerate(t.events):
        given = msgspec.structs.asdict(e)
        given = {k: v for k, v in given.items() if v is not None and (k in ("target", "action") or v != _EVENT_DEFAULTS[k])}
        ev = _event(given, plant.io_hz, f"events[{i}]")
        if ev.sample >= round(t.duration_s * plant.io_hz):
            raise PlanError(f"events[{i}].at_s: expected within the run (< duration_s {t.duration_s:g} s), "
                            f"got sample {ev.sample}")
        events.append(given)
    kind = (t.demand or t.reference).get("kind", "seed")
    criteria = tuple(plan_checks.check_criterion(Criterion(**msgspec.structs.asdict(c)), f"criteria[{i}]", t.mode, kind)
                     for i, c in enumerate(t.criteria))
    names.check(t.name, "name")  # it becomes the run folder's name
    for node in placement.NODES:  # the lists' syntax here; whether this machine has the CPUs, at run time
        placement.parse(getattr(t.cpus, node), f"cpus.{node}")
    if t.duration_s <= t.transient_s:
        raise PlanError(f"duration_s: expected longer than transient_s ({t.transient_s:g} s): nothing after the "
                        f"transient would be measured, got {t.duration_s:g}")
    return Plan(
        name=t.name, description=t.description, duration_s=float(t.duration_s), mode=t.mode, transport=t.transport,
        seed=t.seed, transient_s=float(t.transient_s), plant=plant, controller=dict(t.controller),
        reference=dict(t.reference), criteria=criteria, timeout_s=float(t.timeout_s), events=tuple(events),
        external=t.external, demand=dict(t.demand), gateway=t.gateway,
        realtime={k: v for k, v in msgspec.structs.asdict(t.realtime).items() if v or (k == "spin_us" and v == 0)},
        cpus={k: v for k, v in msgspec.structs.asdict(t.cpus).items() if v and (k, v) != ("placement", "auto")},
        heartbeat_timeout_s=float(t.heartbeat_timeout_s), stop_grace_s=float(t.stop_grace_s),
        mavlink_timeout_s=float(t.mavlink_timeout_s), bench_faults=msgspec.structs.asdict(t.bench_faults),
        first_sample=t.first_sample,
        outputs={k: v for k, v in msgspec.structs.asdict(t.outputs).items() if v != "after"},
    )  # fmt: skip


def _check_references(reference: dict[str, Any], demand: dict[str, Any]) -> None:
    try:
        make_reference(reference)
    except ControllerError as exc:
        raise PlanError(str(exc)) from exc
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


_EVENT_DEFAULTS = {f.name: f.default for f in msgspec.structs.fields(planschema.EventTable)}


def plan_files() -> list[Path]:
    return sorted(PLAN_DIR.glob("*.toml"))
