"""Offline replay for model validation: a rig's recorded motor command in, the model's response out."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from plant_emulator import model
from plant_emulator.errors import ParameterError
from plant_emulator.params import load_preset

OUT_COLUMNS = ("t", "x", "v", "p_a", "p_b", "friction", "motor_speed")


def _read(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if not path.is_file():
        raise ParameterError(f"--input: expected an existing CSV file, got {str(path)!r}")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        cols = set(reader.fieldnames or [])
        if not {"t", "motor_speed_cmd"} <= cols:
            raise ParameterError(f"{path}: expected columns t, motor_speed_cmd; got {sorted(cols)}")
        t, u = [], []
        for i, row in enumerate(reader, start=2):
            try:
                t.append(float(row["t"]))
                u.append(float(row["motor_speed_cmd"]))
            except (TypeError, ValueError):
                raise ParameterError(f"{path}:{i}: expected numbers, got {row}") from None
    ta, ua = np.array(t), np.array(u)
    if ta.size == 0:
        raise ParameterError(f"{path}: no data rows")
    if np.any(np.diff(ta) < 0) or not np.all(np.isfinite(ta)):
        raise ParameterError(f"{path}: column t must be finite and non-decreasing")
    return ta, np.where(np.isfinite(ua), ua, 0.0)


def replay(inp: Path, out: Path, preset: str = "seed-table1", max_step: float = 1e-4) -> int:
    t, u = _read(inp)
    params = load_preset(preset)
    p = params.as_array()
    k = model.jit_kernels()
    s = model.initial_state(params.p0)
    work = model.new_work()
    rows = []
    for i in range(t.size):
        ff = k.friction(s[1], s[4], p)[0]
        w = s[5] if params.motor_tau > 0 else max(-params.omega_max, min(params.omega_max, u[i]))
        rows.append((t[i], s[0], s[1], s[2], s[3], ff, w))
        if i + 1 < t.size:
            span = t[i + 1] - t[i]
            if span > 0:
                n = max(1, math.ceil(span / max_step))
                k.rk4_substeps(t[i], s, np.full(n, u[i]), 0.0, span / n, p, work)
    tmp = out.with_suffix(".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(OUT_COLUMNS)
        w.writerows([f"{v:.9g}" for v in r] for r in rows)
    tmp.replace(out)
    return len(rows)
