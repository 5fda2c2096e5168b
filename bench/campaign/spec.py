"""The campaign file: a plan (or several cases) plus what varies, validated whole before anything runs.

Every error names the field path, what was expected and what came. A valid file resolves into a
frozen `Campaign` whose `to_dict` goes into the campaign folder, so `--resume` needs the folder
alone and every row is reproducible from it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.campaign.errors import CampaignError
from bench.campaign.variables import Variable, check_table, check_values, parse_vary
from bench.core import names as path_names
from bench.errors import PlanError
from bench.judging.criteria import Criterion
from bench.plans import plan as plan_mod

# What the compiled in-process path measures (bench.judging.metrics.compute on its telemetry): no bus,
# no events, no streamed demand, so no latency, lateness, frames or fault-reaction metrics.
INPROCESS_METRICS = {
    "tracking_rms_m": "m", "tracking_max_m": "m", "tracking_rms_after_transient_m": "m",
    "tracking_max_after_transient_m": "m", "tracking_rms_lvdt_m": "m", "control_effort_rms_rad_s": "rad/s",
    "saturation_time_s": "s",
}  # fmt: skip
SQUARE_METRICS = {"steady_state_rms_m": "m", "steady_state_max_m": "m"}  # only with a square reference

STATISTICS = ("yield", "p50", "p95", "max", "mean")
GRID_MODES = ("product", "one-at-a-time")
MAX_RUNS = 1_000_000

_TOP = {"name": str, "description": str, "seed": int, "runs": int, "duration_s": float, "plan": str, "case": list,
        "criteria": list, "campaign_criteria": list, "vary": dict, "grid_mode": str, "worst": int, "rank_by": str,
        "compare_to": str}
_CASE = {"name": str, "plan": str, "criteria": list, "description": str}
_CCRIT = {"statistic": str, "metric": str, "min": float, "max": float, "description": str}


@dataclass(frozen=True)
class CampaignCriterion:
    """A limit on the whole campaign (or on each case): yield, or a statistic of a metric."""

    statistic: str  # one of STATISTICS
    metric: str = ""  # none for yield
    min: float | None = None
    max: float | None = None
    description: str = ""

    @property
    def label(self) -> str:
        return "yield" if self.statistic == "yield" else f"{self.statistic}({self.metric})"

    def as_criterion(self) -> Criterion:
        return Criterion(metric=self.label, min=self.min, max=self.max, description=self.description)


@dataclass(frozen=True)
class Case:
    """One plan of the campaign, with the per-run criteria its runs are judged by."""

    name: str
    plan: dict[str, Any]  # Plan.to_dict() of the resolved plan (kept, so a folder resumes without the plans/ dir)
    criteria: tuple[Criterion, ...]

    def load_plan(self) -> plan_mod.Plan:
        return plan_mod.from_dict(self.plan, source=f"case {self.name}")


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    seed: int
    runs: int  # draws per case and grid point
    duration_s: float
    cases: tuple[Case, ...]
    variables: tuple[Variable, ...]
    grid_mode: str = "product"
    campaign_criteria: tuple[CampaignCriterion, ...] = ()
    worst: int = 5
    rank_by: str = ""  # "": each case by its first criterion's metric
    compare_to: str = ""  # a case name: other cases' rank_by metric as a change from it, draw by draw
    source: str = ""
    metrics: tuple[str, ...] = field(default=())

    @property
    def distributions(self) -> tuple[Variable, ...]:
        return tuple(sorted((v for v in self.variables if v.dist != "grid"), key=lambda v: v.name))

    @property
    def grids(self) -> tuple[Variable, ...]:
        return tuple(v for v in self.variables if v.dist == "grid")

    def grid_points(self) -> list[dict[str, Any]]:
        """Product: every combination. One at a time: the plan's point, then each value of each grid alone."""
        grids = self.grids
        if not grids:
            return [{}]
        if self.grid_mode == "one-at-a-time":
            return [{}] + [{g.name: v} for g in grids for v in g.grid]
        return [dict(zip([g.name for g in grids], combo)) for combo in itertools.product(*(g.grid for g in grids))]

    def case(self, name: str) -> Case:
        return next(x for x in self.cases if x.name == name)

    def key_metric(self, case: str) -> str:
        """The metric a case's runs are ranked and compared by: rank_by, else its first criterion's."""
        return self.rank_by or self.case(case).criteria[0].metric

    def badness(self, row: dict[str, Any]) -> float:
        """How far a run is from its key criterion's limit, comparable across cases: value / max (or min / value)."""
        m = self.key_metric(row["case"])
        v = row.get(m)
        if v is None or not math.isfinite(v):
            return math.inf
        crit = next((c for c in self.case(row["case"]).criteria if c.metric == m), None)
        if crit is None or (crit.max is None and crit.min is None):
            return v
        if crit.max is not None:
            return v / crit.max if crit.max else v
        return crit.min / v if v else math.inf

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def with_runs(self, runs: int) -> Campaign:
        if not 1 <= runs <= MAX_RUNS:
            raise CampaignError(f"--runs: expected 1 to {MAX_RUNS}, got {runs}")
        return dataclasses.replace(self, runs=runs)


def _plan_path(text: str, base: Path) -> str:
    p = Path(text)
    if p.suffix and not p.is_absolute() and (base / p).is_file():
        return str(base / p)
    return text


def _criteria(data: Any, where: str) -> tuple[Criterion, ...]:
    if not isinstance(data, list):
        raise CampaignError(f"{where}: expected an array of tables, got {data!r}")
    out = []
    for i, c in enumerate(data):
        c = check_table(c, {"metric": str, "min": float, "max": float, "marginal": float, "units": str,
                             "description": str}, f"{where}[{i}]")
        if "metric" not in c or ("min" not in c and "max" not in c):
            raise CampaignError(f"{where}[{i}]: expected a metric and a min or max limit, got {sorted(c)}")
        out.append(Criterion(**{k: (float(v) if k in ("min", "max", "marginal") else v) for k, v in c.items()}))
    return tuple(out)


def _metrics_for(plan: plan_mod.Plan, variables: tuple[Variable, ...]) -> set[str]:
    kinds = next((v.grid for v in variables if v.name == "reference.kind"), (plan.reference.get("kind", "seed"),))
    return set(INPROCESS_METRICS) | (set(SQUARE_METRICS) if all(k == "square" for k in kinds) else set())


def _case(data: Any, where: str, base: Path, default_criteria: tuple[Criterion, ...]) -> tuple[Case, plan_mod.Plan]:
    d = check_table(data, _CASE, where)
    if "plan" not in d:
        raise CampaignError(f"{where}.plan: missing; expected a plan name or a .toml path")
    try:
        plan = plan_mod.load(_plan_path(d["plan"], base))
    except PlanError as exc:
        raise CampaignError(f"{where}.plan: {exc}") from exc
    why = ("events (no bus in-process)" if plan.events else "an external device" if plan.external else
           "a streamed demand" if plan.demand else "the bus gateway" if plan.gateway else "")
    if why:
        raise CampaignError(f"{where}.plan: expected a plan the in-process path can run, got {plan.name!r} with {why}")
    crit = _criteria(d["criteria"], f"{where}.criteria") if "criteria" in d else default_criteria
    if not crit:
        raise CampaignError(f"{where}.criteria: expected per-run criteria here or at the top level (a campaign "
                            "judges by its own, not by the plan's)")
    plan_dict = plan.to_dict()
    plan_dict.pop("resolved")
    return Case(d.get("name", plan.name), plan_dict, crit), plan


def from_dict(data: dict[str, Any], source: str = "<campaign>", base: Path | None = None) -> Campaign:
    base = base or Path.cwd()
    check_table(data, _TOP, source)
    if "name" not in data:
        raise CampaignError(f"{source}: name: missing; expected a string")
    # room for the worst-N plans' names, `<campaign>-worst-N`
    path_names.check(data["name"], f"{source}: name", path_names.MAX_LEN - 16, CampaignError)
    if ("plan" in data) == ("case" in data):
        raise CampaignError(f"{source}: expected exactly one of plan (one plan) or [[case]] (several), got neither or both")
    default_crit = _criteria(data.get("criteria", []), "criteria")
    raw_cases = [{"plan": data["plan"]}] if "plan" in data else data["case"]
    if not raw_cases:
        raise CampaignError("case: expected at least one [[case]]")
    pairs = [_case(c, f"case[{i}]", base, default_crit) for i, c in enumerate(raw_cases)]
    names = [c.name for c, _ in pairs]
    if len(set(names)) != len(names):
        raise CampaignError(f"case: expected distinct case names, got {names}")
    variables = parse_vary(data.get("vary", {}))
    grid_mode = data.get("grid_mode", "product")
    if grid_mode not in GRID_MODES:
        raise CampaignError(f"grid_mode: expected one of {list(GRID_MODES)}, got {grid_mode!r}")
    has_dist = any(v.dist != "grid" for v in variables)
    if has_dist and "runs" not in data:
        raise CampaignError("runs: missing; expected the number of draws (distributions are varied)")
    runs = int(data.get("runs", 1))
    durations = {p.duration_s for _, p in pairs}
    duration = float(data.get("duration_s", max(durations)))
    if not 0 < duration <= 3600:
        raise CampaignError(f"duration_s: expected > 0 and at most 3600 s, got {duration!r}")
    transient = max(p.transient_s for _, p in pairs)
    if duration <= transient:  # the plans' own rule: each run and each worst-N.toml must be a valid plan
        raise CampaignError(f"duration_s: expected longer than the plans' transient_s ({transient:g} s), got {duration:g}")
    for case, plan in pairs:
        check_values(case.name, plan, variables)
    produced = set.intersection(*(_metrics_for(p, variables) for _, p in pairs))
    for case, _ in pairs:
        for c in case.criteria:
            if c.metric not in produced:
                raise CampaignError(f"case {case.name}: criterion metric {c.metric!r}: the in-process path does not "
                                    f"produce it here; expected one of {sorted(produced)}")
    ccrit = []
    for i, c in enumerate(data.get("campaign_criteria", [])):
        c = check_table(c, _CCRIT, f"campaign_criteria[{i}]")
        st = c.get("statistic")
        if st not in STATISTICS:
            raise CampaignError(f"campaign_criteria[{i}].statistic: expected one of {list(STATISTICS)}, got {st!r}")
        if (st == "yield") == ("metric" in c):
            raise CampaignError(f"campaign_criteria[{i}]: expected a metric for {st} (and none for yield), got {sorted(c)}")
        if st != "yield" and c["metric"] not in produced:
            raise CampaignError(f"campaign_criteria[{i}].metric: expected one of {sorted(produced)}, got {c['metric']!r}")
        if "min" not in c and "max" not in c:
            raise CampaignError(f"campaign_criteria[{i}]: expected a min or max limit")
        if st == "yield" and not all(0 <= c.get(k, 0) <= 1 for k in ("min", "max")):
            raise CampaignError(f"campaign_criteria[{i}]: yield is a fraction of runs; expected limits 0 to 1")
        ccrit.append(CampaignCriterion(**{k: (float(v) if k in ("min", "max") else v) for k, v in c.items()}))
    rank_by = data.get("rank_by", "")
    if rank_by and rank_by not in produced:
        raise CampaignError(f"rank_by: expected one of {sorted(produced)}, got {rank_by!r}")
    compare_to = data.get("compare_to", "")
    if compare_to and compare_to not in names:
        raise CampaignError(f"compare_to: expected one of the case names {names}, got {compare_to!r}")
    campaign = Campaign(
        name=data["name"], description=data.get("description", ""), seed=int(data.get("seed", 0)), runs=runs,
        duration_s=duration, cases=tuple(c for c, _ in pairs), variables=variables, grid_mode=grid_mode,
        campaign_criteria=tuple(ccrit), worst=int(data.get("worst", 5)), rank_by=rank_by, compare_to=compare_to,
        source=source, metrics=tuple(m for m in (*INPROCESS_METRICS, *SQUARE_METRICS) if m in produced),
    )  # fmt: skip
    if not 0 <= campaign.worst <= 100:
        raise CampaignError(f"worst: expected 0 to 100 worst runs to keep as plans, got {campaign.worst}")
    campaign.with_runs(runs)  # the bounds on runs
    points = len(campaign.grid_points())
    if len(campaign.cases) * points * runs > MAX_RUNS:
        raise CampaignError(f"runs: expected at most {MAX_RUNS} runs in all, got "
                            f"{len(campaign.cases)} cases x {points} grid points x {runs} draws")
    return campaign


def load(path: str | Path) -> Campaign:
    """A campaign from TOML; plan paths in it are relative to the file, names are from plans/."""
    p = Path(path)
    if not p.exists() and not p.suffix:
        p = plan_mod.PLAN_DIR / "campaigns" / f"{path}.toml"
    if not p.is_file():
        raise CampaignError(f"campaign: expected a .toml file or a name in {plan_mod.PLAN_DIR / 'campaigns'}, got {str(path)!r}")
    return from_dict(parsed(p, tomllib.loads, tomllib.TOMLDecodeError, "TOML"), source=str(p), base=p.parent)


def parsed(path: Path, loads: Callable[[str], Any], decode_error: type[Exception], kind: str) -> Any:
    """The document in `path`, or a CampaignError naming the file and what is wrong in it."""
    try:
        return loads(path.read_text())
    except decode_error as exc:
        raise CampaignError(f"{path}: invalid {kind}: {exc}") from exc


def from_record(data: dict[str, Any]) -> Campaign:
    """The frozen campaign a folder stored (campaign.json's "campaign"), for --resume."""
    try:
        d = dict(data)
        d["cases"] = tuple(Case(c["name"], c["plan"], tuple(Criterion(**x) for x in c["criteria"])) for c in d["cases"])
        d["variables"] = tuple(Variable(**{**v, "grid": tuple(v["grid"])}) for v in d["variables"])
        d["campaign_criteria"] = tuple(CampaignCriterion(**c) for c in d["campaign_criteria"])
        d["metrics"] = tuple(d["metrics"])
        return Campaign(**d)
    except (KeyError, TypeError) as exc:
        raise CampaignError(f"campaign record: expected the campaign a folder stores, got a bad entry ({exc})") from exc
