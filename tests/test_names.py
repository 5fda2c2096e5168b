"""Names that become paths: a plan, a run id or a campaign cannot put a folder outside --runs-dir."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from bench.campaign import spec
from bench.campaign.errors import CampaignError
from bench.core import names
from bench.errors import PlanError
from bench.plans import plan as plan_mod
from bench.session import Session

ROOT = Path(__file__).resolve().parent.parent

BAD = ["../../../x", "..", ".", ".hidden", "/etc/passwd", "/tmp/x", "a/b", "a\\b", "nul\x00byte", "", " lead",
       "x" * (names.MAX_LEN + 1), "x" * 5000, "new\nline", "tab\tname", "ü-umlaut"]


@pytest.mark.parametrize("bad", BAD)
def test_a_plan_name_that_is_not_one_path_component_is_refused(bad):
    with pytest.raises(PlanError, match="name: expected a name of 1 to 128"):
        plan_mod.from_dict({"name": bad, "duration_s": 3.0})


@pytest.mark.parametrize("bad", BAD)
def test_a_campaign_name_that_is_not_one_path_component_is_refused(bad):
    data = {"name": bad, "plan": "seed-sine", "duration_s": 2.3}
    with pytest.raises(CampaignError, match="name: expected a name of 1 to 112"):
        spec.from_dict(data, source="test")


@pytest.mark.parametrize("bad", ["../../../x", "/abs/olute", "nul\x00", "x" * 300, ".."])
def test_a_run_id_or_a_plan_built_in_code_cannot_leave_the_runs_dir(bad, tmp_path):
    runs = tmp_path / "runs"
    plan = plan_mod.load("seed-sine")
    with pytest.raises(PlanError, match="run id"):
        Session(plan, runs, run_id=bad)
    with pytest.raises(PlanError, match="plan name"):  # a Plan made without from_dict skips its check
        Session(dataclasses.replace(plan, name=bad), runs)
    assert list(tmp_path.iterdir()) == []


def test_good_names_pass_and_make_a_folder_inside(tmp_path):
    for good in ["seed-sine", "Table2_ABSC.v2", "a", "x" * names.MAX_LEN, "1+1"]:
        assert names.check(good, "name") == good
        assert names.child(tmp_path, good, "run id").parent == tmp_path


def test_the_cli_refuses_a_traversing_plan_and_writes_nothing_outside(tmp_path):
    runs = tmp_path / "deep" / "er" / "runs"
    runs.mkdir(parents=True)
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "../../../x"\nduration_s = 3.0\n')
    r = subprocess.run([sys.executable, "-m", "bench", "run", str(bad), "--runs-dir", str(runs)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2 and "name: expected a name" in r.stderr, r.stderr
    assert list(runs.iterdir()) == [] and not (tmp_path / "x").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "deep"]


def test_a_campaign_file_with_a_traversing_name_is_refused():
    data = tomllib.loads('name = "../../x"\nplan = "seed-sine"\n')
    with pytest.raises(CampaignError, match=r"test: name: expected"):
        spec.from_dict(data, source="test")
