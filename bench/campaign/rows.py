"""runs.csv: one row per run, appended as runs finish (so an interrupt keeps them), read back to resume.

Floats are written with repr, which reads back bit for bit: rows from two engines compare equal
as text. The finished file is rewritten in run order.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

from bench.campaign.sampling import columns
from bench.campaign.spec import Campaign

KEYS = ("run", "case", "point", "draw", "seed")
INT_KEYS = ("run", "point", "draw", "seed")
TEXT = {"case", "verdict", "error", "reference.kind"}


def header(c: Campaign) -> list[str]:
    return [*KEYS, *columns(c), *c.metrics, "verdict", "error"]


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    return str(v)


def _parse(name: str, text: str) -> Any:
    if text == "" and name not in ("error",):
        return None
    if name in TEXT:
        return text
    if name in INT_KEYS:
        return int(text)
    return float(text)


def format_rows(c: Campaign, rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = header(c)
    for r in rows:
        w.writerow([_cell(r.get(k)) for k in cols])
    return buf.getvalue()


class RowWriter:
    """Appends finished rows to runs.csv and flushes them at once."""

    def __init__(self, c: Campaign, path: Path) -> None:
        self.c = c
        self.path = path
        new = not path.exists() or path.stat().st_size == 0
        self._fh = path.open("a", newline="")
        if new:
            self._fh.write(",".join(header(c)) + "\n")
        self._fh.flush()

    def append(self, rows: list[dict[str, Any]]) -> None:
        self._fh.write(format_rows(self.c, rows))
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def read(c: Campaign, path: Path) -> list[dict[str, Any]]:
    """The complete rows of runs.csv (a line cut short by a hard kill is dropped), one per run, in run order."""
    if not path.is_file():
        return []
    cols = header(c)
    out: dict[tuple[str, int, int], dict[str, Any]] = {}
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        first = next(reader, None)
        if first is None:
            return []
        if first != cols:
            from bench.campaign.errors import CampaignError

            raise CampaignError(f"{path}: expected the columns {cols}, got {first}")
        for line in reader:
            if len(line) != len(cols):
                continue
            try:
                row = {k: _parse(k, v) for k, v in zip(cols, line)}
            except ValueError:
                continue
            out[(row["case"], row["point"], row["draw"])] = row
    return sorted(out.values(), key=lambda r: r["run"])


def rewrite_sorted(c: Campaign, path: Path, rows: list[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    tmp.write_text(",".join(header(c)) + "\n" + format_rows(c, rows))
    os.replace(tmp, path)
