"""One contract, run against every registered fault (protocols/faults.py), as python-can tests
its interfaces back to back: a plan can name it, its parameters are validated, it does something
where it applies and undoes it when cleared, and its default reaction judges declared metrics."""

from __future__ import annotations

import numpy as np
import pytest

from bench.judging import reactions as reactions
from bench.judging.metrics import METRICS
from bench.plans import plan as plan_mod
from plant_emulator.node import F_SENSOR, PlantNode, PlantRates
from plant_emulator.params import load_preset
from protocols import faults
from protocols.schedule import Schedule, ScheduledEvent, ScheduleError, validate

VALUES = {"delay": 0.01, "flood": 100.0, "fuzz": 100.0, "speed_limit": 5.0, "dead_zone": 50.0, "force": 2000.0,
          "lvdt_offset": 1e-3, "lvdt_drift": 0.01, "lvdt_noise": 1e-4}


def _event(cls: type[faults.Fault], action: str = "fault", sample: int = 100) -> ScheduledEvent:
    bus = dict(frame_id=0x7FF, direction="both") if cls.target == "bus" else {}
    return ScheduledEvent(sample, cls.target, action, cls.name, VALUES.get(cls.name, 1.0), **bus)


ALL = sorted(faults.FAULTS.values(), key=lambda c: (c.target, c.name))
PLANT = [c for c in ALL if c.target == "plant"]
STALLS_LOCKSTEP = {("controller", "silence"), ("bus", "drop"), ("bus", "reorder"), ("bus", "corrupt"), ("bus", "freeze"),
                   ("bus", "freeze_stale"), ("bus", "silence")}
BUS = [c for c in ALL if c.target == "bus"]


def _id(c: type[faults.Fault]) -> str:
    return f"{c.target}.{c.name}"


@pytest.mark.parametrize("cls", ALL, ids=_id)
class TestEveryFault:
    def test_a_plan_can_schedule_it_by_name(self, cls):
        e = {"at_s": 0.5, "target": cls.target, "action": "fault", "name": cls.name,
             "value": VALUES.get(cls.name, 1.0), "duration_s": 0.2}
        if cls.target == "bus":
            e["frame_id"] = 0x7FF
        plan = plan_mod.from_dict({"name": "t", "duration_s": 3.0, "transport": "virtual", "events": [e]})
        (ev,) = plan.scheduled_events()
        assert faults.lookup(ev.target, ev.name) is cls and cls.description

    def test_it_is_found_only_where_it_applies(self, cls):
        other = next(t for t in ("plant", "controller", "bus") if t != cls.target and (t, cls.name) not in faults.FAULTS)
        with pytest.raises(ScheduleError, match=r"events\.name: expected a"):
            validate(ScheduledEvent(0, other, "fault", cls.name))

    def test_its_default_reaction_judges_declared_metrics(self, cls):
        e = {"at_s": 0.5, "target": cls.target, "action": "fault", "name": cls.name,
             "value": VALUES.get(cls.name, 1.0), "frame_id": 0x7FF} if cls.target == "bus" else \
            {"at_s": 0.5, "target": cls.target, "action": "fault", "name": cls.name, "value": VALUES.get(cls.name, 1.0)}
        plan = plan_mod.from_dict({"name": "t", "duration_s": 3.0, "transport": "virtual", "events": [e]})
        crit = reactions.default_criteria(plan)
        assert crit and crit[0].metric == "events_confirmed"
        assert all(c.metric in METRICS for c in crit), [c.metric for c in crit]

    def test_lockstep_stall_is_decided_by_the_class(self, cls):
        """Losing a pacing frame (the LVDT or the command echoing it) ends a lockstep run; nothing else does."""
        assert reactions.may_stall_lockstep(_event(cls)) is ((cls.target, cls.name) in STALLS_LOCKSTEP)
        if cls.target == "bus":
            off_pace = ScheduledEvent(100, "bus", "fault", cls.name, VALUES.get(cls.name, 1.0), frame="EHA_Pressures")
            assert reactions.may_stall_lockstep(off_pace) is False


def _frames_and_state(node: PlantNode, n: int) -> tuple[list[tuple[int, bytes]], np.ndarray]:
    out = []
    for _ in range(n):
        out += [(m.arbitration_id, bytes(m.data)) for m in node.frames()]
        node.advance(np.full(node.rates.substeps, 20.0))
    return out, node.state.copy()


def check_plant_fault(cls: type[faults.Fault]) -> None:
    """Applied at sample 100 and cleared at 200, a plant fault changes what the plant sends or does,
    and the plant is back to clean overrides and flags after the clear."""
    clean = PlantNode(load_preset("seed-table1"), PlantRates())
    faulty = PlantNode(load_preset("seed-table1"), PlantRates(),
                       schedule=Schedule([_event(cls), _event(cls, "clear", 200)]))
    fa, sa = _frames_and_state(clean, 150)
    fb, sb = _frames_and_state(faulty, 150)
    assert fa != fb or not np.array_equal(sa, sb), f"{cls.name} changed nothing"
    assert set(faulty.overrides) == set(cls.override_keys()), f"{cls.name} set other override keys than it declares"
    _frames_and_state(faulty, 60)
    assert faulty.overrides == {} and faulty.f_ex == 0.0 and not faulty.fault_flags & F_SENSOR, cls.name


@pytest.mark.parametrize("cls", PLANT, ids=_id)
def test_every_plant_fault_acts_and_clears(cls):
    check_plant_fault(cls)


def check_bus_fault(cls: type[faults.Fault]) -> None:
    """Over 50 frames at value 1 (or its value), a forwarding bus fault changes, drops, adds, delays
    or counts frames; a junk fault is one the gateway's flood thread sends instead."""
    import can

    from bench.nodes.gateway import Gateway

    a, b = (can.Bus(interface="virtual", channel=f"contract-{cls.name}-{i}") for i in range(2))
    try:
        gw = Gateway(a, b, Schedule([]), seed=3)
        side, ev = gw.sides["to_controller"], _event(cls)
        assert isinstance(side, faults.Link)  # what a fault may use of the gateway, and nothing else
        changed = False
        for k in range(50):
            msg = can.Message(arbitration_id=0x101, data=bytes([k % 256, k % 16, 1, 2, 3, 4, 5, 6]),
                              is_extended_id=False)
            out, delay = cls.forward(side, ev, [msg], msg)
            changed |= delay > 0 or [bytes(m.data) for m in out] != [bytes(msg.data)]
            side.last_sent[0x101] = msg
        assert changed or cls.junk, f"{cls.name} changed no frame"
        if cls.junk:
            frames = [cls.junk_frame(ev, np.random.default_rng(k), gw._dbc_ids) for k in range(20)]
            assert len({(m.arbitration_id, bytes(m.data)) for m in frames}) > 1, f"{cls.name}: no varied junk"
        assert cls.counter in side.stats.as_dict(), f"{cls.name}: the gateway has no {cls.counter} counter"
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize("cls", BUS, ids=_id)
def test_every_bus_fault_acts_on_frames(cls):
    check_bus_fault(cls)


def test_the_contract_fails_a_fault_that_does_nothing():
    """A fault that registers but does nothing is caught by the contract, where it applies."""

    class Inert(faults.PlantFault):
        name = "lvdt_offset"  # a real name, so the node can look its class up
        description = "does nothing"

        @classmethod
        def apply(cls, node, ev):
            return None

    class InertBus(faults.BusFault):
        name = "inert"
        description = "does nothing"

    real = faults.FAULTS[("plant", "lvdt_offset")]
    faults.FAULTS[("plant", "lvdt_offset")] = Inert
    try:
        with pytest.raises(AssertionError, match="changed nothing"):
            check_plant_fault(Inert)
    finally:
        faults.FAULTS[("plant", "lvdt_offset")] = real
    with pytest.raises(AssertionError, match="changed no frame"):
        check_bus_fault(InertBus)


def _override_keys_read(source: str) -> set[str]:
    """The string keys plant code reads from, or writes to, an override table (`overrides` or its alias `o`)."""
    import ast

    def table(node: ast.AST) -> bool:
        return (isinstance(node, ast.Name) and node.id == "o") or (isinstance(node, ast.Attribute)
                                                                    and node.attr == "overrides")

    keys = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and table(node.func.value) \
                and node.args and isinstance(node.args[0], ast.Constant):
            keys.add(node.args[0].value)
        elif isinstance(node, ast.Subscript) and table(node.value) and isinstance(node.slice, ast.Constant):
            keys.add(node.slice.value)
        elif isinstance(node, ast.Compare) and isinstance(node.left, ast.Constant) and table(node.comparators[0]):
            keys.add(node.left.value)
    return keys


def test_the_plant_reads_exactly_the_override_keys_its_faults_declare():
    from pathlib import Path

    import plant_emulator

    root = Path(plant_emulator.__file__).parent
    read = set().union(*(_override_keys_read(p.read_text()) for p in root.glob("*.py")))
    assert read == faults.plant_override_keys()
    assert _override_keys_read('y = o.get("lvdt_ofset", 0.0)\nif "stal" in self.overrides: pass\n') == {"lvdt_ofset", "stal"}
