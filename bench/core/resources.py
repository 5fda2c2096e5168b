"""Where the files the bench ships with are: the plans and the docs.

In a checkout they are the top-level `plans/` and `docs/` folders; an installed package
carries them as package data under `bench/plan_files` and `bench/docs` (pyproject.toml maps
the folders there without moving them), found through importlib.resources.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

_CHECKOUT = Path(__file__).resolve().parents[2]


def _shipped(packaged: str, checkout: str) -> Path:
    folder = resources.files("bench") / packaged
    if folder.is_dir():
        return Path(str(folder))
    return _CHECKOUT / checkout


def plan_dir() -> Path:
    """The folder of the test plans a name (`seed-sine`) refers to."""
    return _shipped("plan_files", "plans")


def docs_dir() -> Path:
    return _shipped("docs", "docs")
