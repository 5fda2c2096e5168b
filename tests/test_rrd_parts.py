"""A long run's recording in parts (issue 19): each part a file of its own, written by a process
of its own, under the run's one recording id. Read back with Rerun's own reader, and opened by
the real viewer, the parts are one recording holding every sample exactly once."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from types import SimpleNamespace

import pytest

from bench.errors import BenchError
from bench.rundata.rrd import layout
from bench.rundata.rrd.check import check_runs, one_recording
from bench.rundata.rrd.parts import part_path, parts
from bench.rundata.rrd.writer import RerunWriter
from bench.tools.measure.memory import minute

ICD = Path("/usr/share/vulkan/icd.d")
needs_viewer = pytest.mark.skipif(not (ICD.is_dir() and any(ICD.glob("*.json"))) and not os.environ.get("CI"),
                                  reason="headless Rerun needs a Vulkan driver (Debian: mesa-vulkan-drivers)")
ROWS, PART_ROWS = 20_000, 6_000  # 20 s at 1 kHz in parts of 6 s: four parts


def _record() -> SimpleNamespace:
    return SimpleNamespace(events=(), verdict="PASS", error="", judgements=(), run_id="parts", started_utc="",
                           metrics={"can_frames_recorded": {"EHA_LVDT": 10, "EHA_MotorSpeedCmd": 9}},
                           plan={"name": "parts", "controller": {"kind": "bsc"}}, transport="virtual")


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A 20-second run written with a part bound of 6,000 rows, as a session writes it."""
    run_dir = tmp_path_factory.mktemp("parts-run")
    (run_dir / "record.json").write_text(json.dumps({"status": "complete"}))
    plant, ctrl = minute(0)
    w = RerunWriter(run_dir / "recording.rrd", "parts-run", 1e-3, part_rows=PART_ROWS)
    for i in range(0, ROWS, 200):
        w.push(plant[i:i + 200], ctrl[i:i + 200])
        if i == 15_000:
            w.event(i, "a live event in a later part")
    w.log_run(_record(), [], ROWS)
    w.close()
    assert w.parts == len(parts(run_dir / "recording.rrd"))
    return run_dir / "recording.rrd"


def _read(path: Path) -> dict[str, object]:
    """What one part holds, read by Rerun's own reader: samples per entity, event texts, the ids."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    samples: dict[str, list[int]] = {}
    texts, static = [], set()
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        entity = str(chunk.entity_path).lstrip("/")
        if chunk.is_static:
            static.add(entity)
        if "Scalars:scalars" in names and "sample" in names:
            samples.setdefault(entity, []).extend(batch.column("sample").to_pylist())
        text = next((n for n in names if n.endswith("TextLog:text")), None)
        if text is not None:
            texts += [t[0] if isinstance(t, list) else t for t in batch.column(text).to_pylist()]
    return {"recording_ids": {r.recording_id for r in reader.recordings()}, "blueprints": len(reader.blueprints()),
            "samples": samples, "texts": texts, "static": static}


def test_a_long_recording_is_split_in_parts_each_sample_once_under_one_recording_id(recording):
    files = parts(recording)
    assert len(files) >= 3
    assert [p.name for p in files] == ["recording.rrd"] + [f"recording.part-{i:04d}.rrd" for i in range(1, len(files))]
    read = [_read(p) for p in files]
    assert all(r["recording_ids"] == {"parts-run"} for r in read)
    assert all(r["blueprints"] == 1 for r in read)  # every part opens with the bench's layout
    assert all({layout.PLANT, layout.CTRL, layout.ERROR} <= r["static"] for r in read)  # and the series styles
    k = minute(0)[0][:ROWS, 0].astype(int).tolist()
    for entity in (layout.PLANT, layout.CTRL, layout.ERROR):
        got = [s for r in read for s in r["samples"].get(entity, [])]
        assert sorted(got) == k, entity  # every sample once, none twice, across the parts
        assert all(r["samples"].get(entity) for r in read[:-1]), entity  # each part but maybe the last has some
    assert "a live event in a later part" in read[-1]["texts"] or "a live event in a later part" in read[-2]["texts"]
    verdicts = [i for i, r in enumerate(read) if any(t.startswith("verdict PASS") for t in r["texts"])]
    assert verdicts == [len(read) - 1]  # the end of the run goes to the last part
    assert layout.RUN in read[-1]["static"] and f"{layout.BUS}/frames" in read[-1]["static"]
    assert all(layout.RUN not in r["static"] for r in read[:-1])


def test_part_names_and_listing(tmp_path):
    first = tmp_path / "recording.rrd"
    assert parts(first) == []
    assert part_path(first, 0) == first and part_path(first, 12).name == "recording.part-0012.rrd"
    for p in (first, part_path(first, 2), part_path(first, 1), tmp_path / "recording.part-x.rrd", tmp_path / "other.rrd"):
        p.write_bytes(b"")
    assert parts(first) == [first, part_path(first, 1), part_path(first, 2)]


def test_the_parts_of_one_recording_must_load_as_one():
    assert one_recording(Path("r.rrd"), [Path("a"), Path("b")], ["s1", "s1"]) == "s1"
    with pytest.raises(BenchError, match=r"expected its 2 parts to load as one recording, got 2"):
        one_recording(Path("r.rrd"), [Path("a"), Path("b")], ["s1", "s2"])


def test_hil_bench_view_opens_every_part(recording, monkeypatch):
    from bench.cli import view

    calls = []
    monkeypatch.setattr(view.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    args = argparse.Namespace(run=str(recording.parent), run2=None, runs_dir=recording.parent.parent, check=False)
    assert view.run(args) == 0
    assert calls[0][-len(parts(recording)):] == [str(p) for p in parts(recording)]


@needs_viewer
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_viewer_loads_the_parts_as_one_recording_with_every_sample(recording):
    (check_rrd, check), = check_runs([recording], log=recording.parent / "viewer.log", per_view=0)
    assert check_rrd == recording and check.parts == parts(recording)
    assert check.timelines["sample"] == (0, ROWS), check.timelines  # 0..19,999 and the verdict at 20,000
    assert check.ok, check.summary() + "\n" + "\n".join(map(str, check.views))


def test_a_file_only_recording_starts_its_process_at_its_first_call_and_is_a_file_either_way(tmp_path):
    """Built after the run, the writer's process (rerun-sdk's import and start) costs nothing while
    the run goes; a recording never written to still closes into a file Rerun reads."""
    from rerun.chunk import RrdReader

    w = RerunWriter(tmp_path / "late.rrd", "late", 1e-3)
    assert w.rss_kib() == 0 and not (tmp_path / "late.rrd").exists()
    w.event(0, "first call")
    assert w.rss_kib() > 0
    w.close()
    empty = RerunWriter(tmp_path / "empty.rrd", "empty", 1e-3)
    empty.close()
    empty.close()  # twice, as a session's cleanup may
    for name in ("late.rrd", "empty.rrd"):
        list(RrdReader(str(tmp_path / name)).stream())  # a valid file (raises on a bad one)
