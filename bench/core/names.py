"""Names that become paths (a plan's name, a run id, a campaign's name): checked, never trusted.

A name is one path component under `--runs-dir`, so it may hold no separator, no NUL, no
leading dot (no `..`, no hidden folder) and stays well under the file system's 255 bytes
(a run folder is a 27-character UTC stamp, a dash and the plan's name). A path the user gives
on purpose (a plan or preset file) is not a name and is not checked here.
"""

from __future__ import annotations

import re
from pathlib import Path

from bench.errors import PlanError

MAX_LEN = 128
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")


def check(value: object, what: str, max_len: int = MAX_LEN, error: type[PlanError] = PlanError) -> str:
    """`value` if it is a safe single path component; otherwise `error` naming what was expected."""
    if not isinstance(value, str) or len(value) > max_len or not _NAME.fullmatch(value):
        shown = value if not isinstance(value, str) or len(value) <= 60 else value[:60] + "..."
        raise error(f"{what}: expected a name of 1 to {max_len} letters, digits and . _ + - (starting with a letter "
                    f"or digit: it becomes a folder under --runs-dir), got {shown!r}")
    return value


def child(base: Path, name: str, what: str) -> Path:
    """`base / name`, refused unless it stays directly inside `base` (a last guard after `check`)."""
    path = base / check(name, what, max_len=2 * MAX_LEN)
    if path.resolve().parent != base.resolve():
        raise PlanError(f"{what}: expected a folder directly inside {str(base)!r}, got {str(path)!r}")
    return path
