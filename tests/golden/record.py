"""Golden deterministic metrics of every shipped lockstep plan, at a shortened duration.

`python -m tests.golden.record` (from the repository's root) writes lockstep-metrics.json;
tests/test_golden.py recomputes the same figures with the current code and compares. Two paths:
"inprocess" (bench.nodes.inprocess: plant and controller in one compiled loop, events not applied) for
every lockstep plan and campaign base, and "session" (a real lockstep session over the isolated
bus, events applied) for the plans at 1 kHz or less. Timing columns are left out.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).with_name("lockstep-metrics.json")
DURATION_S = 3.0
TRANSIENT_MAX_S = 1.0  # the plans' 2 s transient would leave nothing after it in 3 s
SESSION_IO_HZ_MAX = 1000  # 10 kHz plans cost 10x the round trips per second: in-process only
# metrics that depend on the machine's timing or the wall clock: never golden
TIMING = ("_us", "cpu", "rss", "wall", "batch_gaps", "can_frames_recorded", "frames", "can_log")
# session metrics that vary run to run even in lockstep: the status frames go on a wall-clock cycle,
# the fuzzer and the flood inject at a rate per second, a frozen frame repeats on its wall-clock cycle
SESSION_VARIABLE = ("controller_rows", "_flood_", "_fuzz_", "freeze_stale_injected")


def plan_paths() -> list[Path]:
    """Every shipped plan in lockstep mode, and the campaigns' base plans."""
    out = []
    for path in sorted((ROOT / "plans").glob("*.toml")) + sorted((ROOT / "plans/campaigns/bases").glob("*.toml")):
        if tomllib.loads(path.read_text()).get("mode", "lockstep") == "lockstep":
            out.append(path)
    return out


def session_plan(path: Path) -> bool:
    """A plan cheap enough for a real lockstep session (1 kHz or less), shipped at the top level."""
    io_hz = tomllib.loads(path.read_text()).get("plant", {}).get("io_hz", 1000)
    return path.parent.name == "plans" and io_hz <= SESSION_IO_HZ_MAX


def deterministic(metrics: dict[str, Any], drop: tuple[str, ...] = ()) -> dict[str, Any]:
    """The scalar metrics that do not depend on timing, plus the names of those not measured."""
    out: dict[str, Any] = {}
    for name, value in sorted(metrics.items()):
        if name == "not_measured":
            out[name] = sorted(value)
        elif any(t in name for t in TIMING + drop):
            continue
        elif isinstance(value, bool) or not isinstance(value, int | float):
            continue
        else:
            out[name] = None if isinstance(value, float) and not math.isfinite(value) else value
    return out


def inprocess(path: Path) -> dict[str, Any]:
    """The campaign runner's path: bench.nodes.inprocess, its telemetry tables, bench.judging.metrics.compute."""
    from bench.campaign.runner import telemetry
    from bench.judging import metrics as metrics_mod
    from bench.nodes.inprocess import simulate
    from bench.plans import plan as plan_mod

    plan = plan_mod.load(path)
    cfg = plan.controller_config()
    res = simulate(plan.plant.params(), cfg, plan.reference, DURATION_S, seed=plan.seed, substeps=plan.plant.substeps)
    p, k = telemetry(res)
    m = metrics_mod.compute(p, k, res.period, min(plan.transient_s, TRANSIENT_MAX_S), "lockstep",
                            cfg.model.omega_max, plan.reference.get("kind", "seed"))
    return deterministic(m)


def session_duration(path: Path) -> float:
    """DURATION_S, or the plan's own duration where it has events (an event must fall within the run)."""
    plan = tomllib.loads(path.read_text())
    return float(plan["duration_s"]) if plan.get("events") else DURATION_S


def session_command(path: Path, runs_dir: Path, duration_s: float = DURATION_S) -> list[str]:
    return [sys.executable, "-m", "bench", "run", str(path), "--duration", str(duration_s), "--quiet",
            "--no-plots", "--runs-dir", str(runs_dir)]


def session(path: Path) -> dict[str, Any]:
    """One real lockstep session (the isolated bus makes its own network namespace)."""
    with tempfile.TemporaryDirectory() as tmp:
        duration = session_duration(path)
        done = subprocess.run(session_command(path, Path(tmp), duration), cwd=ROOT, timeout=120,
                              capture_output=True, text=True, check=False)
        summaries = list(Path(tmp).glob("*/summary.json"))
        if len(summaries) != 1:
            raise RuntimeError(f"{path.name}: expected one run folder with summary.json, got {summaries}: "
                               f"{done.stderr[-500:]}")
        summary = json.loads(summaries[0].read_text())
    return {"duration_s": duration, "verdict": summary["verdict"], "error": summary.get("error", ""),
            "metrics": deterministic(summary["metrics"], SESSION_VARIABLE)}


def record(with_sessions: bool) -> dict[str, Any]:
    plans: dict[str, Any] = {}
    for path in plan_paths():
        key = str(path.relative_to(ROOT))
        plans[key] = {"inprocess": inprocess(path)}
        if with_sessions and session_plan(path):
            plans[key]["session"] = session(path)
    return {
        "command": "cd REPO && scripts/in-netns .venv/bin/python -m tests.golden.record"
        + ("" if with_sessions else " --no-sessions"),
        "session_command": shlex.join(session_command(Path("PLAN"), Path("RUNS"))[1:]),
        "duration_s": DURATION_S,
        "transient_max_s": TRANSIENT_MAX_S,
        "left_out": list(TIMING) + list(SESSION_VARIABLE),
        "plans": plans,
    }


def add_missing(golden: dict[str, Any], commit: str) -> dict[str, Any]:
    """The golden file with every lockstep plan shipped since it was recorded added, in-process only
    (the session path is covered by the plans recorded first), each with the commit it was recorded at."""
    plans = dict(golden["plans"])
    for path in plan_paths():
        key = str(path.relative_to(ROOT))
        if key not in plans:
            plans[key] = {"inprocess": inprocess(path), "recorded_at_commit": commit}
    return {**golden, "plans": plans}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-sessions", action="store_true", help="the in-process path only")
    ap.add_argument("--add-missing", action="store_true",
                    help="keep every recorded plan as it is; record the lockstep plans shipped since (in-process)")
    ap.add_argument("--out", type=Path, default=GOLDEN)
    args = ap.parse_args()
    if args.add_missing:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                check=True).stdout.strip()
        doc = add_missing(json.loads(args.out.read_text()), commit)
    else:
        doc = record(not args.no_sessions)
    args.out.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
