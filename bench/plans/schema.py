"""The plan's schema as msgspec types: structure, types, ranges and unknown keys checked by the
library, exported as JSON Schema (`hil-bench schema`) for editors. Errors come out as
`path: expected ..., got ...`, the path as a plan writer sees it (`events[0].at_s`).
"""

from __future__ import annotations

import re
import types
import typing
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta

from bench.errors import PlanError
from bench.judging import stalls as benchfaults


def _text(description: str) -> Any:
    return Annotated[str, Meta(description=description)]


class PlantTable(msgspec.Struct, forbid_unknown_fields=True, kw_only=True, frozen=True):
    preset: _text("the plant's parameter preset: a shipped name or a .toml file of parameters") = "seed-table1"
    perturbation: Annotated[dict[str, float], Meta(description="factors on the preset's parameters by name")] = {}
    io_hz: Annotated[float, Meta(ge=1.0, le=20000.0, description="I/O rate: LVDT frames and controller steps, Hz")] = 1000.0
    substeps: Annotated[int, Meta(ge=1, le=1000, description="RK4 substeps per I/O period")] = 10
    speed_hz: Annotated[float, Meta(ge=0.0, le=20000.0, description="EHA_MotorSpeed frame rate, Hz; 0 = off")] = 100.0
    pressure_hz: Annotated[float, Meta(ge=0.0, le=20000.0, description="EHA_Pressures frame rate, Hz; 0 = off")] = 100.0
    status_hz: Annotated[float, Meta(ge=0.0, le=1000.0, description="EHA_PlantStatus frame rate, Hz; 0 = off")] = 10.0
    watchdog_s: Annotated[float, Meta(ge=1e-3, le=10.0, description="command watchdog timeout, s")] = 0.05
    lockstep_timeout_s: Annotated[float, Meta(gt=0.0, le=600.0, description="lockstep: no answer to a sample within "
                                              "this, re-sends included, and the controller is silent, s")] = 2.0
    lockstep_repeats: Annotated[int, Meta(ge=0, le=100, description="lockstep: re-sends of an unanswered sample "
                                          "(EHA_LVDT.Repeat = 1), one every lockstep_timeout_s / (repeats + 1)")] = 3


class EventTable(msgspec.Struct, forbid_unknown_fields=True, kw_only=True, omit_defaults=True):
    """A scheduled event: a fault, its clearing, a parameter change or a kill, at a time of the run."""

    target: _text("plant, controller or bus")
    action: _text("fault, clear, set_param or kill (the bench SIGKILLs the target)")
    at_s: Annotated[float, Meta(ge=0.0, description="when, s from the run's start (or at_sample)")] | None = None
    at_sample: Annotated[int, Meta(ge=0, description="when, as a sample of the run (or at_s)")] | None = None
    name: _text("the fault's or the parameter's name") = ""
    value: Annotated[float, Meta(description="the fault's or the parameter's value")] = 0.0
    duration_s: Annotated[float, Meta(ge=0.0, description="how long the fault lasts, s; 0 = until cleared")] = 0.0
    description: _text("free text for the report") = ""
    frame: _text("a bus fault's frame: a frame name of the DBC") = ""
    direction: _text("a bus fault's direction: both, or one side's frames") = "both"
    jitter_s: Annotated[float, Meta(ge=0.0, description="a bus delay's jitter, s")] = 0.0
    burst: Annotated[int, Meta(ge=1, description="frames per burst of a bus fault")] = 1
    frame_id: Annotated[int, Meta(description="a flood's CAN identifier")] = 0

    def __post_init__(self) -> None:
        if (self.at_s is None) == (self.at_sample is None):
            raise ValueError("expected exactly one of at_s or at_sample")


class CriterionTable(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    metric: _text("a declared metric (hil-bench metrics); one the plan's mode produces")
    min: Annotated[float, Meta(description="lower limit, in the metric's unit")] | None = None
    max: Annotated[float, Meta(description="upper limit, in the metric's unit")] | None = None
    marginal: Annotated[float, Meta(ge=0.0, description="band beyond each limit where the outcome is MARGINAL "
                                    "(passes, flagged), in the metric's unit")] = 0.0
    units: _text("the metric's declared unit, or empty (it is filled in); any other unit is refused") = ""
    description: _text("free text for the report") = ""

    def __post_init__(self) -> None:
        if self.min is None and self.max is None:
            raise ValueError("expected a min or a max limit")


HEARTBEAT_TIMEOUT_S = 30.0  # see bench/plans/plan.py
MAVLINK_TIMEOUT_S = 3.0  # a parameter table or a command's ACK; a host answers in milliseconds
STOP_GRACE_S = 5.0  # a child writes its report in well under a second on a host; an emulated guest takes longer


class RealtimeTable(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    fifo: Annotated[int, Meta(ge=0, le=99, description="SCHED_FIFO priority, 0 = off")] = 0
    mlock: Annotated[bool, Meta(description="lock the nodes' memory (mlockall)")] = False
    spin_us: Annotated[int, Meta(ge=0, le=100_000, description="lockstep under SCHED_FIFO: the plant and the "
                                 "controller poll the bus this long before sleeping; 0 = off; unset = the "
                                 "nodes' default; off where the gateway or a streamed demand is on the "
                                 "step's path (each node's report says what it applied)")] | None = None


class CpusTable(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """CPU placement of the node processes (bench/plans/placement.py): taskset lists, "" = not pinned."""

    placement: Annotated[Literal["auto", "off"], Meta(description="auto: the bench places the nodes on CPUs of "
                         "their own where it can; off: not pinned")] = "auto"
    plant: _text("the plant's CPUs, a taskset list such as \"2\" or \"2-3\"") = ""
    controller: _text("the controller's CPUs, a taskset list") = ""
    gateway: _text("the gateway's CPUs, a taskset list") = ""


class BenchFaultsTable(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """The bench's own timing faults (bench/judging/stalls.py): judged apart from the device's."""

    max_fraction: Annotated[float, Meta(ge=0.0, le=1.0, description="bench-fault windows may cover at most this "
                                        "share of the samples; more: the run is INVALID")] = benchfaults.MAX_FRACTION
    late_periods: Annotated[float, Meta(ge=1.0, le=1000.0, description="a plant period later than this many "
                                        "periods is a bench fault")] = benchfaults.LATE_PERIODS
    settle_s: Annotated[float, Meta(ge=0.0, le=60.0, description="a window extends after its fault by 10 times "
                                    "the fault's length, at most this long, s")] = benchfaults.SETTLE_S


class OutputsTable(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """What the run folder gets at the end of a run, and what is made when asked for."""

    rrd: Annotated[Literal["after", "on_demand"], Meta(description="after: recording.rrd is built from the tables "
                   "at the end of the run; on_demand: not built then, `hil-bench view RUN` builds it (an hour "
                   "at 1 kHz is about 0.7 GB); --live streams and writes it either way")] = "after"


class PlanTable(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    name: _text("the plan's name; the run folder is named after it")
    duration_s: Annotated[float, Meta(gt=0.0, le=86400.0, description="run length, s (at most a day)")]
    description: _text("free text for the report") = ""
    mode: Annotated[Literal["realtime", "lockstep"], Meta(description="lockstep: the plant waits for each answer "
                    "(deterministic, any speed); realtime: the plant keeps its own clock")] = "lockstep"
    transport: _text("the bus: auto, virtual, isolated, socketcan:IFACE, can:INTERFACE:CHANNEL, with ,KEY=VALUE "
                     "options") = "auto"
    seed: Annotated[int, Meta(description="seed of the sensors' noise")] = 0
    transient_s: Annotated[float, Meta(ge=0.0, description="metrics *_after_transient and *_settled skip this "
                                       "start, s (*_settled also 0.5 s after every reference edge)")] = 2.0
    timeout_s: Annotated[float, Meta(ge=0.0, description="wall-clock limit; 0 = from the duration")] = 0.0
    plant: PlantTable = msgspec.field(default_factory=PlantTable)
    controller: dict[str, Any] = {}  # checked by controller_target.config (its own field paths)
    reference: dict[str, Any] = msgspec.field(default_factory=lambda: {"kind": "seed"})  # controller_target.references
    demand: dict[str, Any] = {}
    criteria: Annotated[list[CriterionTable], Meta(description="what the run must meet")] = []
    events: Annotated[list[EventTable], Meta(description="scheduled faults and changes")] = []
    external: Annotated[Literal["controller", "plant", ""], Meta(description="the side that is a real device on "
                        "the bus; the bench starts only the other")] = ""
    gateway: Annotated[bool, Meta(description="put the bench's gateway in the path without bus faults")] = False
    realtime: RealtimeTable = msgspec.field(default_factory=RealtimeTable)
    cpus: CpusTable = msgspec.field(default_factory=CpusTable)
    bench_faults: BenchFaultsTable = msgspec.field(default_factory=BenchFaultsTable)
    outputs: OutputsTable = msgspec.field(default_factory=OutputsTable)
    heartbeat_timeout_s: Annotated[float, Meta(gt=0.0, description="wait this long for the children's first "
                                               "HEARTBEAT, s (the SocketCAN QEMU guest needs minutes)")] = HEARTBEAT_TIMEOUT_S
    mavlink_timeout_s: Annotated[float, Meta(gt=0.0, description="wait this long for each control-plane answer at "
                                             "bring-up (parameter table, PARAM_SET echo, ACK), and the nodes at least "
                                             "this long for the bench's heartbeat, s")] = MAVLINK_TIMEOUT_S
    stop_grace_s: Annotated[float, Meta(gt=0.0, description="at the end, a child may take this long after SIGTERM "
                                        "to write its report and exit before SIGKILL, s")] = STOP_GRACE_S
    first_sample: Annotated[int, Meta(ge=0, lt=2**48, description="the plant's sample counter starts here (to "
                                      "cross the counters' wrap points in a short run); events stay run-relative")] = 0


def convert(data: Any, source: str) -> PlanTable:
    if not isinstance(data, dict):
        raise PlanError(f"{source}: expected a table at the top level")
    data = {k: v for k, v in data.items() if k != "resolved"}
    for key in ("events", "criteria"):  # a record stores absent values as null
        if isinstance(data.get(key), list):
            data[key] = [{k: v for k, v in e.items() if v is not None} if isinstance(e, dict) else e
                         for e in data[key]]
    try:
        return msgspec.convert(data, PlanTable)
    except msgspec.ValidationError as exc:
        raise PlanError(explain(str(exc), data)) from None


def json_schema() -> dict[str, Any]:
    """The JSON Schema of a plan, every table typed: the open tables (controller, reference, demand,
    perturbation) from bench/plans/fields.py, metric names and presets from their registries; each
    property with its description, default and "x-unit"."""
    from bench.judging import metrics
    from bench.plans import fields as planfields
    from plant_emulator.params import preset_names

    schema = msgspec.json.schema(PlanTable)
    defs = schema["$defs"]
    defs.update(planfields.reference_schema())
    defs["Controller"], defs["Perturbation"] = planfields.controller_schema(), planfields.perturbation_schema()
    top = defs["PlanTable"]["properties"]
    top["controller"] = {"$ref": "#/$defs/Controller"}
    top["reference"] = {"$ref": "#/$defs/Reference", "default": {"kind": "seed"}}
    top["demand"] = {"$ref": "#/$defs/Reference", "description": "the reference the bench streams when "
                     "reference.kind = \"stream\" (any kind but stream)"}
    defs["PlantTable"]["properties"]["perturbation"] = {"$ref": "#/$defs/Perturbation"}
    defs["PlantTable"]["properties"]["preset"] = {
        "anyOf": [{"enum": preset_names()}, {"type": "string", "pattern": "\\.toml$"}], "default": "seed-table1",
        "description": "the plant's parameter preset: a shipped name or a .toml file of parameters"}
    from protocols.schedule import ACTIONS, TARGETS

    defs["EventTable"]["properties"]["target"]["enum"] = list(TARGETS)
    defs["EventTable"]["properties"]["action"]["enum"] = list(ACTIONS)
    judgeable = sorted(m["name"] for m in metrics.catalog() if m["judgeable"])
    defs["CriterionTable"]["properties"]["metric"]["enum"] = judgeable
    for table in defs.values():
        for name, prop in table.get("properties", {}).items():
            described = [a for a in prop.get("anyOf", ()) if "description" in a]  # an optional's meaning
            if described and "description" not in prop:
                prop["description"] = described[0].pop("description")
            unit = next((u for end, u in _UNIT_SUFFIXES if name.endswith(end)), None)
            if unit and "x-unit" not in prop and "$ref" not in prop:
                prop["x-unit"] = unit
    return schema


_UNIT_SUFFIXES = (("_hz", "Hz"), ("_s", "s"), ("_us", "us"), ("_m", "m"))


# --- msgspec's messages in the plan's words ---
_AT = re.compile(r"^(?P<msg>.*?)(?: - at `\$(?P<path>[^`]*)`)?$")


def explain(message: str, data: dict[str, Any]) -> str:
    m = _AT.match(message)
    msg, path = (m.group("msg"), m.group("path") or "") if m else (message, "")
    steps = [s for s in re.findall(r"\.(\w+)|\[(\d+|\.\.\.)\]", path)]
    keys: list[str | int] = [a if a else (int(b) if b.isdigit() else "...") for a, b in steps]
    value, owner = _walk(data, keys)
    if keys and keys[-1] == "..." and isinstance(owner, dict):  # a dict value: find the key msgspec elides
        bad = next((k for k, v in owner.items() if not _fits(v)), "?")
        keys[-1], value = bad, owner.get(bad)
    where = _dotted(keys)
    if found := re.match(r"Object contains unknown field `(\w+)`", msg):
        key = found.group(1)
        return f"{_dotted([*keys, key])}: unknown key; expected one of {_fields_at(keys)}"
    if found := re.match(r"Object missing required field `(\w+)`", msg):
        key = found.group(1)
        return f"{_dotted([*keys, key])}: missing; expected a {_type_at([*keys, key])}"
    if found := re.match(r"Expected `(\w+)(?: \| null)?`, got `(\w+)`", msg):
        return f"{where}: expected {found.group(1)}, got {found.group(2)} {value!r}"
    if re.match(r"Expected `\w+` [<>]=? ", msg):
        return f"{where}: expected {_range_at(keys)}, got {value!r}"
    if msg.startswith("Invalid enum value"):
        choices = [repr(c) for c in _literal_at(keys)]
        return f"{where}: expected {', '.join(choices[:-1])} or {choices[-1]}, got {value!r}"
    return f"{where}: {msg}" if where else msg


def _walk(data: Any, keys: list[str | int]) -> tuple[Any, Any]:
    value, owner = data, None
    for k in keys:
        owner = value
        try:
            value = value[k] if k != "..." else None
        except (KeyError, IndexError, TypeError):
            return None, owner
    return value, owner


def _fits(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _dotted(keys: list[str | int]) -> str:
    out = ""
    for k in keys:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else str(k))
    return out


def _field_type(keys: list[str | int]) -> Any:
    """The annotated type at a path through the schema (list items and struct fields)."""
    t: Any = PlanTable
    for k in keys:
        base = _unwrap(t)
        if isinstance(k, int):
            t = typing.get_args(base)[0]
        elif isinstance(base, type) and issubclass(base, msgspec.Struct):
            t = typing.get_type_hints(base, include_extras=True)[k]
        else:
            return None
    return t


def _unwrap(t: Any) -> Any:
    while typing.get_origin(t) is Annotated:
        t = typing.get_args(t)[0]
    args = [a for a in typing.get_args(t) if a is not type(None)]
    if typing.get_origin(t) in (typing.Union, types.UnionType) and len(args) == 1:
        return _unwrap(args[0])
    return t


def _fields_at(keys: list[str | int]) -> list[str]:
    t = _unwrap(_field_type(keys))
    return sorted(t.__struct_fields__) if isinstance(t, type) and issubclass(t, msgspec.Struct) else []


def _type_at(keys: list[str | int]) -> str:
    t = _unwrap(_field_type(keys))
    return getattr(t, "__name__", str(t))


def _literal_at(keys: list[str | int]) -> tuple[Any, ...]:
    return typing.get_args(_unwrap(_field_type(keys)))


def _range_at(keys: list[str | int]) -> str:
    t = _field_type(keys)
    for arm in (t, *typing.get_args(t)):  # Annotated[float, Meta] or Optional of it
        if typing.get_origin(arm) is Annotated:
            t = arm
            break
    meta = next((a for a in typing.get_args(t)[1:] if isinstance(a, Meta)), None) if t is not None else None
    if meta is None:
        return "a value in range"
    lo = meta.ge if meta.ge is not None else meta.gt
    if lo is not None and meta.le is not None and meta.ge is not None:
        return f"{lo:g} to {meta.le:g}"
    parts = [f"{op} {b:g}" for op, b in ((">=", meta.ge), (">", meta.gt), ("<=", meta.le), ("<", meta.lt))
             if b is not None]
    return " and ".join(parts)
