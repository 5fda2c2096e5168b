"""The MAVLink 2 control plane every program shares, in the bench's dialect (protocols/dialect).

Topology: the supervisor is the ground station, listening (`udpin`) on a per-session port on
127.0.0.1; the plant and the controller connect to it (`udpout`), each with its own system
id. HEARTBEAT 1 Hz both ways (the components' state and armed flag follow their safety
state); PARAM_* for every tunable; COMMAND_LONG/ACK for start, stop, reset, arm and emergency
stop; EHA_EVENT for events as data (protocols/nodeevents.py), each followed by a STATUSTEXT with
its text for people; EHA_TELEMETRY carries batched telemetry (true plant state, controller
internals, cycle timing) off the control bus. The ground station keeps it all as
a .tlog.

Modules: link (connections, ids), params (the table and its wire encoding), stream
(telemetry), component (the node's end), ground (the supervisor's end), tlog.
"""

from protocols.runtime.mavlink.component import ComponentLink, Safety, heartbeat_fields
from protocols.runtime.mavlink.ground import ComponentSeen, GroundStation
from protocols.runtime.mavlink.link import (
    COMPID,
    CONTROLLER_SYSID,
    GATEWAY_SYSID,
    GCS_COMPID,
    GCS_SYSID,
    HEARTBEAT_PERIOD_S,
    PLANT_SYSID,
    as_float32,
    commands,
    connect,
    dialect,
    free_udp_port,
    mavlink,
    mavutil,
)
from protocols.runtime.mavlink.params import INT32, MAX_PARAM_NAME, REAL32, Param, ParamTable
from protocols.runtime.mavlink.stream import TelemetryRing
from protocols.runtime.mavlink.tlog import TlogWriter

__all__ = [
    "COMPID", "CONTROLLER_SYSID", "GATEWAY_SYSID", "GCS_COMPID", "GCS_SYSID", "HEARTBEAT_PERIOD_S", "INT32",
    "MAX_PARAM_NAME", "PLANT_SYSID", "REAL32", "ComponentLink", "ComponentSeen", "GroundStation", "Param",
    "ParamTable", "Safety", "TelemetryRing", "TlogWriter", "as_float32", "commands", "connect", "dialect",
    "free_udp_port", "heartbeat_fields", "mavlink", "mavutil",
]  # fmt: skip
