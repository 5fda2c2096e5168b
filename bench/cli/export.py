"""hil-bench export RUN --format csv: decoded signals of a run for other tools."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench.cli.show import resolve_run
from bench.metrics import joined
from protocols.telemetry import CONTROLLER_COLUMNS as CTRL
from protocols.telemetry import PLANT_COLUMNS as PLANT


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="write a run's decoded signals as CSV")
    p.add_argument("run", help="a run folder (runs/<id>) or its id")
    p.add_argument("--format", choices=["csv"], default="csv", help="output format (csv: one row per sample)")
    p.add_argument("--output", type=Path, help="default: RUN/signals.csv")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")


def run(args: argparse.Namespace) -> int:
    d = resolve_run(args.run, args.runs_dir)
    plant = np.load(d / "telemetry_plant.npy")
    ctrl = np.load(d / "telemetry_controller.npy")
    k, p, c = joined(plant, ctrl)
    header = ["sample"] + [f"plant_{n}" for n in PLANT[1:]] + [f"ctrl_{n}" for n in CTRL[1:]]
    out = args.output or d / "signals.csv"
    data = np.column_stack([k, p[:, 1:], c[:, 1:]])
    np.savetxt(out, data, delimiter=",", header=",".join(header), comments="", fmt="%.9g")
    print(f"{data.shape[0]} rows -> {out}")
    return 0
