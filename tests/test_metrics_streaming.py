"""A run judged from its telemetry in chunks (issue 19): `Accumulator` on the joined rows cut anywhere gives
`compute`'s dict on the whole arrays (RMS to 1e-12 relative, everything else exactly), `compute` gives what it
gave before it was built on the accumulator, percentiles past the exact buffer are within the histogram's
stated resolution, and the accumulator's state does not grow with the number of rows."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
import pytest

from bench.errors import BenchError
from bench.judging.metrics import (
    EXACT_VALUES,
    NOT_MEASURED_KEY,
    Accumulator,
    ChunkError,
    Distribution,
    compute,
    joined,
    steady_state,
)
from protocols.telemetry import CONTROLLER, CONTROLLER_COLUMNS, PLANT, PLANT_COLUMNS

PERIOD, TRANSIENT_S, OMEGA = 1e-3, 0.5, 300.0
RMS_REL = 1e-12  # float64 sums of per-chunk sums against one np.mean: the last bits may differ


def _steady_before(e, ref):
    """bench.judging.metrics.steady_state as it was before the Accumulator (commit ecf0661), verbatim."""
    settled = np.abs(np.gradient(ref)) < 1e-9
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


def _before(plant, ctrl, period, transient_s, mode, omega_max, reference_kind, k_start=None):
    """bench.judging.metrics.compute as it was before the Accumulator (commit ecf0661), verbatim, with the metrics added
    since (the peak command, the tracking error settled after every reference edge) written out sample by sample."""
    def pct(values, prefix):
        if values.size == 0:
            return {}
        return {f"{prefix}_p50_us": float(np.percentile(values, 50)), f"{prefix}_p99_us": float(np.percentile(values, 99)),
                f"{prefix}_max_us": float(np.max(values))}

    PC, CC = PLANT, CONTROLLER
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
    settled = after & _settled_before(k, c[:, CC["x_ref"]], period, 0.5)
    if settled.any():
        m["tracking_rms_settled_m"] = float(np.sqrt(np.mean(e[settled] ** 2)))
        m["tracking_max_settled_m"] = float(np.max(np.abs(e[settled])))
    else:
        m.setdefault(NOT_MEASURED_KEY, {}).update(dict.fromkeys(
            ("tracking_rms_settled_m", "tracking_max_settled_m"),
            f"no joined sample after transient_s = {transient_s:g} s and 0.5 s after the latest reference edge"))
    u = c[:, CC["motor_cmd"]]
    m["control_effort_rms_rad_s"] = float(np.sqrt(np.mean(u * u)))
    m["control_effort_max_rad_s"] = float(np.max(np.abs(u)))
    m["saturation_time_s"] = float(np.sum(np.abs(u) >= omega_max * (1 - 1e-6)) * period)
    m["samples_missing"] = int(k[-1] - k[0] + 1 - k.size)
    if reference_kind == "square":
        m.update(_steady_before(e, c[:, CC["x_ref"]]))
    if mode == "realtime":
        m.update(pct(p[:, PC["lateness_us"]], "plant_lateness"))
        m.update(pct(c[:, CC["lateness_us"]], "controller_lateness"))
        lat = p[:, PC["latency_us"]]
        m.update(pct(lat[lat >= 0], "latency"))
        m["plant_overrun_cycles"] = int(np.sum(p[:, PC["lateness_us"]] > 0.5 * period * 1e6))
    m.update(pct(p[:, PC["compute_us"]], "plant_compute"))
    m.update(pct(c[:, CC["compute_us"]], "controller_compute"))
    return m


def _settled_before(k: np.ndarray, ref: np.ndarray, period: float, window_s: float) -> np.ndarray:
    """Rows at least window_s after the latest edge: a move (>= 1e-9 m) after more than 20 rows at rest."""
    edge_k, rest, out = -np.inf, 0, np.zeros(k.size, dtype=bool)
    for i in range(k.size):
        if i > 0 and abs(ref[i] - ref[i - 1]) >= 1e-9:
            edge_k, rest = (k[i] if rest > 20 else edge_k), 0
        else:
            rest += 1
        out[i] = (k[i] - edge_k) * period >= window_s
    return out


def reference(rng: np.random.Generator, k: np.ndarray, kind: str) -> np.ndarray:
    """A sine, or a square wave of plateaus 1 to 700 samples long (20, 21, 22 among them: the > 20 rule)."""
    if kind == "sine":
        return 0.01 * np.sin(2 * np.pi * 0.7 * k * PERIOD)
    lengths = rng.choice([1, 2, 3, 20, 21, 22, 60, 300, 700], size=k.size // 20 + 2)
    levels = rng.choice([-0.01, 0.0, 0.005, 0.01], size=lengths.size)
    return np.repeat(levels, lengths)[: k.size]


def rows(rng: np.random.Generator, k: np.ndarray, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """Plant and controller rows for samples k, every column the metrics read filled, some negative lateness,
    overruns, latencies of -1 (no echo), saturated commands."""
    n = k.size
    plant, ctrl = np.zeros((n, len(PLANT_COLUMNS))), np.zeros((n, len(CONTROLLER_COLUMNS)))
    plant[:, 0] = ctrl[:, 0] = k
    ref = reference(rng, k, kind)
    x = ref + rng.normal(0.0, 1e-4, n)
    plant[:, PLANT["x"]] = x
    ctrl[:, CONTROLLER["x_ref"]] = ref
    ctrl[:, CONTROLLER["y_lvdt"]] = x + rng.normal(0.0, 2e-5, n)
    ctrl[:, CONTROLLER["motor_cmd"]] = np.clip(rng.normal(0.0, 150.0, n), -OMEGA, OMEGA)
    plant[:, PLANT["lateness_us"]] = rng.lognormal(3.0, 1.0, n) - 5.0 + 900.0 * (rng.random(n) < 0.003)
    plant[:, PLANT["compute_us"]] = rng.lognormal(2.0, 0.5, n)
    plant[:, PLANT["latency_us"]] = np.where(rng.random(n) < 0.05, -1.0, rng.lognormal(5.0, 0.3, n))
    ctrl[:, CONTROLLER["lateness_us"]] = rng.exponential(20.0, n)
    ctrl[:, CONTROLLER["compute_us"]] = rng.lognormal(1.5, 0.5, n)
    return plant, ctrl


def telemetry(seed: int, n: int, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """A run from sample 100 with rows lost on either side and a block of samples neither recorded."""
    rng = np.random.default_rng(seed)
    plant, ctrl = rows(rng, np.arange(100, 100 + n, dtype=float), kind)
    hole = (plant[:, 0] >= 100 + n // 3) & (plant[:, 0] < 100 + n // 3 + 57)
    return plant[(rng.random(n) > 0.01) & ~hole], ctrl[(rng.random(n) > 0.01) & ~hole]


def streamed(plant: np.ndarray, ctrl: np.ndarray, cuts: Any, mode: str, kind: str, **kw: Any) -> dict[str, Any]:
    """The accumulator's dict for the joined rows cut at `cuts` (a cut repeated: an empty chunk)."""
    acc = Accumulator(PERIOD, TRANSIENT_S, mode, OMEGA, kind, **kw)
    k, p, c = joined(plant, ctrl)
    bounds = [0, *sorted(int(x) for x in cuts), k.size]
    for a, b in zip(bounds[:-1], bounds[1:]):
        acc.add(k[a:b], p[a:b], c[a:b])
    return acc.result(plant.shape[0], ctrl.shape[0])


def assert_same(got: dict[str, Any], want: dict[str, Any]) -> None:
    assert list(got) == list(want)  # the same keys in the same order
    for name, w in want.items():
        if "_rms_" in name:
            assert got[name] == pytest.approx(w, rel=RMS_REL, abs=0.0), name
        else:
            assert got[name] == w, name


def plateau_edges(plant: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
    """Where the settled flags of the joined reference change (the first sample of each run)."""
    ref = joined(plant, ctrl)[2][:, CONTROLLER["x_ref"]]
    return np.flatnonzero(np.diff((np.abs(np.gradient(ref)) < 1e-9).astype(np.int8))) + 1


@pytest.mark.parametrize("kind", ["sine", "square"])
@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_compute_gives_what_it_gave_before_the_accumulator(kind, mode):
    plant, ctrl = telemetry(1, 20_000, kind)
    m = compute(plant, ctrl, PERIOD, TRANSIENT_S, mode, OMEGA, kind)
    assert list(m) == list(before := _before(plant, ctrl, PERIOD, TRANSIENT_S, mode, OMEGA, kind))
    assert m == before  # bit for bit, the RMS too: one chunk sums as np.mean does
    assert m["samples_missing"] > 57 and m["saturation_time_s"] > 0 and m["joined_rows"] < 20_000
    if kind == "square":
        assert m["steady_state_rms_m"] > 0
        k, p, c = joined(plant, ctrl)
        e, ref = p[:, PLANT["x"]] - c[:, CONTROLLER["x_ref"]], c[:, CONTROLLER["x_ref"]]
        assert steady_state((k - k[0]) * PERIOD, e, ref) == _steady_before(e, ref)  # bench/cli/reproduce.py's use
    if mode == "realtime":
        assert m["plant_overrun_cycles"] > 0 and m["plant_lateness_p50_us"] != m["plant_lateness_max_us"]
    k_first = float(joined(plant, ctrl)[0][0])
    assert compute(plant, ctrl, PERIOD, TRANSIENT_S, mode, OMEGA, kind, k_start=k_first - 250) == _before(
        plant, ctrl, PERIOD, TRANSIENT_S, mode, OMEGA, kind, k_start=k_first - 250)


@pytest.mark.parametrize("kind", ["sine", "square"])
@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_chunks_cut_at_random_points_give_computes_dict(kind, mode):
    plant, ctrl = telemetry(2, 20_000, kind)
    want = compute(plant, ctrl, PERIOD, TRANSIENT_S, mode, OMEGA, kind)
    rng = np.random.default_rng(3)
    n = want["joined_rows"]
    for _ in range(5):
        cuts = rng.integers(0, n + 1, size=rng.integers(1, 200))
        cuts = np.concatenate([cuts, cuts[:5]])  # repeated cuts: empty chunks
        assert_same(streamed(plant, ctrl, cuts, mode, kind), want)
    ks = float(joined(plant, ctrl)[0][0]) - 250
    assert_same(streamed(plant, ctrl, rng.integers(0, n + 1, size=50), mode, kind, k_start=ks),
                compute(plant, ctrl, PERIOD, TRANSIENT_S, mode, OMEGA, kind, k_start=ks))


@pytest.mark.parametrize("kind", ["sine", "square"])
@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_single_rows_and_empty_chunks_give_computes_dict(kind, mode):
    plant, ctrl = telemetry(4, 3_000, kind)
    want = compute(plant, ctrl, PERIOD, TRANSIENT_S, mode, OMEGA, kind)
    n = want["joined_rows"]
    every = np.arange(n + 1)
    assert_same(streamed(plant, ctrl, np.concatenate([every, every[::7], [0, 0, n, n]]), mode, kind), want)


def test_chunks_cut_at_plateau_edges_and_inside_plateaus_give_the_same_steady_state():
    plant, ctrl = telemetry(5, 20_000, "square")
    want = compute(plant, ctrl, PERIOD, TRANSIENT_S, "realtime", OMEGA, "square")
    edges = plateau_edges(plant, ctrl)
    assert edges.size > 100
    n = want["joined_rows"]
    middles = (edges[:-1] + edges[1:]) // 2
    for cuts in (edges, edges - 1, edges + 1, edges - 2, np.concatenate([edges - 1, edges, edges + 1]), middles,
                 [1], [2], [1, 2], [n - 1], [n - 2], [n - 2, n - 1]):
        got = streamed(plant, ctrl, np.clip(cuts, 0, n), "realtime", "square")
        assert_same(got, want)
        assert got["steady_state_max_m"] == want["steady_state_max_m"]


def test_a_plateau_through_the_end_and_a_reference_settled_from_the_first_sample():
    """The run's first and last plateaus touch its ends (one-sided gradients there), one is open when it ends."""
    rng = np.random.default_rng(6)
    k = np.arange(0, 400, dtype=float)
    plant, ctrl = rows(rng, k, "sine")
    ctrl[:, CONTROLLER["x_ref"]] = np.where(k < 150, 0.01, -0.01)
    plant[:, PLANT["x"]] = ctrl[:, CONTROLLER["x_ref"]] + rng.normal(0, 1e-4, k.size)
    want = compute(plant, ctrl, PERIOD, 0.05, "lockstep", OMEGA, "square")
    assert want == _before(plant, ctrl, PERIOD, 0.05, "lockstep", OMEGA, "square")
    for cuts in ([1], [399], [148, 149, 150, 151], range(0, 401, 3), range(400)):
        acc = Accumulator(PERIOD, 0.05, "lockstep", OMEGA, "square")
        bounds = [0, *cuts, 400]
        kk, p, c = joined(plant, ctrl)
        for a, b in zip(bounds[:-1], bounds[1:]):
            acc.add(kk[a:b], p[a:b], c[a:b])
        assert_same(acc.result(400, 400), want)


def test_what_a_short_run_does_not_measure_is_said_the_same_way():
    plant, ctrl = telemetry(7, 300, "square")  # 0.3 s, all inside the 0.5 s transient
    want = compute(plant, ctrl, PERIOD, TRANSIENT_S, "realtime", OMEGA, "square")
    assert "tracking_rms_after_transient_m" in want[NOT_MEASURED_KEY]
    assert want == _before(plant, ctrl, PERIOD, TRANSIENT_S, "realtime", OMEGA, "square")
    assert_same(streamed(plant, ctrl, [5, 5, 100, 101], "realtime", "square"), want)
    apart = ctrl.copy()
    apart[:, 0] += 10_000  # no sample both sides recorded
    none = compute(plant, apart, PERIOD, TRANSIENT_S, "realtime", OMEGA, "square")
    assert none == _before(plant, apart, PERIOD, TRANSIENT_S, "realtime", OMEGA, "square")
    assert none[NOT_MEASURED_KEY] == {"*": "no sample was recorded by both the plant and the controller"}
    assert_same(streamed(plant, apart, [], "realtime", "square"), none)


def test_one_joined_sample_has_no_plateau():
    """np.gradient needs two samples: compute raised on a one-sample square run before; no plateau now."""
    plant, ctrl = rows(np.random.default_rng(8), np.array([100.0]), "square")
    with pytest.raises(ValueError, match="too small to calculate a numerical gradient"):
        _before(plant, ctrl, PERIOD, TRANSIENT_S, "lockstep", OMEGA, "square")
    m = compute(plant, ctrl, PERIOD, TRANSIENT_S, "lockstep", OMEGA, "square")
    assert m["joined_rows"] == 1 and "steady_state_rms_m" not in m
    assert_same(streamed(plant, ctrl, [0, 1], "lockstep", "square"), m)


def test_chunks_out_of_order_or_overlapping_are_refused():
    plant, ctrl = rows(np.random.default_rng(9), np.arange(100, 200, dtype=float), "sine")
    k, p, c = joined(plant, ctrl)
    acc = Accumulator(PERIOD, TRANSIENT_S, "lockstep", OMEGA, "sine")
    acc.add(k[:50], p[:50], c[:50])
    with pytest.raises(ChunkError, match=r"expected increasing samples after 1\d\d\.0, got a chunk of"):
        acc.add(k[40:60], p[40:60], c[40:60])
    with pytest.raises(ChunkError, match="expected as many plant and controller rows as samples, got 10 samples, 10 plant"
                                         " and 9 controller rows"):
        acc.add(k[50:60], p[50:60], c[50:59])
    assert issubclass(ChunkError, BenchError)


def resolution(v: np.ndarray) -> np.ndarray:
    """Distribution's stated resolution at values v: 0.05 us below 104.8576 ms, 2**-11 of the value beyond."""
    return np.maximum(0.05, np.abs(v) * 2.0**-11) * (1 + 1e-9) + 1e-9


def assert_within_resolution(d: Distribution, values: np.ndarray, prefix: str) -> None:
    s = np.sort(values)
    got = d.summary(prefix)
    assert got[f"{prefix}_max_us"] == float(np.max(values))  # exact
    for q in (50, 99):
        h = (s.size - 1) * q / 100
        near = s[[int(np.floor(h)), min(int(np.floor(h)) + 1, s.size - 1)]]  # the values it interpolates between
        want = float(np.percentile(values, q))
        assert abs(got[f"{prefix}_p{q}_us"] - want) <= resolution(near).max(), (q, got, want)


def test_percentiles_past_the_exact_buffer_are_within_the_histograms_resolution():
    rng = np.random.default_rng(10)
    n = EXACT_VALUES + 60_000
    body = rng.lognormal(3.0, 1.0, n) - 4.0  # some negative
    tail = np.where(rng.random(n) < 0.03, rng.uniform(1.1e5, 5e7, n), body)  # p99 beyond 104.8576 ms
    for values, prefix in ((body, "body"), (tail, "tail")):
        d = Distribution()
        for part in np.array_split(values, 23):
            d.add(part)
        assert not d.exact and d.n == n
        assert_within_resolution(d, values, prefix)
        assert d.summary(prefix) != {f"{prefix}_p50_us": float(np.percentile(values, 50)),
                                     f"{prefix}_p99_us": float(np.percentile(values, 99)),
                                     f"{prefix}_max_us": float(np.max(values))}  # the histogram answered
    assert np.percentile(tail, 99) > 104_857.6 > np.percentile(body, 99)
    fits = Distribution()
    fits.add(body[:EXACT_VALUES])
    assert fits.exact and fits.summary("x") == {"x_p50_us": float(np.percentile(body[:EXACT_VALUES], 50)),
                                                "x_p99_us": float(np.percentile(body[:EXACT_VALUES], 99)),
                                                "x_max_us": float(np.max(body[:EXACT_VALUES]))}


def test_an_accumulator_past_its_exact_buffer_keeps_every_other_metric_exact():
    plant, ctrl = telemetry(11, 20_000, "square")
    want = compute(plant, ctrl, PERIOD, TRANSIENT_S, "realtime", OMEGA, "square")
    got = streamed(plant, ctrl, np.random.default_rng(12).integers(0, want["joined_rows"], 40), "realtime", "square",
                   exact_values=3_000)
    pct = [n for n in want if n.endswith(("_p50_us", "_p99_us"))]
    assert_same({n: v for n, v in got.items() if n not in pct}, {n: v for n, v in want.items() if n not in pct})
    k, p, c = joined(plant, ctrl)
    lat = p[:, PLANT["latency_us"]]
    for prefix, values in (("plant_lateness", p[:, PLANT["lateness_us"]]), ("latency", lat[lat >= 0]),
                           ("controller_lateness", c[:, CONTROLLER["lateness_us"]]),
                           ("plant_compute", p[:, PLANT["compute_us"]]), ("controller_compute", c[:, CONTROLLER["compute_us"]])):
        d = Distribution(exact_values=3_000)
        d.add(values)
        assert not d.exact and d.summary(prefix) == {n: got[n] for n in got if n.startswith(prefix + "_")}
        assert_within_resolution(d, values, prefix)


def retained_bytes(obj: Any, seen: set[int] | None = None) -> int:
    """Bytes an object keeps: its arrays' (a view counts its base, once) and its other attributes'."""
    seen = set() if seen is None else seen
    while isinstance(obj, np.ndarray) and isinstance(obj.base, np.ndarray):
        obj = obj.base
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, dict):
        return sys.getsizeof(obj) + sum(retained_bytes(v, seen) for v in obj.values())
    if isinstance(obj, list | tuple):
        return sys.getsizeof(obj) + sum(retained_bytes(v, seen) for v in obj)
    if hasattr(obj, "__dict__"):
        return retained_bytes(vars(obj), seen)
    return sys.getsizeof(obj)


def feed(acc: Accumulator, rng: np.random.Generator, first: int, n: int, chunk: int) -> None:
    for a in range(first, first + n, chunk):
        k = np.arange(a, a + chunk, dtype=float)
        p, c = rows(rng, k, "square")
        acc.add(k, p, c)


@pytest.mark.slow
def test_the_state_does_not_grow_with_the_number_of_rows():
    chunk = 50_000
    rng = np.random.default_rng(13)
    acc = Accumulator(PERIOD, TRANSIENT_S, "realtime", OMEGA, "square")
    feed(acc, rng, 0, 1_500_000, chunk)  # past the exact buffers: every distribution a histogram
    early = retained_bytes(acc)
    feed(acc, rng, 1_500_000, 3_500_000, chunk)
    late = retained_bytes(acc)
    assert acc.n == 5_000_000
    fixed = 5 * 2 * Distribution.NBINS * 8  # five distributions, both signs' counts
    assert late <= fixed + 8 * 8 * chunk  # plus a few chunks' worth of floats
    assert late <= early + 8 * 4 * chunk  # what varies: the open plateau, the quarters closed by the last chunk
    m = acc.result(acc.n, acc.n)
    assert m["joined_rows"] == 5_000_000 and m["samples_missing"] == 0 and m["steady_state_rms_m"] > 0
    # the measure sees growth: percentiles kept exact hold every value
    exact = Accumulator(PERIOD, TRANSIENT_S, "realtime", OMEGA, "square", exact_values=None)
    feed(exact, rng, 0, 200_000, chunk)
    small = retained_bytes(exact)
    feed(exact, rng, 200_000, 200_000, chunk)
    assert retained_bytes(exact) >= small + 5 * 8 * 190_000
