"""--confirm-worst: the worst runs again as HIL sessions over the bus, in lockstep, through `hil-bench run`.

Each worst-N.toml goes through the command every run goes through (its own process, which
enters the transport's namespace itself), recorded like any run; the bus result agrees with the
in-process one when the verdicts match and the metric is within a relative tolerance.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

from bench.core import (
    lifetime,  # Lockstep over the bus runs the same kernels with the bus's one-sample delay, so the RMS after the
)

# transient differs by a fraction of a percent (docs/measurements/): agreement is the same verdict
# and the metric within 1%.
AGREE_REL = 0.01


def confirm(worst: list[dict[str, Any]], plans: list[Path], runs_dir: Path) -> list[dict[str, Any]]:
    out = []
    runs_dir.mkdir(parents=True, exist_ok=True)
    for w, plan in zip(worst, plans):
        metric = w["metric"]
        before = set(runs_dir.iterdir())
        proc = subprocess.run([sys.executable, "-m", "bench", "run", str(plan), "--runs-dir", str(runs_dir), "--quiet"],
                              capture_output=True, text=True, preexec_fn=lifetime.preexec())
        new = sorted(set(runs_dir.iterdir()) - before)
        record_path = next((p / "summary.json" for p in new if (p / "summary.json").is_file()), None)
        entry: dict[str, Any] = {"rank": w["rank"], "plan": str(plan), "exit_code": proc.returncode,
                                 "metric": metric,
                                 "inprocess": {"value": w["value"], "verdict": w["verdict"]}}
        if record_path is None:
            entry.update(agrees=False, error=(proc.stderr or proc.stdout).strip()[-500:] or "no run folder written")
            out.append(entry)
            continue
        rec = json.loads(record_path.read_text())
        bus_value = rec.get("metrics", {}).get(metric)
        entry["bus"] = {"value": bus_value, "verdict": rec.get("verdict"), "run": str(record_path.parent),
                        "transport": rec.get("transport")}
        a, b = w["value"], bus_value
        rel = abs(b - a) / abs(a) if isinstance(a, float) and isinstance(b, float) and a and math.isfinite(a) else None
        entry["relative_difference"] = rel
        entry["agrees"] = rel is not None and rel <= AGREE_REL and rec.get("verdict") == w["verdict"]
        out.append(entry)
    return out
