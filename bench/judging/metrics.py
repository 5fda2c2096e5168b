"""Metrics of a finished run, computed from the recorded telemetry by pure functions; their
declarations (name, unit, meaning, window, modes) are bench/judging/catalog.py's.

A declared metric a run did not produce is NOT_MEASURED with the reason `not_measured_reason`
gives, never a FAIL.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.core.percentiles import EXACT_VALUES, Distribution
from bench.errors import BenchError
from bench.judging.catalog import (
    BOTH,
    EDGE_SETTLE_S,
    METRICS,
    NOT_MEASURED_KEY,
    PER_SAMPLE,
    PLATEAU_MIN,
    SETTLED,
    Metric,
    declare,
    not_measured_reason,
)
from protocols.telemetry import CONTROLLER as CC
from protocols.telemetry import PLANT as PC

__all__ = ["BOTH", "CC", "METRICS", "NOT_MEASURED_KEY", "PC", "PER_SAMPLE", "Accumulator", "Edges", "Metric", "Plateaus",
           "catalog", "compute", "declare", "joined", "not_measured_reason", "steady_state"]


def catalog() -> list[dict[str, Any]]:
    """Every declared metric, the faults' too, sorted by name (`hil-bench metrics --json`, the docs site)."""
    return [METRICS[name].as_dict() for name in sorted(METRICS)]


def _top(so_far: Any, v: np.ndarray) -> Any:
    """The largest |value| so far (NaN once there was one, as np.max)."""
    m = np.max(np.abs(v))
    return m if so_far is None else np.maximum(so_far, m)


def joined(plant: np.ndarray, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(samples, plant rows, controller rows) for the samples both sides recorded."""
    common, ip, ic = np.intersect1d(plant[:, 0], ctrl[:, 0], return_indices=True)
    return common, plant[ip], ctrl[ic]


def compute(plant: np.ndarray, ctrl: np.ndarray, period: float, transient_s: float, mode: str,
            omega_max: float, reference_kind: str, k_start: float | None = None,
            settle_s: float = EDGE_SETTLE_S) -> dict[str, Any]:
    """k_start: the run's first sample, where the rows given start later (windows excluded).
    One `Accumulator.add` of the whole run, percentiles exact whatever the size (the rows are in memory)."""
    acc = Accumulator(period, transient_s, mode, omega_max, reference_kind, k_start, exact_values=None, settle_s=settle_s)
    acc.add(*joined(plant, ctrl))
    return acc.result(plant.shape[0], ctrl.shape[0])


def steady_state(t: np.ndarray, e: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """Steady-state error of a square wave: the last 25% of each plateau (reference settled)."""
    plateaus = Plateaus()
    plateaus.add(ref, e)
    return plateaus.result()


class ChunkError(BenchError, ValueError):
    """A chunk given to `Accumulator.add` is not the next part of the joined telemetry."""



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


class Edges:
    """Which samples lie at least `window_s` after the latest reference edge: a sample where the reference moves
    (|change| >= SETTLED) after resting more than PLATEAU_MIN samples. From chunks cut anywhere: it carries the
    last reference, the rest so far and the latest edge's sample."""

    def __init__(self, window_s: float, period: float) -> None:
        self.window_s, self.period = window_s, period
        self._ref: float | None = None
        self._rest, self._edge_k = 0, -np.inf

    def settled(self, k: np.ndarray, ref: np.ndarray) -> np.ndarray:
        prev = np.concatenate([[ref[0] if self._ref is None else self._ref], ref[:-1]])
        rest = np.abs(ref - prev) < SETTLED
        idx = np.arange(ref.size)
        moved = np.maximum.accumulate(np.where(rest, -1, idx))  # the latest moving row at or before each
        run = np.where(moved >= 0, idx - moved, idx + 1 + self._rest)  # rows at rest ending at each (0: moving)
        edge = ~rest & (np.concatenate([[self._rest], run[:-1]]) > PLATEAU_MIN)
        latest = np.maximum.accumulate(np.concatenate([[self._edge_k], np.where(edge, k, -np.inf)]))[1:]
        self._ref, self._rest, self._edge_k = float(ref[-1]), int(run[-1]), float(latest[-1])
        return (k - latest) * self.period >= self.window_s


class Accumulator:
    """`compute`'s metrics from the joined telemetry in chunks (`joined` of the whole run cut anywhere, empty or
    one row too), in memory bounded by the chunk plus fixed state (`Distribution`, `Plateaus`). Counts, maxima,
    samples_missing, duration, saturation are exact; a mean square sums per-chunk sums in float64, so over
    several chunks an RMS may differ in the last bits from one np.mean of the run (one chunk: the same floats)."""

    def __init__(self, period: float, transient_s: float, mode: str, omega_max: float, reference_kind: str,
                 k_start: float | None = None, exact_values: int | None = EXACT_VALUES,
                 settle_s: float = EDGE_SETTLE_S) -> None:
        self.period, self.transient_s, self.mode, self.omega_max = period, transient_s, mode, omega_max
        self.n, self._n_after, self._saturated, self._overruns = 0, 0, 0, 0
        self._k0, self._k_first, self._k_last, self._t_last = k_start, None, None, None
        self._sq = dict.fromkeys(("e", "after", "settled", "lvdt", "u"), 0.0)  # sums of squares
        self._max: dict[str, Any] = {"e": None, "after": None, "settled": None, "u": None}
        self._edges, self._n_settled = Edges(settle_s, period), 0  # settle_s after each reference edge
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
        settled = after & self._edges.settled(k, c[:, CC["x_ref"]])
        if settled.any():
            self._n_settled += int(np.sum(settled))
            self._sq["settled"] += np.sum(e[settled] ** 2)
            self._max["settled"] = _top(self._max["settled"], e[settled])
        u = c[:, CC["motor_cmd"]]
        self._sq["u"] += np.sum(u * u)
        self._max["u"] = _top(self._max["u"], u)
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
        if self._n_settled:
            m["tracking_rms_settled_m"] = float(np.sqrt(self._sq["settled"] / self._n_settled))
            m["tracking_max_settled_m"] = float(self._max["settled"])
        else:
            m.setdefault(NOT_MEASURED_KEY, {}).update(dict.fromkeys(
                ("tracking_rms_settled_m", "tracking_max_settled_m"),
                f"no joined sample after transient_s = {self.transient_s:g} s and {self._edges.window_s:g} s after "
                "the latest reference edge"))
        m["control_effort_rms_rad_s"] = float(np.sqrt(self._sq["u"] / self.n))
        m["control_effort_max_rad_s"] = float(self._max["u"])
        m["saturation_time_s"] = float(self._saturated * self.period)
        m["samples_missing"] = int(self._k_last - self._k_first + 1 - self.n)
        if self._plateaus is not None:
            m.update(self._plateaus.result())
        for name, dist in self._dist.items():
            m.update(dist.summary(name))
            if name == "latency":  # compute's order of keys
                m["plant_overrun_cycles"] = self._overruns
        return m


# --- device checks (computed by bench/judging/device_checks.py; judged by default in every run) ---
# name -> (max, units, what it counts); the controller side always, the plant side when external
DEVICE_LIMITS: dict[str, tuple[float, str, str]] = {
    "controller_bad_e2e": (0, "frames", "commands failing the E2E check (CRC, counter 15, length)"),
    "controller_counter_stuck": (0, "frames", "commands repeating the previous command's E2E alive counter"),
    "controller_wrong_echo": (0, "frames", "commands whose EchoSample is not a sample the plant sent in the last 100"),
    "controller_non_finite": (0, "frames", "commands with a non-finite SpeedCmd (the int32 indefinite on the bus)"),
    "controller_out_of_range": (0, "frames", "commands with SpeedCmd beyond the DBC's +-200 rad/s"),
    "controller_silent_s": (1.0, "s", "longest time the plant's LVDT frames went without a valid command"),
    "controller_status_gap_s": (1.0, "s", "longest time the LVDT frames flowed without a valid EHA_ControllerStatus"),
    "plant_bad_e2e": (0, "frames", "plant frames (LVDT, status) failing the E2E check"),
    "plant_counter_stuck": (0, "frames", "LVDT frames repeating the previous frame's E2E alive counter"),
    "plant_sample_stuck": (0, "frames", "LVDT frames repeating a sample, beyond 3 lockstep re-sends with Repeat = 1"),
    "plant_sample_jump": (0, "jumps", "LVDT sample counter skips while the E2E alive counter had no gap"),
    "plant_non_finite": (0, "frames", "LVDT positions that are non-finite (the int32 indefinite on the bus)"),
    "plant_out_of_range": (0, "frames", "LVDT positions beyond the DBC's +-0.1 m"),
    "plant_silent_s": (1.0, "s", "longest gap between valid LVDT frames, or from the last one to the run's end"),
    "plant_overrun_fraction": (0.05, "", "overruns the plant's EHA_PlantStatus reported, per sample of the run "
                               "(judged against the plan's bench_faults.max_fraction)"),
}
for _name, (_max, _units, _desc) in DEVICE_LIMITS.items():
    declare(_name, _units, _desc, how="one pass over the plant-side CAN log; frames in the plan's fault windows "
            "(+100 samples) and in bench-fault windows left out", needs="" if _name.startswith("controller") else
            "an external plant")
declare("plant_overruns_reported", "cycles", "overruns the plant's EHA_PlantStatus frames reported during the run",
        how="last minus first Overruns value on the bus")
# --- end device checks ---
