"""The supervisor `hil-bench`: plans, sessions, faults, verdicts, recordings, reports."""

__version__ = "0.1.0"  # the package's one version (pyproject.toml reads it from here)
