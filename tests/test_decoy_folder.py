"""The nodes run the installed code whatever the current folder holds: a `plant_emulator/` and a
`controller_target/` there are not imported, whether a node is a new interpreter or forked from
the warm fork server."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from bench.session import forkserver
from bench.session.children import Children
from bench.session.launch import Launch
from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent
HIL_BENCH = ROOT / ".venv" / "bin" / "hil-bench"


def decoy(folder: Path) -> Path:
    """Packages named as the nodes' that leave a mark and exit 7 when imported."""
    for name in ("plant_emulator", "controller_target"):
        pkg = folder / name
        pkg.mkdir(parents=True)
        code = f"import pathlib, sys\npathlib.Path({str(folder / 'imported')!r}).write_text({name!r})\nsys.exit(7)\n"
        (pkg / "__init__.py").write_text(code)
        (pkg / "__main__.py").write_text(code)
    return folder


@pytest.mark.parametrize("mode", ["fork", "exec"])
def test_a_node_process_imports_the_installed_package_not_the_folder(tmp_path, monkeypatch, mode):
    here = decoy(tmp_path / "work")
    monkeypatch.chdir(here)
    monkeypatch.setenv(forkserver.LAUNCH_ENV, mode)
    forkserver.warm()  # started here, in the decoy's folder ("exec": none)
    kids = Children(tmp_path, lambda e: None)
    child = kids.spawn("plant", Launch("plant", "plant_emulator", ("--help",)).argv())
    assert child.proc.wait(120) == 0, (tmp_path / "plant.log").read_text()
    assert child.launch == mode
    assert "--preset" in (tmp_path / "plant.log").read_text()  # the real node's help
    assert not (here / "imported").exists()


@needs_isolated
def test_a_session_run_beside_a_decoy_folder_passes(tmp_path):
    here = decoy(tmp_path / "work")
    runs = tmp_path / "runs"
    out = subprocess.run([str(HIL_BENCH), "run", "seed-sine", "--duration", "2.5", "--runs-dir", str(runs), "--quiet",
                          "--no-plots", "--transport", "isolated"], cwd=here, capture_output=True, text=True,
                         timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    assert not (here / "imported").exists()
    (run,) = runs.iterdir()
    assert json.loads((run / "summary.json").read_text())["verdict"] == "PASS"
