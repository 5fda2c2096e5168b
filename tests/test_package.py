"""The bench as a user installs it: `pip install .` into a fresh venv, run from another folder.

Affordable on purpose: the venv borrows the dev venv's already-installed dependencies through a
.pth line (not its editable bench: .pth files of a borrowed folder are not processed), so only
the bench itself is built and installed. The build backend is the dev venv's setuptools (no build
isolation: the tests' network namespace reaches no package index).
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_the_package_list_names_every_package_of_the_checkout():
    """pyproject lists packages by hand (two are mapped folders): a new package must be added there."""
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for p in ROOT.glob("*/**/__init__.py")
               if not p.relative_to(ROOT).parts[0].startswith((".", "tests", "runs", "build", "dist"))}
    assert on_disk <= listed, f"add to [tool.setuptools] packages: {sorted(on_disk - listed)}"


@pytest.mark.slow
@pytest.mark.timeout(600)  # the wheel build is most of it
def test_pip_install_into_a_fresh_venv_then_run_plans_by_name_from_another_folder(tmp_path):
    venv, work = tmp_path / "venv", tmp_path / "elsewhere"
    work.mkdir()
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "borrowed_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-build-isolation",
                    str(ROOT)], check=True, cwd=work)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}

    def run(*argv: str) -> str:
        done = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, timeout=240)
        assert done.returncode in (0, 1), f"{argv}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
        return done.stdout

    where = run(str(py), "-c", "import bench, bench.core.resources as r; print(bench.__file__); print(r.plan_dir())")
    assert str(ROOT) not in where and str(venv) in where  # the installed copy, its own plans
    assert "seed-sine" in run(str(venv / "bin" / "hil-bench"), "list")
    out = run(str(venv / "bin" / "hil-bench"), "run", "seed-sine", "--duration", "2.2", "--transport", "virtual",
              "--quiet")
    assert "verdict" in out and (work / "runs").is_dir()
    assert '"max_position_error_m"' in run(str(py), "-m", "plant_emulator", "validate", "--duration", "0.05")
