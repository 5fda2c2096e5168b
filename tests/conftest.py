"""Shared fixtures: which transports this machine has, and a runs folder per test."""

from __future__ import annotations

import pytest

from protocols.transport import netns


def isolated_available() -> bool:
    return netns.in_private_namespace()


needs_isolated = pytest.mark.skipif(
    not isolated_available(),
    reason="not inside a loopback-only network namespace: run the suite with ./scripts/test",
)


@pytest.fixture
def runs_dir(tmp_path):
    d = tmp_path / "runs"
    d.mkdir()
    return d
