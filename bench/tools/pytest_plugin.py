"""pytest plugin (entry point `pytest11`): test plans as test items, and `hil_session` for tests in Python.

`pytest path/to/plans/` collects every plan `.toml` under a folder named `plans` (or listed in the ini
option `hil_plans`); pyproject.toml, presets and campaigns are never collected. Each item runs
`hil-bench run PLAN` in a subprocess (the isolated bus needs its own network namespace, which
hil-bench enters by re-executing itself under unshare) and reports every criterion: PASS passes,
MARGINAL passes with a HilMarginalWarning, FAIL fails with the value, limits and unit of each failing
criterion and the device's cause (the run's `error` when the verdict is FAIL: what the device did
wrong), and a run the bench could not judge (INVALID, a criterion NOT_MEASURED in a run that did not
FAIL) is a pytest error, never a failure of the device. The mapping is bench/core/outcomes.py's (junit_kind).
A plan `hil-bench run` refuses (exit 2) is an error with the bench's own message and no traceback.

A plan with the same options runs once per pytest session: items and `hil_session` share it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import tomllib
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from bench.core.outcomes import CriterionOutcome, RunOutcome, junit_kind
from bench.judging.criteria import describe

NEVER_COLLECTED = {"pyproject.toml"}
NOT_PLAN_FOLDERS = {"presets", "campaigns"}
SUBPROCESS_MARGIN_S = 120.0  # numba compiles the kernels before the first heartbeat


class HilMarginalWarning(UserWarning):
    """A criterion outside its limits but inside its marginal band: the device passes, flagged."""


class HilBenchError(Exception):
    """The bench could not judge the device (INVALID run, a criterion not measured, a crash)."""


class HilFailure(AssertionError):
    """The device under test failed a criterion."""


class HilPlanError(HilBenchError):
    """`hil-bench run` refused the plan (exit 2): its message, without a traceback."""


@dataclass(frozen=True)
class HilRun:
    """A finished run read back from its folder: summary.json and record.json."""

    run_dir: Path
    returncode: int
    summary: dict[str, Any]
    record: dict[str, Any]
    output: str = ""
    criteria: tuple[dict[str, Any], ...] = field(default=())

    @property
    def verdict(self) -> RunOutcome:
        """The run's verdict; a criterion not measured makes a run that did not FAIL INVALID (the
        `error` of a FAIL is the device's cause, not the bench's failure)."""
        try:
            said = RunOutcome(self.summary.get("verdict"))
        except ValueError:
            return RunOutcome.INVALID
        if said is not RunOutcome.FAIL and any(c["outcome"] == CriterionOutcome.NOT_MEASURED.value
                                               for c in self.criteria):
            return RunOutcome.INVALID
        return said

    @property
    def cause(self) -> str:
        """Why the run FAILed or was INVALID, as the bench said it ("" when it did not say)."""
        return str(self.summary.get("error") or "")

    def failing(self) -> list[dict[str, Any]]:
        """The criteria outside their limits (FAIL)."""
        return [c for c in self.criteria if c["outcome"] == CriterionOutcome.FAIL.value]

    def explain(self) -> str:
        """One paragraph: the verdict, every failing criterion with value, limit and unit, the cause."""
        parts = [f"FAIL {describe(c)}" for c in self.failing()] + ([self.cause] if self.cause else [])
        return f"{self.verdict.value}" + (": " + "; ".join(parts) if parts else "")

    def assert_passed(self) -> None:
        """Raise HilFailure (or HilBenchError for a run the bench could not judge) with `explain()`."""
        __tracebackhide__ = True
        judge(self)

    def __repr__(self) -> str:
        # what pytest prints for `assert hil_session.passed` (cut at 240 characters): the verdict
        # and the failing criteria first, the folder last
        return f"HilRun({self.explain()}; run {self.run_dir})"

    @property
    def passed(self) -> bool:
        return self.verdict.passed

    @property
    def metrics(self) -> dict[str, Any]:
        return self.summary.get("metrics", {})

    def criterion(self, metric: str) -> dict[str, Any]:
        for c in self.criteria:
            if c.get("metric") == metric:
                return c
        raise KeyError(f"{self.run_dir.name}: no criterion on {metric!r}; judged: {[c.get('metric') for c in self.criteria]}")


def criterion_outcome(c: dict[str, Any]) -> str:
    """Read tolerantly (summaries before and after NOT_MEASURED existed): a criterion without a value
    was not measured; an outcome this bench does not know is INVALID."""
    if c.get("value") is None:
        return CriterionOutcome.NOT_MEASURED.value
    try:
        return CriterionOutcome(str(c.get("outcome"))).value
    except ValueError:
        return RunOutcome.INVALID.value


def run_plan(plan: str | Path, runs_dir: Path, transport: str | None = None, duration: float | None = None,
             timeout: float | None = None, plots: bool = True) -> HilRun:
    """`hil-bench run PLAN` in a subprocess; the run folder it made, read back."""
    runs_dir.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "bench", "run", str(plan), "--runs-dir", str(runs_dir), "--quiet"]
    if not plots:
        argv.append("--no-plots")
    if transport:
        argv += ["--transport", transport]
    if duration is not None:
        argv += ["--duration", repr(float(duration))]
    before = set(runs_dir.iterdir())
    try:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        raise HilBenchError(f"hil-bench run {plan} took more than {timeout:.0f} s") from exc
    output = r.stdout + r.stderr
    made = sorted(set(runs_dir.iterdir()) - before)
    if r.returncode == 2 and not made:  # a usage or plan error: the bench's own lines are the message
        said = [ln for ln in output.splitlines() if ln.strip() and not ln.startswith(("Traceback", "  "))]
        raise HilPlanError(f"hil-bench refused {plan}: " + "\n".join(said[-5:]))
    if len(made) != 1:
        raise HilBenchError(f"hil-bench run {plan} exited {r.returncode} without a run folder:\n{output[-3000:]}")
    run_dir = made[0]
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise HilBenchError(f"hil-bench run {plan} exited {r.returncode}; {run_dir} has no summary.json:\n{output[-3000:]}")
    summary = json.loads(summary_path.read_text())
    record = json.loads((run_dir / "record.json").read_text())
    criteria = tuple({**c, "outcome": criterion_outcome(c)} for c in summary.get("criteria", []))
    return HilRun(run_dir, r.returncode, summary, record, output, criteria)


def _own_settings(plan: Path) -> dict[str, Any]:
    """The plan file's top-level keys as written ({} when it cannot be read: `hil-bench run` says why)."""
    try:
        return tomllib.loads(plan.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def _timeout_for(plan: Path, duration: float | None) -> float:
    data = _own_settings(plan)
    d = duration if duration is not None else float(data.get("duration_s", 60.0))
    factor = 1.5 if data.get("mode") == "realtime" else 40.0  # lockstep over a bus: up to 40x slower than real time
    return float(data.get("timeout_s") or d * factor) + SUBPROCESS_MARGIN_S


class _Runs:
    """Runs of this pytest session by (plan, transport, duration): each is run once."""

    def __init__(self, config: pytest.Config) -> None:
        self.config = config
        self._dir: Path | None = None
        self._done: dict[tuple[str, str | None, float | None], HilRun | HilBenchError] = {}

    def runs_dir(self) -> Path:
        """--hil-runs-dir, else a folder under pytest's basetemp (kept like every tmp_path)."""
        if self._dir is None:
            given = self.config.getoption("hil_runs_dir")
            factory = getattr(self.config, "_tmp_path_factory", None)
            self._dir = Path(given) if given else factory.mktemp("hil-runs") if factory else Path(tempfile.mkdtemp())
        return self._dir

    def get(self, plan: Path, transport: str | None = None, duration: float | None = None) -> HilRun:
        __tracebackhide__ = True
        transport = transport or self.config.getoption("hil_transport")
        duration = duration if duration is not None else self.config.getoption("hil_duration")
        own = _own_settings(plan)  # the plan's own transport or duration, given again, is no other run
        transport = None if transport == own.get("transport") else transport
        duration = None if duration is not None and duration == own.get("duration_s") else duration
        key = (str(plan.resolve()), transport, duration)
        if key not in self._done:
            try:
                self._done[key] = run_plan(plan, self.runs_dir(), transport, duration, _timeout_for(plan, duration),
                                           plots=not self.config.getoption("hil_no_plots"))
            except HilBenchError as exc:
                self._done[key] = exc
        got = self._done[key]
        if isinstance(got, HilBenchError):
            raise got
        return got


def _kind(outcome: str) -> str | None:
    """junit_kind of an outcome name (bench/core/outcomes.py); an unknown name is the bench's error."""
    try:
        return junit_kind(CriterionOutcome(outcome))
    except ValueError:
        return junit_kind(RunOutcome.INVALID)


def judge(run: HilRun) -> None:
    """Raise HilBenchError (pytest error) or HilFailure (pytest failure); warn on MARGINAL. A FAIL
    verdict is the device's failure whatever else the run shows (the bench found it at fault)."""
    __tracebackhide__ = True
    for c in run.criteria:  # a marginal criterion is said whatever the verdict
        if c["outcome"] == CriterionOutcome.MARGINAL.value:
            warnings.warn(HilMarginalWarning(f"{run.run_dir.name}: MARGINAL {describe(c)}"), stacklevel=2)
    if run.verdict is RunOutcome.FAIL:
        raise HilFailure(f"{run.run_dir.name}: {run.explain()}")
    bad = [c for c in run.criteria if _kind(c["outcome"]) == "error"]
    if bad or run.verdict is RunOutcome.INVALID:
        why = run.cause or "; ".join(f"{c['outcome']}: {describe(c)}" for c in bad) or "run INVALID"
        raise HilBenchError(f"{run.run_dir.name}: the bench could not judge the device: {why}")
    if run.failing():
        raise HilFailure(f"{run.run_dir.name}: {run.explain()}")


def criteria_table(run: HilRun) -> str:
    lines = [f"run {run.run_dir}  verdict {run.verdict.value}"]
    lines += [f"  {c['outcome']:13s} {describe(c)}" for c in run.criteria]
    return "\n".join(lines)


# --- hooks ---
def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hil-bench", "HIL sessions of the EHA bench (bench.tools.pytest_plugin)")
    group.addoption("--hil-transport", default=None, help="override every plan's transport (auto, isolated, socketcan:can0, ...)")
    group.addoption("--hil-runs-dir", default=None, help="where run folders go (default: a temporary folder of the session)")
    group.addoption("--hil-duration", type=float, default=None, help="override every plan's duration in seconds")
    group.addoption("--hil-no-plots", action="store_true",
                    help="report.html of each run without its signal plots (`hil-bench report RUN` draws them)")
    parser.addini("hil_plans", type="paths", default=[], help="plan .toml files collected wherever they are")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "hil_plan(path, transport=None, duration=None): the plan hil_session runs")
    config.addinivalue_line("markers", "hil: a test item that is a HIL session of a plan")
    config.stash[_RUNS] = _Runs(config)


_RUNS = pytest.StashKey[_Runs]()


def _is_plan(path: Path, config: pytest.Config) -> bool:
    if path.suffix != ".toml" or path.name in NEVER_COLLECTED:
        return False
    listed = {Path(p).resolve() for p in config.getini("hil_plans")}
    if path.resolve() in listed:
        return True
    parents = [p.name for p in path.parents]
    return "plans" in parents and not NOT_PLAN_FOLDERS & set(parents[: parents.index("plans")])


def pytest_collect_file(file_path: Path, parent: pytest.Collector) -> pytest.Collector | None:
    if _is_plan(file_path, parent.config):
        return PlanFile.from_parent(parent, path=file_path)
    return None


class PlanFile(pytest.File):
    def collect(self) -> Iterator[pytest.Item]:
        yield PlanItem.from_parent(self, name=self.path.stem)


class PlanItem(pytest.Item):
    """One plan: the session runs in setup (a bench failure is then a pytest error), judged in the call."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_marker("hil")
        if self.config.pluginmanager.hasplugin("timeout"):
            self.add_marker(pytest.mark.timeout(_timeout_for(self.path, self.config.getoption("hil_duration")) + 30))
        self.run: HilRun | None = None

    def setup(self) -> None:
        __tracebackhide__ = True
        try:
            self._setup()
            return
        except HilBenchError as exc:  # a pytest error whose text is the bench's, without a traceback
            message = f"{exc}\n{criteria_table(self.run)}" if self.run is not None else str(exc)
        pytest.fail(message, pytrace=False)  # outside the except: no "during handling" chain

    def _setup(self) -> None:
        self.run = self.config.stash[_RUNS].get(self.path)
        self.add_report_section("call", "hil-bench criteria", criteria_table(self.run))
        for c in self.run.criteria:
            self.user_properties.append((c.get("metric", "?"), f"{c['outcome']}: {describe(c)}"))
        self.user_properties.append(("run_dir", str(self.run.run_dir)))
        if self.run.verdict is RunOutcome.INVALID:
            judge(self.run)  # raises HilBenchError here: a pytest error, not a failure of the device

    def runtest(self) -> None:
        assert self.run is not None
        judge(self.run)

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> str:
        if isinstance(excinfo.value, HilFailure | HilBenchError):
            return f"{excinfo.value}\n{criteria_table(self.run)}" if self.run is not None else str(excinfo.value)
        return str(super().repr_failure(excinfo))

    def reportinfo(self) -> tuple[Path, int, str]:
        return self.path, 0, f"hil plan {self.name}"


@pytest.fixture
def hil_run(request: pytest.FixtureRequest) -> Any:
    """A function `hil_run(plan, transport=None, duration=None) -> HilRun` for tests that compare runs."""

    def run(plan: str | Path, transport: str | None = None, duration: float | None = None) -> HilRun:
        return request.config.stash[_RUNS].get(_plan_path(plan), transport, duration)

    return run


def _plan_path(plan: str | Path) -> Path:
    """A path, or a plan's name in the bench's plans/ (as `hil-bench run NAME`)."""
    path = Path(plan)
    if not path.exists() and not path.suffix:
        from bench.plans.plan import PLAN_DIR

        path = PLAN_DIR / f"{plan}.toml"
    return path


@pytest.fixture
def hil_session(request: pytest.FixtureRequest) -> HilRun:
    """The run of a plan: `@pytest.mark.hil_plan("plans/x.toml", transport=..., duration=...)` on the test,
    or `@pytest.mark.parametrize("hil_session", ["plans/x.toml"], indirect=True)`. The run is returned
    whatever its verdict; assert on it (`hil_session.passed`, `.criterion(metric)`, `.metrics`)."""
    mark = request.node.get_closest_marker("hil_plan")
    param = getattr(request, "param", None)
    if param is not None:
        kw = dict(param) if isinstance(param, dict) else {"plan": param}
        plan = kw.pop("plan")
    elif mark is not None:
        plan, kw = mark.args[0], dict(mark.kwargs)
    else:
        raise pytest.UsageError("hil_session: expected @pytest.mark.hil_plan(PLAN) or an indirect parameter naming a plan")
    try:
        run = request.config.stash[_RUNS].get(_plan_path(plan), kw.get("transport"), kw.get("duration"))
    except HilBenchError as exc:  # the bench's message is the whole story: no traceback of the plugin
        pytest.fail(str(exc), pytrace=False)
    if run.verdict is RunOutcome.INVALID:
        pytest.fail(f"{run.run_dir.name}: the bench could not judge the device: {run.cause or 'run INVALID'}",
                    pytrace=False)
    return run
