"""hil-bench export RUN --format csv|asc|log|tlog: a run's decoded signals (CSV), its CAN log as Vector
ASC or candump -L, made from the BLF the session keeps (the one capture written while it runs), or
its full .tlog: the control plane the run kept with the telemetry packed back in as EHA_TELEMETRY."""

from __future__ import annotations

import argparse
import heapq
import json
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from bench.cli.show import resolve_run
from bench.errors import BenchError
from bench.rundata import stream as ts
from bench.rundata.recording import CAN_STEMS, DERIVED_FORMATS, log_parts, write_can_log
from bench.rundata.tables import FILES, Tables, resolver
from protocols.runtime.mavlink import COMPID, CONTROLLER_SYSID, PLANT_SYSID
from protocols.runtime.mavlink import tlog as tlogs
from protocols.runtime.mavlink.fastpack import TelemetryPacker
from protocols.runtime.mavlink.stream import STREAM_IDS
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL
from protocols.telemetry import PLANT_COLUMNS as PLANT

READ_ROWS = 1 << 16  # joined rows written at a time: the export holds one chunk, whatever the run's length


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a run's decoded signals as CSV, or its CAN log as ASC or candump .log")
    p.add_argument("run", help="a run folder (runs/<id>) or its id")
    p.add_argument("--format", choices=["csv", *DERIVED_FORMATS, "tlog"], default="csv",
                   help="csv: one row per sample (RUN/signals.csv); asc: Vector ASC, log: candump -L (what "
                        "`cantools decode` and can-utils read), each CAN log of the run (can, and "
                        "can_controller_side behind a gateway) from its BLF, as RUN/<log>.asc or .log; "
                        "tlog: mavlink.tlog with the telemetry as EHA_TELEMETRY at its arrival times "
                        "(RUN/mavlink_full.tlog)")
    p.add_argument("--output", type=Path, help="csv, tlog: the file (default RUN/signals.csv, RUN/mavlink_full.tlog); "
                                               "asc, log: the folder (default RUN)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")


def run(args: argparse.Namespace) -> int:
    d = resolve_run(args.run, args.runs_dir)
    if args.format in DERIVED_FORMATS:
        return _can_logs(d, args.format, args.output)
    if args.format == "tlog":
        return _tlog(d, args.output)
    return _csv(d, args.output)


def _can_logs(d: Path, suffix: str, folder: Path | None) -> int:
    """One file per CAN log the run has, every rotated part of it in order; an unclosed BLF (a killed
    supervisor) up to its last whole container."""
    stems = [s for s in CAN_STEMS if any(log_parts(d, s, x) for x in ("blf", *DERIVED_FORMATS) if x != suffix)]
    if not stems:
        raise BenchError(f"{d}: expected can.blf in the run folder, found no CAN log")
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    for stem in stems:
        out, frames = write_can_log(d, suffix, stem, (folder / f"{stem}.{suffix}") if folder else None)
        print(f"{frames} frames -> {out}")
    return 0


def _csv(d: Path, output: Path | None) -> int:
    """One CSV row per sample both sides recorded, written a chunk at a time. A run whose supervisor
    was killed has only its telemetry stream: its tables are sorted from it first (into the run folder)."""
    tables = Tables.of_run(d)
    header = ["sample"] + [f"plant_{n}" for n in PLANT[1:]] + [f"ctrl_{n}" for n in CTRL[1:]]
    out = output or d / "signals.csv"
    rows = 0
    with out.open("w") as fh:
        fh.write(",".join(header) + "\n")
        for k, p, c in tables.joined(READ_ROWS):
            np.savetxt(fh, np.column_stack([k, p[:, 1:], c[:, 1:]]), delimiter=",", fmt="%.9g")
            rows += k.size
    print(f"{rows} rows -> {out}")
    return 0


FULL_TLOG = "mavlink_full.tlog"
SYSIDS = {"plant": PLANT_SYSID, "controller": CONTROLLER_SYSID}


def _tlog(d: Path, output: Path | None) -> int:
    """The control plane's records and the stream's blocks, each block packed into EHA_TELEMETRY
    messages (TelemetryPacker, 4 rows a message, as the nodes send them) stamped with its arrival
    time, merged in time order (a control record first at equal stamps). A tlog that already holds
    the telemetry (a run made with it in) is copied as it is."""
    src, stream = d / "mavlink.tlog", d / ts.FILE_NAME
    if not src.is_file():
        raise BenchError(f"{src}: expected the run's control-plane tlog, found none")
    out = output or d / FULL_TLOG
    control = list(tlogs.records(src))
    msgid = TelemetryPacker().msgid
    has_telemetry = any(f[0] == 253 and int.from_bytes(f[7:10], "little") == msgid for _, f in control)
    if has_telemetry or not stream.is_file():
        n = tlogs.write_records(out, control)
        why = "it holds the telemetry already" if has_telemetry else f"no {ts.FILE_NAME} in the run"
        print(f"{n} records -> {out} (the run's tlog as it is: {why})")
        return 0
    merged = heapq.merge(((t, 0, f) for t, f in control), _telemetry(d, stream))
    n = tlogs.write_records(out, ((t, f) for t, _, f in merged))
    print(f"{n} records ({n - len(control)} EHA_TELEMETRY) -> {out}")
    return 0


def _telemetry(d: Path, stream: Path) -> Iterator[tuple[int, int, bytes]]:
    """(arrival in us, 1, frame) of every telemetry message the stream's blocks make, in the file's order."""
    record = json.loads((d / "record.json").read_text()) if (d / "record.json").is_file() else {}
    first_sample = int(record.get("plan", {}).get("first_sample", 0))  # the rows are kept run-relative
    rows_of = resolver(d) if all((d / f).is_file() for f in FILES.values()) else None
    packer = TelemetryPacker()
    mavs = {name: SimpleNamespace(seq=0, srcSystem=sysid, srcComponent=COMPID, total_packets_sent=0,
                                  total_bytes_sent=0) for name, sysid in SYSIDS.items()}
    for b in ts.records(stream):
        if b.arrival_us == ts.NO_ARRIVAL:
            raise BenchError(f"{stream}: an EHT1 stream has no arrival times; that run's mavlink.tlog holds its telemetry")
        if b.rows is None and rows_of is None:
            raise BenchError(f"{stream}: a compact stream needs the run's tables ({', '.join(FILES.values())})")
        rows = np.array(b.rows if b.rows is not None else rows_of(b.name, b.first, b.n))  # type: ignore[misc]
        if not rows.size:
            continue
        rows[:, 0] += first_sample
        frames, _ = packer.pack(mavs[b.name], STREAM_IDS[b.name], b.seq, rows)
        for f in frames:
            yield b.arrival_us, 1, f
