"""Shared fixtures: which transports this machine has, and a runs folder per test."""

from __future__ import annotations

import os

import pytest

from protocols.runtime.transport import netns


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


@pytest.fixture(autouse=True)
def _no_developer_can_config(tmp_path_factory, monkeypatch):
    """python-can reads ~/.canrc, ~/can.conf, ~/.can and CAN_* variables: a developer's own must
    never steer a test's bus (HOME is a fresh folder; the node processes inherit it)."""
    home = tmp_path_factory.mktemp("home")
    monkeypatch.setenv("HOME", str(home))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)


@pytest.fixture(autouse=True)
def _no_realtime_priority_unasked(monkeypatch):
    """`hil-bench run`, `soak` and `bench` take SCHED_FIFO where permitted (bench/cli/_realtime.py);
    in the suite (root, two cores) only a test that asks for it gets it."""
    from bench.cli import _realtime

    monkeypatch.setenv(_realtime.ENV, "off")


@pytest.fixture(autouse=True)
def _patient_start_up(monkeypatch):
    """The suite does not judge how fast nodes start: on a loaded CI machine (2.5x slower than this
    one in one run) a session's nodes took over 30 s, the plans' default, to send their first heartbeat."""
    from bench.session.bringup import STARTUP_TIMEOUT_ENV

    monkeypatch.setenv(STARTUP_TIMEOUT_ENV, "180")


@pytest.fixture(autouse=True)
def _sessions_draw_no_plots(request, monkeypatch):
    """A session's report.html without its signal plots (matplotlib costs seconds per run, about a
    minute of the suite); a test marked `plots` gets them. `hil-bench report` draws them in any case."""
    if request.node.get_closest_marker("plots") is None:
        from bench.session import outputs

        monkeypatch.setattr(outputs, "WRITERS", outputs.WRITERS_WITHOUT_PLOTS)


REQUIRE_SOCKETCAN = "HIL_REQUIRE_SOCKETCAN"  # set by the SocketCAN lane (scripts/socketcan-lane)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Where SocketCAN is required, a skipped `socketcan` test is a failure, never a quiet pass."""
    outcome = yield
    rep = outcome.get_result()
    if rep.skipped and item.get_closest_marker("socketcan") and os.environ.get(REQUIRE_SOCKETCAN) == "1":
        rep.outcome = "failed"
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.longrepr = f"skipped on the SocketCAN lane, where nothing may skip: {reason}"
