"""Campaigns: Monte Carlo draws and parameter grids over a plan, run on the compiled in-process path.

spec (the file, validated whole before anything starts) -> sampling (one RunSpec per run, seeds
derived from the campaign seed and the draw index) -> runner (one run: plan + values -> row) ->
engines (local process pool, Dask cluster) -> outputs (runs.csv appended as runs finish,
campaign.json, plots, worst-N.toml plans). Rows depend only on the campaign and its seed.
"""
