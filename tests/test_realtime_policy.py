"""SCHED_FIFO and mlockall: on by default for `run`, `soak` and `bench` where permitted, off in the
suite unless a test asks (issue 16); what a node runs under is in its report."""

from __future__ import annotations

import argparse
import os

import pytest

from bench.cli import _realtime
from bench.plans import plan as plan_mod
from bench.session import Session, launch
from bench.session.topology import Topology
from protocols.runtime import realtime
from protocols.runtime.realtime import DEFAULT_FIFO, SPIN_US, realtime_permitted, scheduling, spin_permitted
from protocols.runtime.transport import TransportSpec
from tests.conftest import needs_isolated


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    _realtime.add_argument(p)
    return p


@pytest.mark.parametrize(("cpus", "spin"), [(4, SPIN_US), (2, SPIN_US), (1, 0)], ids=["4-cpus", "2-cpus", "1-cpu"])
def test_auto_applies_fifo_and_mlock_where_permitted_and_the_poll_where_there_is_room(monkeypatch, cpus, spin):
    """The poll from 2 CPUs, one per polling node; on one a peer would wait out each poll (docs/timing.md)."""
    monkeypatch.setattr(_realtime, "realtime_permitted", lambda priority: (True, "CAP_SYS_NICE"))
    monkeypatch.setattr(realtime.os, "cpu_count", lambda: cpus)
    table, said = _realtime.choose("auto", {})
    assert table == {"fifo": DEFAULT_FIFO, "mlock": True, "spin_us": spin}
    assert f"SCHED_FIFO {DEFAULT_FIFO}" in said and "CAP_SYS_NICE" in said
    assert (f"{SPIN_US} us" in said) if spin else ("no lockstep poll" in said)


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


def _short_session(runs_dir, mode: str, table: dict):
    """A 0.6 s seed-sine session with this [realtime] table; skipped where SCHED_FIFO is asked but refused."""
    ok, why = realtime_permitted()
    if table.get("fifo") and not ok:
        pytest.skip(f"SCHED_FIFO not permitted here: {why}")
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d.update(duration_s=0.6, transient_s=0.2, transport="isolated", criteria=[], mode=mode, realtime=table)
    rec = Session(plan_mod.from_dict(d), runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    return rec


@needs_isolated
@pytest.mark.isolated
@pytest.mark.slow
@pytest.mark.parametrize("asked", [True, False], ids=["fifo-asked", "default"])
def test_nodes_run_under_fifo_only_when_the_plan_asks(runs_dir, asked):
    rec = _short_session(runs_dir, "lockstep", {"fifo": DEFAULT_FIFO, "mlock": True} if asked else {})
    for node in ("plant", "controller"):
        s = rec.processes[node]["report"]["scheduling"]
        if asked:
            assert s["policy"] == "SCHED_FIFO" and s["priority"] == DEFAULT_FIFO, (node, s)
            assert s["locked_kib"] > 10_000, (node, s)  # mlockall: the whole interpreter is locked
        else:
            assert s["policy"] == "SCHED_OTHER" and s["locked_kib"] == 0, (node, s)


@pytest.mark.parametrize(("policy", "ok"), [("SCHED_FIFO", True), ("SCHED_RR", True), ("SCHED_OTHER", False),
                                            ("SCHED_BATCH", False)])
def test_the_lockstep_poll_is_permitted_under_a_real_time_policy_only(monkeypatch, policy, ok):
    monkeypatch.setattr(realtime.os, "sched_getscheduler", lambda pid: getattr(os, policy))
    monkeypatch.setattr(realtime.os, "sched_getaffinity", lambda pid: {0, 1})
    allowed, why = spin_permitted()
    assert allowed is ok
    assert ("real-time policy" in why) if ok else ("normal scheduling" in why)


def test_no_poll_on_a_single_cpu_where_the_peer_would_wait_out_each_poll(monkeypatch):
    monkeypatch.setattr(realtime.os, "sched_getscheduler", lambda pid: os.SCHED_FIFO)
    monkeypatch.setattr(realtime.os, "sched_getaffinity", lambda pid: {1})  # a plan's [cpus] or --node-cpus 1
    allowed, why = spin_permitted()
    assert not allowed and "one CPU" in why


def test_a_plan_that_sets_only_the_poll_keeps_the_automatic_real_time(monkeypatch):
    monkeypatch.setattr(_realtime, "realtime_permitted", lambda priority: (True, "running as root"))
    table, said = _realtime.choose("auto", {"spin_us": 0})
    assert table == {"fifo": DEFAULT_FIFO, "mlock": True, "spin_us": 0} and "no lockstep poll" in said
    table, said = _realtime.choose("auto", {}, spin_us=150)  # hil-bench bench --spin-us 150
    assert table["spin_us"] == 150 and "150 us" in said
    assert _realtime.choose("off", {"spin_us": 300})[0] == {}


def test_the_poll_is_frozen_into_the_plan_and_reaches_both_nodes_only():
    direct = Topology(TransportSpec("isolated"), TransportSpec("isolated"), "test")
    plan = plan_mod.load("seed-sine").with_overrides(realtime={"fifo": DEFAULT_FIFO, "spin_us": 0})
    assert plan_mod.from_dict(plan.to_dict() | {"resolved": {}}).realtime == {"fifo": DEFAULT_FIFO, "spin_us": 0}
    assert launch._rt_flags(plan, direct)[-2:] == ["--spin-us", "0.0"]  # 0 is off, not "unset"
    asked = plan_mod.load("seed-sine").with_overrides(realtime={"fifo": DEFAULT_FIFO, "spin_us": 250})
    assert launch._rt_flags(asked, direct)[-2:] == ["--spin-us", "250.0"]
    unset = plan_mod.load("seed-sine").with_overrides(realtime={"fifo": DEFAULT_FIFO})
    assert "--spin-us" not in launch._rt_flags(unset, direct)  # the nodes' default
    assert "--spin-us" not in launch._fifo_flags(asked)  # the gateway's


@pytest.mark.parametrize("plan_name", ["fault-bus", "streamed-square"])
def test_no_poll_where_a_third_process_is_on_the_steps_path(plan_name):
    """The gateway between the buses, or the supervisor streaming the demand: two polling nodes on
    two cores would hold the CPUs that process needs, every step."""
    plan = plan_mod.load(plan_name)
    plan = plan.with_overrides(realtime={"fifo": DEFAULT_FIFO, "spin_us": 250})
    top = Topology(TransportSpec("isolated"), TransportSpec("isolated", port=1) if plan.needs_gateway
                   else TransportSpec("isolated"), "test")
    assert top.gateway or plan.demand
    assert launch._rt_flags(plan, top)[-2:] == ["--spin-us", "0"]


@needs_isolated
@pytest.mark.isolated
@pytest.mark.slow
@pytest.mark.parametrize("asked", [True, False], ids=["fifo-asked", "default"])
def test_lockstep_nodes_poll_only_under_fifo_and_report_it(runs_dir, asked):
    rec = _short_session(runs_dir, "lockstep", {"fifo": DEFAULT_FIFO, "spin_us": 200} if asked else {"spin_us": 200})
    for node in ("plant", "controller"):
        spin = rec.processes[node]["report"]["spin"]
        assert spin["requested_us"] == 200, (node, spin)
        assert spin["applied_us"] == (200 if asked else 0), (node, spin)
