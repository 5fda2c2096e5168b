"""The plan my-square.toml as a pytest test (the bench's pytest plugin provides `hil_session`)."""

from pathlib import Path

import pytest

from bench.tools.pytest_plugin import HilRun

PLAN = Path(__file__).with_name("my-square.toml")


@pytest.mark.hil_plan(PLAN)
def test_my_square(hil_session: HilRun) -> None:
    hil_session.assert_passed()  # a failure names each failing criterion: value, limit, unit
    assert hil_session.criterion("steady_state_rms_m")["value"] < 1e-6
