"""Which buses a session uses: the plan's transport made private to this run, and a second bus
beside it when the gateway sits between the plant and the controller."""

from __future__ import annotations

import sys
import uuid
from dataclasses import dataclass

from bench.errors import BenchError
from bench.plans.plan import Plan
from protocols.errors import ProtocolError
from protocols.runtime import transport
from protocols.runtime.mavlink import free_udp_port
from protocols.runtime.transport import TransportSpec


@dataclass(frozen=True)
class Topology:
    plant_bus: TransportSpec
    controller_bus: TransportSpec  # the plant's, or the gateway's other side
    why: str  # how `auto` chose

    @property
    def gateway(self) -> bool:
        return self.controller_bus != self.plant_bus


def plan_buses(plan: Plan) -> Topology:
    """The session's buses; with an external device, the line it must open is printed first."""
    spec, why = transport.resolve_auto(transport.parse(plan.transport))
    spec = spec.private(free_udp_port(), uuid.uuid4().hex[:8])
    if not plan.needs_gateway:
        top = Topology(spec, spec, why)
    else:
        try:
            top = Topology(spec, spec.sibling(free_udp_port()), why)
        except ProtocolError as exc:
            raise BenchError(f"bus faults need two buses: {exc}") from exc
    if plan.external:
        bus = top.plant_bus if plan.external == "plant" else top.controller_bus
        print(f"hil-bench: the external {plan.external} {join_line(bus)}", file=sys.stderr, flush=True)
    return top


def join_line(spec: TransportSpec) -> str:
    """How a device outside the bench opens this bus: python-can's own call and this project's spec."""
    if spec.in_process_only:
        return f"cannot join {spec}: the virtual bus is in-process only (use socketcan or can:udp_multicast:GROUP)"
    if spec.kind == "isolated":
        return (f"cannot join {spec}: the bench makes a private network namespace of its own; run bench and device "
                "in one namespace you make (unshare -rn) with --transport can:udp_multicast:GROUP")
    kwargs = ", ".join(f"{k}={v!r}" for k, v in transport.bus_kwargs(spec).items())
    multicast = transport.bus_kwargs(spec).get("interface") == "udp_multicast"
    extra = ("; udp_multicast needs msgpack (pip install msgpack) and this network namespace" if multicast else "")
    return f"joins with python-can: can.Bus({kwargs}) (or --transport {spec}){extra}"
