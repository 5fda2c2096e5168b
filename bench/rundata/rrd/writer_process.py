"""One part of a run's recording, written by a process of its own: `python -m bench.rundata.rrd.writer_process PATH
RECORDING_ID PERIOD [URL]`, fed pickled `(method, args)` calls of `Part` on stdin until EOF.

Why a process: rerun-sdk's native memory (its own allocator, mimalloc) grows 10-25 MB per hour of
streaming and does not come back when a RecordingStream is flushed, disconnected and dropped (a new
stream per half hour in the same process still grew 5 MB/h, measured). A process that ends with its
part gives all of it back, and the supervisor holds none of it. The process ignores SIGINT (Ctrl-C
stops the session, which still logs the run's end here) and ends on EOF: also when the supervisor
is killed, so the part on disk stays readable up to the kill.
"""

from __future__ import annotations

import pickle
import signal
import sys
from typing import Any

import numpy as np
import rerun as rr

from bench.rundata.rrd import layout
from bench.rundata.rrd.layout import CTRL, ERROR, EVENTS, PLANT

APPLICATION_ID = "eha-hil-bench"
READY = b"ready\n"


class Part:
    """A RecordingStream for one part file (and a live viewer, if any), with the static data every
    part carries: the blueprint and the series styles."""

    CALLS = frozenset({"columns", "event", "series_names", "properties", "document", "bar_chart"})

    def __init__(self, path: str, recording_id: str, period: float, url: str = "") -> None:
        self.period = period
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        if url:
            self.rec.set_sinks(rr.FileSink(path), rr.GrpcSink(url), default_blueprint=layout.blueprint())
        else:
            self.rec.save(path, default_blueprint=layout.blueprint())
        for entity in (PLANT, CTRL, ERROR):
            self.rec.log(entity, layout.series_style(entity), static=True)

    def columns(self, entity: str, k: np.ndarray, values: np.ndarray) -> None:
        k = np.asarray(k, dtype=np.int64)
        self.rec.send_columns(entity, indexes=[rr.TimeColumn("sample", sequence=k), rr.TimeColumn("t", duration=k * self.period)],
                              columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values, dtype=np.float64)))

    def event(self, sample: int, text: str, level: str) -> None:
        self.rec.set_time("sample", sequence=int(sample))
        self.rec.set_time("t", duration=int(sample) * self.period)
        self.rec.log(EVENTS, rr.TextLog(text, level=level))

    def series_names(self, entity: str, names: list[str]) -> None:
        self.rec.log(entity, rr.SeriesLines(names=names), static=True)

    def properties(self, props: dict[str, str], name: str) -> None:
        self.rec.send_property("run", rr.AnyValues(**props))
        self.rec.send_recording_name(name)

    def document(self, entity: str, markdown: str) -> None:
        self.rec.log(entity, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)

    def bar_chart(self, entity: str, values: list[float]) -> None:
        self.rec.log(entity, rr.BarChart(values), static=True)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def serve(part: Part, stream: Any) -> None:
    """Run the calls read from `stream` until EOF."""
    while True:
        try:
            method, args = pickle.load(stream)  # noqa: S301 - our own pipe, from the supervisor that started us
        except EOFError:
            return
        if method not in Part.CALLS:
            raise ValueError(f"expected one of {sorted(Part.CALLS)}, got {method!r}")
        getattr(part, method)(*args)


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    path, recording_id, period = argv[0], argv[1], float(argv[2])
    part = Part(path, recording_id, period, argv[3] if len(argv) > 3 else "")
    sys.stdout.buffer.write(READY)
    sys.stdout.buffer.flush()
    try:
        serve(part, sys.stdin.buffer)
    finally:
        part.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
