"""Every fault a plan can schedule, as a registered class: its name, where it applies, what its
value means, the validation of its parameters, and how it applies.

The python-can pattern: one base (`Fault`), a registry (`FAULTS`, by target and name), the
base doing the generic work. A plant fault applies to the plant node (`apply`/`clear` on its
override table); a bus fault to a frame in the gateway (`forward`); a controller fault is
applied by the controller node. The bench's expected reactions (bench/faults.py) are looked up
by the same names, and tests/test_fault_contract.py runs one contract over every class here.
"""

from __future__ import annotations

from typing import Any, ClassVar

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
    target = "plant"
    sensor: ClassVar[bool] = False  # sets SensorOK = 0 / the F_SENSOR flag

    @classmethod
    def apply(cls, node: Any, ev: Any) -> None:
        node.overrides[cls.name] = ev.value

    @classmethod
    def clear(cls, node: Any, ev: Any) -> None:
        node.overrides.pop(cls.name, None)


def _plant(name: str, description: str, sensor: bool = False, flag_only: bool = False) -> type[PlantFault]:
    attrs: dict[str, Any] = {"name": name, "description": description, "sensor": sensor}
    if flag_only:
        attrs["apply"] = classmethod(lambda cls, node, ev: node.overrides.__setitem__(cls.name, 1.0))
    return register(type(f"Plant_{name}", (PlantFault,), attrs))


@register
class LvdtStuck(PlantFault):
    name = "lvdt_stuck"
    description = "LVDT output frozen at its last reading"

    @classmethod
    def apply(cls, node: Any, ev: Any) -> None:
        node.overrides[cls.name] = node.last_lvdt


@register
class LvdtDrift(PlantFault):
    name = "lvdt_drift"
    description = "LVDT drift, value in m/s from the event on"

    @classmethod
    def apply(cls, node: Any, ev: Any) -> None:
        node.overrides["lvdt_drift"] = ev.value
        node.overrides["lvdt_drift_t0"] = node.t

    @classmethod
    def clear(cls, node: Any, ev: Any) -> None:
        node.overrides.pop("lvdt_drift", None)
        node.overrides.pop("lvdt_drift_t0", None)


@register
class Force(PlantFault):
    name = "force"
    description = "external force step, value in N"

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


# --- bus: the gateway hands each frame of the fault's reach to `forward` ---
class BusFault(Fault):
    target = "bus"
    probability: ClassVar[bool] = False  # value is a probability in (0, 1]
    stalls_pacing: ClassVar[bool] = True  # losing pacing frames in lockstep ends the run
    junk: ClassVar[bool] = False  # sends frames of its own instead of changing forwarded ones

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        if cls.probability and not 0 < ev.value <= 1:
            raise FaultError(f"{where}.value: expected a probability in (0, 1] for {cls.name}, got {ev.value}")

    @classmethod
    def stalls_lockstep(cls, ev: Any) -> bool:
        return cls.stalls_pacing and ev.frame in ("", "EHA_LVDT", "EHA_MotorSpeedCmd")

    @classmethod
    def forward(cls, gw: Any, side: Any, f: Any, out: list, msg: Any) -> tuple[list, float]:
        """The frames to send instead of `out` (the frame as received so far), and a delay in s."""
        return out, 0.0


@register
class Drop(BusFault):
    name = "drop"
    description = "drop frames: value = probability (1 = all), burst = frames dropped per hit"
    probability = True

    @classmethod
    def forward(cls, gw: Any, side: Any, f: Any, out: list, msg: Any) -> tuple[list, float]:
        key = f.tag()
        if side.drop_left.get(key, 0) > 0 or gw.rng.random() < f.value:
            side.drop_left[key] = (side.drop_left.get(key, 0) or max(f.burst, 1)) - 1
            side.stats.dropped += len(out)
            return [], 0.0
        return out, 0.0


@register
class Delay(BusFault):
    name = "delay"
    description = "delay frames by value s, plus uniform jitter_s"
    stalls_pacing = False

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        if not 0 < ev.value <= 1.0:
            raise FaultError(f"{where}.value: expected a delay in (0, 1] s, got {ev.value}")

    @classmethod
    def forward(cls, gw: Any, side: Any, f: Any, out: list, msg: Any) -> tuple[list, float]:
        return out, f.value + (gw.rng.random() * f.jitter_s if f.jitter_s > 0 else 0.0)


@register
class Duplicate(BusFault):
    name = "duplicate"
    description = "send frames twice: value = probability"
    probability = True
    stalls_pacing = False

    @classmethod
    def forward(cls, gw: Any, side: Any, f: Any, out: list, msg: Any) -> tuple[list, float]:
        if gw.rng.random() < f.value:
            side.stats.duplicated += 1
            return [*out, out[0]], 0.0
        return out, 0.0


@register
class Reorder(BusFault):
    name = "reorder"
    description = "swap each frame with the next one of its ID: value = probability"
    probability = True

    @classmethod
    def forward(cls, gw: Any, side: Any, f: Any, out: list, msg: Any) -> tuple[list, float]:
        fid = msg.arbitration_id
        held = side.held.pop(fid, None)
        if held is not None:
            side.stats.reordered += 1
            return [*out, held], 0.0  # the held one goes after its successor
        if gw.rng.random() < f.value:
            side.held[fid] = out[0]
            return [], 0.0
        return out, 0.0


@register
class Corrupt(BusFault):
    name = "corrupt"
    description = "flip `burst` random payload bits (default 1) after the CRC: value = probability"
    probability = True

    @classmethod
    def forward(cls, gw: Any, side: Any, f: Any, out: list, msg: Any) -> tuple[list, float]:
        if not gw.rng.random() < f.value:
            return out, 0.0
        data = bytearray(out[0].data)
        for bit in gw.rng.choice(8 * len(data), size=min(max(f.burst, 1), 8 * len(data)), replace=False):
            data[bit // 8] ^= 1 << (bit % 8)
        side.stats.corrupted += 1
        return [gw.frame(msg.arbitration_id, data)], 0.0


@register
class Freeze(BusFault):
    name = "freeze"
    description = "repeat the last payload with a fresh alive counter and CRC"
    stale: ClassVar[bool] = False

    @classmethod
    def forward(cls, gw: Any, side: Any, f: Any, out: list, msg: Any) -> tuple[list, float]:
        last = side.last.get(msg.arbitration_id)
        if last is None:
            return out, 0.0
        side.stats.frozen += 1
        return [last if cls.stale else gw.refresh(last, msg.data[1] & 0x0F)], 0.0


@register
class FreezeStale(Freeze):
    name = "freeze_stale"
    description = "repeat the last frame as it was (stale counter)"
    stale = True


@register
class BusSilence(BusFault):
    name = "silence"
    description = "stop forwarding"

    @classmethod
    def forward(cls, gw: Any, side: Any, f: Any, out: list, msg: Any) -> tuple[list, float]:
        side.stats.silenced += len(out)
        return [], 0.0


@register
class Flood(BusFault):
    name = "flood"
    description = "a babbling node: value = frames per second at frame_id, on the side `direction` leads to"
    junk = True
    stalls_pacing = False

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        if ev.value <= 0 or not 0 <= ev.frame_id <= 0x7FF:
            raise FaultError(f"{where}: flood expected value > 0 frames/s and frame_id 0..0x7FF, got "
                             f"{ev.value}, {ev.frame_id}")


@register
class Fuzz(BusFault):
    name = "fuzz"
    description = "random frames (half the DBC's IDs, half any; 5% extended; lengths 0-8; random bytes) at value/s"
    junk = True
    stalls_pacing = False

    @classmethod
    def validate(cls, ev: Any, where: str) -> None:
        if ev.value <= 0:
            raise FaultError(f"{where}.value: expected fuzz frames per second > 0, got {ev.value}")
