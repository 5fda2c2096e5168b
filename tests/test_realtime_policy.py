"""SCHED_FIFO and mlockall: on by default for `run`, `soak` and `bench` where permitted, off in the
suite unless a test asks (issue 16); what a node runs under is in its report."""

from __future__ import annotations

import argparse
import os

import pytest

from bench import plan as plan_mod
from bench.cli import _realtime
from bench.session import Session
from protocols.realtime import DEFAULT_FIFO, realtime_permitted, scheduling
from tests.conftest import needs_isolated


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    _realtime.add_argument(p)
    return p


def test_auto_applies_fifo_and_mlock_where_permitted(monkeypatch):
    monkeypatch.setattr(_realtime, "realtime_permitted", lambda priority: (True, "CAP_SYS_NICE"))
    table, said = _realtime.choose("auto", {})
    assert table == {"fifo": DEFAULT_FIFO, "mlock": True}
    assert f"SCHED_FIFO {DEFAULT_FIFO}" in said and "CAP_SYS_NICE" in said


def test_auto_falls_back_to_normal_scheduling_and_says_why(monkeypatch):
    monkeypatch.setattr(_realtime, "realtime_permitted", lambda priority: (False, "not root, no CAP_SYS_NICE"))
    table, said = _realtime.choose("auto", {})
    assert table == {}
    assert "not permitted" in said and "no CAP_SYS_NICE" in said


def test_off_and_the_plans_own_table_win_over_auto(monkeypatch):
    monkeypatch.setattr(_realtime, "realtime_permitted", lambda priority: (True, "running as root"))
    assert _realtime.choose("off", {})[0] == {}
    assert _realtime.choose("auto", {"fifo": 10})[0] == {"fifo": 10}
    assert _realtime.choose("off", {"fifo": 10, "mlock": True})[0] == {"fifo": 10, "mlock": True}


def test_the_suite_runs_with_it_off_and_a_user_gets_auto(monkeypatch):
    assert os.environ[_realtime.ENV] == "off"  # tests/conftest.py
    assert _parser().parse_args([]).realtime == "off"
    monkeypatch.delenv(_realtime.ENV)
    assert _parser().parse_args([]).realtime == "auto"
    monkeypatch.setenv(_realtime.ENV, "sometimes")  # a bad value is not a silent off
    assert _parser().parse_args([]).realtime == "auto"


def test_the_chosen_table_is_frozen_into_the_plan():
    plan = plan_mod.load("seed-sine").with_overrides(realtime={"fifo": DEFAULT_FIFO, "mlock": True})
    assert plan.realtime == {"fifo": DEFAULT_FIFO, "mlock": True}
    assert plan_mod.from_dict(plan.to_dict() | {"resolved": {}}).realtime == plan.realtime


def test_a_process_reports_what_it_runs_under():
    s = scheduling()
    assert s["policy"] == "SCHED_OTHER" and s["priority"] == 0  # pytest itself is never raised
    assert isinstance(s["locked_kib"], int)


@needs_isolated
@pytest.mark.isolated
@pytest.mark.slow
@pytest.mark.parametrize("asked", [True, False], ids=["fifo-asked", "default"])
def test_nodes_run_under_fifo_only_when_the_plan_asks(runs_dir, asked):
    ok, why = realtime_permitted()
    if asked and not ok:
        pytest.skip(f"SCHED_FIFO not permitted here: {why}")
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d.update(duration_s=0.6, transient_s=0.2, transport="isolated", criteria=[],
             realtime={"fifo": DEFAULT_FIFO, "mlock": True} if asked else {})
    rec = Session(plan_mod.from_dict(d), runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    for node in ("plant", "controller"):
        s = rec.processes[node]["report"]["scheduling"]
        if asked:
            assert s["policy"] == "SCHED_FIFO" and s["priority"] == DEFAULT_FIFO, (node, s)
            assert s["locked_kib"] > 10_000, (node, s)  # mlockall: the whole interpreter is locked
        else:
            assert s["policy"] == "SCHED_OTHER" and s["locked_kib"] == 0, (node, s)
