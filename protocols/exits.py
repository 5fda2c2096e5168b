"""How a node's process ends, as a number its supervisor reads (a contract like the DBC)."""

from __future__ import annotations

from enum import IntEnum


class NodeExit(IntEnum):
    OK = 0  # stopped as asked, or its duration ran out
    USAGE = 2  # bad command line or configuration
    PEER_SILENT = 3  # lockstep: the peer stopped answering, so the node ended instead of hanging
