"""`python -m bench.tools.measure.supervisor`: the supervisor's CPU per frame and per row, split by
part, each measured on the real recorder and writer (figures are CPU time, never asserted)."""

from __future__ import annotations

import json
import math

from bench.tools.measure import supervisor


def test_the_split_names_every_part_with_a_cpu_figure(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert supervisor.main(["--frames", "300", "--rows", "300", "--rounds", "1", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert set(figures["recorder_writers_us_per_frame"]) == {"asc", "blf", "log", "all"}
    values = [figures["recorder_receive_us_per_frame"], *figures["recorder_writers_us_per_frame"].values(),
              *figures["rerun_push"].values()]
    assert all(math.isfinite(v) and v > 0 for v in values), figures
    assert "CAN recorder, CPU per frame: receive loop" in capsys.readouterr().out


def test_the_receive_loop_reads_back_every_frame_it_was_given():
    assert supervisor.receive_us(50) > 0  # raises unless all 50 frames came back
