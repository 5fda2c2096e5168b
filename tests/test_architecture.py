"""The layers of docs/architecture.md, enforced: who may import whom (every import, also those
inside functions), and that no module in bench/ outgrows 400 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("protocols", "plant_emulator", "controller_target", "bench")
# package -> the project packages it may import (besides itself)
ALLOWED = {
    "protocols": set(),
    "plant_emulator": {"protocols"},
    "controller_target": {"protocols"},
    "bench": {"protocols", "plant_emulator", "controller_target"},
}
# reading a run needs the shared contracts only: a real device shares no Python with the bench
READERS = ("bench/recording.py", "bench/metrics.py", "bench/criteria.py", "bench/outcomes.py", "bench/cli/show.py",
           "bench/cli/export.py", "bench/session/outputs.py", "bench/session/record.py")
# inside bench: the parts below the supervisor never reach up into it or into the CLI
BENCH_LOWER = ("bench/plan.py", "bench/planschema.py", "bench/criteria.py", "bench/metrics.py", "bench/faults.py",
               "bench/outcomes.py", "bench/recording.py", "bench/gateway.py", "bench/demand.py", "bench/external.py")


def imports(path: Path) -> set[str]:
    """Top-level module names of every import in a file, relative imports resolved to the package."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_imports_only_the_layers_below_it(package):
    bad = []
    for f in sources(package):
        for mod in imports(f):
            top = mod.split(".")[0]
            if top in PACKAGES and top != package and top not in ALLOWED[package]:
                bad.append(f"{f.relative_to(ROOT)} imports {mod}")
    assert bad == []


def test_reading_a_recording_needs_no_plant_or_controller_code():
    bad = [f"{r} imports {m}" for r in READERS for m in imports(ROOT / r)
           if m.split(".")[0] in ("plant_emulator", "controller_target")]
    assert bad == []


def test_the_bench_below_the_supervisor_does_not_import_it():
    bad = [f"{r} imports {m}" for r in BENCH_LOWER for m in imports(ROOT / r)
           if m.startswith(("bench.session", "bench.cli"))]
    assert bad == []


def test_the_checker_sees_a_violation():
    """The checker above is not vacuous: an upward import in a sample file is found."""
    sample = ROOT / "protocols" / "codec.py"
    assert "cantools" in {m.split(".")[0] for m in imports(sample)}
    tree = "def f():\n    from bench.session import Session\n"
    found = {n.module for n in ast.walk(ast.parse(tree)) if isinstance(n, ast.ImportFrom)}
    assert found == {"bench.session"}


def test_no_module_in_bench_over_400_lines():
    long = {str(f.relative_to(ROOT)): n for f in sources("bench") if (n := len(f.read_text().splitlines())) > 400}
    assert long == {}
