"""Identification: how often the 95% intervals hold the truth, and what an identification costs.

Coverage: --draws plants drawn away from the realistic preset (bench/tools/identify/truth.py), each
logged through the DBC from the in-process path (LVDT-only and with pressures) and identified;
per parameter, how often it is identified and how often its truth lies inside its 95% interval.
Speed: one identification of a --speed-duration-s log at 1 kHz against one simulation of the same
log with the plant's kernel (the ratio is the cost in simulations; the seconds are this machine's).
"""

from __future__ import annotations

import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from bench.tools.identify import fit, kernel, truth
from bench.tools.identify.logs import read_log
from bench.tools.measure import parser, save_json
from plant_emulator.params import load_preset

KINDS = ("lvdt", "pressures")


def _one_draw(seed: int, duration_s: float) -> list[tuple[str, dict[str, Any], list[tuple[str, bool, int]]]]:
    """One drawn plant, logged and identified each way: (kind, its row, (parameter, identified,
    truth inside its interval) per estimate)."""
    base = load_preset("realistic")
    plant = truth.draw(seed)
    out = []
    with tempfile.TemporaryDirectory(prefix="identify-bench-") as tmp:
        for kind in KINDS:
            path = Path(tmp) / f"{seed}-{kind}.log"
            truth.record(plant, path, duration_s, seed, pressures=kind == "pressures")
            res = fit.fit([read_log(path)], base)
            row = {"seed": seed, "kind": kind, "held_out_rms_um": res.validation[0].rms_um, "warnings": res.warnings,
                   "outside": [e.name for e in res.estimates
                               if e.identified and not e.low <= fit._get(plant, e.name) <= e.high]}
            out.append((kind, row, [(e.name, e.identified, int(e.low <= fit._get(plant, e.name) <= e.high))
                                    for e in res.estimates]))
    return out


def coverage(draws: int, duration_s: float, first_seed: int = 1000, workers: int = 1) -> dict[str, Any]:
    tally: dict[str, dict[str, dict[str, int]]] = {k: {} for k in KINDS}
    held: dict[str, list[float]] = {k: [] for k in KINDS}
    rows: list[dict[str, Any]] = []  # per draw and kind: the held-out RMS, the identified truths outside
    seeds = range(first_seed, first_seed + draws)
    with ProcessPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        results = (pool.map(_one_draw, seeds, [duration_s] * draws) if pool is not None
                   else (_one_draw(seed, duration_s) for seed in seeds))
        for i, per_kind in enumerate(results):
            for kind, row, estimates in per_kind:
                held[kind].append(row["held_out_rms_um"])
                rows.append(row)
                for name, identified, inside in estimates:
                    t = tally[kind].setdefault(name, {"fits": 0, "identified": 0, "inside": 0,
                                                      "identified_unwarned": 0, "inside_unwarned": 0})
                    t["fits"] += 1
                    if identified:
                        t["identified"] += 1
                        t["inside"] += inside
                        if not row["warnings"]:  # what a user would trust: the fit reached its noise floor
                            t["identified_unwarned"] += 1
                            t["inside_unwarned"] += inside
            print(f"draw {i + 1}/{draws}", file=sys.stderr, flush=True)
    out: dict[str, Any] = {"draws": draws, "duration_s": duration_s, "rows": rows}
    for kind in KINDS:
        per = {n: {**t, "coverage": t["inside"] / t["identified"] if t["identified"] else None}
               for n, t in tally[kind].items()}
        ident = sum(t["identified"] for t in per.values())
        clean = sum(t["identified_unwarned"] for t in per.values())
        out[kind] = {"parameters": per, "coverage_all": sum(t["inside"] for t in per.values()) / ident if ident else None,
                     "coverage_unwarned": sum(t["inside_unwarned"] for t in per.values()) / clean if clean else None,
                     "fits_warned": sum(1 for r in rows if r["kind"] == kind and r["warnings"]),
                     "held_out_rms_um_median": float(np.median(held[kind])),
                     "held_out_rms_um_max": float(np.max(held[kind]))}
    return out


def speed(duration_s: float, seed: int = 7) -> dict[str, Any]:
    base = load_preset("realistic")
    plant = truth.draw(seed)
    with tempfile.TemporaryDirectory(prefix="identify-bench-") as tmp:
        path = Path(tmp) / "speed.log"
        truth.record(plant, path, duration_s, seed, pressures=True)
        t0 = time.perf_counter()
        lg = read_log(path)
        t_read = time.perf_counter() - t0
    kernel.simulate(base.as_array(), lg.u[:100], lg.period, 10, 0, 0.0, base.p0, base.p0)  # compiled
    sims = []
    for _ in range(3):
        t0 = time.perf_counter()
        kernel.simulate(base.as_array(), lg.u, lg.period, 10, 0, 0.0, base.p0, base.p0)
        sims.append(time.perf_counter() - t0)
    res = fit.fit([lg], base)
    one = min(sims)
    return {"duration_s": duration_s, "read_s": t_read, "one_simulation_s": one, "identification_s": res.seconds,
            "ratio_to_one_simulation": res.seconds / one, "simulations_counted": res.simulations}


def main(argv: list[str] | None = None) -> int:
    p = parser("bench.tools.measure.identify", __doc__)
    p.add_argument("--draws", type=int, default=100, help="plants to draw for the coverage (default 100)")
    p.add_argument("--duration-s", type=float, default=20.0, help="each coverage log's length (default 20 s)")
    p.add_argument("--speed-duration-s", type=float, default=60.0, help="the speed log's length (default 60 s)")
    p.add_argument("--skip-speed", action="store_true")
    p.add_argument("--workers", type=int, default=1, help="draws identified side by side (default 1)")
    args = p.parse_args(argv)
    figures: dict[str, Any] = {"coverage": coverage(args.draws, args.duration_s, workers=args.workers)}
    if not args.skip_speed:
        figures["speed"] = speed(args.speed_duration_s)
    for kind in KINDS:
        c = figures["coverage"][kind]
        print(f"{kind}: 95% interval coverage over identified parameters {c['coverage_all']} "
              f"({c['coverage_unwarned']} without the {c['fits_warned']} warned fits), held-out RMS median "
              f"{c['held_out_rms_um_median']:.3f} um (max {c['held_out_rms_um_max']:.3f})")
        for n, t in c["parameters"].items():
            print(f"  {n:12s} identified {t['identified']}/{t['fits']}, inside {t['inside']}, coverage {t['coverage']}")
    if "speed" in figures:
        s = figures["speed"]
        print(f"identification of a {s['duration_s']:g} s log: {s['identification_s']:.1f} s = "
              f"{s['ratio_to_one_simulation']:.0f} simulations of {s['one_simulation_s'] * 1e3:.0f} ms "
              f"(log read {s['read_s']:.1f} s)")
    save_json(args.json, figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
