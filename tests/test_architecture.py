"""The layers of docs/architecture.md, enforced over every module: who may import whom (every import,
also those inside functions and under TYPE_CHECKING), every bench module in a room, no circle of
imports among bench modules, no import made for its side effects, and no module in bench/ over 400
lines. The checks are functions of a source tree, so `test_the_checker_sees_a_violation` runs them
on a broken one."""

from __future__ import annotations

import ast
from collections.abc import Iterable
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
# The bench's rooms, lowest first: a module imports its own room and those below it, never one above.
# A subpackage is a room's as a whole; each flat module is named. A module in no room fails the test.
ROOMS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("bench", "bench.errors", "bench.core.*")),
    ("nodes", ("bench.nodes.*",)),
    ("run data", ("bench.rundata.*",)),
    ("judging", ("bench.judging.*",)),
    ("plans", ("bench.plans.*",)),
    ("report", ("bench.report.*",)),
    ("session", ("bench.session.*",)),
    ("tools", ("bench.campaign.*", "bench.tools.*")),
    ("cli", ("bench.cli.*", "bench.__main__")),
)
# rooms whose modules read a finished run through the shared contracts alone (a device shares no Python)
READING_ROOMS = ("run data",)
# a reader that builds run data for an external device from the plan's reference definition
BUILDERS = ("bench.rundata.external",)
READERS = ("bench.judging.metrics", "bench.judging.criteria", "bench.core.outcomes", "bench.cli.show", "bench.cli.export",
           "bench.session.outputs", "bench.session.record")


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path, package: str) -> dict[str, Path]:
    return {module_name(root, p): p for p in sorted((root / package).rglob("*.py"))}


def imported(path: Path, name: str, known: Iterable[str]) -> set[str]:
    """Every module `path` imports (relative imports resolved); `from pkg import sub` is the submodule
    when `sub` is one of `known`, else the package itself."""
    known = set(known)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*up, *([node.module] if node.module else [])])
            for a in node.names:
                out.add(f"{base}.{a.name}" if f"{base}.{a.name}" in known else base)
    return out


def graph(root: Path, package: str = "bench") -> dict[str, set[str]]:
    """module -> the modules of `package` it imports (the longest known prefix of each import)."""
    mods = modules(root, package)
    out: dict[str, set[str]] = {}
    for name, path in mods.items():
        deps = set()
        for imp in imported(path, name, mods):
            parts = imp.split(".")
            hit = next((".".join(parts[:k]) for k in range(len(parts), 0, -1) if ".".join(parts[:k]) in mods), None)
            if hit is not None and hit != name:
                deps.add(hit)
        out[name] = deps
    return out


def layer_violations(root: Path) -> list[str]:
    bad = []
    for package in PACKAGES:
        mods = modules(root, package)
        for name, path in mods.items():
            for mod in imported(path, name, mods):
                top = mod.split(".")[0]
                if top in PACKAGES and top != package and top not in ALLOWED[package]:
                    bad.append(f"{name} imports {mod}")
    return bad


def room_of(name: str) -> int | None:
    for i, (_, members) in enumerate(ROOMS):
        for m in members:
            if name == m or (m.endswith(".*") and (name == m[:-2] or name.startswith(m[:-1]))):
                return i
    return None


def room_violations(root: Path) -> list[str]:
    """A bench module in no room, or one importing a module of a room above its own."""
    g = graph(root)
    bad = [f"{m} is in no room of ROOMS (docs/architecture.md): add it to one" for m in g if room_of(m) is None]
    for m, deps in g.items():
        mine = room_of(m)
        for d in deps:
            theirs = room_of(d)
            if mine is not None and theirs is not None and theirs > mine:
                bad.append(f"{m} ({ROOMS[mine][0]}) imports {d} ({ROOMS[theirs][0]}), a room above")
    return bad


def circles(root: Path) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan), each a circle of imports."""
    g = graph(root)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[frozenset[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(frozenset(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def reader_violations(root: Path) -> list[str]:
    g_mods = modules(root, "bench")
    readers = [m for m in g_mods if m not in BUILDERS
               and (m in READERS or (room_of(m) is not None and ROOMS[room_of(m)][0] in READING_ROOMS))]
    return [f"{m} imports {i}" for m in readers for i in imported(g_mods[m], m, g_mods)
            if i.split(".")[0] in ("plant_emulator", "controller_target")]


def side_effect_imports(root: Path) -> list[str]:
    """Imports of a project module kept only for what importing it does (an unused import hidden from
    ruff by `noqa: F401`); a package's __init__.py may re-export names that way."""
    bad = []
    for package in PACKAGES:
        for name, path in modules(root, package).items():
            if path.name == "__init__.py":
                continue
            lines = path.read_text().splitlines()
            for node in ast.walk(ast.parse("\n".join(lines))):
                if isinstance(node, ast.Import | ast.ImportFrom) and "noqa: F401" in lines[node.lineno - 1]:
                    mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                    if any(m.split(".")[0] in PACKAGES for m in mods) or (isinstance(node, ast.ImportFrom)
                                                                         and node.level):
                        bad.append(f"{name}:{node.lineno} imports for a side effect")
    return bad


# the wire contract holds no thread, no clock, no process and no socket: those are the node runtime's
RUNTIME_ONLY = frozenset({"threading", "time", "asyncio", "multiprocessing", "socket", "select", "signal",
                          "subprocess", "concurrent", "selectors"})


GENERATED = frozenset({"protocols.dialect.eha"})  # pymavlink's mavgen output, regenerated, never edited


def wire_violations(root: Path) -> list[str]:
    """A module of the wire contract (protocols outside protocols.runtime) importing the node runtime
    or a thread, clock, process or socket module."""
    mods = modules(root, "protocols")
    return [f"{name} imports {mod}" for name, path in mods.items()
            if not name.startswith("protocols.runtime") and name not in GENERATED
            for mod in sorted(imported(path, name, mods))
            if mod.startswith("protocols.runtime") or mod.split(".")[0] in RUNTIME_ONLY]


def long_modules(root: Path) -> dict[str, int]:
    return {name: n for name, p in modules(root, "bench").items() if (n := len(p.read_text().splitlines())) > 400}


def test_each_package_imports_only_the_layers_below_it():
    assert layer_violations(ROOT) == []


def test_every_bench_module_is_in_a_room_and_imports_no_room_above_it():
    assert room_violations(ROOT) == []


def test_no_circle_of_imports_among_bench_modules():
    assert [sorted(c) for c in circles(ROOT)] == []


def test_no_import_is_made_for_its_side_effects():
    assert side_effect_imports(ROOT) == []


def test_reading_a_recording_needs_no_plant_or_controller_code():
    assert reader_violations(ROOT) == []


def test_the_wire_contract_holds_no_runtime():
    assert wire_violations(ROOT) == []


def test_no_module_in_bench_over_400_lines():
    assert long_modules(ROOT) == {}


def test_docs_name_every_room():
    text = (ROOT / "docs" / "architecture.md").read_text()
    assert [name for name, _ in ROOMS if f"**{name}**" not in text] == []


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)


def test_the_checker_sees_a_violation(tmp_path: Path):
    """Each check, run on a tree with one violation of its rule, reports exactly that violation."""
    _write(tmp_path, {f"{p}/__init__.py": "" for p in PACKAGES})
    _write(tmp_path, {"bench/errors.py": "", "bench/plans/plan.py": "from bench import errors\n",
                      "bench/rundata/recording.py": "", "bench/cli/__init__.py": "",
                      "bench/cli/run.py": "import bench.plans.plan\n"})
    assert (layer_violations(tmp_path), room_violations(tmp_path), circles(tmp_path), reader_violations(tmp_path),
            side_effect_imports(tmp_path), long_modules(tmp_path), wire_violations(tmp_path)) == ([], [], [], [], [], {}, [])
    _write(tmp_path, {"protocols/codec.py": "import threading\n", "protocols/runtime/__init__.py": "",
                      "protocols/runtime/realtime.py": "import time\n"})
    assert wire_violations(tmp_path) == ["protocols.codec imports threading"]
    _write(tmp_path, {"protocols/codec.py": "from protocols.runtime import realtime\n"})
    assert wire_violations(tmp_path) == ["protocols.codec imports protocols.runtime.realtime"]
    _write(tmp_path, {"protocols/codec.py": "def f():\n    from bench.session import Session\n"})
    assert layer_violations(tmp_path) == ["protocols.codec imports bench.session"]
    _write(tmp_path, {"bench/errors.py": "from bench.cli import run\n"})
    assert room_violations(tmp_path) == ["bench.errors (foundation) imports bench.cli.run (cli), a room above"]
    assert circles(tmp_path) == [frozenset({"bench.errors", "bench.plans.plan", "bench.cli.run"})]
    _write(tmp_path, {"bench/errors.py": "", "bench/newthing.py": ""})
    assert room_violations(tmp_path) == ["bench.newthing is in no room of ROOMS (docs/architecture.md): add it to one"]
    _write(tmp_path, {"bench/newthing.py": "", "bench/rundata/recording.py": "from plant_emulator import model\n"})
    assert reader_violations(tmp_path) == ["bench.rundata.recording imports plant_emulator"]
    _write(tmp_path, {"bench/rundata/recording.py": "", "bench/plans/plan.py": "from bench import errors  # noqa: F401\n",
                      "bench/cli/__init__.py": "from bench.cli import run  # noqa: F401\n"})
    assert side_effect_imports(tmp_path) == ["bench.plans.plan:1 imports for a side effect"]
    _write(tmp_path, {"bench/plans/plan.py": "x = 1\n" * 401})
    assert long_modules(tmp_path) == {"bench.plans.plan": 401}


@pytest.mark.parametrize("name, room", [("bench.session.verdict", "session"), ("bench.cli", "cli"),
                                        ("bench.rundata.rrd", "run data"), ("bench.plans.schema", "plans"),
                                        ("bench.judging.stalls", "judging")])
def test_rooms_take_subpackages_whole(name: str, room: str):
    assert ROOMS[room_of(name)][0] == room
