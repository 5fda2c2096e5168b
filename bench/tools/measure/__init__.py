"""hil-bench bench: bare baselines (bare.py) and the bench's own measurements (suite.py); each other
module is a `python -m bench.tools.measure.NAME` command that prints its figures and saves them (--json)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def parser(module: str, doc: str | None) -> argparse.ArgumentParser:
    """A benchmark command's parser: its module name, its docstring as help, and --json."""
    p = argparse.ArgumentParser(prog=f"python -m {module}", description=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", type=Path, help="also save the figures here")
    return p


def save_json(path: Path | None, figures: dict[str, Any]) -> None:
    if path is not None:
        path.write_text(json.dumps(figures, indent=2))
