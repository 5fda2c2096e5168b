"""Runs of a campaign: cases x grid points x draws, each draw seeded from the campaign seed alone.

Draw i takes its values and its sensor-noise seed from `SeedSequence(seed, spawn_key=(i, ...))`
(the i-th child `SeedSequence.spawn` would give), so a run's row depends on the campaign, its
seed and the draw index only: not on the engine, the workers, the order runs finish in, nor the
number of runs (raising --runs appends draws, the first ones stay). Every case and grid point
sees the same draws (common random numbers: differences between cases are not sampling noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np

from bench.campaign.spec import Campaign
from bench.campaign.variables import Variable


@dataclass(frozen=True)
class RunSpec:
    run: int  # index in the campaign; rows are sorted by it
    case: int
    point: int  # grid point
    draw: int
    seed: int  # the run's sensor-noise seed
    values: tuple[tuple[str, Any], ...]  # (variable name, value) of everything set in this run

    @property
    def value_map(self) -> dict[str, Any]:
        return dict(self.values)


def _sample(var: Variable, rng: np.random.Generator) -> float:
    u = float(rng.random())
    assert var.low is not None and var.high is not None
    if var.dist == "uniform":
        return var.low + (var.high - var.low) * u
    if var.dist == "log-uniform":
        return math.exp(math.log(var.low) + (math.log(var.high) - math.log(var.low)) * u)
    nd = NormalDist(var.mean or 0.0, var.sd or 1.0)  # truncated to [low, high] by inverting the CDF
    a, b = nd.cdf(var.low), nd.cdf(var.high)
    return min(max(nd.inv_cdf(a + (b - a) * u), var.low), var.high)


def draw(c: Campaign, index: int) -> tuple[dict[str, float], int]:
    """(values of every distribution, sensor-noise seed) of draw `index`."""
    rng = np.random.default_rng(np.random.SeedSequence(c.seed, spawn_key=(index, 0)))
    values = {v.name: _sample(v, rng) for v in c.distributions}  # sorted by name: adding a variable is explicit
    noise_seed = int(np.random.SeedSequence(c.seed, spawn_key=(index, 1)).generate_state(1)[0])
    return values, noise_seed


def expand(c: Campaign) -> list[RunSpec]:
    points = c.grid_points()
    draws = [draw(c, i) for i in range(c.runs)]
    out = []
    for ci in range(len(c.cases)):
        for pi, point in enumerate(points):
            for di, (values, seed) in enumerate(draws):
                run = (ci * len(points) + pi) * c.runs + di
                out.append(RunSpec(run, ci, pi, di, seed, tuple({**values, **point}.items())))
    return out


def columns(c: Campaign) -> list[str]:
    """The varied parameters' columns of runs.csv, in a fixed order."""
    return [v.name for v in c.distributions] + [g.name for g in c.grids]
