"""CPU placement of the nodes (bench/plans/placement.py, plan key [cpus], the nodes' --cpus)."""

from __future__ import annotations

import pytest

from bench.errors import PlanError
from bench.plans import placement
from bench.plans import plan as plan_mod
from protocols.runtime.realtime import parse_cpus, try_realtime

TWO = frozenset({0, 1})


def test_lockstep_puts_the_nodes_on_one_cpu_and_real_time_leaves_them():
    got = placement.resolve({}, "lockstep", cpus=TWO)
    assert (got["plant"], got["controller"], got["gateway"]) == ("1", "1", "1") and "take turns" in got["why"]
    got = placement.resolve({}, "realtime", cpus=TWO)
    assert (got["plant"], got["controller"], got["gateway"]) == ("", "", "")
    assert placement.resolve({}, "lockstep", cpus=frozenset({3}))["plant"] == ""  # one CPU: nothing to place
    assert placement.resolve({}, "lockstep", threads=True, cpus=TWO)["plant"] == ""  # threads of the bench
    assert placement.resolve({"placement": "off"}, "lockstep", cpus=TWO)["controller"] == ""
    got = placement.resolve({}, "lockstep", fifo=50, cpus=TWO)  # the loops under SCHED_FIFO
    assert got["plant"] == "" and "SCHED_FIFO" in got["why"]


def test_the_plans_lists_win_and_are_checked_against_the_machine():
    got = placement.resolve({"plant": "0", "placement": "off"}, "realtime", cpus=TWO)
    assert (got["plant"], got["controller"]) == ("0", "") and "the plan's [cpus] lists for plant;" in got["why"]
    got = placement.resolve({"plant": "0", "controller": "1"}, "lockstep", cpus=TWO)
    assert (got["plant"], got["controller"], got["gateway"]) == ("0", "1", "1")
    assert got["why"].count("the plan's [cpus]") == 1 and "plant, controller;" in got["why"]
    with pytest.raises(PlanError, match=r"cpus\.controller: expected CPUs among 0,1 .* got '5'"):
        placement.resolve({"controller": "5"}, "lockstep", cpus=TWO)


@pytest.mark.parametrize("text, want", [("", set()), ("1", {1}), ("0-2", {0, 1, 2}), ("0, 2-3", {0, 2, 3})])
def test_cpu_lists_parse_as_taskset_writes_them(text, want):
    assert parse_cpus(text) == want


@pytest.mark.parametrize("bad", ["x", "1-", "3-1", "-1", "1;2"])
def test_a_bad_cpu_list_in_a_plan_is_refused_at_load_naming_the_field(bad):
    d = plan_mod.load("seed-sine").to_dict()
    d.pop("resolved")
    d["cpus"] = {"plant": bad}
    with pytest.raises(PlanError, match=r"cpus\.plant: expected"):
        plan_mod.from_dict(d)


def test_a_node_pins_its_loop_thread_and_leaves_the_others_free():
    import os
    import threading

    before = os.sched_getaffinity(0)
    ready, done = threading.Event(), threading.Event()
    seen: list[set[int]] = []

    def other() -> None:  # a thread the start-up made, as the MAVLink link's
        ready.set()
        done.wait(5)
        seen.append(os.sched_getaffinity(0))

    th = threading.Thread(target=other)
    th.start()
    ready.wait(5)
    one = str(max(before))
    try:
        assert try_realtime(cpus=one) == [f"loop on CPU {one}"]
        assert os.sched_getaffinity(0) == {int(one)}
    finally:
        done.set()
        th.join(5)
        os.sched_setaffinity(0, before)
    assert seen == [before]
    assert "refused" in try_realtime(cpus="x")[0]


def test_the_benchmark_places_its_sessions_nodes_where_asked():
    from bench.tools.measure import suite
    from protocols.runtime import transport
    spec = transport.parse("isolated:239.74.163.9:47000")
    plan = suite._session_plan("realtime", 2.0, 1000.0, spec, node_cpus="0")  # hil-bench bench --node-cpus 0
    assert {k: plan.cpus[k] for k in placement.NODES} == dict.fromkeys(placement.NODES, "0")
    assert placement.resolve(plan.cpus, plan.mode, cpus=TWO)["plant"] == "0"
    assert suite._session_plan("realtime", 2.0, 1000.0, spec).cpus == {}  # the plans' own placement


def test_the_placement_benchmark_writes_both_plans_and_reads_the_stepping_time(tmp_path):
    import json

    from bench.tools.measure import placement as bench_placement

    assert plan_mod.load(str(bench_placement._plan(tmp_path, "off"))).cpus == {"placement": "off"}
    assert plan_mod.load(str(bench_placement._plan(tmp_path, "auto"))).cpus == {}  # the default
    run = tmp_path / "run"
    run.mkdir()
    events = [{"t": 100.0, "source": "bench", "code": "started"}, {"t": 107.5, "source": "controller", "code": "stopped"},
              {"t": 106.25, "source": "plant", "code": "stopped"}]
    (run / "summary.json").write_text(json.dumps({"verdict": "PASS", "events": events}))
    (run / "record.json").write_text(json.dumps({"placement": {"plant": "1"}}))
    assert bench_placement._stepping_s(run) == (6.25, {"verdict": "PASS", "placed": {"plant": "1"}})
