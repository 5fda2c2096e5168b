"""`hil-bench compare` shows what differed between the two runs' plans beside the metrics."""

from __future__ import annotations

import json
from pathlib import Path

from bench.cli import main
from bench.cli.compare import plan_differences
from bench.plans import plan as plan_mod


def _run(folder: Path, plan: plan_mod.Plan, rms: float) -> Path:
    folder.mkdir()
    (folder / "record.json").write_text(json.dumps({"plan": plan.to_dict()}))
    (folder / "summary.json").write_text(json.dumps({"verdict": "PASS", "metrics": {"tracking_rms_m": rms}}))
    return folder


def test_compare_prints_the_plans_differences_then_the_metrics(tmp_path, capsys):
    base = plan_mod.load("square-absc")
    other = plan_mod.from_dict({**base.to_dict(), "name": "other", "plant": {
        **base.to_dict()["plant"], "perturbation": {"fc": 1.3}}, "reference": {**base.reference, "amplitude_m": 0.005}})
    a, b = _run(tmp_path / "a", base, 1e-4), _run(tmp_path / "b", other, 2e-4)
    assert main(["compare", str(a), str(b)]) == 1  # B's RMS doubled: a regression
    out = capsys.readouterr().out
    plans, metrics = out.split("\nmetric")
    assert "3 difference(s)" in plans and "resolved.* are the plant parameters" in plans
    assert "  plant.perturbation.fc" in plans and "(absent) -> 1.3" in plans
    assert "  reference.amplitude_m" in plans and "0.01 -> 0.005" in plans
    fc = f"{base.plant.params().fc!s:>18s} -> {other.plant.params().fc!s}"
    assert f"  {'resolved.plant_params.fc':46s} {fc}" in plans
    assert "name" not in [line.split()[0] for line in plans.splitlines()[1:]]
    assert "tracking_rms_m" in metrics and "REGRESSION" in metrics


def test_identical_plans_have_no_difference():
    d = plan_mod.load("seed-sine").to_dict()
    assert plan_differences(d, {**d, "name": "renamed"}) == []
    assert plan_differences({"events": []}, {"events": [{"at_s": 1.0}]}) == [("events[0].at_s", "(absent)", 1.0)]
