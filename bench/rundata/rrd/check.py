"""A recording checked from the viewer's side: it loaded, its timelines span the run, every view
of the blueprint is there without an error report, and every view shows data.

"Shows data" is read from the viewer's own rendering: a time-series view's screenshot must hold a
line in the colour of one of the series it is meant to show (a legend dot alone is far below the
pixel count a drawn line makes); a text or bar-chart view's entity must be in the viewer's schema
of the recording with its component."""

from __future__ import annotations

import io
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.errors import BenchError
from bench.rundata.rrd import layout
from bench.rundata.rrd.parts import parts
from bench.rundata.rrd.viewer import Viewer

MIN_LINE_PIXELS = 150  # a legend dot is ~60 pixels; a line across a view is thousands
COLOUR_TOLERANCE = 30
NON_SERIES = {  # view name -> (entity, component the viewer must hold)
    "Events, faults and verdict": (f"/{layout.EVENTS}", "TextLog:text"),
    "Bus: frames recorded per frame type": (f"/{layout.BUS}/frames", "BarChart:values"),
    "Bus and run statistics": (f"/{layout.BUS}/statistics", "TextDocument:text"),
    "Run": (f"/{layout.RUN}", "TextDocument:text"),
}


@dataclass
class ViewCheck:
    name: str
    found: bool = False
    reports: list[str] = field(default_factory=list)
    line_pixels: int = 0  # time series: pixels in the colours of the view's series
    has_component: bool = False  # text and bar charts

    @property
    def ok(self) -> bool:
        data = self.line_pixels >= MIN_LINE_PIXELS if self.name not in NON_SERIES else self.has_component
        return self.found and not self.reports and data


@dataclass
class RecordingCheck:
    rrd: Path  # the first part; `parts` all of them, loaded as this one recording
    store_id: str = ""
    timelines: dict[str, tuple[int | None, int | None]] = field(default_factory=dict)
    views: list[ViewCheck] = field(default_factory=list)
    screenshot: Path | None = None
    viewer_version: str = ""
    parts: list[Path] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.store_id) and {"sample", "t"} <= set(self.timelines) and all(v.ok for v in self.views)

    def summary(self) -> str:
        bad = [v.name for v in self.views if not v.ok]
        span = self.timelines.get("sample", (None, None))
        head = f"viewer {self.viewer_version}: {len(self.views)} views, samples {span[0]}..{span[1]}"
        head += f" ({len(self.parts)} parts, one recording)" if len(self.parts) > 1 else ""
        return head + (f"; EMPTY or failing: {bad}" if bad else "; every view shows data") + (
            f"; screenshot {self.screenshot}" if self.screenshot else "")


def _series_views() -> dict[str, layout.SeriesView]:
    return {v.name: v for _, group in layout.VIEWS for v in group}


def _colours(view: layout.SeriesView) -> list[tuple[int, int, int]]:
    return [layout.series_colours(entity)[c] for entity, shown in view.shows for c in shown]


def line_pixels(png: bytes, colours: list[tuple[int, int, int]]) -> int:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)
    best = 0
    for c in colours:
        near = np.abs(img - np.array(c, dtype=np.int16)).max(axis=2) <= COLOUR_TOLERANCE
        best = max(best, int(near.sum()))
    return best


def screenshot(viewer: Viewer, view_id: str | None = None, tries: int = 4) -> bytes:
    """A PNG from the viewer; a software renderer on a busy machine may miss the 15 s deadline of one try."""
    assert viewer.client is not None
    for i in range(tries):
        try:
            return viewer.client.take_screenshot(view_id)
        except TimeoutError:
            if i == tries - 1:
                raise
    raise AssertionError("unreachable")


def check_loaded(viewer: Viewer, rrd: Path, store_id: str, shot: Path | None, per_view: bool = True) -> RecordingCheck:
    """per_view=False: the views and their reports only, no screenshot of each (a software renderer
    paints one in 1-10 s); the recording's timelines and its whole-viewer screenshot are still checked."""
    client = viewer.client
    assert client is not None
    state = client.get_state()
    rec = next(r for r in state.recordings if r.store_id == store_id)
    if state.active_recording != store_id:
        client.set_location(rec.location)
        state = client.get_state()
    end = {t.name: t.end for t in rec.timelines}.get("t")
    if end is not None:
        client.set_time("t", duration=end / 1e9, play_state="paused")  # the cursor at the end: the whole run
    out = RecordingCheck(rrd, store_id, {t.name: (t.start, t.end) for t in rec.timelines},
                         viewer_version=state.viewer_version or "")
    schema = client.get_recording_schema(store_id)
    components = {e.entity_path: {c.component for c in e.components} for e in schema.entities}
    series_views = _series_views()
    by_name = {v.name: v for v in state.views}
    for name in layout.all_view_names():
        check = ViewCheck(name)
        view = by_name.get(name)
        if view is not None:
            check.found = True
            check.reports = [f"{r.severity}: {r.summary}" for r in view.reports]
            if name in NON_SERIES:
                entity, comp = NON_SERIES[name]
                check.has_component = comp in components.get(entity, set())
            elif not per_view:
                entities = series_views[name].entities()
                has = all("Scalars:scalars" in components.get(f"/{e}", set()) for e in entities)
                check.line_pixels = MIN_LINE_PIXELS if has else 0
            else:
                check.line_pixels = line_pixels(screenshot(viewer, view.view_id), _colours(series_views[name]))
        out.views.append(check)
    if shot is not None:
        shot.write_bytes(screenshot(viewer))
        out.screenshot = shot
    return out


def one_recording(rrd: Path, part_files: list[Path], store_ids: list[str]) -> str:
    """The store id the parts of one recording loaded as: the viewer must have merged them into one."""
    found = sorted(set(store_ids))
    if len(found) != 1:
        raise BenchError(f"{rrd}: expected its {len(part_files)} parts to load as one recording, got {len(found)}: {found}")
    return found[0]


def check_runs(rrds: list[Path], log: Path | None = None, per_view: int | None = None) -> Iterator[tuple[Path, RecordingCheck]]:
    """Open every recording (each with all its parts) in one headless viewer; check each (the first
    `per_view` ones view by view on screenshots, the others from the viewer's schema); save
    viewer.png beside each .rrd."""
    with Viewer(headless=True, log=log) as viewer:
        groups = [parts(rrd) or [rrd] for rrd in rrds]
        ids = viewer.open(*(p for g in groups for p in g))
        at = 0
        for i, (rrd, group) in enumerate(zip(rrds, groups)):
            store_id = one_recording(rrd, group, ids[at:at + len(group)])
            at += len(group)
            check = check_loaded(viewer, rrd, store_id, rrd.parent / "viewer.png", per_view is None or i < per_view)
            check.parts = group
            yield rrd, check
