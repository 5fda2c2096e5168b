"""Campaigns: validation at load, deterministic rows whatever the workers, resume, outputs, verdicts."""

from __future__ import annotations

import csv
import json
import shutil
import tomllib
from pathlib import Path

import pytest

from bench.campaign import folder, sampling, spec, worstplans
from bench.campaign.engines import get_engine
from bench.campaign.engines.local import LocalPool
from bench.campaign.errors import CampaignError
from bench.campaign.runner import apply
from bench.cli import main
from bench.plans import plan as plan_mod

BASE = """
name = "small"
plan = "seed-sine"
seed = 11
runs = 4
duration_s = 2.3
[[criteria]]
metric = "tracking_rms_m"
max = 5e-6
[[campaign_criteria]]
statistic = "yield"
min = 0.5
[[campaign_criteria]]
statistic = "p95"
metric = "tracking_rms_m"
max = 1e-5
[vary.plant]
fc = { dist = "uniform", low = 0.5, high = 1.5, relative = true }
beta = { dist = "log-uniform", low = 1.2e9, high = 2.2e9 }
[vary.sensors]
lvdt_noise_m = { dist = "normal", mean = 3e-7, sd = 1e-7, low = 0.0, high = 6e-7 }
[vary.controller]
kr = { grid = [30.0, 40.0] }
"""


def small(**edits: object) -> spec.Campaign:
    data = tomllib.loads(BASE)
    data.update(edits)
    return spec.from_dict(data, source="test")


def run_rows(c: spec.Campaign, out: Path, workers: int) -> str:
    folder.execute(c, out, get_engine("local", workers=workers), progress=False)
    return (out / "runs.csv").read_text()


@pytest.mark.parametrize(("edit", "message"), [
    ({"vary": {"plant": {"fcc": {"dist": "uniform", "low": 0.5, "high": 1.5}}}}, "vary.plant.fcc: unknown parameter"),
    ({"vary": {"plant": {"fc": {"dist": "uniform", "low": 1.5, "high": 0.5}}}}, "expected low < high"),
    ({"vary": {"plant": {"fc": {"dist": "log-uniform", "low": 0.0, "high": 2.0}}}}, "expected > 0 for a log-uniform"),
    ({"vary": {"plant": {"fc": {"dist": "normal", "low": 0.0, "high": 2.0}}}}, "expected mean and sd"),
    ({"vary": {"plant": {"fc": {"dist": "uniform", "low": 0.0}}}}, "expected bounds low and high"),
    ({"vary": {"plant": {"mass": {"dist": "uniform", "low": -1.0, "high": 2.0}}}}, "mass > 0"),
    ({"vary": {"plant": {"fc": {"dist": "gamma", "low": 0.5, "high": 1.5}}}}, "vary.plant.fc.dist: expected one of"),
    ({"vary": {"plant": {"fc": {"grid": [1.0], "dist": "uniform"}}}}, "exactly one of dist"),
    ({"vary": {"motor": {"tau": {"grid": [1.0]}}}}, "vary.motor: unknown key"),
    ({"vary": {"controller": {"rate_hz": {"grid": [2000.0]}}}}, "vary.controller.rate_hz: unknown parameter"),
    ({"vary": {"reference": {"frequency_hz": {"grid": [1.0]}}}}, "frequency_hz"),
    ({"vary": {"sensors": {"lvdt_delay_samples": {"dist": "uniform", "low": 0, "high": 3}}}}, "grid of integers"),
    ({"criteria": [{"metric": "latency_p50_us", "max": 100.0}]}, "the in-process path does not produce it"),
    ({"criteria": [{"metric": "steady_state_rms_m", "max": 1.0}]}, "the in-process path does not produce it"),
    ({"criteria": [{"metric": "samples_missing", "max": 0}]}, "samples_missing"),
    ({"criteria": []}, "expected per-run criteria"),
    ({"campaign_criteria": [{"statistic": "p99", "metric": "tracking_rms_m", "max": 1.0}]}, "statistic: expected one of"),
    ({"campaign_criteria": [{"statistic": "yield", "min": 99.0}]}, "yield is a fraction"),
    ({"plan": "fault-sensor"}, "events"),
    ({"plan": "streamed-square"}, "the in-process path can run"),
    ({"plan": "no-such-plan"}, "plan: expected a .toml file"),
    ({"runs": 0}, "--runs: expected 1 to"),
    ({"colour": "red"}, "test.colour: unknown key"),
    ({"duration_s": 2.0}, "duration_s: expected longer than the plans' transient_s"),
])  # fmt: skip
def test_refused_at_load_with_a_clear_error(edit, message):
    with pytest.raises(CampaignError, match=message.replace("(", r"\(").replace(".", r"\.")):
        small(**edit)


def test_the_shipped_campaigns_load():
    for path in sorted((plan_mod.PLAN_DIR / "campaigns").glob("*.toml")):
        c = spec.load(path)
        assert c.cases and c.variables, path


def test_draws_depend_on_the_seed_and_index_only():
    c = small()
    more = c.with_runs(9)
    assert [sampling.draw(c, i) for i in range(4)] == [sampling.draw(more, i) for i in range(4)]
    assert sampling.draw(c, 0) != sampling.draw(c, 1)
    assert sampling.draw(c, 0) != sampling.draw(small(seed=12), 0)
    for s in sampling.expand(c):
        values = s.value_map
        assert 1.2e9 <= values["plant.beta"] <= 2.2e9 and 0.0 <= values["sensors.lvdt_noise_m"] <= 6e-7
    # every case and grid point sees the same draws (common random numbers)
    runs = sampling.expand(c)
    assert len(runs) == 8 and {r.draw for r in runs[:4]} == {r.draw for r in runs[4:]}
    assert [r.values[:3] for r in runs[:4]] == [r.values[:3] for r in runs[4:]]


@pytest.mark.slow
@pytest.mark.timeout(300)  # compiles the loop once; minutes on a loaded 2-core machine
def test_same_rows_with_one_and_two_workers_and_outputs(tmp_path):
    c = small()
    one = run_rows(c, tmp_path / "one", 1)
    two = run_rows(c, tmp_path / "two", 2)
    assert one == two
    rows = list(csv.DictReader(one.splitlines()))
    assert len(rows) == 8 and [int(r["run"]) for r in rows] == list(range(8))
    assert {"plant.fc", "plant.beta", "sensors.lvdt_noise_m", "controller.kr", "tracking_rms_m", "verdict"} <= set(rows[0])
    assert len({r["tracking_rms_m"] for r in rows}) == 8  # every draw differs
    doc = json.loads((tmp_path / "two" / "campaign.json").read_text())
    assert doc["n_runs"] == 8 and doc["engine"] == "local" and doc["workers"] == 2 and doc["state"] == "complete"
    assert set(doc["metrics"]["tracking_rms_m"]) >= {"p50", "p95", "max"}
    assert set(doc["metrics"]) == set(c.metrics)
    assert doc["yield"] == sum(r["verdict"] in ("PASS", "MARGINAL") for r in rows) / 8
    assert len(doc["groups"]) == 2 and all(len(g["campaign_criteria"]) == 2 for g in doc["groups"].values())
    assert doc["worst"][0]["value"] == max(float(r["tracking_rms_m"]) for r in rows)
    assert (tmp_path / "two" / "distribution-tracking_rms_m.png").stat().st_size > 1000
    assert (tmp_path / "two" / "tracking_rms_m-vs-parameters.png").stat().st_size > 1000
    # the worst run as a plan: `hil-bench run` gets the run's plant, gains and noise seed exactly
    w = doc["worst"][0]
    plan = plan_mod.load(tmp_path / "two" / "worst-1.toml")
    row = next(r for r in rows if int(r["run"]) == w["run"])
    plant, cfg, _ = apply(c.cases[0].load_plan(), {k: float(row[k]) for k in sampling.columns(c)}, c.variables)
    assert plan.plant.params() == plant and plan.controller_config() == cfg
    assert plan.seed == int(row["seed"]) and plan.mode == "lockstep" and plan.duration_s == c.duration_s


class _Interrupted(LocalPool):
    """Ctrl-C after the first finished batch (what the CLI gets from SIGINT)."""

    def finished(self, handles):
        for i, rows in enumerate(super().finished(handles)):
            if i == 1:
                raise KeyboardInterrupt
            yield rows


@pytest.mark.slow
@pytest.mark.timeout(300)  # compiles the loop once; minutes on a loaded 2-core machine
def test_interrupt_keeps_the_rows_and_resume_finishes_them(tmp_path):
    c = small(runs=6)
    whole = run_rows(c, tmp_path / "whole", 2)
    out = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        folder.execute(c, out, _Interrupted(workers=1), progress=False)
    doc = json.loads((out / "campaign.json").read_text())
    kept = (out / "runs.csv").read_text().splitlines()
    assert doc["state"] == "interrupted" and 1 < len(kept) < 13 and doc["n_runs"] == len(kept) - 1
    assert doc["verdict"] == "INVALID"  # runs missing: nothing may be concluded yet
    assert main(["campaign", "--resume", str(out), "--quiet", "--workers", "2"]) in (0, 1)
    assert (out / "runs.csv").read_text() == whole
    assert json.loads((out / "campaign.json").read_text())["state"] == "complete"


@pytest.mark.slow
@pytest.mark.timeout(300)  # compiles the loop once; minutes on a loaded 2-core machine
def test_failing_criteria_fail_the_campaign_through_outcomes(tmp_path, capsys):
    text = BASE.replace("max = 5e-6", "max = 1e-9")
    path = tmp_path / "strict.toml"
    path.write_text(text.replace('plan = "seed-sine"', f'plan = "{plan_mod.PLAN_DIR / "seed-sine.toml"}"'))
    code = main(["campaign", str(path), "--runs", "2", "--runs-dir", str(tmp_path / "runs"), "--quiet", "--workers", "1"])
    assert code == 1
    out = capsys.readouterr().out
    assert "verdict FAIL" in out and "yield 0 FAIL" in out
    (camp,) = (tmp_path / "runs").iterdir()
    assert camp.name.endswith("-campaign-small")
    rows = list(csv.DictReader((camp / "runs.csv").open()))
    assert len(rows) == 4 and {r["verdict"] for r in rows} == {"FAIL"}


def test_worst_plan_toml_round_trips():
    d = {"name": "x", "seed": 3, "gateway": False, "plant": {"preset": "realistic", "perturbation": {"fc": 1.5}},
         "reference": {"kind": "seed"}, "criteria": [{"metric": "tracking_rms_m", "max": 1e-06, "min": None}]}
    back = tomllib.loads(worstplans.dumps(d))
    assert back == {**d, "criteria": [{"metric": "tracking_rms_m", "max": 1e-06}]}


def test_resume_refuses_a_folder_that_is_not_a_campaign(tmp_path, capsys):
    assert main(["campaign", "--resume", str(tmp_path)]) == 2
    assert "expected a campaign folder" in capsys.readouterr().err
    shutil.rmtree(tmp_path)


def test_the_default_path_imports_no_cluster_engine():
    import subprocess
    import sys

    code = ("import sys; from bench.cli import main; import bench.cli.campaign, bench.campaign.folder, "
            "bench.campaign.timing; from bench.campaign.engines import get_engine; get_engine('local'); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed', 'ray')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_values_reach_every_section_of_the_plan():
    plan = plan_mod.load("table2-absc-perturbed")  # fc, mu, leak x1.5 on seed-table1
    variables = (spec.Variable("perturbation.fc", "grid", grid=(2.0,)),
                 spec.Variable("plant.mass", "grid", grid=(1.1,), relative=True),
                 spec.Variable("plant.motor_tau", "grid", grid=(0.004,)),
                 spec.Variable("sensors.lvdt_delay_samples", "grid", grid=(2,)),
                 spec.Variable("controller.k1", "grid", grid=(0.5,), relative=True),
                 spec.Variable("reference.kind", "grid", grid=("sine",)),
                 spec.Variable("reference.frequency_hz", "grid", grid=(0.3,)))
    values = {v.name: v.grid[0] for v in variables}
    plant, cfg, ref = apply(plan, values, variables)
    assert plant.fc == 370.0 * 2.0 and plant.mu == 2318.0 * 1.5 and plant.mass == 5.0 * 1.1
    assert plant.motor_tau == 0.004 and plant.sensors.lvdt_delay_samples == 2
    assert cfg.k1 == 25.0 and cfg.k2 == 40.0 and cfg.rate_hz == 10000.0  # seed-table2's k1 = 50, halved
    assert ref == {"kind": "sine", "frequency_hz": 0.3}


def test_the_benchmark_scenario_is_a_valid_campaign():
    from bench.campaign.timing import SCENARIO

    c = spec.from_dict(SCENARIO, source="benchmark")
    assert c.runs == 1000 and c.duration_s == 40.0 and c.cases[0].load_plan().plant.preset == "realistic"


def test_a_runs_telemetry_is_the_simulation_in_the_nodes_columns():
    import numpy as np

    from bench.campaign.runner import telemetry
    from bench.nodes.inprocess import COLUMNS, SimResult
    from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS

    res = SimResult(np.random.default_rng(3).normal(size=(50, len(COLUMNS))), 1e-3)
    for table, columns in zip(telemetry(res), (PLANT_COLUMNS, CONTROLLER_COLUMNS)):
        assert table.shape == (50, len(columns)) and table.flags.c_contiguous
        for i, name in enumerate(columns):
            expected = (np.arange(50.0) if name == "k" else np.zeros(50) if name.endswith("_us") else res.col(name))
            assert table[:, i].tobytes() == expected.tobytes(), name
