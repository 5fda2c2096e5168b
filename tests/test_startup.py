"""What a child does before its first heartbeat: load numba's cached kernels, not recompile them."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from bench.errors import PlanError
from bench.plans import plan as plan_mod
from controller_target import laws
from plant_emulator import model, params

ROOT = Path(__file__).resolve().parent.parent

_PROBE = """
from plant_emulator.node import PlantNode, PlantRates
from plant_emulator.params import load_preset
from controller_target.config import from_dict
from controller_target.node import ControllerNode
from plant_emulator import model
from controller_target import laws
PlantNode(load_preset("realistic"), PlantRates(1000, 10, 100, 100, 10))
ControllerNode(from_dict({"kind": "rbsc", "preset": "tuned"}), {"kind": "seed"})
k = [model.jit_kernels().rk4_substeps, laws.jit_kernels().step_rbsc]
print(sum(sum(f.stats.cache_hits.values()) for f in k), sum(sum(f.stats.cache_misses.values()) for f in k))
"""


def test_the_kernels_index_their_parameters_by_names_defined_beside_them():
    assert model.KERNEL_FIELDS == params.KERNEL_FIELDS  # the array's order is the kernels' order
    assert model.P_STOP_X == params.IDX["stop_x"] and model.P_SIGMA0 == params.IDX["sigma0"]
    assert laws.P_AREA == laws.P["area"] and laws.P_KR == laws.P["kr"]


def test_the_kernels_are_cached_on_disk_and_keep_a_pure_python_twin():
    for k in (model._rk4_substeps, model._derivatives, laws.step, laws.estimate):
        assert type(k._cache).__name__ != "NullCache", k  # cache=True on a module-level function
    assert model.PY.rk4_substeps is not model._rk4_substeps.py_func  # rebound: its callees are pure Python too
    assert model.PY.rk4_substeps.__globals__["_derivatives"] is model.PY.derivatives


@pytest.mark.slow
@pytest.mark.timeout(300)  # two fresh interpreters importing numba (about 3 s CPU each)
def test_a_second_process_loads_the_kernels_from_the_cache_instead_of_compiling():
    run = [sys.executable, "-c", _PROBE]
    subprocess.run(run, check=True, cwd=ROOT, capture_output=True)  # fills the cache if it was empty
    hits, misses = (int(v) for v in subprocess.run(run, check=True, cwd=ROOT, capture_output=True,
                                                   text=True).stdout.split())
    assert hits >= 2 and misses == 0


def test_the_heartbeat_timeout_is_a_plan_setting():
    data = tomllib.loads((ROOT / "plans" / "seed-sine.toml").read_text())
    assert plan_mod.from_dict(data).heartbeat_timeout_s == plan_mod.HEARTBEAT_TIMEOUT_S
    assert plan_mod.from_dict({**data, "heartbeat_timeout_s": 600}).heartbeat_timeout_s == 600.0
    with pytest.raises(PlanError, match="heartbeat_timeout_s"):
        plan_mod.from_dict({**data, "heartbeat_timeout_s": 0})


def test_building_the_command_line_loads_no_heavy_library():
    """`hil-bench` imports every subcommand's module to build its parser: none may pull numba,
    scipy, rerun or matplotlib in at import (numba via `reproduce` cost every session's supervisor 2.5 s)."""
    import subprocess
    import sys

    code = ("import sys, bench.cli as c\n"
            "for n in c.SUBCOMMANDS: __import__('bench.cli.' + n)\n"
            "print(sorted(m for m in ('numba', 'scipy', 'rerun', 'matplotlib', 'distributed') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
