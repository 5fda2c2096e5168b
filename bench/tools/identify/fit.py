"""Output-error fit of the plant's uncertain parameters, with intervals that say how sure it is.

Each residual evaluation simulates every log's fit window with the plant's own kernel (one
compiled call per log). Positive parameters are fitted as ln(value / starting value), so an
interval is a factor either side; the LVDT offset in units of 10 um. The channels (LVDT, chamber
pressures, motor speed) are weighted by their residual standard deviation times the square root
of the residual's integrated autocorrelation time: an autocorrelated residual carries fewer
independent samples than it has. Intervals (95%: 1.96 sd) come from the Newey-West sandwich
covariance at the solution (stats.py), which also holds when a model error correlates with the
sensitivities, and never narrower than the white-residual Gauss-Newton one.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from bench.tools.identify import kernel
from bench.tools.identify.errors import IdentifyError
from bench.tools.identify.logs import IdLog
from bench.tools.identify.stats import HAC_LAGS, autocorrelation_time, expected_reading, hac_covariance
from plant_emulator.params import PlantParams

FITTABLE = ("fc", "fs", "vs", "mu", "sigma0", "sigma1", "beta", "leak", "motor_tau", "lvdt_offset")
# without pressures, fc and mu stand in for the oil compliance's deflection (static and viscous friction over
# the oil's stiffness: the viscous part looks exactly like a lag): fitted as proxies at the base bulk
# modulus, so the lag and the offset are not biased by them, and never reported as identified
FREE_LVDT_ONLY = ("motor_tau", "lvdt_offset", "fc", "mu")
NEEDS_PRESSURES = ("fc", "fs", "vs", "mu", "sigma0", "sigma1", "beta", "leak")
FREE_WITH_PRESSURES = ("fc", "fs", "vs", "mu", "sigma0", "sigma1", "beta", "leak", "motor_tau", "lvdt_offset")
OFFSET_UNIT = 1e-5  # m per unit of the fitted offset
BOUND = math.log(10.0)  # a positive parameter stays within 10x of its starting value
IDENTIFIED_FACTOR = 1.5  # identified: the 95% interval lies within /1.5 .. x1.5 of the estimate
IDENTIFIED_OFFSET_M = 5e-6
STRONG_CORRELATION = 0.95
Z95 = 1.959963984540054
SIGMA0 = {"y": 1e-6, "p": 2e3, "w": 1e-2}  # starting weights: the realistic preset's sensors
EXCITES = {
    "fc": "pressures through the friction sweeps (plans/identify-friction-*.toml)",
    "fs": "pressures through slow and fast friction sweeps (below and above the Stribeck velocity)",
    "vs": "pressures at constant speeds around the Stribeck velocity (identify-friction-*.toml)",
    "mu": "pressures at the fast friction sweep's speed (identify-friction-fast.toml)",
    "sigma0": "pressures through slow reversals (presliding travel of about 0.1 mm, identify-friction-slow.toml)",
    "sigma1": "the hydraulic mode (about 1.2 kHz): pressures sampled at 5 kHz or more; no shipped plan",
    "beta": "pressures with the LVDT through reversals and steps (the oil compliance, identify-steps.toml)",
    "leak": "a held load for minutes (pressure decay with the motor stopped); no shipped plan",
    "motor_tau": "steps or the chirp (identify-steps.toml, identify-chirp.toml); the motor speed feedback pins it",
    "lvdt_offset": "a known start position (--start-position)",
}


@dataclass(frozen=True)
class FitSettings:
    free: tuple[str, ...] | None = None  # None: by what the logs carry
    holdout: float = 0.25  # the tail of each log kept out of the fit
    delay: int | None = None  # None: the best of 0..MAX_DELAY samples
    substeps: int = 10
    start_position_m: float = 0.0
    use_speed: bool = True
    max_nfev: int = 60  # iterations of each stage
    restarts: bool = True  # start again elsewhere when the residual stays above its floor (RESTARTS)


MAX_DELAY = 2


@dataclass
class Estimate:
    name: str
    start: float
    value: float
    low: float
    high: float
    identified: bool
    correlated_with: list[str] = field(default_factory=list)
    proxy: bool = False  # fitted without the pressures it needs: a stand-in, not the plant's value
    spread: float = 0.0  # standard deviation in the fit's units (ln factor; 10 um for the offset)

    def interval(self, z: float) -> tuple[float, float]:
        """The interval of z standard deviations (1.96: 95%)."""
        if self.name == "lvdt_offset":
            return self.value - z * self.spread * OFFSET_UNIT, self.value + z * self.spread * OFFSET_UNIT
        f = math.exp(min(z * self.spread, 50.0))
        return self.value / f, self.value * f


@dataclass
class Validation:
    source: str
    held_out: bool  # the tail of a fitted log (else a --validate log)
    samples: int
    fit_pct: float  # normalised RMS fit: 100 (1 - |y - yhat| / |y - mean y|)
    rms_um: float


@dataclass
class IdResult:
    estimates: list[Estimate]
    correlation: np.ndarray
    delay: int
    plant: PlantParams  # the base with every fitted value
    validation: list[Validation]
    fit_rms_um: float
    channels: dict[str, dict[str, float]]  # per channel: sigma, tau (autocorrelation time)
    simulations: int
    seconds: float
    sources: list[str]
    traces: list[dict[str, Any]]  # per log: measured and simulated series, for the report
    warnings: list[str] = field(default_factory=list)  # why the estimates may not be trusted

    def by_name(self) -> dict[str, Estimate]:
        return {e.name: e for e in self.estimates}


def default_free(logs: list[IdLog]) -> tuple[str, ...]:
    return FREE_WITH_PRESSURES if all(lg.has_pressures for lg in logs) else FREE_LVDT_ONLY


def _get(p: PlantParams, name: str) -> float:
    return p.sensors.lvdt_offset_m if name == "lvdt_offset" else float(getattr(p, name))


def with_values(p: PlantParams, values: dict[str, float]) -> PlantParams:
    plant = {k: v for k, v in values.items() if k != "lvdt_offset"}
    out = dataclasses.replace(p, **plant)
    if "lvdt_offset" in values:
        out = dataclasses.replace(out, sensors=dataclasses.replace(p.sensors, lvdt_offset_m=values["lvdt_offset"]))
    return out


class _Problem:
    """The residual function over all logs' fit windows; counts its simulations."""

    def __init__(self, logs: list[IdLog], base: PlantParams, free: tuple[str, ...], s: FitSettings) -> None:
        self.logs, self.base, self.free, self.s = logs, base, free, s
        self.start = np.array([_get(base, n) for n in free])
        self.weights = {c: 1.0 / v for c, v in SIGMA0.items()}
        # each log's initial chamber pressures (a nuisance pair after the free parameters, in kPa from
        # the first logged value: that value's noise would otherwise bias the fit for the whole log)
        self.p0 = [(_first(lg.pa, base.p0), _first(lg.pb, base.p0)) for lg in logs]
        self.p0_at = {}
        for i, lg in enumerate(logs):
            if lg.pa is not None:
                self.p0_at[i] = len(free) + 2 * len(self.p0_at)
        self.size = len(free) + 2 * len(self.p0_at)
        self.delay = s.delay or 0
        self.sims = 0
        self.converged = True
        self.blocks: list[int] = []  # rows per channel in the residual vector

    def values(self, theta: np.ndarray) -> dict[str, float]:
        return {n: (self.start[i] + th * OFFSET_UNIT if n == "lvdt_offset" else self.start[i] * math.exp(th))
                for i, (n, th) in enumerate(zip(self.free, theta[: len(self.free)], strict=True))}

    def run(self, theta: np.ndarray, lg: IdLog, i: int) -> tuple[np.ndarray, float]:
        """The simulated (n, 4) outputs for the i-th log (or its whole length) and the LVDT offset."""
        p = with_values(self.base, self.values(theta))
        p0a, p0b = self.p0[i] if i >= 0 else (_first(lg.pa, self.base.p0), _first(lg.pb, self.base.p0))
        if i in self.p0_at:
            j = self.p0_at[i]
            p0a, p0b = p0a + 1e3 * theta[j], p0b + 1e3 * theta[j + 1]
        self.sims += 1
        return kernel.simulate(p.as_array(), lg.u, lg.period, self.s.substeps, self.delay, self.s.start_position_m,
                               p0a, p0b), p.sensors.lvdt_offset_m

    def channels(self, theta: np.ndarray, logs: list[IdLog] | None = None) -> dict[str, np.ndarray]:
        """Unweighted residuals per channel, all logs concatenated."""
        out: dict[str, list[np.ndarray]] = {"y": [], "p": [], "w": []}
        for i, lg in enumerate(logs or self.logs):
            sim, off = self.run(theta, lg, i)
            out["y"].append(lg.y - self.reading(sim[:, 0] + off))
            if lg.pa is not None and lg.pb is not None:
                m = ~np.isnan(lg.pa)
                out["p"].append(np.concatenate([lg.pa[m] - sim[m, 1], lg.pb[m] - sim[m, 2]]))
            if lg.w is not None and self.s.use_speed:
                m = ~np.isnan(lg.w)
                out["w"].append(lg.w[m] - sim[m, 3])
        return {c: np.concatenate(v) for c, v in out.items() if v}

    def reading(self, x: np.ndarray) -> np.ndarray:
        """What the LVDT reads on average at true reading x (its datasheet's noise and resolution)."""
        return expected_reading(x, self.base.sensors.lvdt_noise_m, self.base.sensors.lvdt_resolution_m)

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        ch = self.channels(theta)
        self.blocks = [ch[c].size for c in ch]
        return np.concatenate([ch[c] * self.weights[c] for c in ch])


def _first(x: np.ndarray | None, default: float) -> float:
    if x is None or not np.any(~np.isnan(x)):
        return default
    return float(x[np.flatnonzero(~np.isnan(x))[0]])


def fit(logs: list[IdLog], base: PlantParams, settings: FitSettings | None = None,
        validate: list[IdLog] | None = None) -> IdResult:
    """Fit `settings.free` (default: by what the logs carry) on each log's head; validate on its tail."""
    s = settings or FitSettings()
    t0 = time.perf_counter()
    free = s.free or default_free(logs)
    unknown = [n for n in free if n not in FITTABLE]
    if unknown:
        raise IdentifyError(f"--free: expected names among {list(FITTABLE)}, got {unknown}")
    if any(n in ("fc", "fs", "vs", "mu", "sigma0", "sigma1", "beta", "leak") and _get(base, n) <= 0 for n in free):
        raise IdentifyError("base preset: a parameter to fit is zero; expected a positive starting value")
    if "motor_tau" in free and base.motor_tau <= 0:
        raise IdentifyError("base preset: motor_tau = 0 (ideal motor); expected a positive starting value to fit")
    heads = logs if validate else [lg.window(0, int(lg.n * (1.0 - s.holdout))) for lg in logs]
    prob = _Problem(heads, base, free, s)
    # a coarse fit on the first quarter of each window (a quarter of the cost per simulation) finds the
    # delay and comes near; the full windows, reweighted by their residuals, finish it
    coarse = _Problem([lg.window(0, max(lg.n // 4, min(lg.n, 2000))) for lg in heads], base, free, s)
    coarse.delay = s.delay if s.delay is not None else _best_delay(coarse)
    lo = np.array([-1e3 if n == "lvdt_offset" else -BOUND for n in free] + [-1e3] * (prob.size - len(free)))
    prob.delay = coarse.delay
    opt, stats = _two_stage(prob, coarse, np.zeros(prob.size), lo, s)
    best = (_misfit(prob, opt.x), opt, stats, dict(prob.weights))
    for name, step in RESTARTS:  # the Stribeck curve has local minima: start again elsewhere if the fit failed
        if not s.restarts or not all(lg.has_pressures for lg in heads) or not _floor_warnings(prob, best[1].x):
            break
        if name not in free:
            continue
        theta = np.zeros(prob.size)
        theta[free.index(name)] = step
        prob.weights = {c: 1.0 / v for c, v in SIGMA0.items()}
        other, other_stats = _two_stage(prob, coarse, theta, lo, s)
        if _misfit(prob, other.x) < best[0]:
            best = (_misfit(prob, other.x), other, other_stats, dict(prob.weights))
    _, opt, stats, prob.weights = best
    prob.sims += round(coarse.sims * sum(lg.n for lg in coarse.logs) / sum(lg.n for lg in heads))
    warnings = [] if opt.status > 0 else [f"the fit stopped at its iteration limit ({s.max_nfev}) before converging"]
    warnings += _floor_warnings(prob, opt.x)
    estimates, corr = _intervals(prob, opt)
    if not all(lg.has_pressures for lg in logs):
        for e in estimates:
            if e.name in NEEDS_PRESSURES:
                e.identified, e.proxy = False, True
    plant = with_values(base, {e.name: e.value for e in estimates})
    validation = _validate(prob, opt.x, logs, heads, validate)
    traces = _traces(prob, opt.x, validate or logs, not validate)
    y_fit = prob.channels(opt.x)["y"]
    return IdResult(estimates, corr, prob.delay, plant, validation, float(np.sqrt(np.mean(y_fit**2)) * 1e6), stats,
                    prob.sims, time.perf_counter() - t0, [lg.source for lg in logs], traces, warnings)


RESTARTS = (("vs", math.log(2.0)), ("vs", -math.log(2.0)), ("mu", -math.log(2.0)))


def _two_stage(prob: _Problem, coarse: _Problem, theta: np.ndarray, lo: np.ndarray, s: FitSettings) -> tuple[Any, Any]:
    """The coarse fit from theta, then the full windows reweighted by its residuals."""
    coarse.weights = dict(prob.weights)
    opt = _solve(coarse, theta, lo, s)
    stats = _reweight(prob, opt.x)
    opt = _solve(prob, opt.x, lo, s)
    return opt, stats


def _solve(prob: _Problem, theta: np.ndarray, lo: np.ndarray, s: FitSettings) -> Any:
    return least_squares(prob.residuals, theta, bounds=(lo, -lo), diff_step=1e-4, max_nfev=s.max_nfev, x_scale="jac",
                         ftol=1e-6, xtol=1e-6)


def _best_delay(prob: _Problem) -> int:
    """The command delay (whole samples) whose quick fit of the lag and offset alone costs least: a
    delay and the motor lag look alike at low frequency, so each delay gets its own lag first."""
    quick = [n for n in ("motor_tau", "lvdt_offset") if n in prob.free]
    costs = []
    for d in range(MAX_DELAY + 1):
        prob.delay = d
        sub = _Problem(prob.logs, prob.base, tuple(quick), prob.s)
        sub.delay = d
        if quick:
            opt = least_squares(sub.residuals, np.zeros(sub.size), diff_step=1e-4, max_nfev=12, xtol=1e-4)
            costs.append(float(opt.cost))
        else:
            costs.append(float(np.sum(sub.residuals(np.zeros(sub.size)) ** 2)))
        prob.sims += sub.sims
    return int(np.argmin(costs))


FLOOR_FACTOR = 1.5
FLOOR_FACTOR_LVDT_ONLY = 2.5


def _floors(prob: _Problem) -> dict[str, float]:
    """Each channel's residual floor: its sensor's noise and quantisation (the base preset's datasheet)."""
    sp = prob.base.sensors
    return {"y": math.hypot(sp.lvdt_noise_m, sp.lvdt_resolution_m / math.sqrt(12)),
            "p": math.hypot(sp.pressure_noise_pa, sp.pressure_resolution_pa / math.sqrt(12))}


def _misfit(prob: _Problem, theta: np.ndarray) -> float:
    """Residual variance over the floor's, summed over the LVDT and the pressures: comparable across
    fits whatever weights each ended with."""
    floors = _floors(prob)
    return sum(float(np.var(r)) / floors[c] ** 2 for c, r in prob.channels(theta).items() if floors.get(c, 0.0) > 0)


def _floor_warnings(prob: _Problem, theta: np.ndarray) -> list[str]:
    """A channel whose residual stays well above its floor was not fitted: a local minimum, or a
    plant the model does not describe."""
    floors = _floors(prob)
    # without pressures the friction's compliance deflection has only stand-ins, which leave up to about
    # twice the floor (known-truth draws: 1.0-1.8x) without biasing the lag or the offset
    factor = FLOOR_FACTOR if all(lg.has_pressures for lg in prob.logs) else FLOOR_FACTOR_LVDT_ONLY
    out = []
    for c, r in prob.channels(theta).items():
        floor = floors.get(c, 0.0)
        sd = float(np.std(r))
        if floor > 0 and sd > factor * floor:
            out.append(f"the {'LVDT' if c == 'y' else 'pressure'} residual ({sd:.3g}) is {sd / floor:.1f}x its sensor's "
                       f"noise and quantisation ({floor:.3g}): a local minimum or a plant the model does not "
                       f"describe; the intervals assume neither")
    return out


def _reweight(prob: _Problem, theta: np.ndarray) -> dict[str, dict[str, float]]:
    """Each channel's weight from its residual at the first solution: 1 / (sd sqrt(tau))."""
    stats = {}
    for c, r in prob.channels(theta).items():
        sd = float(np.std(r)) or SIGMA0[c]
        tau = autocorrelation_time(r)
        prob.weights[c] = 1.0 / (sd * math.sqrt(tau))
        stats[c] = {"sd": sd, "tau": tau}
    return stats


def _intervals(prob: _Problem, opt: Any) -> tuple[list[Estimate], np.ndarray]:
    jac, r = np.asarray(opt.jac), np.asarray(opt.fun)
    prob.residuals(opt.x)  # the blocks of this solution
    k = len(prob.free)
    m = jac.shape[0]
    s2 = float(np.sum(r**2)) / max(m - jac.shape[1], 1)
    cov = hac_covariance(jac, r, prob.blocks, HAC_LAGS)[:k, :k]
    hac_sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    # never narrower than the white-residual interval (a short log's lag sums can come out small)
    sd = np.maximum(hac_sd, np.sqrt(np.maximum(np.diag(np.linalg.pinv(jac.T @ jac) * s2)[:k], 0.0)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.clip(np.nan_to_num(cov / np.outer(hac_sd, hac_sd)), -1.0, 1.0)
    np.fill_diagonal(corr, 1.0)
    values = prob.values(opt.x)
    out = []
    for i, n in enumerate(prob.free):
        v = values[n]
        e = Estimate(n, float(prob.start[i]), float(v), 0.0, 0.0, False, spread=float(sd[i]))
        e.low, e.high = e.interval(Z95)
        e.identified = bool(sd[i] > 0 and (e.high - e.low < 2 * IDENTIFIED_OFFSET_M if n == "lvdt_offset"
                                           else e.high / e.value < IDENTIFIED_FACTOR))
        e.correlated_with = [prob.free[j] for j in range(k) if j != i and abs(corr[i, j]) > STRONG_CORRELATION]
        out.append(e)
    return out, corr


def fit_figures(y: np.ndarray, yhat: np.ndarray) -> tuple[float, float]:
    """(normalised RMS fit %, residual RMS um)."""
    e = y - yhat
    den = float(np.linalg.norm(y - y.mean()))
    return (100.0 * (1.0 - float(np.linalg.norm(e)) / den) if den > 0 else float("nan"),
            float(np.sqrt(np.mean(e * e))) * 1e6)


def _validate(prob: _Problem, theta: np.ndarray, logs: list[IdLog], heads: list[IdLog],
              validate: list[IdLog] | None) -> list[Validation]:
    out = []
    for i, (lg, head) in enumerate(zip(validate or logs, validate or heads, strict=True)):
        sim, off = prob.run(theta, lg, i if not validate else -1)
        a = 0 if validate else head.n
        pct, rms = fit_figures(lg.y[a:], prob.reading(sim[a:, 0] + off))
        out.append(Validation(lg.source, not validate, lg.n - a, pct, rms))
    return out


def _traces(prob: _Problem, theta: np.ndarray, logs: list[IdLog], held: bool) -> list[dict[str, Any]]:
    out = []
    for i, lg in enumerate(logs):
        sim, off = prob.run(theta, lg, i if held else -1)
        out.append({"source": lg.source, "period": lg.period, "y": lg.y, "y_fit": prob.reading(sim[:, 0] + off),
                    "pa": lg.pa, "pb": lg.pb, "pa_fit": sim[:, 1], "pb_fit": sim[:, 2], "w": lg.w, "w_fit": sim[:, 3],
                    "held_out_from": prob.logs[i].n if held else 0})
    return out
