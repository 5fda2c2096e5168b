"""A law and a fault, each added in one file of its own, appear in every table derived from the registries."""

from __future__ import annotations

import importlib
import os
from collections.abc import Iterator
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from controller_target import layout
from controller_target.config import ControllerConfig, from_dict
from controller_target.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def hold_law() -> Iterator[layout.Law]:
    module = importlib.import_module("registry_example_law")
    layout.register(module.LAW)
    try:
        yield module.LAW
    finally:
        layout.unregister(module.LAW.name)


def test_design_md_carries_the_registry_s_table() -> None:
    design = (ROOT / "controller_target" / "DESIGN.md").read_text()
    assert layout.docs_table() in design


def test_every_law_reads_fields_of_the_config_and_has_a_kernel() -> None:
    config_fields = {f.name for f in fields(ControllerConfig)}
    for law in layout.LAWS.values():
        assert set(law.fields) <= config_fields, law
        assert callable(law.step_kernel()), law


def test_a_law_in_one_file_is_in_the_cli_the_bounds_the_config_the_docs_and_the_node(hold_law: layout.Law) -> None:
    from controller_target.__main__ import parse_run
    from controller_target.node import ControllerNode

    assert parse_run(["--controller", "hold"]).controller == "hold"
    assert layout.code_bounds() == (0, 9)
    assert "| `hold` | 9 | holds the motor still" in layout.docs_table()
    cfg = from_dict({"kind": "hold"})
    assert cfg.params_array()[0] == 9.0
    node = ControllerNode(cfg, {"kind": "seed"})
    assert node.step is hold_law.step_kernel()
    assert node.params.params["CTRL_KIND"].value == 9 and node.params.params["CTRL_KIND"].hi == 9
    u = node.step(node.state, node.p, node.g, 1e-3, np.array([0.0, 0, 0, 0]), node.internals)
    assert u == 0.0 and node.internals[4] == pytest.approx(1e-3)


def test_an_unregistered_law_is_refused_with_the_registered_ones_named() -> None:
    with pytest.raises(ConfigError, match=r"expected one of \['absc', 'bsc', 'pid', 'rbsc'\], got 'hold'"):
        from_dict({"kind": "hold"})
    with pytest.raises(ConfigError, match="expected a new name and code"):
        layout.register(layout.Law("pid2", 3, "", (), "x:y"))


_NEW_FAULT_PROBE = """
import json, can
import registry_example_fault
from bench.judging import reactions as faults
from bench.nodes import gateway
from bench.plans import plan
from bench.judging.metrics import METRICS
from protocols.schedule import Schedule
a, b = (can.Bus(interface="virtual", channel=f"registry-{i}") for i in range(2))
gw = gateway.Gateway(a, b, Schedule([]), seed=1)
side = gw.sides["to_controller"]
msg = can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=False)
ev = {"at_s": 0.5, "target": "bus", "action": "fault", "name": "truncate", "value": 1.0, "duration_s": 0.2}
p = plan.from_dict({"name": "t", "duration_s": 3.0, "transport": "virtual", "events": [ev]})
(e,) = p.scheduled_events()
out, _ = registry_example_fault.Truncate.forward(side, e, [msg], msg)
a.shutdown(); b.shutdown()
print(json.dumps({
    "detection": faults.BUS_DETECTION.get("truncate"),
    "gateway_counter": side.stats.as_dict().get("truncated"),
    "metrics": sorted(m for m in METRICS if "truncate" in m),
    "criteria": [c.metric for c in faults.default_criteria(p)],
    "forwarded_length": len(out[0].data),
}))
"""


def test_a_fault_in_one_file_is_in_the_gateway_the_detection_the_metrics_and_the_criteria() -> None:
    import json
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _NEW_FAULT_PROBE], cwd=ROOT, capture_output=True, text=True,
                          timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT / "tests")})
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout.splitlines()[-1])
    assert got == {"detection": ["bad_length", "truncated"], "gateway_counter": 1,
                   "metrics": ["bus_truncate_detected", "bus_truncate_injected"],
                   "criteria": ["events_confirmed", "bus_truncate_detected"], "forwarded_length": 4}
