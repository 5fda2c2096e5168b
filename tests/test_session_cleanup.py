"""A failure at any acquisition closes everything the session opened and leaves a final record."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest

from bench.plans import plan as plan_mod
from bench.rundata.recording import blf_readable_end
from bench.session import ACQUISITIONS, Session


class Injected(RuntimeError):
    pass


class FailingAt(Session):
    """A session whose acquisition named `fail_at` raises instead of acquiring."""

    fail_at = ""

    def acquire(self, name, make):
        if name == self.fail_at:
            raise Injected(f"injected failure at {name}")
        return make()


def _open_files_under(d: Path) -> list[str]:
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(str(d)):
            out.append(target)
    return out


def _every_resource_plan() -> plan_mod.Plan:
    """On the in-process bus with a streamed demand and the gateway: every acquisition happens."""
    d = plan_mod.load("streamed-square").to_dict()
    d.pop("resolved")
    d.update(transport="virtual", gateway=True, duration_s=2.0, transient_s=0.5, criteria=[])
    return plan_mod.from_dict(d)


@pytest.mark.parametrize("where", ACQUISITIONS)
def test_a_failure_at_each_acquisition_closes_the_logs_and_leaves_the_record_final(runs_dir, where):
    session = FailingAt(_every_resource_plan(), runs_dir, progress=False)
    session.fail_at = where
    rec = session.run()
    assert rec.verdict == "INVALID" and f"injected failure at {where}" in rec.error, rec.error
    assert int(rec.exit_code) == 3
    record = json.loads((rec.run_dir / "record.json").read_text())
    assert record["status"] == "finished" and record["verdict"] == "INVALID" and record["exit_code"] == 3
    junit = (rec.run_dir / "junit.xml").read_text()
    assert '<error message="bench error: Injected' in junit and 'errors="1"' in junit
    assert _open_files_under(rec.run_dir) == []  # .rrd, BLF, child logs: all closed
    left = [t.name for t in threading.enumerate() if t.name in ("plant", "controller", "gateway", "can-recorder",
                                                                 "demand", "gw-to_plant", "gw-to_controller")]
    assert left == [], left
    if where != "recording.rrd":
        from rerun.chunk import RrdReader

        assert sum(1 for _ in RrdReader(str(rec.run_dir / "recording.rrd")).stream()) > 0  # a readable file
    if ACQUISITIONS.index(where) > ACQUISITIONS.index("can_recorder"):
        blf = rec.run_dir / "can.blf"  # python-can's BLFWriter wrote its header and closed the file whole
        assert blf.read_bytes()[:4] == b"LOGG" and blf_readable_end(blf) == blf.stat().st_size


def test_the_failure_test_can_fail_a_session_that_leaks_a_recorder(runs_dir, monkeypatch):
    """Proof the check above bites: a session that forgets to stop its CAN recorder is caught."""
    from bench.rundata.recording import CanRecorder

    leaked: list[CanRecorder] = []
    real_stop = CanRecorder.stop
    monkeypatch.setattr(CanRecorder, "stop", lambda self: leaked.append(self))
    session = FailingAt(_every_resource_plan(), runs_dir, progress=False)
    session.fail_at = "demand_streamer"
    rec = session.run()
    try:
        assert any(p.endswith("can.blf") for p in _open_files_under(rec.run_dir))
    finally:
        for r in leaked:
            real_stop(r)
