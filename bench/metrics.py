"""Metrics of a finished run, computed from the recorded telemetry (pure functions)."""

from __future__ import annotations

from typing import Any

import numpy as np

from controller_target.node import TELEMETRY_COLUMNS as CTRL_COLUMNS
from plant_emulator.node import TELEMETRY_COLUMNS as PLANT_COLUMNS

PC = {c: i for i, c in enumerate(PLANT_COLUMNS)}
CC = {c: i for i, c in enumerate(CTRL_COLUMNS)}


def _pct(values: np.ndarray, prefix: str, unit: str = "us") -> dict[str, float]:
    if values.size == 0:
        return {}
    return {f"{prefix}_p50_{unit}": float(np.percentile(values, 50)),
            f"{prefix}_p99_{unit}": float(np.percentile(values, 99)),
            f"{prefix}_max_{unit}": float(np.max(values))}


def joined(plant: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(samples, plant rows, controller rows) for the samples both sides recorded."""
    common, ip, ic = np.intersect1d(plant[:, 0], ctrl[:, 0], return_indices=True)
    return common, plant[ip], ctrl[ic]


def compute(plant: np.ndarray, ctrl: np.ndarray, period: float, transient_s: float, mode: str,
            omega_max: float, reference_kind: str) -> dict[str, Any]:
    m: dict[str, Any] = {"plant_rows": int(plant.shape[0]), "controller_rows": int(ctrl.shape[0])}
    k, p, c = joined(plant, ctrl)
    m["joined_rows"] = int(k.size)
    if k.size == 0:
        return m
    k0 = k[0]
    t = (k - k0) * period
    e = p[:, PC["x"]] - c[:, CC["x_ref"]]
    e_lvdt = c[:, CC["y_lvdt"]] - c[:, CC["x_ref"]]
    after = t >= transient_s
    m["duration_recorded_s"] = float(t[-1] + period)
    m["tracking_rms_m"] = float(np.sqrt(np.mean(e * e)))
    m["tracking_max_m"] = float(np.max(np.abs(e)))
    if after.any():
        m["tracking_rms_after_transient_m"] = float(np.sqrt(np.mean(e[after] ** 2)))
        m["tracking_max_after_transient_m"] = float(np.max(np.abs(e[after])))
        m["tracking_rms_lvdt_m"] = float(np.sqrt(np.mean(e_lvdt[after] ** 2)))
    u = c[:, CC["motor_cmd"]]
    m["control_effort_rms_rad_s"] = float(np.sqrt(np.mean(u * u)))
    m["saturation_time_s"] = float(np.sum(np.abs(u) >= omega_max * (1 - 1e-6)) * period)
    missing = int(k[-1] - k[0] + 1 - k.size)
    m["samples_missing"] = missing
    if reference_kind == "square":
        m.update(steady_state(t, e, c[:, CC["x_ref"]]))
    if mode == "realtime":
        m.update(_pct(p[:, PC["lateness_us"]], "plant_lateness"))
        m.update(_pct(c[:, CC["lateness_us"]], "controller_lateness"))
        lat = p[:, PC["latency_us"]]
        m.update(_pct(lat[lat >= 0], "latency"))
        m["plant_overrun_cycles"] = int(np.sum(p[:, PC["lateness_us"]] > 0.5 * period * 1e6))
    m.update(_pct(p[:, PC["compute_us"]], "plant_compute"))
    m.update(_pct(c[:, CC["compute_us"]], "controller_compute"))
    return m


def steady_state(t: np.ndarray, e: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Steady-state error of a square wave: the last 25% of each plateau (reference settled)."""
    settled = np.abs(np.gradient(ref)) < 1e-9
    # index plateaus by runs of settled samples
    mask = np.zeros_like(settled)
    edges = np.flatnonzero(np.diff(settled.astype(np.int8)) != 0) + 1
    bounds = np.concatenate([[0], edges, [settled.size]])
    for a, b in zip(bounds[:-1], bounds[1:]):
        if settled[a] and b - a > 20:
            mask[a + int(0.75 * (b - a)) : b] = True
    if not mask.any():
        return {}
    return {"steady_state_rms_m": float(np.sqrt(np.mean(e[mask] ** 2))),
            "steady_state_max_m": float(np.max(np.abs(e[mask])))}
