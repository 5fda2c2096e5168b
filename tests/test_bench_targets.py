"""Issue 31's targets table over canned `hil-bench bench` results: each row met, missed or not
measured (with why), as printed and as written to the JSON. No timing: the figures are made up."""

from __future__ import annotations

import json

from bench.cli import bench as bench_cli
from bench.tools.measure import targets
from bench.tools.measure.suite import bench_faults_in


def canned() -> dict:
    """A run's results: some figures under their targets, some over, some parts skipped."""
    out = {
        "transport": "isolated", "loadavg_start": [0, 0, 0], "skipped": ["throughput"],
        "critical_path": {"step_us": 46.6, "plant_us": 28.6, "controller_us": 18.0},
        "baseline": {"pingpong": {"rtt": {"p50_us": 120.0, "p99_us": 300.0}},
                     "pingpong_polled": {"rtt": {"p50_us": 70.0, "p99_us": 200.0}},
                     "periodic_1khz": {"lateness": {"p99_us": 100.0}, "echo": {"cpu_share": 0.2},
                                       "bench_faults": {"samples": 10_000, "fraction": 0.004}}},
        "realtime": {"supervisor_cpu_share": 0.08, "duration_s": 10.0, "bench_fault_fraction": 0.008,
                     "supervisor_cpu": {"before_cpu_s": 0.5, "run_cpu_s": 0.8, "after_cpu_s": 1.2, "outputs_cpu_s": 0.3},
                     "plant_lateness": {"p99_us": 150.0}, "latency": {"p50_us": 150.0, "p99_us": 400.0},
                     "cpu_share": {"plant": 0.25}},
        "lockstep": {"step_us": 92.0, "supervisor_cpu_share": 0.3},
        "recorder": {"receive_vs_bare": 0.8, "receive_us_per_frame": 4.0, "bare_python_can_us_per_frame": 5.0,
                     "writers_us_per_frame": 6.5, "writers": ["blf"]},
        "lockstep_sessions": {"sessions": 3, "duration_s": 10.0, "rows_lost": 321, "sessions_losing_rows": 1},
        "overrun_pairs": {"pairs": 3, "seconds": 5.0, "median_ratio": 1.5},
        "disk": {"not_measured": "bench/tools/measure/disk.py (disk_per_hour) is not there yet"},
    }
    out.update(bench_cli._derived(out))
    return out


def by_figure(rows: list[dict]) -> dict[str, dict]:
    return {r["figure"].split(",")[0].split(" (")[0]: r for r in rows}


def test_each_row_is_met_missed_or_not_measured_with_why():
    rows = by_figure(targets.judge(canned()))
    assert len(rows) == len(targets.TARGETS)
    met = {"supervisor CPU", "recorder receive loop vs a bare python-can loop", "overruns vs the sleep loop",
           "soak proxy: bench-fault share", "plant CPU vs the bare echo", "sensor-to-command latency p50 vs the round trip"}
    missed = {"recorder writers per frame", "nodes' code per lockstep step", "rows lost over consecutive default "
              "lockstep sessions", "plant lateness p99 vs the bare periodic exchange",
              "lockstep step vs the round trip", "soak proxy: bench faults vs a bare periodic exchange"}
    assert {f for f, r in rows.items() if r["status"] == targets.MET} == met
    assert {f for f, r in rows.items() if r["status"] == targets.MISSED} == missed
    # the skipped, the absent and the never-run say why
    assert rows["supervisor telemetry throughput"]["why"] == "not run (--skip throughput)"
    assert rows["disk per hour at 1 kHz"]["why"].startswith("bench/tools/measure/disk.py")
    assert "hil-bench soak" in rows["60-minute soak"]["why"]
    for r in rows.values():
        assert (r["status"] == targets.NOT) == (r["value"] is None) and bool(r["why"]) == (r["value"] is None)


def test_the_lockstep_step_is_judged_against_the_round_trip_measured_the_same_way():
    out = canned()
    row = by_figure(targets.judge(out))["lockstep step vs the round trip"]
    # the nodes poll (the polled baseline is measured only then): against the polled round trip
    assert row["value"] == 92.0 / 70.0 and row["status"] == targets.MISSED and "polled vs polled" in row["shown"]
    del out["baseline"]["pingpong_polled"]
    row = by_figure(targets.judge(out))["lockstep step vs the round trip"]
    assert row["value"] == 92.0 / 120.0 and row["status"] == targets.MET and "unpolled vs unpolled" in row["shown"]


def test_the_supervisor_row_shows_its_post_run_seconds_apart_and_the_soak_proxy_floors_a_clean_bare_loop():
    out = canned()
    row = by_figure(targets.judge(out))["supervisor CPU"]
    assert row["value"] == 0.08 and "post-run 1.20 CPU s" in row["shown"] and "lockstep 30.0%" in row["shown"]
    out["baseline"]["periodic_1khz"]["bench_faults"]["fraction"] = 0.0  # none on the bare loop: one sample's worth
    row = by_figure(targets.judge(out))["soak proxy: bench faults vs a bare periodic exchange"]
    assert row["value"] == 0.008 / (1 / 10_000) and row["status"] == targets.MISSED


def test_the_block_prints_every_row_and_the_targets_survive_json():
    rows = targets.judge(canned())
    text = targets.format_block(rows)
    for r in rows:
        assert r["figure"] in text and r["target"] in text
    assert "not measured (not run (--skip throughput))" in text
    assert text.splitlines()[-1] == "targets: 6 met, 6 missed, 4 not measured"
    assert json.loads(json.dumps(rows)) == rows


def test_the_bare_loops_bench_faults_come_from_the_sessions_detector():
    late = [0.0] * 1000
    late[500] = 5_000.0  # one period 5 ms late at 1 kHz: beyond seed-sine's 3 periods
    got = bench_faults_in(late, 1000.0)
    assert got["faults"] == 1 and got["windows"] == 1 and got["samples"] == 1000
    assert 0 < got["fraction"] < 0.02  # one sample and its settling (10 samples for a 1-sample fault)
    assert bench_faults_in([10.0] * 1000, 1000.0)["fraction"] == 0.0


def test_telemetry_throughput_counts_the_rows_kept_and_a_late_sender_its_own_seconds():
    out = canned()
    out["telemetry_throughput"] = {"rows_per_s": 30_000, "seconds": 2.0, "send_s": 2.01, "rows_sent": 60_000,
                                   "rows_kept": 60_000, "rows_lost": 0, "batch_gaps": {}, "kernel_drops": 0}
    rows = by_figure(targets.judge(out))
    assert rows["supervisor telemetry throughput"]["value"] == 30_000 and rows["supervisor telemetry throughput"][
        "status"] == targets.MET and rows["supervisor telemetry rows lost at that rate"]["status"] == targets.MET
    out["telemetry_throughput"].update(send_s=4.0, rows_kept=59_679, rows_lost=321)  # behind, and rows lost
    rows = by_figure(targets.judge(out))
    assert rows["supervisor telemetry throughput"]["value"] == 59_679 / 4.0
    assert "behind its schedule" in rows["supervisor telemetry throughput"]["shown"]
    assert rows["supervisor telemetry rows lost at that rate"]["status"] == targets.MISSED


def test_disk_per_hour_counts_the_rrd_apart_as_made_again_on_demand(tmp_path):
    """What a run keeps is judged against the target; the .rrd (rebuilt by `hil-bench view`) is shown apart."""
    import json

    from bench.tools.measure.disk import disk_per_hour

    (tmp_path / "summary.json").write_text(json.dumps({"metrics": {"duration_recorded_s": 36.0}}))
    (tmp_path / "can.blf").write_bytes(b"x" * 1_000_000)
    (tmp_path / "plant.npy").write_bytes(b"x" * 2_000_000)
    (tmp_path / "recording.rrd").write_bytes(b"x" * 3_000_000)
    d = disk_per_hour(tmp_path)
    summary = len((tmp_path / "summary.json").read_bytes())
    assert d["derived_gb_per_h"] == round(3_000_000 * 100 / 1e9, 3)
    assert d["kept_gb_per_h"] == round((3_000_000 + summary) * 100 / 1e9, 3)
    out = canned()
    out["disk"] = d
    row = by_figure(targets.judge(out))["disk per hour at 1 kHz"]
    assert row["status"] == targets.MET and "made again on demand" in row["shown"]
