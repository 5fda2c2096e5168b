"""Metrics of a finished run: declared once (name, units, meaning, which runs produce them), then
computed from the recorded telemetry by pure functions.

A plan may judge only a declared metric (checked at load). A declared metric a run did not
produce is NOT_MEASURED with the reason `not_measured_reason` gives, never a FAIL.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.benchfaults import OUTSIDE
from protocols.telemetry import CONTROLLER as CC
from protocols.telemetry import PLANT as PC

BOTH = ("lockstep", "realtime")
NOT_MEASURED_KEY = "not_measured"  # metrics[NOT_MEASURED_KEY]: {metric: why the run did not produce it}


@dataclass(frozen=True)
class Metric:
    name: str
    units: str
    description: str
    modes: tuple[str, ...] = BOTH  # the run modes that produce it
    needs: str = ""  # the condition besides the mode, e.g. "a square reference"


METRICS: dict[str, Metric] = {}


def declare(name: str, units: str, description: str, modes: tuple[str, ...] = BOTH, needs: str = "") -> Metric:
    """Register a metric (faults declare theirs with their class); a name is declared once."""
    if name in METRICS and METRICS[name] != Metric(name, units, description, modes, needs):
        raise ValueError(f"metric {name!r} declared twice, differently")
    METRICS[name] = Metric(name, units, description, modes, needs)
    return METRICS[name]


def not_measured_reason(name: str, metrics: dict[str, Any], mode: str) -> str:
    """Why a declared metric is missing from this run's metrics."""
    said = metrics.get(NOT_MEASURED_KEY, {}).get(name) or metrics.get(NOT_MEASURED_KEY, {}).get("*")
    if said:
        return said
    m = METRICS.get(name)
    if m is None:
        return f"{name} is not a declared metric"
    if mode not in m.modes:
        return f"{name} is produced by {' and '.join(m.modes)} runs only; this run was {mode}"
    if m.needs:
        return f"{name} needs {m.needs}; this run had none"
    return f"{name} was not produced by this run"


for _name, _units, _desc in (
    ("plant_rows", "rows", "telemetry rows the plant sent"),
    ("controller_rows", "rows", "telemetry rows the controller sent"),
    ("joined_rows", "rows", "samples both sides recorded"),
    ("duration_recorded_s", "s", "span of the joined samples"),
    ("tracking_rms_m", "m", "RMS of true position minus reference over the whole run"),
    ("tracking_max_m", "m", "largest |true position - reference| over the whole run"),
    ("tracking_rms_after_transient_m", "m", "RMS tracking error after transient_s"),
    ("tracking_max_after_transient_m", "m", "largest tracking error after transient_s"),
    ("tracking_rms_lvdt_m", "m", "RMS of LVDT reading minus reference after transient_s"),
    ("control_effort_rms_rad_s", "rad/s", "RMS motor speed command"),
    ("saturation_time_s", "s", "time the command sat at the motor's speed limit"),
    ("samples_missing", "samples", "samples between the first and last joined one that no side recorded"),
    ("supervisor_cpu_share", "cores", "CPU time of the supervisor process over wall time"),
    ("can_log_write_errors", "frames", "frames the CAN log writer could not store"),
    ("telemetry_batch_gaps", "", "telemetry batches lost per source (dict)"),
    ("rss_kib", "KiB", "resident memory per process over the run (dict)"),
    ("can_frames_recorded", "frames", "recorded CAN frames per frame name (dict)"),
    ("frames", "", "each node's receive statistics per frame (dict)"),
    ("frames_sent", "", "each node's transmit counts (dict)"),
):
    declare(_name, _units, _desc)
declare("steady_state_rms_m", "m", "RMS error over the last quarter of each square-wave plateau", needs="a square reference")
declare("steady_state_max_m", "m", "largest error over the last quarter of each plateau", needs="a square reference")
declare("plant_overrun_cycles", "cycles", "plant periods late by more than half a period", modes=("realtime",))
for _prefix, _what, _modes in (("plant_lateness", "plant loop lateness", ("realtime",)),
                               ("controller_lateness", "controller loop lateness", ("realtime",)),
                               ("latency", "LVDT-to-command round trip", ("realtime",)),
                               ("plant_compute", "plant compute time per period", BOTH),
                               ("controller_compute", "controller compute time per period", BOTH)):
    for _q in ("p50", "p99", "max"):
        declare(f"{_prefix}_{_q}_us", "us", f"{_q} of the {_what}", modes=_modes)
declare("demand_received", "frames", "position demands the controller received", needs="a streamed demand")
declare("demand_late", "frames", "position demands that came after their sample", needs="a streamed demand")
declare("external", "", "the side that is a real device", needs="an external device")
declare("true_position_recorded", "", "false when x is the LVDT of a real rig", needs="an external device")
declare("gateway", "", "the gateway's per-direction counts (dict)", needs="the gateway in the path")
declare("lvdt_never_sent", "frames", "LVDT frames the plant never sent: periods a plant stall swallowed",
        modes=("realtime",))
declare("lvdt_lost_on_wire", "frames", "LVDT frames sent and not received by the controller (0 outside planned "
        "faults)", modes=("realtime",))
declare("commands_lost_on_wire", "frames", "command frames sent and not received by the plant (0 outside planned "
        "faults)", modes=("realtime",))
declare("bench_faults", "", "the bench's own timing faults: windows of samples, kinds, fraction (dict)")
declare("bench_fault_fraction", "", "share of the run's samples inside bench-fault windows (bench/benchfaults.py)")
declare("bench_fault_windows", "windows", "bench-fault windows found (plant late, stalls, telemetry lost, "
        "supervisor behind)")

# every metric `compute` produces, judged again on the samples outside the bench-fault windows
# (bench/benchfaults.py): a plan picks that form by the name, e.g. tracking_rms_m_outside_bench_faults
PER_SAMPLE = ("joined_rows", "duration_recorded_s", "tracking_rms_m", "tracking_max_m", "tracking_rms_after_transient_m",
              "tracking_max_after_transient_m", "tracking_rms_lvdt_m", "control_effort_rms_rad_s", "saturation_time_s",
              "samples_missing", "steady_state_rms_m", "steady_state_max_m", "plant_overrun_cycles",
              *(n for n in METRICS if n.endswith(("_p50_us", "_p99_us", "_max_us"))))
for _name in PER_SAMPLE:
    _m = METRICS[_name]
    declare(_name + OUTSIDE, _m.units, f"{_m.description}, on the samples outside bench-fault windows", _m.modes,
            _m.needs)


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
            omega_max: float, reference_kind: str, k_start: float | None = None) -> dict[str, Any]:
    """k_start: the run's first sample, where the rows given start later (windows excluded)."""
    m: dict[str, Any] = {"plant_rows": int(plant.shape[0]), "controller_rows": int(ctrl.shape[0])}
    k, p, c = joined(plant, ctrl)
    m["joined_rows"] = int(k.size)
    if k.size == 0:
        m[NOT_MEASURED_KEY] = {"*": "no sample was recorded by both the plant and the controller"}
        return m
    k0 = k[0] if k_start is None else k_start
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
    else:
        why = (f"no joined sample after transient_s = {transient_s:g} s (recorded {m['duration_recorded_s']:g} s)")
        m[NOT_MEASURED_KEY] = dict.fromkeys(("tracking_rms_after_transient_m", "tracking_max_after_transient_m",
                                             "tracking_rms_lvdt_m"), why)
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
