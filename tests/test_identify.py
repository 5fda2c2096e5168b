"""Plant identification on logs whose truth is known: bench logs (through the DBC, from the in-process
path) of plants drawn away from the realistic preset, LVDT-only and with pressures, in each of the
three log formats python-can writes. The fit must put each parameter it calls identified within
its interval around the truth, reproduce the held-out tail, and fail that check when broken.

The tests check the 99.9% interval (Z_TEST standard deviations): with some thirty identified
parameters over the six fits, a 95% check would miss one or two by design. Whether the 95%
intervals cover 95% of the time is the benchmark's to measure (bench/tools/measure/identify.py)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import can
import numpy as np
import pytest

from bench.cli import main
from bench.nodes import inprocess as sim
from bench.plans import plan as plan_mod
from bench.tools.identify import fit, truth
from bench.tools.identify.errors import LogClipped, LogGaps, LogTooShort, MissingFrames
from bench.tools.identify.logs import SignalMap, read_log
from controller_target.config import from_dict as controller_from_dict
from plant_emulator.node import PlantRates
from plant_emulator.params import load_preset

DURATION_S = 8.0
DRAWS = (11, 12, 13)
Z_TEST = 3.29  # 99.9%
# the realistic LVDT's noise and quantisation alone give about 0.42 um; without pressures the friction's
# compliance deflection is modelled only by stand-ins, which leave a few tenths of a um more
HELD_OUT_RMS_UM = {"lvdt": 1.0, "pressures": 0.6}
HELD_OUT_FIT_PCT = 99.9
TRACKING_REL = 0.02  # the controller's tracking RMS on the fitted emulator within 2% of the true plant's
FORMATS = (".blf", ".asc", ".log")
pytestmark = pytest.mark.timeout(300)  # the module fixture fits six logs on a shared 2-core machine
MUST_IDENTIFY = {"lvdt": {"motor_tau", "lvdt_offset"},
                 "pressures": {"motor_tau", "lvdt_offset", "sigma0", "beta"}}


def misses(res: fit.IdResult, true_plant) -> list[str]:
    """Each identified parameter whose truth lies outside its Z_TEST interval."""
    out = []
    for e in res.estimates:
        v = fit._get(true_plant, e.name)
        lo, hi = e.interval(Z_TEST)
        if e.identified and not lo <= v <= hi:
            out.append(f"{e.name}: true {v:.6g} outside [{lo:.6g}, {hi:.6g}] (estimate {e.value:.6g})")
    return out


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[tuple[int, str], tuple[Path, object]]:
    d = tmp_path_factory.mktemp("identify")
    out = {}
    for i, seed in enumerate(DRAWS):
        plant = truth.draw(seed)
        for kind in ("lvdt", "pressures"):
            path = d / f"draw{seed}-{kind}{FORMATS[i]}"
            truth.record(plant, path, DURATION_S, seed, pressures=kind == "pressures")
            out[(seed, kind)] = (path, plant)
    return out


@pytest.fixture(scope="module")
def fits(logs) -> dict[tuple[int, str], fit.IdResult]:
    base = load_preset("realistic")
    return {key: fit.fit([read_log(path)], base) for key, (path, _) in logs.items()}


def failures(res: fit.IdResult, true_plant, kind: str) -> list[str]:
    """What makes an identification wrong: a truth outside its interval, a parameter the log should
    identify that it does not, a held-out tail the fitted model does not reproduce."""
    out = misses(res, true_plant) + res.warnings
    identified = {e.name for e in res.estimates if e.identified}
    out += [f"{n} not identified" for n in sorted(MUST_IDENTIFY[kind] - identified)]
    for v in res.validation:
        if not (v.held_out and v.rms_um < HELD_OUT_RMS_UM[kind] and v.fit_pct > HELD_OUT_FIT_PCT):
            out.append(f"held-out {v.source}: {v.rms_um:.3f} um, {v.fit_pct:.3f} %")
    return out


@pytest.mark.parametrize("kind", ["lvdt", "pressures"])
@pytest.mark.parametrize("seed", DRAWS)
def test_each_identified_parameter_lies_within_its_interval_and_the_tail_is_reproduced(logs, fits, seed, kind):
    res, plant = fits[(seed, kind)], logs[(seed, kind)][1]
    assert failures(res, plant, kind) == []
    assert res.delay == 0  # the in-process path applies each command from the sample it echoes
    (val,) = res.validation
    assert val.samples == int(DURATION_S * 1000 * 0.25)


def test_an_lvdt_only_log_never_claims_friction_or_bulk_modulus(fits):
    for (_, kind), res in fits.items():
        for e in res.estimates:
            if kind == "lvdt" and e.name in fit.NEEDS_PRESSURES:
                assert e.proxy and not e.identified


@pytest.mark.parametrize("kind", ["lvdt", "pressures"])
def test_the_check_fails_when_an_identifiable_parameter_is_fixed_at_nominal(logs, kind):
    path, plant = logs[(DRAWS[0], kind)]
    base = load_preset("realistic")
    free = tuple(n for n in fit.default_free([read_log(path)]) if n != "motor_tau")  # kept at the base's 4 ms
    res = fit.fit([read_log(path)], base, fit.FitSettings(free=free, restarts=False))  # none would find the lag
    assert abs(plant.motor_tau / base.motor_tau - 1) > 0.05  # the draw moved it
    assert failures(res, plant, kind) != []


def test_the_written_preset_runs_from_a_plan_and_says_where_it_came_from(logs, tmp_path, capsys):
    path, plant = logs[(DRAWS[1], "pressures")]
    out = tmp_path / "fitted.toml"
    assert main(["identify", str(path), "--out", str(out)]) == 0
    text = out.read_text()
    assert f"# source log: {path}" in text and "held-out fit" in text
    assert "<img" in (tmp_path / "fitted.report.html").read_text()
    p = plan_mod.from_dict({"name": "fitted", "duration_s": 3.0, "plant": {"preset": str(out)},
                            "controller": {"kind": "rbsc", "preset": "tuned"}, "reference": {"kind": "seed"}},
                           source="test").plant.params()
    assert math.isclose(p.motor_tau, plant.motor_tau, rel_tol=1e-3)
    assert abs(p.sensors.lvdt_offset_m - plant.sensors.lvdt_offset_m) < 1e-6
    base = load_preset("realistic")
    assert p.area == base.area  # the datasheet's, not fitted
    # the controller's tracking on the fitted emulator against the true plant (the seed's reference)
    ctrl = controller_from_dict(truth.CONTROLLER)
    rms = [sim.simulate(q, ctrl, {"kind": "seed"}, 12.0, seed=3).tracking_rms(2.0) for q in (plant, p, base)]
    assert abs(rms[1] / rms[0] - 1) < TRACKING_REL < abs(rms[2] / rms[0] - 1)
    assert "identified" in capsys.readouterr().out


def _messages(path: Path) -> list[can.Message]:
    return list(can.LogReader(str(path)))


def _write(path: Path, msgs: list[can.Message]) -> Path:
    with can.Logger(str(path)) as log:
        for m in msgs:
            log.on_message_received(m)
    return path


def _short_log(tmp_path: Path, seconds: float = 3.0, **plant_changes) -> tuple[Path, sim.SimResult]:
    plant = dataclasses.replace(load_preset("realistic"), **plant_changes)
    path = tmp_path / "short.log"
    res = truth.record(plant, path, seconds, seed=1)
    return path, res


def _refused(tmp_path: Path, log: Path, error: type, words: str, capsys) -> None:
    with pytest.raises(error, match=words):
        read_log(log)
    out = tmp_path / "never.toml"
    assert main(["identify", str(log), "--out", str(out)]) == 2
    assert not out.exists() and not out.with_suffix(".report.html").exists()
    assert capsys.readouterr().err.startswith("hil-bench: error: ")


def test_a_log_without_commands_names_the_frame_it_needs(tmp_path, capsys):
    path, _ = _short_log(tmp_path)
    only_lvdt = [m for m in _messages(path) if m.arbitration_id != 0x100]
    _refused(tmp_path, _write(tmp_path / "nocmd.asc", only_lvdt), MissingFrames, "EHA_MotorSpeedCmd", capsys)


def test_a_log_of_another_dbc_names_the_ids_it_saw_and_the_way_to_read_it(tmp_path, capsys):
    other = [can.Message(arbitration_id=0x123, data=bytes(8), timestamp=i * 1e-3) for i in range(3000)]
    _refused(tmp_path, _write(tmp_path / "other.log", other), MissingFrames, "0x123.*--dbc", capsys)


def test_a_log_too_short_gaps_and_clipping_are_refused(tmp_path, capsys):
    path, _ = _short_log(tmp_path, seconds=1.5)
    _refused(tmp_path, path, LogTooShort, "at least 2000 samples", capsys)
    path, _ = _short_log(tmp_path)
    msgs = _messages(path)
    lvdt = [i for i, m in enumerate(msgs) if m.arbitration_id == 0x110]
    holed = [m for i, m in enumerate(msgs) if i not in set(lvdt[1000:1005])]
    _refused(tmp_path, _write(tmp_path / "gaps.log", holed), LogGaps, "5 missing", capsys)
    res = sim.simulate(load_preset("realistic"), controller_from_dict(truth.CONTROLLER), {"kind": "seed"}, 3.0)
    res.data[2500:2600, sim.COL["y_lvdt"]] = 0.1  # the LVDT's range
    clipped = tmp_path / "clipped.log"
    truth.write_log(res, load_preset("realistic"), clipped, 1, PlantRates(), pressures=True)
    _refused(tmp_path, clipped, LogClipped, "100 samples at the limit", capsys)


def test_a_rig_with_its_own_dbc_is_read_through_a_signal_map(tmp_path, logs):
    import cantools

    path, _ = logs[(DRAWS[0], "lvdt")]
    bench_db = cantools.database.load_file("protocols/eha.dbc")
    rig_dbc = tmp_path / "rig.dbc"
    rig_dbc.write_text('VERSION ""\n\nBU_: Rig Ctl\n\n'
                       'BO_ 1025 RigPos: 8 Rig\n SG_ Count : 0|16@1+ (1,0) [0|65535] "" Ctl\n'
                       ' SG_ PosMM : 16|32@1- (1e-05,0) [-100|100] "mm" Ctl\n\n'
                       'BO_ 1026 RigCmd: 8 Ctl\n SG_ Echo : 0|16@1+ (1,0) [0|65535] "" Rig\n'
                       ' SG_ Speed : 16|32@1- (1e-05,0) [-200|200] "rad/s" Rig\n')
    rig_db = cantools.database.load_file(str(rig_dbc))
    out = []
    for m in _messages(path)[:12000]:
        if m.arbitration_id == 0x110:
            v = bench_db.decode_message(m.arbitration_id, m.data)
            data = rig_db.encode_message("RigPos", {"Count": v["Sample"], "PosMM": v["Position"] * 1e3})
            out.append(can.Message(arbitration_id=1025, data=data, timestamp=m.timestamp, is_extended_id=False))
        elif m.arbitration_id == 0x100:
            v = bench_db.decode_message(m.arbitration_id, m.data)
            data = rig_db.encode_message("RigCmd", {"Echo": v["EchoSample"], "Speed": v["SpeedCmd"]})
            out.append(can.Message(arbitration_id=1026, data=data, timestamp=m.timestamp, is_extended_id=False))
    rig_log = _write(tmp_path / "rig.log", out)
    with pytest.raises(MissingFrames, match="EHA_LVDT"):
        read_log(rig_log)
    mapped = SignalMap.parse(rig_dbc, ["position=RigPos.PosMM*0.001", "position_sample=RigPos.Count",
                                       "command=RigCmd.Speed", "command_echo=RigCmd.Echo"])
    got, want = read_log(rig_log, mapped), read_log(path)
    assert got.n > 5000 and got.w is None and got.pa is None
    assert np.allclose(got.y, want.y[: got.n], atol=2e-8) and np.allclose(got.u, want.u[: got.n], atol=2e-5)


@pytest.mark.parametrize("path", sorted(Path("plans").glob("identify-*.toml")), ids=lambda p: p.stem)
def test_each_shipped_excitation_stays_inside_its_soft_limit_and_speed_limit(path):
    p = plan_mod.load(path)
    cfg = p.controller_config()
    res = sim.simulate(p.plant.params(), cfg, p.reference, p.duration_s, substeps=p.plant.substeps)
    stroke = np.max(np.abs(res.col("x")))
    assert stroke < cfg.soft_limit_m and stroke <= p.plant.params().stop_x - 0.03  # 30 mm inside the end stops
    assert np.max(np.abs(res.col("v"))) < 0.040  # the speed the plans state
    assert np.max(np.abs(res.col("motor_cmd"))) < p.plant.params().omega_max


def test_validate_on_another_log_of_the_same_plant(logs, tmp_path):
    path, plant = logs[(DRAWS[2], "lvdt")]
    other = tmp_path / "other-run.blf"
    truth.record(plant, other, 4.0, seed=99, pressures=False)  # another run: other noise, same plant
    res = fit.fit([read_log(path)], load_preset("realistic"), validate=[read_log(other)])
    (val,) = res.validation
    assert not val.held_out and val.samples == 4000 and val.source == str(other)
    assert val.rms_um < HELD_OUT_RMS_UM["lvdt"] and val.fit_pct > HELD_OUT_FIT_PCT
    assert misses(res, plant) == []


def test_a_run_folder_is_read_from_its_best_log(logs, tmp_path):
    path, _ = logs[(DRAWS[0], "pressures")]  # a BLF
    run = tmp_path / "run"
    run.mkdir()
    (run / "can.blf").write_bytes(path.read_bytes()[:200])  # an unclosed BLF (a killed recorder's): skipped
    _write(run / "can.log", _messages(path))
    got, want = read_log(run), read_log(path)
    assert got.n == want.n and np.array_equal(got.y, want.y) and np.array_equal(got.pa, want.pa, equal_nan=True)
