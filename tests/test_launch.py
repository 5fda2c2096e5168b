"""The controller's configuration travels one way: what a board is flashed with on its command line
(law, preset, fixed fields), everything live by MAVLink. Together they rebuild the plan's config."""

from __future__ import annotations

import dataclasses

import pytest

from bench.plans import plan as plan_mod
from bench.session import launch
from bench.session.bringup import live_parameters
from controller_target import laws
from controller_target.__main__ import config_from_args, parse_run
from controller_target.node import PARAMS

SHIPPED = sorted(p.stem for p in plan_mod.PLAN_DIR.glob("*.toml"))


def _flashed_config(argv: list[str]):
    """The config the node builds from its argv alone (controller_target's own parsing)."""
    return config_from_args(parse_run(argv))


@pytest.mark.parametrize("name", SHIPPED)
def test_command_line_plus_live_parameters_rebuild_the_plan_config(name):
    plan = plan_mod.load(name)
    if plan.external == "controller":
        pytest.skip("an external controller: the bench launches none")
    argv = launch._flashed(plan)
    assert "--config" not in argv
    live = {fld for fld, _, _ in PARAMS.values()}
    assert not any(a.split("=")[0] in live for a in argv[argv.index("--controller") + 2:] if "=" in a)
    cfg = _flashed_config(argv)
    kinds = {number: kind for kind, number in laws.KIND_NAMES.items()}
    params = live_parameters(plan)  # what bring-up sets by PARAM_SET and reads back
    changes = {fld: kinds[int(params[pname])] if fld == "kind" else params[pname]
               for pname, (fld, _, _) in PARAMS.items()}
    cfg = dataclasses.replace(cfg, **changes)
    assert cfg == plan.controller_config()


def test_a_model_override_is_flashed_as_set_model_fields():
    plan = plan_mod.load("seed-sine")
    d = plan.to_dict()
    d.pop("resolved")
    d["controller"] = {**d["controller"], "model": {"mass": 12.5}, "rate_hz": 1000.0}
    argv = launch._flashed(plan_mod.from_dict(d))
    assert argv[argv.index("--set") + 1:].count("model.mass=12.5") == 1
    assert _flashed_config(argv).model.mass == 12.5
