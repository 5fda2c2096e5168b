"""Every fault a plan can schedule, as a registered class: its name, where it applies, what its
value means, the validation of its parameters, and how it applies.

The python-can pattern: one base (`Fault`), a registry (`FAULTS`, by target and name), the
base doing the generic work. A plant fault applies to the plant node (`apply`/`clear` on its
override table, under its `keys`); a bus fault to a frame in the gateway (`forward`, through
the `Link` the gateway gives it), and names as data the counter it moves and the receiver
counters that must see it; a controller fault is applied by the controller node. The bench
derives its expected reactions (bench/judging/reactions.py), the gateway its counters and the plant its
override keys from this registry; tests/test_fault_contract.py runs one contract over every class.
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol, runtime_checkable

import can
import numpy as np

from protocols.errors import ProtocolError


class FaultError(ProtocolError):
    """A scheduled fault's parameters are invalid; the message names the field."""


class Fault:
    target: ClassVar[str]  # plant | controller | bus
    name: ClassVar[str]
    description: ClassVar[str]
    pacing: ClassVar[bool] = False  # in lockstep, losing the paced frames ends the run

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        """Raise FaultError naming the field when the event's parameters make no sense."""
        return None

    @classmethod
    def stalls_lockstep(cls, ev: Any) -> bool:
        return False


FAULTS: dict[tuple[str, str], type[Fault]] = {}


def register(cls: type[Fault]) -> type[Fault]:
    key = (cls.target, cls.name)
    if key in FAULTS:
        raise ValueError(f"fault {key} registered twice")
    FAULTS[key] = cls
    return cls


def lookup(target: str, name: str, where: str = "events") -> type[Fault]:
    try:
        return FAULTS[(target, name)]
    except KeyError:
        known = sorted(n for t, n in FAULTS if t == target)
        raise FaultError(f"{where}.name: expected a {target} fault, one of {known}, got {name!r}") from None


def names(target: str) -> dict[str, str]:
    return {n: c.description for (t, n), c in FAULTS.items() if t == target}


# --- plant: the node keeps an override table its sensors and motor read every period ---
class PlantFault(Fault):
    """A plant fault sets its `keys` in the node's override table while active (the sensors and the
    motor read them by these names); `values` says what it sets, `clear` removes the keys."""

    target = "plant"
    sensor: ClassVar[bool] = False  # sets SensorOK = 0 / the F_SENSOR flag
    keys: ClassVar[tuple[str, ...]] = ()  # the override keys it sets; () = its name alone

    @classmethod
    def override_keys(cls) -> tuple[str, ...]:
        return cls.keys or (cls.name,)

    @classmethod
    def values(cls, node: Any, ev: Any) -> dict[str, float]:
        return {cls.name: ev.value}

    @classmethod
    def apply(cls, node: Any, ev: Any) -> None:
        node.overrides.update(cls.values(node, ev))

    @classmethod
    def clear(cls, node: Any, ev: Any) -> None:
        for key in cls.override_keys():
            node.overrides.pop(key, None)


def plant_override_keys() -> frozenset[str]:
    """Every key a registered plant fault may set in the plant node's override table."""
    return frozenset(k for c in FAULTS.values() if issubclass(c, PlantFault) for k in c.override_keys())


def _plant(name: str, description: str, sensor: bool = False, flag_only: bool = False,
           values: Any = None) -> type[PlantFault]:
    attrs: dict[str, Any] = {"name": name, "description": description, "sensor": sensor}
    if flag_only:
        attrs["values"] = classmethod(lambda cls, node, ev: {cls.name: 1.0})
    if values is not None:
        attrs["values"] = classmethod(values)
    return register(type(f"Plant_{name}", (PlantFault,), attrs))


_plant("lvdt_stuck", "LVDT output frozen at its last reading", values=lambda cls, node, ev: {cls.name: node.last_lvdt})


@register
class LvdtDrift(PlantFault):
    name = "lvdt_drift"
    description = "LVDT drift, value in m/s from the event on"
    keys = ("lvdt_drift", "lvdt_drift_t0")

    @classmethod
    def values(cls, node: Any, ev: Any) -> dict[str, float]:
        return {"lvdt_drift": ev.value, "lvdt_drift_t0": node.t}


@register
class Force(PlantFault):
    name = "force"
    description = "external force step, value in N"
    @classmethod
    def override_keys(cls) -> tuple[str, ...]:
        return ()  # not an override: the node's external force

    @classmethod
    def apply(cls, node: Any, ev: Any) -> None:
        node.f_ex = ev.value

    @classmethod
    def clear(cls, node: Any, ev: Any) -> None:
        node.f_ex = 0.0


_plant("lvdt_offset", "LVDT offset step, value in m")
_plant("lvdt_noise", "extra LVDT noise, value = standard deviation in m")
_plant("lvdt_fail", "LVDT reports SensorOK = 0", sensor=True, flag_only=True)
_plant("pressure_fail", "pressure frames stop", sensor=True, flag_only=True)
_plant("speed_limit", "motor speed limited to value rad/s")
_plant("dead_zone", "motor ignores commands below value rad/s")
_plant("stall", "motor stalls (speed 0)", flag_only=True)


# --- controller ---
@register
class Silence(Fault):
    target = "controller"
    name = "silence"
    description = "controller stops sending commands"

    @classmethod
    def stalls_lockstep(cls, ev: Any) -> bool:
        return True


# --- bus: the gateway hands each frame of the fault's reach to `forward`, through a Link ---
@runtime_checkable
class Link(Protocol):
    """What a bus fault may use of the gateway direction it acts on: its generator, its counters,
    a state of the fault's own and the last frame forwarded per ID. The gateway implements it."""

    rng: np.random.Generator

    def count(self, counter: str, n: int = 1) -> None: ...

    def state(self, fault: str) -> dict[Any, Any]: ...

    def last(self, frame_id: int) -> can.Message | None: ...

    def refresh(self, msg: can.Message, counter: int) -> can.Message: ...


def _frame(fid: int, data: bytes | bytearray) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


class BusFault(Fault):
    """A fault in the gateway. What the bench expects of it is data, read by bench/judging/reactions.py:
    `counter` is the gateway's count of what it did; `detected_by` the receiver's E2E counter that
    must count each spoiled frame; `counted_by` the receiver report's counters that must count each
    junk frame; `reports_count` makes the count a metric of its own (bus_<counter>)."""

    target = "bus"
    counter: ClassVar[str]
    detected_by: ClassVar[str] = ""
    counted_by: ClassVar[tuple[str, ...]] = ()
    reports_count: ClassVar[bool] = False
    checks_acted_on: ClassVar[bool] = False  # also: no node accepts more frames than its peer sent
    junk_texts: ClassVar[tuple[str, str]] = ("", "")  # a junk fault's frames, as its two metrics describe them
    probability: ClassVar[bool] = False  # value is a probability in (0, 1]
    stalls_pacing: ClassVar[bool] = True  # losing pacing frames in lockstep ends the run
    junk: ClassVar[bool] = False  # sends frames of its own (`junk_frame`) instead of changing forwarded ones
    holds_last: ClassVar[bool] = False  # while active, the frame it repeats is not replaced by new ones

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        if cls.probability and not 0 < ev.value <= 1:
            raise FaultError(f"{where}.value: expected a probability in (0, 1] for {cls.name}, got {ev.value}")

    @classmethod
    def stalls_lockstep(cls, ev: Any) -> bool:
        return cls.stalls_pacing and ev.frame in ("", "EHA_LVDT", "EHA_MotorSpeedCmd")

    @classmethod
    def judged(cls, ev: Any) -> bool:
        """Whether the receivers can see this event's every spoiled frame (its detection is judged)."""
        return True

    @classmethod
    def forward(cls, link: Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        """The frames to send instead of `out` (the frame as received so far), and a delay in s."""
        return out, 0.0

    @classmethod
    def junk_frame(cls, f: Any, rng: np.random.Generator, dbc_ids: np.ndarray) -> can.Message:
        """A junk fault's next frame of its own."""
        raise NotImplementedError(cls.name)


def bus_faults() -> list[type[BusFault]]:
    """Every registered bus fault, in registration order."""
    return [c for (t, _), c in FAULTS.items() if t == "bus" and issubclass(c, BusFault)]


def bus_counters() -> tuple[str, ...]:
    """The gateway's counters of what its faults did, one per counter name the bus faults declare."""
    return tuple(dict.fromkeys(c.counter for c in bus_faults()))


@register
class Drop(BusFault):
    name = "drop"
    description = "drop frames: value = probability (1 = all), burst = frames dropped per hit"
    probability = True
    counter = "dropped"
    detected_by = "lost"

    @classmethod
    def judged(cls, ev: Any) -> bool:
        return ev.burst < 16 or ev.frame == "EHA_LVDT"  # a 4-bit alive counter cannot size a gap of 16 or more

    @classmethod
    def forward(cls, link: Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        left = link.state(cls.name)
        key = f.tag()
        if left.get(key, 0) > 0 or link.rng.random() < f.value:
            left[key] = (left.get(key, 0) or max(f.burst, 1)) - 1
            link.count(cls.counter, len(out))
            return [], 0.0
        return out, 0.0


@register
class Delay(BusFault):
    name = "delay"
    description = "delay frames by value s, plus uniform jitter_s"
    stalls_pacing = False
    counter = "delayed"  # counted by the gateway as it queues each delayed frame
    reports_count = True

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        if not 0 < ev.value <= 1.0:
            raise FaultError(f"{where}.value: expected a delay in (0, 1] s, got {ev.value}")

    @classmethod
    def forward(cls, link: Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        return out, f.value + (link.rng.random() * f.jitter_s if f.jitter_s > 0 else 0.0)


@register
class Duplicate(BusFault):
    name = "duplicate"
    description = "send frames twice: value = probability"
    probability = True
    stalls_pacing = False
    counter = "duplicated"
    detected_by = "duplicate"

    @classmethod
    def forward(cls, link: Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        if link.rng.random() < f.value:
            link.count(cls.counter)
            return [*out, out[0]], 0.0
        return out, 0.0


@register
class Reorder(BusFault):
    name = "reorder"
    description = "swap each frame with the next one of its ID: value = probability"
    probability = True
    counter = "reordered"
    detected_by = "reordered"

    @classmethod
    def forward(cls, link: Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        held = link.state(cls.name)
        fid = msg.arbitration_id
        waiting = held.pop(fid, None)
        if waiting is not None:
            link.count(cls.counter)
            return [*out, waiting], 0.0  # the held one goes after its successor
        if link.rng.random() < f.value:
            held[fid] = out[0]
            return [], 0.0
        return out, 0.0


@register
class Corrupt(BusFault):
    name = "corrupt"
    description = "flip `burst` random payload bits (default 1) after the CRC: value = probability"
    probability = True
    counter = "corrupted"
    detected_by = "bad_crc"

    @classmethod
    def forward(cls, link: Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        if not link.rng.random() < f.value:
            return out, 0.0
        data = bytearray(out[0].data)
        for bit in link.rng.choice(8 * len(data), size=min(max(f.burst, 1), 8 * len(data)), replace=False):
            data[bit // 8] ^= 1 << (bit % 8)
        link.count(cls.counter)
        return [_frame(msg.arbitration_id, data)], 0.0


@register
class Freeze(BusFault):
    name = "freeze"
    description = "repeat the last payload with a fresh alive counter and CRC"
    counter = "frozen"
    holds_last = True
    stale: ClassVar[bool] = False

    @classmethod
    def forward(cls, link: Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        last = link.last(msg.arbitration_id)
        if last is None:
            return out, 0.0
        link.count(cls.counter)
        return [last if cls.stale else link.refresh(last, msg.data[1] & 0x0F)], 0.0


@register
class FreezeStale(Freeze):
    name = "freeze_stale"
    description = "repeat the last frame as it was (stale counter)"
    stale = True
    detected_by = "duplicate"


@register
class BusSilence(BusFault):
    name = "silence"
    description = "stop forwarding"
    counter = "silenced"

    @classmethod
    def forward(cls, link: Link, f: Any, out: list[can.Message], msg: can.Message) -> tuple[list[can.Message], float]:
        link.count(cls.counter, len(out))
        return [], 0.0


@register
class Flood(BusFault):
    name = "flood"
    description = "a babbling node: value = frames per second at frame_id, on the side `direction` leads to"
    junk = True
    stalls_pacing = False
    counter = "flooded"
    counted_by = ("rx_bus.filtered",)
    junk_texts = ("babbling-node frames sent", "flood frames the receivers counted and ignored")

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        if ev.value <= 0 or not 0 <= ev.frame_id <= 0x7FF:
            raise FaultError(f"{where}: flood expected value > 0 frames/s and frame_id 0..0x7FF, got "
                             f"{ev.value}, {ev.frame_id}")

    @classmethod
    def junk_frame(cls, f: Any, rng: np.random.Generator, dbc_ids: np.ndarray) -> can.Message:
        return _frame(f.frame_id, bytes(rng.integers(0, 256, 8, dtype=np.uint8)))


@register
class Fuzz(BusFault):
    name = "fuzz"
    description = "random frames (half the DBC's IDs, half any; 5% extended; lengths 0-8; random bytes) at value/s"
    junk = True
    stalls_pacing = False
    counter = "fuzzed"
    counted_by = ("rx.rejected", "rx.unknown_id", "rx.ignored", "rx_bus.filtered", "rx_bus.extended",
                  "rx_bus.error_frames", "rx_bus.own_id_foreign")
    checks_acted_on = True
    junk_texts = ("random frames sent", "random frames rejected and counted by reason")

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        if ev.value <= 0:
            raise FaultError(f"{where}.value: expected fuzz frames per second > 0, got {ev.value}")

    @classmethod
    def junk_frame(cls, f: Any, rng: np.random.Generator, dbc_ids: np.ndarray) -> can.Message:
        extended = rng.random() < 0.05
        if extended:
            fid = int(rng.integers(0, 1 << 29))
        elif rng.random() < 0.5:
            fid = int(rng.choice(dbc_ids))
        else:
            fid = int(rng.integers(0, 0x800))
        n = int(rng.integers(0, 9))
        return can.Message(arbitration_id=fid, data=bytes(rng.integers(0, 256, n, dtype=np.uint8)), is_extended_id=extended)
