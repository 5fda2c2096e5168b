"""The plant model against numbers the tests compute themselves."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from plant_emulator import model
from plant_emulator.params import PlantParams, load_preset

P = PlantParams()


def _open_loop_cmd(t: float) -> float:
    """The seed sine's pump feed-forward: area/cp * x_d'(t)."""
    xd1 = 0.01 * (0.25 * math.pi * math.cos(0.25 * math.pi * t) + 0.05 * math.pi * math.cos(0.05 * math.pi * t))
    return P.area / P.cp * xd1


def test_compiled_and_python_paths_agree():
    p = P.as_array()
    k = model.jit_kernels()
    s1, s2 = model.initial_state(P.p0), model.initial_state(P.p0)
    w1, w2 = model.new_work(), model.new_work()
    for i in range(300):
        cmds = np.full(10, _open_loop_cmd(i * 1e-3))
        k.rk4_substeps(i * 1e-3, s1, cmds, 0.0, 1e-4, p, w1)
        model.step_python(i * 1e-3, s2, cmds, 0.0, 1e-4, p, w2)
    assert np.allclose(s1, s2, rtol=1e-9, atol=1e-15)


def test_steady_velocity_is_pump_flow_minus_leakage():
    p = dataclasses.replace(P, fc=0.0, fs=0.0, sigma0=0.0, sigma1=0.0).as_array()
    k = model.jit_kernels()
    s = model.initial_state(P.p0)
    w = 20.0
    k.rk4_substeps(0.0, s, np.full(20000, w), 0.0, 1e-4, p, model.new_work())
    pl = s[2] - s[3]  # load pressure that pushes the viscous friction
    expected = (P.cp * w - P.leak * pl) / P.area
    assert s[1] == pytest.approx(expected, rel=1e-6)
    assert P.mu * s[1] == pytest.approx(P.area * pl, rel=1e-4)


@pytest.mark.parametrize("v", [-0.05, -0.01, -0.002, 0.001, 0.005, 0.02, 0.08])
def test_steady_friction_is_the_stribeck_expression(v):
    p = P.as_array()
    z = math.copysign(P.fc + P.fs * math.exp(-((v / P.vs) ** 2)), v) / P.sigma0  # dz/dt = 0
    expected = math.copysign(P.fc + P.fs * math.exp(-((v / P.vs) ** 2)), v) + P.mu * v
    assert model.friction_force(v, z, p) == pytest.approx(expected, rel=1e-12)
    assert model.steady_friction(v, p) == pytest.approx(expected, rel=1e-12)


@pytest.mark.slow
def test_default_step_against_a_tight_reference_solver():
    """2 s of the seed scenario (open loop); the 40 s figure (python -m plant_emulator validate) is in MODEL.md."""
    from plant_emulator import analysis

    got = analysis.solver_comparison(P, 2.0)
    assert got["max_position_error_m"] < 1e-8, got  # 10 nm: the DBC's LVDT resolution
    assert got["max_pressure_error_pa"] < 1e3, got  # 1 kPa


def test_end_stops_hold_the_piston_and_no_nan_ever():
    params = load_preset("realistic")
    p = params.as_array()
    k = model.jit_kernels()
    s = model.initial_state(params.p0)
    work = model.new_work()
    for _ in range(3000):  # full speed into the stop for 3 s
        k.rk4_substeps(0.0, s, np.full(10, 178.0), 0.0, 1e-4, p, work)
    assert np.all(np.isfinite(s))
    assert params.stop_x < s[0] < params.stop_x + 0.002
    assert s[2] - s[3] <= params.relief_p * 1.2  # the relief valve limits the load pressure


def test_no_nan_even_without_end_stops():
    p = P.as_array()
    k = model.jit_kernels()
    s = model.initial_state(P.p0)
    work = model.new_work()
    for _ in range(2000):
        k.rk4_substeps(0.0, s, np.full(10, 178.0), 0.0, 1e-4, p, work)
    assert np.all(np.isfinite(s))


def test_constant_sigma1_negatively_damps_the_hydraulic_mode_and_the_refinement_does_not():
    import dataclasses

    from plant_emulator import analysis

    speeds = np.geomspace(1e-3, 0.1, 30)
    const = analysis.damping_table(load_preset("seed-table1"), speeds)
    assert min(m.damping_ratio for m in const) < -0.05  # measured -0.077 near 0.033 m/s
    assert all(1150 < m.frequency_hz < 1250 for m in const)
    refined = analysis.damping_table(dataclasses.replace(load_preset("seed-table1"), sigma1_vd=0.015), speeds)
    assert min(m.damping_ratio for m in refined) > 0.0
    assert load_preset("realistic").sigma1_vd == 0.015


@pytest.mark.parametrize("sizes", [(1, 4095, 4097, 3), (10000,), (0, 4096, 5000, 0, 1)])
def test_noise_take_is_the_same_samples_as_next_one_by_one(sizes):
    from plant_emulator.sensors import NoiseSource

    taken, stepped = NoiseSource(7, 0), NoiseSource(7, 0)
    for n in sizes:
        block = taken.take(n)
        assert block.dtype == np.float64 and block.shape == (n,)
        assert block.tolist() == [stepped.next() for _ in range(n)]
    assert taken.next() == stepped.next()  # and both stand at the same sample afterwards
