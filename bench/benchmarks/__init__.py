"""hil-bench bench: bare baselines (bare.py) and the bench's own measurements (suite.py)."""
