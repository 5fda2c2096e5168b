"""A campaign folder: `<runs-dir>/<UTC>-campaign-<name>/` with runs.csv, campaign.json, plots, worst-N.toml.

campaign.json is written before the first run (with the frozen campaign, so `--resume DIR`
needs nothing else) and again at the end or on an interrupt; runs.csv grows as runs finish.
"""

from __future__ import annotations

import csv
import json
import os
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.campaign import plots, rows, summary, worstplans
from bench.campaign.engines import Engine
from bench.campaign.errors import CampaignError
from bench.campaign.progress import Progress
from bench.campaign.sampling import expand
from bench.campaign.spec import Campaign, from_record, parsed
from bench.core import names

RUNS_CSV = "runs.csv"
CAMPAIGN_JSON = "campaign.json"
PAIRED_CSV = "paired.csv"


def new_folder(runs_dir: Path, c: Campaign) -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return names.child(runs_dir, f"{stamp}-campaign-{c.name}", "campaign name")


def load_folder(folder: Path) -> Campaign:
    path = folder / CAMPAIGN_JSON
    if not path.is_file():
        raise CampaignError(f"--resume: expected a campaign folder holding {CAMPAIGN_JSON}, got {str(folder)!r}")
    return from_record(parsed(path, json.loads, json.JSONDecodeError, "JSON").get("campaign", {}))


def _write_json(folder: Path, doc: dict[str, Any]) -> None:
    tmp = folder / (CAMPAIGN_JSON + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=str, allow_nan=True))
    os.replace(tmp, folder / CAMPAIGN_JSON)


def _write_paired(c: Campaign, all_rows: list[dict[str, Any]], folder: Path) -> None:
    pr = summary.paired_rows(c, all_rows)
    if not pr:
        return
    with (folder / PAIRED_CSV).open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(pr[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(pr)


def execute(c: Campaign, folder: Path, engine: Engine, progress: bool = True) -> dict[str, Any]:
    """Run what runs.csv does not hold yet; write every output; return campaign.json's content."""
    folder.mkdir(parents=True, exist_ok=True)
    csv_path = folder / RUNS_CSV
    specs = expand(c)
    done = {(r["case"], r["point"], r["draw"]) for r in rows.read(c, csv_path)}
    todo = [s for s in specs if (c.cases[s.case].name, s.point, s.draw) not in done]
    started = datetime.now(UTC).isoformat()
    head = {"name": c.name, "state": "running", "started_utc": started, "campaign": c.to_dict()}
    _write_json(folder, head)
    writer = rows.RowWriter(c, csv_path)
    bar = Progress(len(specs), len(specs) - len(todo)) if progress else None
    load0 = os.getloadavg()
    t0 = time.monotonic()
    state = "interrupted"

    def on_rows(batch: list[dict[str, Any]]) -> None:
        writer.append(batch)
        if bar:
            bar.update(len(batch))

    try:
        engine.run(c, todo, on_rows)
        state = "complete"
    finally:
        wall = time.monotonic() - t0
        writer.close()
        if bar:
            bar.close()
        all_rows = rows.read(c, csv_path)
        doc = summary.summarise(c, all_rows, len(specs))
        doc.update(state=state, started_utc=started, finished_utc=datetime.now(UTC).isoformat(), **engine.describe(),
                   this_session={"runs": len(all_rows) - len(done), "wall_s": wall,
                                 "runs_per_s": (len(all_rows) - len(done)) / wall if wall > 0 else None,
                                 "loadavg_start": list(load0), "loadavg_end": list(os.getloadavg())},
                   campaign=c.to_dict())
        if state == "complete":
            rows.rewrite_sorted(c, csv_path, all_rows)
            doc["worst_plans"] = [str(p) for p in worstplans.write(c, doc["worst"], all_rows, folder)]
            doc["plots"] = [str(p) for p in plots.write(c, all_rows, folder)]
            _write_paired(c, all_rows, folder)
        _write_json(folder, doc)
    return doc
