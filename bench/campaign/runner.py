"""One run of a campaign: a case's plan with the run's values applied, simulated in-process, judged.

This is what the workers execute; it imports nothing of the engines. The metrics are
`bench.judging.metrics.compute` on the simulation laid out as the nodes' telemetry, so a campaign's
metric means exactly what the same metric of a HIL session means.
"""

from __future__ import annotations

import math
import traceback
from typing import Any

import numpy as np

from bench.campaign.sampling import RunSpec
from bench.campaign.spec import Campaign
from bench.campaign.variables import apply
from bench.core.outcomes import CriterionOutcome, RunOutcome, run_outcome
from bench.judging import metrics as metrics_mod
from bench.nodes.inprocess import COL, SimResult, simulate
from bench.plans.plan import Plan
from controller_target.config import ControllerConfig
from controller_target.node import TELEMETRY_COLUMNS as CTRL_COLUMNS
from plant_emulator.node import TELEMETRY_COLUMNS as PLANT_COLUMNS
from plant_emulator.params import PlantParams

# each telemetry column's source column in the simulation; the counter k and the timing columns are
# filled after the gather (one gather is twice as fast as copying column by column)
_TIMING = ("lateness_us", "compute_us", "latency_us")


def _sources(columns: tuple[str, ...]) -> tuple[np.ndarray, list[int]]:
    blank = [i for i, name in enumerate(columns) if name == "k" or name in _TIMING]
    return np.array([0 if i in blank else COL[name] for i, name in enumerate(columns)]), blank


_PLANT_FROM, _PLANT_BLANK = _sources(PLANT_COLUMNS)
_CTRL_FROM, _CTRL_BLANK = _sources(CTRL_COLUMNS)


def telemetry(res: SimResult) -> tuple[np.ndarray, np.ndarray]:
    """The simulation as the plant's and controller's telemetry tables (timing columns zero)."""
    plant = np.take(res.data, _PLANT_FROM, axis=1)  # C-ordered like the nodes' tables (res.data[:, idx] is not)
    ctrl = np.take(res.data, _CTRL_FROM, axis=1)
    plant[:, _PLANT_BLANK] = 0.0
    ctrl[:, _CTRL_BLANK] = 0.0
    plant[:, 0] = ctrl[:, 0] = np.arange(res.data.shape[0], dtype=float)
    return plant, ctrl


def judge(case_criteria: tuple[Any, ...], metrics: dict[str, Any]) -> tuple[RunOutcome, list[CriterionOutcome]]:
    """Per-run verdict in bench.core.outcomes terms: a metric that diverged (NaN) fails, a missing one is not measured."""
    outs = []
    for c in case_criteria:
        v = metrics.get(c.metric)
        if v is None:
            outs.append(CriterionOutcome.NOT_MEASURED)
        elif not math.isfinite(v):
            outs.append(CriterionOutcome.FAIL)
        else:
            outs.append(c.judge(metrics).outcome)
    return run_outcome(outs), outs


def run_one(c: Campaign, spec: RunSpec, plans: dict[int, Plan] | None = None) -> dict[str, Any]:
    """The run's row: run, case, point, draw, seed, the varied values, every metric, verdict, error.

    plans: the cases' plans already loaded (run_batch loads each once per batch, not per run)."""
    case = c.cases[spec.case]
    row: dict[str, Any] = {"run": spec.run, "case": case.name, "point": spec.point, "draw": spec.draw, "seed": spec.seed}
    row.update(spec.values)
    metrics: dict[str, Any] = {}
    error = ""
    try:
        plan = plans.get(spec.case) if plans is not None else None
        if plan is None:
            plan = case.load_plan()
            if plans is not None:
                plans[spec.case] = plan
        plant, cfg, ref = apply(plan, spec.value_map, c.variables)
        with np.errstate(all="ignore"):  # a draw that destabilises the loop gives NaN: judged FAIL, not a crash
            res = simulate(plant, cfg, ref, c.duration_s, seed=spec.seed, substeps=plan.plant.substeps)
            p, k = telemetry(res)
            m = metrics_mod.compute(p, k, res.period, plan.transient_s, "lockstep", cfg.model.omega_max,
                                    ref.get("kind", "seed"))
        metrics = {name: m.get(name) for name in c.metrics}
    except Exception as exc:  # a crash of the bench on one run: that run is INVALID, the campaign goes on
        error = f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=2).splitlines()[-1]}"
    verdict, _ = judge(case.criteria, metrics)
    if error:
        verdict = run_outcome([], bench_failed=True)
    row.update({name: metrics.get(name) for name in c.metrics})
    row["verdict"] = verdict.value
    row["error"] = error
    return row


def run_batch(c: Campaign, specs: list[RunSpec]) -> list[dict[str, Any]]:
    plans: dict[int, Plan] = {}
    return [run_one(c, s, plans) for s in specs]


def warm() -> str:
    """Compile the in-process loop in this worker process once, before its first run."""
    simulate(PlantParams(), ControllerConfig(kind="absc"), {"kind": "seed"}, 0.01)
    return "warm"
