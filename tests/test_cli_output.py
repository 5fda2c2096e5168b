"""What the commands print tells the truth: a session names one port (its own, as bus.json has it)."""

from __future__ import annotations

from bench.cli.run import shown
from protocols.runtime import transport
from protocols.runtime.transport import DEFAULT_PORT


def test_a_bus_the_session_makes_private_is_not_named_with_a_port_it_will_not_use():
    for text, own in (("isolated", "a port"), ("virtual", "a channel")):
        said = shown(transport.parse(text))
        assert said == f"{text} ({own} of its own for this run)" and str(DEFAULT_PORT) not in said
    assert shown(transport.parse("isolated:239.74.163.2:40000")) == "isolated:239.74.163.2:40000"  # given: used
    assert shown(transport.parse("socketcan:vcan0")) == "socketcan:vcan0"


def test_a_report_says_what_its_margins_and_lockstep_timing_plots_mean():
    from bench.report import plots
    from bench.report.html import figure_img, table
    from bench.report.run import criteria_table

    html = criteria_table([{"metric": "tracking_rms_m", "value": 4.668e-3, "max": 1e-3, "units": "m", "outcome": "FAIL"}])
    assert "-366.8%" in html  # 1 - value / max
    assert "<b>margin / limit</b>: the margin as a share of that limit: for a max, 1 - value / max." in html
    assert "<b>margin</b>: how far the value is from the nearest limit" in html
    assert 'title="the margin as a share' in table(["margin / limit"], [["+4%"]])
    fig = plots._plt().figure()
    timing = figure_img(fig, "Timing")
    assert "<figcaption>" in timing and "In lockstep there is no clock to be late against" in timing
    assert "<figcaption>" not in figure_img(plots._plt().figure(), "Tracking")


def test_the_progress_bar_shows_the_runs_own_time_beside_the_wall_time(capsys):
    from bench.session.monitor import _progress

    _progress(6300, 6300, 1.6, 1e-3, end=True)  # a 6.3 s lockstep run that took 1.6 s of wall time
    err = capsys.readouterr().err
    assert "t =    6.3 of 6.3 s" in err and "(1.6 s wall)" in err


def test_the_real_time_line_names_only_the_nodes_the_bench_runs(monkeypatch):
    from bench.cli import _realtime

    monkeypatch.setattr(_realtime, "realtime_permitted", lambda priority: (True, "root"))
    _, ours = _realtime.choose("auto", {}, spin_us=0)
    _, rig = _realtime.choose("auto", {}, spin_us=0, external="plant")
    assert ours.startswith("real time: plant, controller and gateway under SCHED_FIFO")
    assert rig.startswith("real time: controller and gateway under SCHED_FIFO") and "external plant" in rig
