"""The bench's CAN fault-insertion unit, a node like the plant and the controller: `forwarder` joins
the two buses and applies the scheduled faults; `__main__` is its `run` command line."""

from bench.nodes.gateway.forwarder import TO_CONTROLLER, TO_PLANT, DirectionStats, Gateway

__all__ = ["TO_CONTROLLER", "TO_PLANT", "DirectionStats", "Gateway"]
