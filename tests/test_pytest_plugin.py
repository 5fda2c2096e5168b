"""The pytest plugin seen from a plan author's pytest (pytester, a pytest of its own in a subprocess):
a FAIL is a test failure naming each failing criterion with value, limit and unit, also through
`assert hil_session.passed`; a device's FAIL is a failure with its cause, never an error; a plan
error is the bench's message without the plugin's traceback; junit properties carry units and no
Python None (read back with junitparser); the plan's own transport given again runs it once."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import needs_isolated

pytest_plugins = ["pytester"]
pytestmark = pytest.mark.timeout(240)

ROOT = Path(__file__).resolve().parent.parent
TINY = '''name = "tiny"
duration_s = 1.0
mode = "lockstep"
transport = "{transport}"
transient_s = 0.5
{extra}
[plant]
preset = "realistic"
io_hz = 100
substeps = 100

[controller]
kind = "rbsc"
preset = "tuned"
rate_hz = 100

[reference]
kind = "seed"

[[criteria]]
metric = "tracking_rms_m"
max = 1e-12
units = "m"
description = "impossible on purpose"

[[criteria]]
metric = "samples_missing"
max = 0
description = "no units given: the metric's own"
'''
HIL_SESSION_TEST = '''
import pytest

@pytest.mark.hil_plan("plans/tiny.toml", transport="{transport}")
def test_the_plan_passes(hil_session):
    assert hil_session.passed
'''


def _plan(pytester: pytest.Pytester, transport: str = "virtual", extra: str = "") -> Path:
    pytester.mkdir("plans")
    path = pytester.path / "plans" / "tiny.toml"
    path.write_text(TINY.format(transport=transport, extra=extra))
    return path


def _run(pytester: pytest.Pytester, *args: str) -> pytest.RunResult:
    runs = pytester.path / "runs"
    return pytester.runpytest_subprocess(*args, "--hil-runs-dir", str(runs), "--hil-no-plots", "-p", "no:cacheprovider",
                                         "-p", "no:randomly")


def test_a_failing_criterion_fails_the_item_and_hil_session_readably_from_one_run(pytester):
    _plan(pytester)
    pytester.makepyfile(test_tiny=HIL_SESSION_TEST.format(transport="virtual"))
    result = _run(pytester, "plans", "test_tiny.py", "--junitxml", "junit.xml")
    result.assert_outcomes(failed=2)
    out = result.stdout.str()
    assert re.search(r"FAIL tracking_rms_m = [0-9.e-]+ m, limits <= 1e-12 m", out), out
    # pytest cuts a repr at 240 characters: the verdict and the failing criterion come first
    assert re.search(r"where False = HilRun\(FAIL: FAIL tracking_rms_m = [0-9.e-]+ m, limits <= 1e-12 m", out), out
    assert len(list((pytester.path / "runs").iterdir())) == 1  # transport="virtual" is the plan's own

    from junitparser import JUnitXml, Properties

    props = {p.name: p.value for suite in JUnitXml.fromfile(str(pytester.path / "junit.xml"))
             for case in suite if case.name == "tiny" for p in (case.child(Properties) or ())}
    assert props, "the plan item recorded no properties"
    assert not [v for v in props.values() if "None" in v], props
    assert props["samples_missing"].endswith("limits <= 0 samples"), props["samples_missing"]
    assert re.fullmatch(r"FAIL: tracking_rms_m = [0-9.e-]+ m, limits <= 1e-12 m", props["tracking_rms_m"])


def test_a_plan_error_is_an_error_with_the_benchs_message_and_no_plugin_traceback(pytester):
    _plan(pytester, extra="duraton_s = 2.0\n")
    pytester.makepyfile(test_tiny=HIL_SESSION_TEST.format(transport="virtual"))
    result = _run(pytester, "plans", "test_tiny.py")
    result.assert_outcomes(errors=2)
    out = result.stdout.str()
    assert "hil-bench refused" in out and "duraton_s" in out, out
    assert "pytest_plugin.py" not in out and "Traceback" not in out, out


@needs_isolated
@pytest.mark.isolated
def test_a_devices_fail_is_a_test_failure_with_its_cause_never_an_error(pytester):
    """The reporter's row: an external controller whose every command has a wrong CRC."""
    from protocols.runtime.mavlink import free_udp_port

    port, group = free_udp_port(), "239.74.163.13"
    _plan(pytester, f"isolated:{group}:{port}", 'external = "controller"\ntimeout_s = 40.0\n')
    board = subprocess.Popen([sys.executable, str(ROOT / "examples" / "python-boards" / "controller_board.py"),
                              "--channel", group, "--port", str(port), "--io-hz", "100", "--fault", "bad-crc",
                              "--duration-s", "200"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert board.stdout is not None and board.stdout.readline().strip() == "ready"
        pytester.makepyfile(test_tiny=HIL_SESSION_TEST.format(transport=f"isolated:{group}:{port}"))
        result = _run(pytester, "plans", "test_tiny.py")
    finally:
        board.terminate()
        board.wait(10)
    result.assert_outcomes(failed=2)
    out = result.stdout.str()
    assert "device fault: the external controller sent" in out and "frames failing the E2E check" in out, out
    assert re.search(r"FAIL controller_bad_e2e = \d+ frames, limits <= 0 frames", out), out
