"""The device contract's plumbing: its windows are plan keys the nodes are launched with, the
example device plans validate and stay out of `pytest plans/` without a device, `hil-bench run`
prints the line a device opens, and docs/devices.md states every clause the suite checks."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bench.plans import plan as plan_mod
from bench.session import launch
from bench.session.topology import Topology, join_line, plan_buses
from bench.tools.conform.clauses import BY_SIDE
from protocols.runtime import transport

ROOT = Path(__file__).resolve().parent.parent
DEVICES = ROOT / "plans" / "devices"
DOC = ROOT / "docs" / "devices.md"


def test_the_lockstep_answer_timeout_and_resends_are_plan_keys_the_plant_is_launched_with(tmp_path):
    plan = plan_mod.load("seed-sine").with_overrides(duration_s=3.0)
    d = plan.to_dict()
    d["plant"] |= {"lockstep_timeout_s": 7.5, "lockstep_repeats": 1}
    changed = plan_mod.from_dict(d)
    spec = transport.parse("virtual")
    argv = launch.plant(changed, Topology(spec, spec, "test"), 1, tmp_path).args
    at = argv.index("--lockstep-timeout")
    assert argv[at + 1] == "7.5" and argv[argv.index("--lockstep-repeats") + 1] == "1"
    assert (plan.plant.lockstep_timeout_s, plan.plant.lockstep_repeats) == (2.0, 3)  # the plant's own defaults
    d["plant"]["lockstep_repeats"] = -1
    with pytest.raises(plan_mod.PlanError, match="lockstep_repeats"):
        plan_mod.from_dict(d)


def _collected(env: dict[str, str]) -> list[str]:
    run = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--collect-only", "-q", "plans/"],
                         capture_output=True, text=True, timeout=60, cwd=ROOT, env=env)
    return [line.split("::")[0] for line in run.stdout.splitlines() if "::" in line]


def test_device_plans_are_collected_only_with_a_device_named_on_the_bus(monkeypatch):
    import os

    env = {k: v for k, v in os.environ.items() if k != "HIL_BENCH_DEVICE"}
    plain = _collected(env)
    assert plain and not [p for p in plain if p.startswith("plans/devices/")], plain
    with_controller = [p for p in _collected({**env, "HIL_BENCH_DEVICE": "controller"}) if "devices/" in p]
    assert with_controller and all("controller" in p for p in with_controller), with_controller
    with_plant = [p for p in _collected({**env, "HIL_BENCH_DEVICE": "plant"}) if "devices/" in p]
    assert with_plant and all("plant-" in p for p in with_plant), with_plant


@pytest.mark.parametrize("path", sorted(DEVICES.glob("*.toml")), ids=lambda p: p.stem)
def test_each_device_plan_validates_and_a_realtime_one_judges_samples_unaccounted(path):
    plan = plan_mod.load(path)
    assert plan.external in ("controller", "plant") and plan.external in path.stem
    metrics = {c.metric for c in plan.criteria}
    if plan.mode == "realtime":  # the bench's own stalls are not the device's missing samples
        assert "samples_unaccounted" in metrics and "samples_missing" not in metrics, metrics


def test_both_sides_have_an_example_plan_in_both_modes():
    plans = [plan_mod.load(p) for p in DEVICES.glob("*.toml")]
    assert {(p.external, p.mode) for p in plans} >= {(s, m) for s in ("controller", "plant")
                                                    for m in ("lockstep", "realtime")}


def test_hil_bench_run_prints_the_line_an_external_device_opens(capsys):
    plan = plan_mod.load(DEVICES / "controller-lockstep.toml").with_overrides(
        transport_text="can:udp_multicast:239.74.163.77")
    plan_buses(plan)
    err = capsys.readouterr().err
    assert ("the external controller joins with python-can: can.Bus(interface='udp_multicast', "
            "channel='239.74.163.77')") in err and "msgpack" in err
    assert join_line(transport.parse("socketcan:vcan0")) == ("joins with python-can: can.Bus(interface='socketcan', "
                                                             "channel='vcan0') (or --transport socketcan:vcan0)")
    assert join_line(transport.parse("isolated")).startswith("cannot join isolated")
    plan_buses(plan_mod.load("seed-sine"))
    assert capsys.readouterr().err == ""  # nothing external: nothing to join


def test_the_contract_page_states_every_clause_the_suite_checks():
    text = DOC.read_text()
    for side, clauses in BY_SIDE.items():
        for c in clauses:
            assert f"`{c.id}`" in text, (side, c.id)
    for key in ("lockstep_timeout_s", "lockstep_repeats", "heartbeat_timeout_s", "watchdog_s", "io_hz",
                "samples_unaccounted", "EHA_BenchCommand", "msgpack", "can:udp_multicast"):
        assert key in text, key


@pytest.mark.parametrize("position", [0.5, -(2**31) * 1e-8, 0.1000001])
def test_the_projects_controller_answers_a_reading_beyond_the_dbc_range_without_motion(position):
    from controller_target.config import from_dict
    from controller_target.node import ControllerNode
    from protocols.codec import Codec

    node, codec = ControllerNode(from_dict({"kind": "rbsc", "preset": "tuned"}), {"kind": "seed"}), Codec()
    assert node.command("arm", [1.0])[0] and node.command("start", [0.0])[0]

    def answer(sample: int, y: float) -> dict[str, float]:
        got = node.receiver.receive(codec.encode("EHA_LVDT", {"SensorOK": 1, "Sample": sample, "Position": y}))
        out = node.on_lvdt(got[1], 0.001 * sample)  # type: ignore[index]
        return codec.decode_raw(out.arbitration_id, out.data)

    assert answer(0, -0.002)["Enable"] == 1
    state = node.state.copy()
    bad = answer(1, position)
    assert (bad["Enable"], bad["SpeedCmd"], bad["EchoSample"]) == (0, 0.0, 1)  # echoed, no motion
    assert (node.state == state).all()  # never fed to the law
    assert answer(2, -0.002)["Enable"] == 1 and node.counters()["lvdt_out_of_range"] == 1
