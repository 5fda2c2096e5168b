"""Which signals go to which entity, and the blueprint a controls engineer opens.

Three entities carry every sample (the plant's row, the controller's row, the joined tracking
error), each a vector of series: Rerun spends a row id and one index per timeline on every entity
row, so one entity per signal would triple the file (measured: 18 entities on two timelines
30 MB/min, three 12 MB/min). Each view shows its own series of those vectors (visible_series
overrides), so series of different units never share an axis. Legends are off (each would list the
entity's hidden series too); the view's title names its series, hovering shows each value.
"""

from __future__ import annotations

from dataclasses import dataclass

import rerun as rr
import rerun.blueprint as rrb

from protocols.telemetry import CONTROLLER_COLUMNS as CTRL_COLUMNS
from protocols.telemetry import PLANT_COLUMNS

PLANT, CTRL, ERROR = "plant", "controller", "error"
EVENTS, RUN, BUS = "events", "run", "bus"
BENCH_FAULTS = "bench_faults"  # 1 inside a bench-fault window (bench/judging/stalls.py), else 0
TIMELINES = ("sample", "t")  # the sample index and seconds since the start, on every row

# column -> legend name (with units); the order is the entity's series order
SERIES: dict[str, dict[str, str]] = {
    PLANT: {"x": "x true [m]", "v": "v true [m/s]", "p_a": "P_A [Pa]", "p_b": "P_B [Pa]", "friction": "friction [N]",
            "z": "LuGre bristle z [m]", "motor_speed": "motor speed [rad/s]", "motor_cmd": "applied command [rad/s]",
            "lateness_us": "plant lateness [us]", "compute_us": "plant compute [us]",
            "latency_us": "sensor-to-command [us]"},
    CTRL: {"x_ref": "x_ref [m]", "y_lvdt": "LVDT [m]", "x_hat": "x_hat [m]", "v_hat": "v_hat [m/s]",
           "a_hat": "a_hat [m/s²]", "d_hat": "d_hat [m/s³]", "z1": "z1 [m]", "z2": "z2 [m/s]", "z3": "z3 [m/s²]",
           "f_hat": "f_hat [m/s³]", "motor_cmd": "command [rad/s]", "lateness_us": "controller lateness [us]",
           "compute_us": "controller compute [us]"},
    ERROR: {"true_minus_ref": "x true - x_ref [m]", "lvdt_minus_ref": "LVDT - x_ref [m]"},
}  # fmt: skip
COLUMNS = {PLANT: PLANT_COLUMNS, CTRL: CTRL_COLUMNS}

PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207), (255, 187, 120), (152, 223, 138),
           (197, 176, 213))  # fmt: skip


@dataclass(frozen=True)
class SeriesView:
    """A time-series view: a name and, per entity, the series it shows."""

    name: str
    shows: tuple[tuple[str, tuple[str, ...]], ...]

    def entities(self) -> tuple[str, ...]:
        return tuple(e for e, _ in self.shows)


def _v(name: str, **shows: tuple[str, ...]) -> SeriesView:
    return SeriesView(name, tuple((CTRL if e == "ctrl" else e, cols) for e, cols in shows.items()))


VIEWS: tuple[tuple[str, tuple[SeriesView, ...]], ...] = (
    ("Tracking", (
        _v("Position: true, reference, LVDT, estimate [m]", plant=("x",), ctrl=("x_ref", "y_lvdt", "x_hat")),
        _v("Tracking error [m]", error=("true_minus_ref", "lvdt_minus_ref")),
        _v("Motor: controller command, applied command, plant motor speed [rad/s]",
           ctrl=("motor_cmd",), plant=("motor_speed", "motor_cmd")),
        _v("Chamber pressures [Pa]", plant=("p_a", "p_b")),
    )),
    ("Estimator and plant state", (
        _v("Velocity: true and estimate [m/s]", plant=("v",), ctrl=("v_hat",)),
        _v("Acceleration estimate [m/s²]", ctrl=("a_hat",)),
        _v("Disturbance estimate d_hat and total f_hat [m/s³]", ctrl=("d_hat", "f_hat")),
        _v("Back-stepping error z1 [m]", ctrl=("z1",)),
        _v("Back-stepping error z2 [m/s]", ctrl=("z2",)),
        _v("Back-stepping error z3 [m/s²]", ctrl=("z3",)),
        _v("Plant friction [N]", plant=("friction",)),
        _v("LuGre bristle deflection z [m]", plant=("z",)),
    )),
    ("Timing", (
        _v("Loop compute time: plant, controller [us]", plant=("compute_us",), ctrl=("compute_us",)),
        _v("Loop lateness: plant, controller [us] (real time; lockstep waits by design)",
           plant=("lateness_us",), ctrl=("lateness_us",)),
        _v("Sensor-to-command latency [us]", plant=("latency_us",)),
    )),
)  # fmt: skip


def series_colours(entity: str) -> dict[str, tuple[int, int, int]]:
    """One colour per series; the series a view shows together differ (plant from 0, controller from 3)."""
    offset = {PLANT: 0, CTRL: 3, ERROR: 6}[entity]
    return {c: PALETTE[(offset + i) % len(PALETTE)] for i, c in enumerate(SERIES[entity])}


def series_style(entity: str) -> rr.SeriesLines:
    """Names and colours, logged once (static) on the entity."""
    names = list(SERIES[entity].values())
    return rr.SeriesLines(names=names, colors=list(series_colours(entity).values()), widths=[2.0] * len(names))


def _time_series_view(view: SeriesView) -> rrb.TimeSeriesView:
    overrides = {}
    for entity, cols in view.shows:
        keys = list(SERIES[entity])
        overrides[entity] = rr.SeriesLines.from_fields(visible_series=[k in cols for k in keys])
    return rrb.TimeSeriesView(origin="/", contents=[f"/{e}" for e in view.entities()], name=view.name,
                              overrides=overrides, plot_legend=rrb.PlotLegend(visible=False))


def all_view_names() -> list[str]:
    """Every view's name, as the viewer reports it back (tests check each has data)."""
    return [v.name for _, group in VIEWS for v in group] + [
        "Events, faults and verdict", "Bus: frames recorded per frame type", "Bus and run statistics", "Run"]


def blueprint() -> rrb.Blueprint:
    tracking, estimator, timing = ([_time_series_view(v) for v in group] for _, group in VIEWS)
    columns = [
        rrb.Vertical(*tracking, rrb.TextLogView(origin=f"/{EVENTS}", name="Events, faults and verdict"), name="Tracking"),
        rrb.Vertical(*estimator, name="Estimator and plant state"),
        rrb.Vertical(*timing,
        rrb.BarChartView(origin=f"/{BUS}/frames", name="Bus: frames recorded per frame type"),
        rrb.TextDocumentView(origin=f"/{BUS}/statistics", name="Bus and run statistics"),
        rrb.TextDocumentView(origin=f"/{RUN}", name="Run"),
        name="Timing, bus, run"),
    ]
    # paused on the seconds timeline: a recording opens showing the whole run, not playing it from 0
    return rrb.Blueprint(rrb.Horizontal(*columns), rrb.TimePanel(timeline="t", play_state="paused"),
                         collapse_panels=True)
