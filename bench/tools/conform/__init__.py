"""`hil-bench conform`: one short check per clause of the device contract (docs/devices.md)
against whatever device is on the bus. `clauses` holds the contract as data, `controller` and
`plant` the counterpart that drives a device of that side, `link` the bus they share, `report`
the table and junit.xml."""

from __future__ import annotations

import time
from dataclasses import dataclass

from bench.errors import BenchError
from bench.nodes.arming import BenchCommander
from bench.tools.conform import controller, plant
from bench.tools.conform.clauses import BY_SIDE, Outcome, Result
from bench.tools.conform.link import Link
from protocols.errors import ProtocolError
from protocols.runtime.transport import TransportSpec


@dataclass(frozen=True)
class Conformance:
    side: str
    device: str  # the bus it was found on
    results: tuple[Result, ...]
    elapsed_s: float

    @property
    def passed(self) -> bool:
        return not any(r.outcome is Outcome.FAIL for r in self.results)


def run(side: str, spec: TransportSpec, wait_s: float = 30.0, io_hz: float = 1000.0,
        allow_lan: bool = False) -> Conformance:
    """Probe the device on `spec` as the other side and the bench; every clause of its side judged."""
    if side not in BY_SIDE:
        raise BenchError(f"conform --external: expected one of {sorted(BY_SIDE)}, got {side!r}")
    t0 = time.monotonic()
    try:
        link = Link(spec, "Plant" if side == "controller" else "Controller", side.capitalize(), allow_lan)
    except ProtocolError as exc:
        raise BenchError(f"conform: cannot join the bus {spec}: {exc}") from exc
    try:
        if side == "controller":
            commander = BenchCommander(spec, allow_lan)
            try:
                results = controller.probe(link, commander, wait_s)
            finally:
                commander.close()
        else:
            results = plant.probe(link, wait_s, io_hz)
    finally:
        link.close()
    order = {c.id: i for i, c in enumerate(BY_SIDE[side])}
    return Conformance(side, str(spec), tuple(sorted(results, key=lambda r: order[r.clause.id])),
                       time.monotonic() - t0)
