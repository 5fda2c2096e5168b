"""`hil-bench campaign` writes its report.html (criteria as tables, what varies, the worst runs with
the files that repeat them, of_limit explained) and names the files it wrote; a case's plan path is
relative to the campaign file, and a relative plant value multiplies the plan's own perturbed value."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

from bench.plans.plan import load
from tests.browser import needs_chromium, render

ROOT = Path(__file__).resolve().parent.parent


def _campaign(folder: Path) -> Path:
    folder.mkdir()
    plan = (ROOT / "plans" / "seed-sine.toml").read_text().replace("perturbation = {}", "perturbation = { fc = 1.2 }")
    assert "fc = 1.2" in plan
    (folder / "my-plan.toml").write_text(plan)
    (folder / "mini.toml").write_text(
        'name = "mini"\nseed = 1\nruns = 3\nduration_s = 3.0\nworst = 2\n'
        '[[case]]\nname = "tuned"\nplan = "my-plan.toml"\n'
        'criteria = [{ metric = "tracking_rms_after_transient_m", max = 1e-6, units = "m" }]\n'
        '[[campaign_criteria]]\nstatistic = "yield"\nmin = 0.5\ndescription = "half within"\n'
        '[vary.plant]\nfc = { grid = [1.5], relative = true }\n'
        'mu = { dist = "uniform", low = 0.9, high = 1.1, relative = true }\n')
    return folder / "mini.toml"


def test_campaign_writes_its_report_and_names_what_it_wrote(tmp_path):
    spec = _campaign(tmp_path / "spec")
    elsewhere = tmp_path / "elsewhere"  # the plan path is the campaign file's, not the current folder's
    elsewhere.mkdir()
    out = subprocess.run([sys.executable, "-P", "-m", "bench", "campaign", str(spec), "--runs-dir", str(tmp_path / "runs"),
                          "--workers", "1", "--quiet"], capture_output=True, text=True, timeout=300, cwd=elsewhere)
    assert out.returncode == 0, out.stdout + out.stderr
    (folder,) = (tmp_path / "runs").iterdir()
    saved = out.stdout.strip().splitlines()[-1]
    assert saved == (f"saved {folder}/: runs.csv, campaign.json, report.html, plots, the worst runs' plans worst-1.toml, "
                     "worst-2.toml (with mini-worst-N.plant.toml where a run drew plant values)")
    for name in ("report.html", "worst-1.toml", "mini-worst-1.plant.toml", "worst-2.toml", "mini-worst-2.plant.toml"):
        assert (folder / name).is_file(), name
    # relative: the drawn 1.5 multiplies the plan's own fc, the preset's 370 N times its perturbation 1.2
    plant = tomllib.loads((folder / "mini-worst-1.plant.toml").read_text())
    assert plant["fc"] == 370.0 * 1.2 * 1.5
    assert load(folder / "worst-1.toml").plant.params().fc == plant["fc"]
    html = (folder / "report.html").read_text()
    text = " ".join(re.sub(r"<[^>]+>", " ", html).split())
    assert re.search(r"Per-run criteria .*tuned tracking_rms_after_transient_m &lt;= 1e-06 m", text)
    assert re.search(r"Campaign criteria .*tuned \| plant.fc=1.5 yield 1 &gt;= 0.5 PASS half within", text)
    assert re.search(r"What varies .*plant.fc grid 1.5 a factor on the case plan", text)
    assert "of_limit</b>: the run&#x27;s key metric over its criterion&#x27;s limit" in html
    assert "worst-1.toml, mini-worst-1.plant.toml" in text
    assert '"campaign_criteria"' not in html.split("campaign.json (the rest)")[0]  # tables, not a JSON dump


@needs_chromium
def test_the_campaign_report_renders_in_chromium(tmp_path):
    spec = _campaign(tmp_path / "spec")
    subprocess.run([sys.executable, "-P", "-m", "bench", "campaign", str(spec), "--runs-dir", str(tmp_path / "runs"),
                    "--workers", "1", "--quiet"], check=True, capture_output=True, timeout=300)
    (folder,) = (tmp_path / "runs").iterdir()
    got = render(folder / "report.html", folder / "report.png")
    assert got.console_errors == [] and got.broken_images == [] and got.empty_tables == 0, got
    assert got.images >= 8 and got.tables >= 5, got
