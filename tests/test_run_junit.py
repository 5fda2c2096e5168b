"""The per-run junit.xml, read by junitparser: each criterion's message gives value, limits and units
as the pytest plugin and `hil-bench show` do (one `bench.judging.criteria.describe`), never a Python None."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from bench.core.outcomes import RunOutcome
from bench.judging.criteria import describe
from bench.session.outputs import write_junit

pytestmark = pytest.mark.timeout(30)

FAILING = {"metric": "tracking_rms_after_transient_m", "value": 0.0021, "min": None, "max": 0.0005,
           "marginal": 0.0, "units": "", "description": "", "outcome": "FAIL", "reason": ""}


def test_describe_names_value_limit_and_the_metrics_declared_unit():
    assert describe(FAILING) == "tracking_rms_after_transient_m = 0.0021 m, limits <= 0.0005 m"
    both = {**FAILING, "min": 0.0001, "units": "m"}
    assert describe(both) == "tracking_rms_after_transient_m = 0.0021 m, limits >= 0.0001 m and <= 0.0005 m"


def test_the_run_junit_message_has_units_and_no_none(tmp_path: Path):
    from junitparser import Failure, JUnitXml

    rec = SimpleNamespace(plan={"name": "p"}, judgements=[FAILING], error="", outcome=RunOutcome.FAIL,
                          wall_s=1.0, run_dir=tmp_path)
    write_junit(rec)  # type: ignore[arg-type]
    xml = JUnitXml.fromfile(str(tmp_path / "junit.xml"))
    cases = [c for suite in (xml if isinstance(xml, JUnitXml) else [xml]) for c in suite]
    failures = [r for c in cases for r in c.result if isinstance(r, Failure)]
    assert [f.message for f in failures] == ["tracking_rms_after_transient_m = 0.0021 m, limits <= 0.0005 m"]
    assert "None" not in (tmp_path / "junit.xml").read_text()
