"""Plans that cannot be meant are refused at load, naming what was expected and what came: a
reference beyond the plant's range or the motor's speed, non-positive periods, min > max, a unit
other than the metric's, a metric the plan's mode never produces, a preset without its kind.
`hil-bench run` exits 2 on each and makes no run folder."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bench.core.outcomes import ExitCode
from bench.errors import PlanError
from bench.plans import plan as plan_mod
from bench.plans import refusals as plan_checks
from plant_emulator.params import PlantParams

ROOT = Path(__file__).resolve().parent.parent
BASE = {"name": "t", "duration_s": 4.0, "controller": {"kind": "rbsc", "preset": "tuned"}}


def refused(patch: dict, match: str) -> str:
    with pytest.raises(PlanError, match=match) as info:
        plan_mod.from_dict({**BASE, **patch})
    return str(info.value)


def test_the_limits_come_from_the_plant_the_controller_and_the_dbc():
    p = PlantParams()
    limits = dict((what, v) for v, what in plan_checks.position_limits(p, plan_mod.from_dict(BASE).controller_config()))
    assert limits["the DBC's EHA_LVDT Position range"] == pytest.approx(0.1)  # [-0.1|0.1] "m" in eha.dbc
    assert min(limits.values()) == pytest.approx(0.06)  # the controller's soft limit binds before the stroke
    assert limits[next(k for k in limits if k.startswith("the stroke"))] == pytest.approx(p.v0a / p.area)
    assert plan_checks.speed_limit_m_s(p) == pytest.approx(p.omega_max * p.cp / p.area)


@pytest.mark.parametrize("reference", [
    {"kind": "square", "amplitude_m": 5.0},  # 5 m: the plan
    {"kind": "sine", "amplitude_m": 0.03, "offset_m": 0.04, "frequency_hz": 0.1},  # offset + amplitude
    {"kind": "seed", "amplitude_m": 0.04},  # the seed's peak is twice its amplitude
    {"kind": "step", "amplitude_m": -0.2},
])
def test_a_reference_beyond_the_range_is_refused_naming_the_limit(reference):
    msg = refused({"reference": reference}, r"reference: expected a reference within \+-0\.06 m, the controller's "
                  r"soft limit .* got a peak \|x_d\| of")
    assert "amplitude_m" in msg


def test_the_stroke_binds_when_the_soft_limit_is_wider():
    refused({"controller": {"kind": "rbsc", "preset": "tuned", "soft_limit_m": 0.09},
             "reference": {"kind": "square", "amplitude_m": 0.07}}, r"within \+-0\.06652 m, the stroke")


def test_a_demand_beyond_the_range_is_refused():
    refused({"reference": {"kind": "stream"}, "demand": {"kind": "sine", "amplitude_m": 0.5}},
            r"^demand: expected a reference within")


@pytest.mark.parametrize(("reference", "how"), [
    ({"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 5.0}, "2 pi f A = 0.3142 m/s"),
    ({"kind": "chirp", "amplitude_m": 0.005, "f0_hz": 0.1, "f1_hz": 20.0}, r"2 pi max\(f0, f1\) A"),
    ({"kind": "trapezoid", "amplitude_m": 0.05, "ramp_s": 0.1}, "A / ramp_s = 0.5 m/s"),
])
def test_a_rate_beyond_the_motors_is_refused(reference, how):
    refused({"reference": reference}, r"expected a rate within the motor's, 0\.05075 m/s \(omega_max 178 rad/s .*"
            + how)


def test_the_rate_limit_follows_the_perturbed_motor():
    ok = {"reference": {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 0.7}}  # 0.044 m/s
    plan_mod.from_dict({**BASE, **ok})
    refused({**ok, "plant": {"perturbation": {"omega_max": 0.5}}}, r"within the motor's, 0\.02538 m/s \(omega_max 89")


def test_a_square_waves_edges_are_not_a_rate_refusal():
    """A square's edge through the prefilter meets the motor's limit for a moment: meant (saturation_time_s)."""
    plan_mod.from_dict({**BASE, "reference": {"kind": "square", "amplitude_m": 0.01, "period_s": 8.0, "tau_s": 0.01}})


@pytest.mark.parametrize(("reference", "field"), [
    ({"kind": "square", "period_s": -2.0}, "period_s: expected > 0 s"),
    ({"kind": "square", "period_s": 0}, "period_s: expected > 0 s"),
    ({"kind": "sine", "frequency_hz": 0.0}, "frequency_hz: expected > 0 Hz"),
    ({"kind": "chirp", "sweep_s": -1.0}, "sweep_s: expected > 0 s"),
    ({"kind": "trapezoid", "hold_s": -0.5}, "hold_s: expected >= 0 s"),
    ({"kind": "step", "at_s": -1.0}, "at_s: expected >= 0 s"),
])
def test_non_positive_periods_and_durations_are_refused(reference, field):
    msg = refused({"reference": reference}, "^reference." + field)
    assert msg.endswith(f"got {next(v for k, v in reference.items() if k != 'kind')!r}")


def test_min_above_max_is_refused():
    refused({"criteria": [{"metric": "tracking_rms_m", "min": 0.002, "max": 0.001}]},
            r"criteria\[0\]: expected min <= max, got min 0\.002 > max 0\.001")


def test_a_unit_other_than_the_metrics_is_refused_and_none_is_filled_in():
    refused({"criteria": [{"metric": "tracking_rms_m", "max": 0.5, "units": "mm"}]},
            r"criteria\[0\]\.units: expected 'm', the unit tracking_rms_m is declared in .* got 'mm'")
    p = plan_mod.from_dict({**BASE, "criteria": [{"metric": "control_effort_max_rad_s", "max": 170.0}]})
    assert p.criteria[0].units == "rad/s" and p.criteria[0].limits_text() == "<= 170 rad/s"


def test_a_metric_the_mode_never_produces_is_refused():
    refused({"criteria": [{"metric": "watchdog_detection_s", "max": 0.1}]},
            r"criteria\[0\]\.metric: expected a metric a lockstep run produces, got 'watchdog_detection_s', which "
            "realtime runs produce only")
    plan_mod.from_dict({**BASE, "mode": "realtime", "criteria": [{"metric": "watchdog_detection_s", "max": 0.1}]})


def test_a_steady_state_metric_needs_a_square_reference():
    refused({"criteria": [{"metric": "steady_state_rms_m", "max": 1e-6}]},
            r"criteria\[0\]\.metric: expected a metric a 'seed' reference produces, got 'steady_state_rms_m', which "
            "needs a square reference")
    plan_mod.from_dict({**BASE, "reference": {"kind": "stream"}, "demand": {"kind": "square"},
                        "criteria": [{"metric": "steady_state_rms_m", "max": 1e-6}]})  # the streamed demand's kind


def test_a_table_metric_cannot_be_a_criterion():
    refused({"criteria": [{"metric": "rss_kib", "max": 1e6}]}, r"expected a metric that is a number, got 'rss_kib', a dict")


def test_a_preset_needs_its_kind():
    refused({"controller": {"preset": "tuned"}}, r"controller\.kind: expected a kind beside preset 'tuned' \(it has "
            r"gains for rbsc\), got none")
    refused({"controller": {"kind": "absc", "preset": "tuned"}},
            r"controller\.preset: expected a preset with gains for kind 'absc'; 'tuned' has gains for rbsc only")


def test_hil_bench_run_exits_2_and_runs_nothing(tmp_path):
    plan = tmp_path / "bad.toml"
    plan.write_text('name = "bad"\nduration_s = 20.0\n[controller]\nkind = "rbsc"\npreset = "tuned"\n'
                    '[reference]\nkind = "square"\namplitude_m = 5\n')
    runs = tmp_path / "runs"
    out = subprocess.run([sys.executable, "-m", "bench", "run", str(plan), "--runs-dir", str(runs)],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == ExitCode.USAGE == 2, out.stderr
    assert "reference: expected a reference within +-0.06 m" in out.stderr and "got a peak |x_d| of 5 m" in out.stderr
    assert not runs.exists() or not any(runs.iterdir())


def test_a_plant_step_beyond_rk4s_stability_is_refused():
    """500 Hz with 2 substeps (a 1 ms RK4 step) diverged silently, its LVDT stuck at -77 mm."""
    msg = refused({"plant": {"preset": "realistic", "io_hz": 500.0, "substeps": 2},
                   "controller": {"kind": "rbsc", "preset": "tuned", "rate_hz": 500.0}}, "plant.substeps")
    assert "expected at least 6 substeps" in msg and "hydraulic mode" in msg and "got 2" in msg
    fastest, _ = PlantParams().fastest_mode()
    assert 7000 < fastest < 8000  # Table 1's oil mode near 1.2 kHz, as the model's own linearisation finds


def test_the_plant_node_alone_refuses_the_same_step():
    r = subprocess.run([sys.executable, "-m", "plant_emulator", "run", "--rate", "500", "--substeps", "2",
                        "--transport", "virtual"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--substeps: expected at least 6 substeps" in r.stderr, r.stderr
