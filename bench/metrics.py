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
from bench.errors import BenchError
from bench.percentiles import EXACT_VALUES, Distribution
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
declare("samples_unaccounted", "samples", "samples no side recorded that were neither never sent (a plant stall swallowed "
        "them) nor lost on the wire or the telemetry path (bench/session/verdict.py; 0 is the target)", modes=("realtime",))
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


def _top(so_far: Any, v: np.ndarray) -> Any:
    """The largest |value| so far (NaN once there was one, as np.max)."""
    m = np.max(np.abs(v))
    return m if so_far is None else np.maximum(so_far, m)


def joined(plant: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(samples, plant rows, controller rows) for the samples both sides recorded."""
    common, ip, ic = np.intersect1d(plant[:, 0], ctrl[:, 0], return_indices=True)
    return common, plant[ip], ctrl[ic]


def compute(plant: np.ndarray, ctrl: np.ndarray, period: float, transient_s: float, mode: str,
            omega_max: float, reference_kind: str, k_start: float | None = None) -> dict[str, Any]:
    """k_start: the run's first sample, where the rows given start later (windows excluded).
    One `Accumulator.add` of the whole run, percentiles exact whatever the size (the rows are in memory)."""
    acc = Accumulator(period, transient_s, mode, omega_max, reference_kind, k_start, exact_values=None)
    acc.add(*joined(plant, ctrl))
    return acc.result(plant.shape[0], ctrl.shape[0])


def steady_state(t: np.ndarray, e: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Steady-state error of a square wave: the last 25% of each plateau (reference settled)."""
    plateaus = Plateaus()
    plateaus.add(ref, e)
    return plateaus.result()


class ChunkError(BenchError, ValueError):
    """A chunk given to `Accumulator.add` is not the next part of the joined telemetry."""


PLATEAU_MIN = 20  # a plateau is a run of more than this many settled samples
SETTLED = 1e-9  # |np.gradient(ref)| below this: the reference is settled


class Plateaus:
    """The last 25% of each plateau (|np.gradient(ref)| < SETTLED for more than PLATEAU_MIN samples) of the
    whole run, from chunks cut anywhere: it carries the last two references (a sample's gradient waits for the
    next) and the open plateau's errors from where its last quarter may start (a quarter plateau at most)."""

    def __init__(self) -> None:
        self.n, self._sq, self._count, self._max = 0, 0.0, 0, None  # samples added; the closed quarters'
        self._ref, self._e = np.zeros(0), np.zeros(0)  # the last two references, the last error (gradient unknown)
        self._start: int | None = None  # first sample of the open plateau
        self._tail, self._tail_k = np.zeros(0), 0  # its errors from sample _tail_k on
        self._closed: list[np.ndarray] = []  # last quarters closed by the latest add, summed at the next one

    def add(self, ref: np.ndarray, e: np.ndarray) -> None:
        if ref.size == 0:
            return
        if self._closed:  # summed one add late, so one add sums all of them at once, as np.mean did
            self._sq, self._closed = self._sq + np.sum(np.concatenate(self._closed) ** 2), []
        r, errs = np.concatenate([self._ref, ref]), np.concatenate([self._e, e])
        off, first, last = self.n - self._ref.size, self.n - self._e.size, self.n + ref.size - 1
        lo = max(first, 1)  # np.gradient of samples first .. last - 1: centred, one-sided at sample 0
        grad = (r[lo + 1 - off:last + 1 - off] - r[lo - 1 - off:last - 1 - off]) / 2.0
        if first == 0 and last > 0:
            grad = np.concatenate([[(r[1] - r[0]) / 1.0], grad])
        self._feed(np.abs(grad) < SETTLED, errs[:-1], first)
        self._ref, self._e = r[-2:].copy(), errs[-1:].copy()
        self.n += ref.size

    def _feed(self, settled: np.ndarray, e: np.ndarray, k0: int) -> None:
        """Settled flags and errors of samples k0 on."""
        if settled.size and not settled[0] and self._start is not None:
            self._close(k0)
        bounds = [0, *(np.flatnonzero(np.diff(settled.astype(np.int8))) + 1).tolist(), settled.size]
        for a, b in zip(bounds[:-1], bounds[1:]):
            if a == b or not settled[a]:  # a == b: no flags
                continue
            if self._start is None:
                self._start, self._tail, self._tail_k = k0 + a, np.zeros(0), k0 + a
            self._tail = np.concatenate([self._tail, e[a:b]])
            if b < settled.size:
                self._close(k0 + b)
            else:  # open: what lies before its last quarter's start at this length never will be in it
                cut = self._start + int(0.75 * (k0 + b - self._start))
                self._tail, self._tail_k = self._tail[cut - self._tail_k:], cut

    @staticmethod
    def _quarter(start: int | None, tail: np.ndarray, tail_k: int, end: int) -> np.ndarray | None:
        if start is None or end - start <= PLATEAU_MIN:
            return None
        return tail[start + int(0.75 * (end - start)) - tail_k:]

    def _close(self, end: int) -> None:
        q = self._quarter(self._start, self._tail, self._tail_k, end)
        if q is not None:
            self._closed.append(q)
            self._count, self._max = self._count + q.size, _top(self._max, q)
        self._start, self._tail = None, np.zeros(0)

    def result(self) -> dict[str, float]:
        """steady_state_rms_m and steady_state_max_m, or nothing without a plateau (state unchanged)."""
        closed, count, top = list(self._closed), self._count, self._max
        start, tail, tail_k = self._start, self._tail, self._tail_k
        if self._ref.size == 2 and abs((self._ref[1] - self._ref[0]) / 1.0) < SETTLED:  # the last sample
            start, tail, tail_k = (self.n - 1, self._e, self.n - 1) if start is None else (
                start, np.concatenate([tail, self._e]), tail_k)
        if (q := self._quarter(start, tail, tail_k, self.n)) is not None:
            closed, count, top = [*closed, q], count + q.size, _top(top, q)
        if count == 0:
            return {}
        sq = self._sq + np.sum(np.concatenate(closed) ** 2) if closed else self._sq
        return {"steady_state_rms_m": float(np.sqrt(sq / count)), "steady_state_max_m": float(top)}


class Accumulator:
    """`compute`'s metrics from the joined telemetry in chunks (`joined` of the whole run cut anywhere, empty or
    one row too), in memory bounded by the chunk plus fixed state (`Distribution`, `Plateaus`). Counts, maxima,
    samples_missing, duration, saturation are exact; a mean square sums per-chunk sums in float64, so over
    several chunks an RMS may differ in the last bits from one np.mean of the run (one chunk: the same floats)."""

    def __init__(self, period: float, transient_s: float, mode: str, omega_max: float, reference_kind: str,
                 k_start: float | None = None, exact_values: int | None = EXACT_VALUES) -> None:
        self.period, self.transient_s, self.mode, self.omega_max = period, transient_s, mode, omega_max
        self.n, self._n_after, self._saturated, self._overruns = 0, 0, 0, 0
        self._k0, self._k_first, self._k_last, self._t_last = k_start, None, None, None
        self._sq = dict.fromkeys(("e", "after", "lvdt", "u"), 0.0)  # sums of squares
        self._max: dict[str, Any] = {"e": None, "after": None}
        self._plateaus = Plateaus() if reference_kind == "square" else None
        timed = ("plant_lateness", "controller_lateness", "latency") if mode == "realtime" else ()
        self._dist = {name: Distribution(exact_values) for name in (*timed, "plant_compute", "controller_compute")}

    def add(self, k: np.ndarray, p: np.ndarray, c: np.ndarray) -> None:
        """One chunk: the samples, their plant rows and their controller rows."""
        if not k.shape[0] == p.shape[0] == c.shape[0]:
            raise ChunkError(f"expected as many plant and controller rows as samples, got {k.shape[0]} samples, "
                             f"{p.shape[0]} plant and {c.shape[0]} controller rows")
        if k.size == 0:
            return
        if (self._k_last is not None and k[0] <= self._k_last) or np.any(np.diff(k) <= 0):
            raise ChunkError(f"expected increasing samples after {self._k_last}, got a chunk of {k[0]:g} .. {k[-1]:g} "
                             "not in order")
        if self._k_first is None:
            self._k_first, self._k0 = k[0], k[0] if self._k0 is None else self._k0
        t = (k - self._k0) * self.period
        e = p[:, PC["x"]] - c[:, CC["x_ref"]]
        self.n, self._k_last, self._t_last = self.n + k.size, k[-1], t[-1]
        self._sq["e"] += np.sum(e * e)
        self._max["e"] = _top(self._max["e"], e)
        after = t >= self.transient_s
        if after.any():
            self._n_after += int(np.sum(after))
            self._sq["after"] += np.sum(e[after] ** 2)
            self._max["after"] = _top(self._max["after"], e[after])
            self._sq["lvdt"] += np.sum((c[:, CC["y_lvdt"]] - c[:, CC["x_ref"]])[after] ** 2)
        u = c[:, CC["motor_cmd"]]
        self._sq["u"] += np.sum(u * u)
        self._saturated += int(np.sum(np.abs(u) >= self.omega_max * (1 - 1e-6)))
        if self._plateaus is not None:
            self._plateaus.add(c[:, CC["x_ref"]], e)
        if self.mode == "realtime":
            self._dist["plant_lateness"].add(p[:, PC["lateness_us"]])
            self._dist["controller_lateness"].add(c[:, CC["lateness_us"]])
            lat = p[:, PC["latency_us"]]
            self._dist["latency"].add(lat[lat >= 0])
            self._overruns += int(np.sum(p[:, PC["lateness_us"]] > 0.5 * self.period * 1e6))
        self._dist["plant_compute"].add(p[:, PC["compute_us"]])
        self._dist["controller_compute"].add(c[:, CC["compute_us"]])

    def result(self, plant_rows: int, controller_rows: int) -> dict[str, Any]:
        """`compute`'s dict for the chunks added so far (given the rows each side sent); state unchanged."""
        m: dict[str, Any] = {"plant_rows": int(plant_rows), "controller_rows": int(controller_rows),
                             "joined_rows": int(self.n)}
        if self.n == 0:
            m[NOT_MEASURED_KEY] = {"*": "no sample was recorded by both the plant and the controller"}
            return m
        m["duration_recorded_s"] = float(self._t_last + self.period)
        m["tracking_rms_m"] = float(np.sqrt(self._sq["e"] / self.n))
        m["tracking_max_m"] = float(self._max["e"])
        if self._n_after:
            m["tracking_rms_after_transient_m"] = float(np.sqrt(self._sq["after"] / self._n_after))
            m["tracking_max_after_transient_m"] = float(self._max["after"])
            m["tracking_rms_lvdt_m"] = float(np.sqrt(self._sq["lvdt"] / self._n_after))
        else:
            why = (f"no joined sample after transient_s = {self.transient_s:g} s (recorded {m['duration_recorded_s']:g} s)")
            m[NOT_MEASURED_KEY] = dict.fromkeys(("tracking_rms_after_transient_m", "tracking_max_after_transient_m",
                                                 "tracking_rms_lvdt_m"), why)
        m["control_effort_rms_rad_s"] = float(np.sqrt(self._sq["u"] / self.n))
        m["saturation_time_s"] = float(self._saturated * self.period)
        m["samples_missing"] = int(self._k_last - self._k_first + 1 - self.n)
        if self._plateaus is not None:
            m.update(self._plateaus.result())
        for name, dist in self._dist.items():
            m.update(dist.summary(name))
            if name == "latency":  # compute's order of keys
                m["plant_overrun_cycles"] = self._overruns
        return m
