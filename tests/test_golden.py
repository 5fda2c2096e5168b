"""Every shipped lockstep plan gives the deterministic metrics recorded in tests/golden/ (timing excepted).

Recorded once with tests/golden/record.py (the command is in the file's header); a change of behaviour
(a gain, a law, the plant, the codec's scale, a metric's definition) shows here as a changed figure.
Re-record only on purpose, and say why in the commit.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path
from typing import Any

import pytest

_SPEC = importlib.util.spec_from_file_location("golden_record", Path(__file__).parent / "golden" / "record.py")
record = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(record)

GOLDEN = json.loads(record.GOLDEN.read_text())
INPROCESS_RTOL = 1e-9  # the same compiled loop: equal to the last bits but for the CPU's fused multiply-adds
SESSION_RTOL = 1e-6  # telemetry rows are float32; a lockstep session is otherwise as exact as the loop


def _differences(got: dict[str, Any], want: dict[str, Any], rtol: float) -> list[str]:
    """Each recorded figure that changed or went missing (metrics declared since are not compared)."""
    out = []
    for name in sorted(want):
        g, w = got.get(name), want[name]
        if name == "not_measured":
            if missing := set(w) - set(g or ()):
                out.append(f"not_measured: {sorted(missing)} are measured now")
        elif isinstance(g, float | int) and isinstance(w, float | int) and not isinstance(g, bool):
            if not math.isclose(g, w, rel_tol=rtol, abs_tol=1e-15):
                out.append(f"{name}: expected {w!r}, got {g!r}")
        elif g != w:
            out.append(f"{name}: expected {w!r}, got {g!r}")
    return out


def test_every_lockstep_plan_is_recorded() -> None:
    shipped = {str(p.relative_to(record.ROOT)) for p in record.plan_paths()}
    assert shipped == set(GOLDEN["plans"]), "a lockstep plan was added or removed: re-record tests/golden/"


@pytest.mark.timeout(120)
@pytest.mark.parametrize("plan", sorted(GOLDEN["plans"]))
def test_inprocess_metrics_are_unchanged(plan: str) -> None:
    got = record.inprocess(record.ROOT / plan)
    assert _differences(got, GOLDEN["plans"][plan]["inprocess"], INPROCESS_RTOL) == []


@pytest.mark.timeout(300)  # a second session where the first was INVALID
# a guest-* plan is timed for the emulated guest (12 ms a lockstep step): natively, at ~10x real time, its
# 0.1 s fault windows may pass without a frame to inject, and the run is INVALID (NOT_MEASURED), not changed
@pytest.mark.parametrize("plan", sorted(p for p, v in GOLDEN["plans"].items()
                                        if "session" in v and not Path(p).name.startswith("guest-")))
def test_lockstep_session_metrics_are_unchanged(plan: str) -> None:
    want = GOLDEN["plans"][plan]["session"]
    got = record.session(record.ROOT / plan)
    if got["verdict"] == "INVALID" != want["verdict"]:  # the bench's own failure says nothing of behaviour
        first, got = got["error"], record.session(record.ROOT / plan)  # once more, its evidence kept
        assert got["verdict"] == want["verdict"], f"INVALID twice: {first}; then {got['error']}"
    assert got["verdict"] == want["verdict"], got["error"]
    assert _differences(got["metrics"], want["metrics"], SESSION_RTOL) == []


def test_a_changed_figure_is_reported() -> None:
    want = {"tracking_rms_m": 1.0e-6, "samples_missing": 0, "not_measured": []}
    assert _differences(dict(want), want, INPROCESS_RTOL) == []
    assert _differences({**want, "tracking_rms_m": 1.0e-6 * (1 + 1e-7)}, want, INPROCESS_RTOL) != []
    assert _differences({**want, "samples_missing": 1}, want, INPROCESS_RTOL) != []
    assert _differences({k: v for k, v in want.items() if k != "samples_missing"}, want, INPROCESS_RTOL) != []
    assert _differences({**want, "control_effort_max_rad_s": 1.0}, want, INPROCESS_RTOL) == []
