"""Each law in-process against the plant model (bench.nodes.inprocess, no bus)."""

from __future__ import annotations

import numpy as np
import pytest

from bench.nodes.inprocess import simulate
from controller_target import laws, layout
from controller_target.config import ControllerConfig, from_dict
from controller_target.errors import ConfigError
from plant_emulator.params import PlantParams, load_preset

SEED = {"kind": "seed"}
PERT = {"fc": 1.5, "mu": 1.5, "leak": 1.5}


# bounds about 30% over the RMS measured on this machine (bsc 1.91 mm, absc 1.23 mm on the 10 mm sine)
@pytest.mark.parametrize(("kind", "limit"), [("bsc", 2.5e-3), ("absc", 1.6e-3), ("rbsc", 1e-6), ("pid", 2e-5)])
def test_each_law_tracks_the_seed_sine(kind, limit):
    r = simulate(PlantParams(), ControllerConfig(kind=kind), SEED, 20.0)
    assert np.isfinite(r.data).all()
    assert r.tracking_rms() < limit


def test_absc_beats_bsc_under_perturbation_at_the_seed_preset():
    plant = PlantParams().perturbed(PERT)
    bsc = simulate(plant, from_dict({"kind": "bsc", "preset": "seed-table2"}), SEED, 16.0, substeps=1)
    absc = simulate(plant, from_dict({"kind": "absc", "preset": "seed-table2"}), SEED, 16.0, substeps=1)
    assert bsc.tracking_rms() > 5 * absc.tracking_rms()


def test_tuned_preset_meets_one_micron_and_five_percent():
    plant = load_preset("realistic")
    cfg = from_dict({"kind": "rbsc", "preset": "tuned"})
    nominal = simulate(plant, cfg, SEED, 20.0, seed=3).tracking_rms(after_s=2.0)
    perturbed = simulate(plant.perturbed(PERT), cfg, SEED, 20.0, seed=3).tracking_rms(after_s=2.0)
    assert nominal <= 1e-6
    assert abs(perturbed / nominal - 1) <= 0.05


def test_output_saturates_and_nan_never_leaves():
    k = laws.jit_kernels()
    cfg = ControllerConfig(kind="pid", kp=1e9)
    st = np.zeros(laws.N_STATE)
    out = np.zeros(laws.N_INTERNALS)
    u = k.step(st, cfg.params_array(), cfg.gains_array(), 0.05, np.array([0.0, 0, 0, 0]), out)
    assert u == -178.0 and st[laws.S_SAT] == 1.0
    u = k.step(st, cfg.params_array(), cfg.gains_array(), float("nan"), np.array([np.nan, 0, 0, 0]), out)
    assert np.isfinite(u) and abs(u) <= 178.0


def test_pid_anti_windup_stops_integrating_in_saturation():
    k = laws.jit_kernels()
    cfg = ControllerConfig(kind="pid", kp=1e6, ki=1e6)
    st = np.zeros(laws.N_STATE)
    out = np.zeros(laws.N_INTERNALS)
    for _ in range(1000):
        k.step(st, cfg.params_array(), cfg.gains_array(), 0.0, np.array([0.05, 0, 0, 0]), out)
    assert abs(st[laws.S_INT]) < 0.05 * 1e-3 * 5  # a few periods' worth, not a second's


@pytest.mark.parametrize("kind", sorted(layout.LAWS))
def test_each_law_s_kernel_agrees_with_its_python_twin_and_the_dispatching_step(kind: str):
    """The node's kernel (chosen from the registry), its pure-Python twin and `laws.step` (the
    in-process loop's, dispatching on the code) give the same commands and the same state."""
    cfg = ControllerConfig(kind=kind)
    p, g = cfg.params_array(), cfg.gains_array()
    kernel, twin = layout.law(kind).step_kernel(), getattr(laws.PY, f"step_{kind}")
    s1, s2, s3 = (np.zeros(laws.N_STATE) for _ in range(3))
    o1, o2, o3 = (np.zeros(laws.N_INTERNALS) for _ in range(3))
    for i in range(200):
        ref = np.array([1e-3 * np.sin(i * 1e-3), 1e-3 * np.cos(i * 1e-3), 0.0, 0.0])
        y = 1e-3 * np.sin((i - 3) * 1e-3)
        u1 = kernel(s1, p, g, y, ref, o1)
        u2 = twin(s2, p, g, y, ref, o2)
        u3 = laws.jit_kernels().step(s3, p, g, y, ref, o3)
        assert u1 == pytest.approx(u2, rel=1e-9, abs=1e-12)
        assert u1 == u3 and np.array_equal(s1, s3)


def test_bad_config_names_the_field():
    with pytest.raises(ConfigError, match=r"controller\.kind: expected one of .*got 'lqr'"):
        from_dict({"kind": "lqr"})
    with pytest.raises(ConfigError, match=r"controller\.k1: expected a number, got 'x'"):
        from_dict({"kind": "bsc", "k1": "x"})
    with pytest.raises(ConfigError, match=r"controller\.preset: expected one of"):
        from_dict({"kind": "bsc", "preset": "nope"})


@pytest.mark.slow
@pytest.mark.timeout(330)  # about 30 s alone; minutes on a loaded 2-core machine
def test_reproduce_writes_the_chapter_comparison_and_meets_the_preset_targets(tmp_path):
    """hil-bench reproduce --no-bus: Table 2 and the square wave in-process, the full 40 s."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    r = subprocess.run([sys.executable, "-m", "bench", "reproduce", "--no-bus", "--runs-dir", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, cwd=root)
    assert r.returncode == 0, r.stderr
    (out,) = tmp_path.iterdir()
    cases = {c["plan"]: c for c in json.loads((out / "reproduce.json").read_text())}
    assert (out / "tracking_errors.png").stat().st_size > 10_000 and (out / "reproduce.md").is_file()
    for c in cases.values():
        assert {"controller", "reference", "perturbation", "preset", "mode", "rms_m", "chapter_rms_m",
                "chapter_table"} <= set(c)
        assert c["chapter_table"] == (3 if c["reference"] == "square" else 2)
    assert cases["table2-bsc-nominal"]["perturbation"] is None
    assert cases["table2-bsc-perturbed"]["perturbation"] == {"fc": 1.5, "mu": 1.5, "leak": 1.5}
    table2 = [c for c in cases.values() if c["chapter_table"] == 2]
    assert all(abs(c["rms_m"] / c["chapter_rms_m"] - 1) <= 0.15 for c in table2)  # the preset's target
    # regression value: 7x is what the seed-table2 preset was tuned to give, not an independent figure
    assert cases["table2-bsc-nominal"]["rms_m"] / cases["table2-absc-nominal"]["rms_m"] >= 7.0
    # the chapter's claims: the adaptive law degrades less under the perturbation (+3.0% against
    # +17.6% on the rig; the model: about +9% against +22%), and holds the square wave's plateaus better
    change = {law: cases[f"table2-{law}-perturbed"]["rms_m"] / cases[f"table2-{law}-nominal"]["rms_m"] - 1
              for law in ("bsc", "absc")}
    assert 0 < change["absc"] < change["bsc"], change
    assert cases["square-absc"]["rms_m"] < cases["square-bsc"]["rms_m"]
    # the table prints the bench's own measured value for each case, not only the chapter's constants
    assert "Table 3" in r.stdout
    for c in cases.values():
        v = c["rms_m"]
        assert (f"{v * 1e6:.3f} um" if abs(v) < 1e-5 else f"{v * 1e3:.4f} mm") in r.stdout, c["plan"]


def test_estimator_matrices_are_computed_once_per_design_and_handed_out_as_copies():
    from controller_target import estimator

    design = from_dict({"kind": "rbsc", "preset": "tuned"}).estimator()
    phi, gam = estimator.discretise(design._a(), design._b(), design.period)
    q = np.diag([0.0, 0.0, design.q_a * design.period, design.q_d * design.period])
    direct = np.concatenate([phi.ravel(), gam, estimator.steady_state_gain(phi, q, design.r)])
    first = design.matrices()
    assert first.tobytes() == direct.tobytes()  # bit for bit what the design computes
    first[:] = 0.0  # a caller's array is its own: the next one is untouched
    assert design.matrices().tobytes() == direct.tobytes()
    hits = estimator._matrices.cache_info().hits
    ControllerConfig(kind="rbsc", kr=40.0, kri=1600.0, est_q_d=0.0, sensor_resolution_m=1e-6,
                     sensor_noise_m=3e-7).gains_array()  # an equal design built anew: served from the cache
    assert estimator._matrices.cache_info().hits == hits + 1
