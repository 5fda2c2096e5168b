"""Opening a MAVLink 2 connection that speaks the bench's dialect (protocols/dialect/eha.xml).

The dialect module is installed on each connection (`conn.mav`), never as pymavlink's global
dialect, so nothing else in the process changes. System ids, the command map and helpers
every end shares live here too.
"""

from __future__ import annotations

import os
import socket
from typing import Any

import numpy as np

GCS_SYSID = 255
GCS_COMPID = 190
CONTROLLER_SYSID = 1
PLANT_SYSID = 2
GATEWAY_SYSID = 3
COMPID = 1

HEARTBEAT_PERIOD_S = 1.0


def mavutil() -> Any:
    """pymavlink's mavutil in MAVLink 2 mode (the variable must precede the import)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil as mu

    return mu


def dialect() -> Any:
    """The generated dialect module (common.xml plus EHA_TELEMETRY)."""
    mavutil()
    from protocols.dialect import eha

    return eha


def mavlink() -> Any:
    return dialect()


def connect(address: str, sysid: int, compid: int) -> Any:
    """`address` as mavutil takes it (udpin:/udpout:HOST:PORT), speaking the bench's dialect."""
    mu = mavutil()
    eha = dialect()
    conn = mu.mavlink_connection(address, source_system=sysid, source_component=compid)
    conn.mav = eha.MAVLink(conn, srcSystem=sysid, srcComponent=compid)
    conn.mav.robust_parsing = True
    return conn


def commands() -> dict[str, int]:
    m = dialect()
    return {
        "start": m.MAV_CMD_USER_1,
        "stop": m.MAV_CMD_USER_2,
        "reset": m.MAV_CMD_USER_3,
        "arm": m.MAV_CMD_COMPONENT_ARM_DISARM,
        "estop": m.MAV_CMD_DO_FLIGHTTERMINATION,
    }


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def as_float32(value: float) -> float:
    return float(np.float32(value))
