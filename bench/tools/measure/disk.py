"""Disk a run folder takes per hour of recording, by kind of file: what a soak at the same rate
would fill, from a short run (the files grow with the samples; the headers and reports do not, so
a short run overstates `other` a little).

`python -m bench.tools.measure.disk runs/<id> [...]` prints each folder's MB/h by kind and its GB/h.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

KINDS = ("blf", "asc", "log", "tlog", "stream", "tables", "rrd", "other")
MB, GB = 1e6, 1e9  # decimal, as the targets count them
# bench/rundata/recording.py: the CAN logs by suffix, rotated parts included (can_*_#NNN.blf)
_BY_SUFFIX = {".blf": "blf", ".asc": "asc", ".tlog": "tlog", ".stream": "stream", ".npy": "tables", ".rrd": "rrd"}
_CAN_STEMS = ("can", "can_controller_side")


def kind_of(path: Path) -> str:
    """The kind a run folder's file counts under; `log` is the candump log only (the nodes' own
    plant.log / controller.log are `other`)."""
    if path.suffix == ".log":
        return "log" if path.stem.split("_#")[0].startswith(_CAN_STEMS) else "other"
    return _BY_SUFFIX.get(path.suffix, "other")


def recorded_seconds(run_dir: Path) -> float:
    """The span of the joined samples (summary.json's `duration_recorded_s`), else the plan's
    duration (record.json) for a run whose summary is missing."""
    try:
        s = float(json.loads((run_dir / "summary.json").read_text())["metrics"]["duration_recorded_s"])
        if s > 0:
            return s
    except (OSError, KeyError, TypeError, ValueError):
        pass
    try:
        return float(json.loads((run_dir / "record.json").read_text())["plan"]["duration_s"])
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{run_dir}: no duration_recorded_s in summary.json nor duration_s in record.json") from exc


# what the run folder holds that is made again from what it keeps: the .rrd (`hil-bench view` builds
# it from the tables when absent; on demand in plans/soak.toml), the ASC and candump logs (`hil-bench export`)
DERIVED = ("rrd", "asc", "log")


def disk_per_hour(run_dir: Path) -> dict[str, Any]:
    """The folder's bytes by kind over the recorded seconds, scaled to an hour: `mb_per_h` by kind,
    `gb_per_h` in all, with the bytes and seconds they come from."""
    run_dir = Path(run_dir)
    seconds = recorded_seconds(run_dir)
    by_kind = dict.fromkeys(KINDS, 0)
    for p in run_dir.rglob("*"):
        if p.is_file():
            by_kind[kind_of(p)] += p.stat().st_size
    total = sum(by_kind.values())
    scale = 3600.0 / seconds
    derived = sum(by_kind[k] for k in DERIVED)
    return {"run_dir": str(run_dir), "recorded_s": seconds, "bytes": by_kind, "total_bytes": total,
            "mb_per_h": {k: round(v * scale / MB, 1) for k, v in by_kind.items()},
            "gb_per_h": round(total * scale / GB, 3),
            "kept_gb_per_h": round((total - derived) * scale / GB, 3),
            "derived_gb_per_h": round(derived * scale / GB, 3)}


def format_line(d: dict[str, Any]) -> str:
    kinds = "  ".join(f"{k} {v:g}" for k, v in d["mb_per_h"].items() if v)
    return f"{d['run_dir']}: {d['gb_per_h']:.3f} GB/h ({d['recorded_s']:g} s recorded; MB/h: {kinds})"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="run folders")
    p.add_argument("--json", action="store_true", help="one JSON object per folder")
    args = p.parse_args(argv)
    for run in args.runs:
        d = disk_per_hour(run)
        print(json.dumps(d) if args.json else format_line(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
