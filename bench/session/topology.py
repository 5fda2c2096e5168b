"""Which buses a session uses: the plan's transport made private to this run, and a second bus
beside it when the gateway sits between the plant and the controller."""

from __future__ import annotations

import uuid
from dataclasses import dataclass

from bench.errors import BenchError
from bench.plan import Plan
from protocols import transport
from protocols.errors import ProtocolError
from protocols.mavlink import free_udp_port
from protocols.transport import TransportSpec


@dataclass(frozen=True)
class Topology:
    plant_bus: TransportSpec
    controller_bus: TransportSpec  # the plant's, or the gateway's other side
    why: str  # how `auto` chose

    @property
    def gateway(self) -> bool:
        return self.controller_bus != self.plant_bus


def plan_buses(plan: Plan) -> Topology:
    spec, why = transport.resolve_auto(transport.parse(plan.transport))
    spec = spec.private(free_udp_port(), uuid.uuid4().hex[:8])
    if not plan.needs_gateway:
        return Topology(spec, spec, why)
    try:
        return Topology(spec, spec.sibling(free_udp_port()), why)
    except ProtocolError as exc:
        raise BenchError(f"bus faults need two buses: {exc}") from exc
