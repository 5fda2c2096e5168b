"""The documentation site: it builds with warnings as errors and clean links (scripts/docs), its
start, plans and metrics pages render in headless Chromium with their generated content, and
every command a page shows in a ``console`` block (a line starting with ``$``) is run here and
prints what the page says it prints (numbers, times and run ids aside)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest

from tests.browser import needs_chromium, render
from tests.conftest import needs_isolated

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs" / "_ext"))
from check_links import broken_links  # noqa: E402  (docs/_ext is not a package)

# pages the docs helper writes; the pages of others are shown as they are
PAGES_WITH_COMMANDS = ("getting-started.md", "plans.md", "run-folder.md", "index.md", "transports.md",
                       "campaigns.md", "chapter.md", "timing.md")
# a command shown but run elsewhere, and where
RUN_ELSEWHERE = {"./scripts/test": ".ci/run"}


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The built site: the build CI made (HIL_DOCS_HTML, from scripts/docs), else built here."""
    given = os.environ.get("HIL_DOCS_HTML")
    if given and (Path(given) / "index.html").is_file():
        return Path(given)
    out = tmp_path_factory.mktemp("docs") / "html"
    done = subprocess.run([str(ROOT / "scripts" / "docs"), str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=240)
    assert done.returncode == 0, f"scripts/docs failed:\n{done.stdout}\n{done.stderr}"
    return out


class Text(HTMLParser):
    """The text of each table row and of the headings of a page."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.rows: list[str] = []
        self.headings: list[str] = []
        self._row: list[str] | None = None
        self._heading: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "tr":
            self._row = []
        elif tag in ("h1", "h2", "h3"):
            self._heading = []

    def handle_endtag(self, tag: str) -> None:
        if tag == "tr" and self._row is not None:
            self.rows.append(" ".join(" ".join(self._row).split()))
            self._row = None
        elif tag in ("h1", "h2", "h3") and self._heading is not None:
            self.headings.append(" ".join(" ".join(self._heading).split()).rstrip("¶#").strip())
            self._heading = None

    def handle_data(self, data: str) -> None:
        for part in (self._row, self._heading):
            if part is not None:
                part.append(data)


def page_text(path: Path) -> Text:
    t = Text()
    t.feed(path.read_text())
    return t


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_site_builds_and_its_links_resolve(site):
    for page in ("index", "getting-started", "plans", "metrics", "commands", "run-folder", "timing"):
        assert (site / f"{page}.html").is_file(), page
    assert broken_links(site) == []


def test_the_link_check_finds_a_broken_link_a_missing_anchor_and_an_external_one(tmp_path):
    (tmp_path / "a.html").write_text('<a href="b.html#there">b</a><a href="gone.html">x</a>'
                                     '<a href="https://example.org/">out</a><p id="here"></p><a href="#here">ok</a>')
    (tmp_path / "b.html").write_text('<h1 id="elsewhere">b</h1>')
    got = broken_links(tmp_path)
    assert len(got) == 3
    assert any("no anchor #there" in g for g in got) and any("no such file" in g for g in got)
    assert any("outside the site" in g for g in got)


@needs_chromium
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_start_plans_and_metrics_pages_render_in_chromium_with_their_content(site, tmp_path):
    for page in ("index", "plans", "metrics"):
        got = render(site / f"{page}.html", tmp_path / f"{page}.png")
        assert got.console_errors == [] and got.broken_images == [], got
        assert "EHA HIL bench" in got.title, got.title
        if page != "index":
            assert got.tables > 0 and got.empty_tables == 0, got
    plans = page_text(site / "plans.html")
    assert any(r.startswith("duration_s float required") for r in plans.rows), plans.rows[:5]
    assert "[plant]" in plans.headings and "[[criteria]]" in plans.headings, plans.headings
    metrics = page_text(site / "metrics.html")
    row = next(r for r in metrics.rows if r.startswith("tracking_rms_after_transient_m "))
    assert " m both modes " in row and "transient_s" in row, row
    assert any(r.startswith("rss_kib KiB") for r in metrics.rows), "the tables of counts are listed too"


# --- the commands the pages show ---
CONSOLE = re.compile(r"^```console\n(.*?)^```", re.S | re.M)
NUMBER = re.compile(r"[-+]?\d[\d.,:]*(?:e[-+]?\d+)?")


def shown_commands() -> list[tuple[str, str, list[str]]]:
    """(page, command, the output lines the page shows under it) for every `$ ` line."""
    out = []
    for path in [ROOT / "README.md", *(ROOT / "docs" / name for name in PAGES_WITH_COMMANDS)]:
        name = path.name
        if not path.is_file():
            continue
        for block in CONSOLE.findall(path.read_text()):
            for chunk in re.split(r"^\$ ", block, flags=re.M)[1:]:
                command, *lines = chunk.rstrip("\n").split("\n")
                out.append((name, command.strip(), lines))
    return out


def masked(line: str) -> str:
    """A line with its numbers (values, times, ports, run ids) and its spacing made neutral."""
    line = re.sub(r"\S*\d{8}T\d{6}\.\d+Z-[\w.+-]+", "RUN", line)  # a run folder, wherever it is
    return " ".join(NUMBER.sub("#", line).split())


def missing_lines(shown: list[str], printed: str) -> list[str]:
    """The shown lines the real output has no counterpart of; progress bars and what this machine's
    scheduling rights decide (the `real time:` line) are compared by their start only."""
    got = [masked(x) for x in printed.splitlines()]
    lacking = []
    for line in shown:
        m = masked(line)
        if not m or m.startswith("[#"):
            continue
        prefix = m.split(":", 2)[0] + ":" + m.split(":", 2)[1] if m.startswith("hil-bench: real time") else None
        if not any(g == m or (prefix and g.startswith(prefix)) for g in got):
            lacking.append(line)
    return lacking


def test_the_commands_shown_are_the_ones_this_file_runs():
    shown = {c for _, c, _ in shown_commands()}
    assert shown, "no console block found: the pages changed their format"
    assert shown <= set(RUNS) | set(RUN_ELSEWHERE), f"shown but run nowhere: {shown - set(RUNS) - set(RUN_ELSEWHERE)}"
    assert set(RUNS) <= shown, f"run here but no longer shown: {set(RUNS) - shown}"
    for command, where in RUN_ELSEWHERE.items():
        assert command in (ROOT / where).read_text()


def test_the_output_check_sees_a_changed_line():
    shown = ["  verdict: PASS   files in runs/20261224T145145.543989Z-seed-sine"]
    assert missing_lines(shown, "  verdict: PASS files in /tmp/x/20270101T000000.1Z-seed-sine\n") == []
    assert missing_lines(shown, "  verdict: FAIL   files in runs/20270101T000000.1Z-seed-sine\n") == shown


RUNS = {  # the command as shown, with report plots off and its runs in the test's own folder (RUNS_DIR)
    "./scripts/session": ["./scripts/session", "--no-plots", "--runs-dir", "RUNS_DIR"],
    ".venv/bin/hil-bench run docs/examples/my-square.toml": [".venv/bin/hil-bench", "run", "docs/examples/my-square.toml",
                                                              "--no-plots", "--runs-dir", "RUNS_DIR"],
    ".venv/bin/python -m pytest -q docs/examples/test_my_square.py": [
        ".venv/bin/python", "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=--hil-no-plots",
        "--hil-runs-dir", "RUNS_DIR", "docs/examples/test_my_square.py"],
}


@pytest.mark.slow
@pytest.mark.isolated
@needs_isolated
@pytest.mark.timeout(600)
@pytest.mark.parametrize("command", sorted(RUNS))
def test_a_shown_command_prints_what_its_page_shows(command, tmp_path):
    page, _, lines = next(s for s in shown_commands() if s[1] == command)  # the first page that shows it
    argv = [str(tmp_path) if a == "RUNS_DIR" else a for a in RUNS[command]]
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=500)
    printed = done.stdout + done.stderr
    assert done.returncode == 0, f"{command} (shown on {page}): exit {done.returncode}\n{printed}"
    assert missing_lines(lines, printed) == [], f"{page} shows lines {command} no longer prints:\n{printed}"


# --- the README: a manual of at most 250 lines, whose copies of the example files are true ---
README = ROOT / "README.md"
FENCE = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)


def readme_blocks(language: str) -> list[str]:
    return [body for lang, body in FENCE.findall(README.read_text()) if lang == language]


def test_the_readme_is_a_manual_of_at_most_250_lines_without_dated_entries():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", text), "dated entries belong on docs/timing.md"


def test_the_readme_links_only_to_files_of_the_repository():
    links = re.findall(r"\]\(([^)]+)\)", README.read_text())
    assert links
    for link in links:
        assert "://" not in link, link
        assert (ROOT / link.split("#")[0]).is_file(), link


def test_the_readme_command_table_names_every_subcommand():
    from bench.cli import SUBCOMMANDS

    table = [line for line in README.read_text().splitlines() if line.startswith("| `hil-bench ")]
    named = {w.strip("`,") for line in table for w in line.split("|")[1].split()} - {"hil-bench"}
    assert set(SUBCOMMANDS) <= named, f"add to the README's command table: {set(SUBCOMMANDS) - named}"


def _without(data, key):
    if isinstance(data, dict):
        return {k: _without(v, key) for k, v in data.items() if k != key}
    if isinstance(data, list):
        return [_without(v, key) for v in data]
    return data


def test_the_readme_shows_the_example_plan_and_test_as_they_are():
    import tomllib

    (shown_plan,) = readme_blocks("toml")
    example = tomllib.loads((ROOT / "docs" / "examples" / "my-square.toml").read_text())
    assert tomllib.loads(shown_plan) == _without(example, "description")
    (shown_test,) = readme_blocks("python")
    test_file = (ROOT / "docs" / "examples" / "test_my_square.py").read_text()
    assert all(line in test_file for line in shown_test.splitlines()), shown_test
