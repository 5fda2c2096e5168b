"""Execution engines: one abstract base (`Engine`), a registry by name, one module per engine."""

from bench.campaign.engines.base import Engine, get_engine
from bench.campaign.engines.local import LocalPool  # noqa: F401  (registers "local")

__all__ = ["Engine", "get_engine"]
