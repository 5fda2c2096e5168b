"""`hil-bench metrics` lists every declared metric (name, unit, modes, meaning, how), numbers apart
from tables; `hil-bench schema` types every section of a plan from the live registries; the peak
command and the tracking error settled after every reference edge are computed as declared."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from bench.cli import main
from bench.judging.metrics import METRICS, compute
from controller_target.config import GAIN_PRESETS, TUNABLE
from controller_target.references import Reference, reference_table
from plant_emulator.params import PlantParams, preset_names
from protocols.telemetry import CONTROLLER, CONTROLLER_COLUMNS, PLANT, PLANT_COLUMNS

KEYS = {"name", "units", "kind", "modes", "needs", "description", "how", "judgeable"}


def test_metrics_json_lists_every_declared_metric_with_its_declaration(capsys):
    assert main(["metrics", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [m["name"] for m in listed] == sorted(METRICS)
    by_name = {m["name"]: m for m in listed}
    for m in listed:
        assert set(m) == KEYS and m["description"] and set(m["modes"]) <= {"lockstep", "realtime"}
        assert m["judgeable"] == (m["kind"] == "number")
    assert by_name["rss_kib"]["kind"] == "dict" and not by_name["rss_kib"]["judgeable"]
    assert by_name["watchdog_detection_s"]["modes"] == ["realtime"]
    assert by_name["control_effort_max_rad_s"]["units"] == "rad/s"
    assert "last 25% of each plateau" in by_name["steady_state_rms_m"]["how"]
    assert "at least 0.5 s after the latest reference edge" in by_name["tracking_rms_settled_m"]["how"]


def test_metrics_text_puts_tables_apart_from_numbers(capsys):
    assert main(["metrics"]) == 0
    out = capsys.readouterr().out
    numbers, tables = out.split("Tables and texts (recorded, not judged):")
    assert "  tracking_rms_m  [m]  (lockstep/realtime)" in numbers and "  frames  [-]" not in numbers
    assert "  frames  [-]  (lockstep/realtime)" in tables and "tracking_rms_m " not in tables


def test_schema_types_every_open_table_from_the_registries(capsys):
    assert main(["schema"]) == 0
    defs = json.loads(capsys.readouterr().out)["$defs"]
    top = defs["PlanTable"]["properties"]
    assert top["reference"]["$ref"] == top["demand"]["$ref"] == "#/$defs/Reference"
    assert {r["$ref"].rsplit("_", 1)[1] for r in defs["Reference"]["oneOf"]} == set(Reference._registry)
    for kind, cls in Reference._registry.items():
        props = defs[f"Reference_{kind}"]["properties"]
        assert set(props) == {"kind"} | {f.name for f in dataclasses.fields(cls)}
        assert all(p["description"] for p in props.values())
    square = defs["Reference_square"]
    assert "starting at +A" in square["properties"]["amplitude_m"]["description"]
    assert square["properties"]["period_s"] == {**square["properties"]["period_s"], "x-unit": "s", "default": 8.0,
                                                "exclusiveMinimum": 0}
    perturbation = defs["Perturbation"]["properties"]
    assert set(perturbation) == {f.name for f in dataclasses.fields(PlantParams)} - {"sensors"}
    assert perturbation["fc"]["x-unit"] == "N" and "Coulomb" in perturbation["fc"]["description"]
    controller = defs["Controller"]["properties"]
    assert set(TUNABLE) <= set(controller) and controller["preset"]["enum"] == sorted(GAIN_PRESETS)
    assert controller["preset"]["x-preset-kinds"]["tuned"] == ["rbsc"]
    assert set(defs["PlantTable"]["properties"]["preset"]["anyOf"][0]["enum"]) == set(preset_names())
    metric = defs["CriterionTable"]["properties"]["metric"]
    assert set(metric["enum"]) == {n for n, m in METRICS.items() if m.judgeable}
    for name, table in defs.items():
        for key, prop in table.get("properties", {}).items():
            assert "description" in prop or "$ref" in prop, (name, key)
    assert top["duration_s"]["x-unit"] == "s" and defs["PlantTable"]["properties"]["io_hz"]["x-unit"] == "Hz"
    assert defs["EventTable"]["properties"]["target"]["enum"] == ["plant", "controller", "bus"]


def _rows(ref: np.ndarray, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = ref.size
    plant, ctrl = np.zeros((n, len(PLANT_COLUMNS))), np.zeros((n, len(CONTROLLER_COLUMNS)))
    plant[:, 0] = ctrl[:, 0] = np.arange(n)
    plant[:, PLANT["x"]], ctrl[:, CONTROLLER["x_ref"]], ctrl[:, CONTROLLER["motor_cmd"]] = x, ref, u
    ctrl[:, CONTROLLER["y_lvdt"]] = x
    return plant, ctrl


def test_the_settled_metric_leaves_out_every_edge_of_a_square_wave():
    """A square wave through its prefilter, tracked with a 1e-4 m offset and a 3 mm error for 0.4 s after every
    edge: after the transient the edges dominate; settled (0.5 s after each edge on), only the offset is left."""
    period, n = 1e-3, 24_000
    ref = reference_table({"kind": "square", "amplitude_m": 0.005, "period_s": 4.0}, n, period)[:, 0]
    k = np.arange(n)
    x = ref + 1e-4 + np.where(((k - 1) % 2000 < 400) & (k > 2000), 3e-3, 0.0)  # the filtered edges, 2 s apart
    u = np.sin(k * 1e-3) * 150.0
    u[5000] = -171.5
    m = compute(*_rows(ref, x, u), period, 1.0, "lockstep", 178.0, "square")
    assert m["tracking_rms_after_transient_m"] > 10 * m["tracking_rms_settled_m"]
    assert m["tracking_rms_settled_m"] == pytest.approx(1e-4, rel=1e-9)
    assert m["tracking_max_settled_m"] == pytest.approx(1e-4, rel=1e-9)
    assert m["steady_state_rms_m"] == pytest.approx(1e-4, rel=1e-9)
    assert m["control_effort_max_rad_s"] == 171.5
    wider = compute(*_rows(ref, x, u), period, 1.0, "lockstep", 178.0, "square", settle_s=0.3)
    assert wider["tracking_max_settled_m"] == pytest.approx(3.1e-3)  # a window shorter than the error's 0.4 s


def test_the_settled_metric_of_a_sine_is_the_after_transient_one():
    period, n = 1e-3, 5000
    ref = reference_table({"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 0.5}, n, period)[:, 0]
    x = ref + 1e-4 * np.cos(np.arange(n))
    m = compute(*_rows(ref, x, np.zeros(n)), period, 1.0, "lockstep", 178.0, "sine")
    assert m["tracking_rms_settled_m"] == m["tracking_rms_after_transient_m"]


def test_a_run_ending_inside_the_window_after_an_edge_says_why_it_has_no_settled_metric():
    period, n = 1e-3, 1400
    ref = np.where(np.arange(n) < 1000, 0.0, 0.005)  # an edge at 1.0 s, the run ends 0.4 s later
    m = compute(*_rows(ref, ref, np.zeros(n)), period, 0.9, "lockstep", 178.0, "step")
    assert "tracking_rms_after_transient_m" in m and "tracking_rms_settled_m" in m  # 0.9 .. 1.0 s counts
    m = compute(*_rows(ref, ref, np.zeros(n)), period, 1.0, "lockstep", 178.0, "step")
    assert "tracking_rms_settled_m" not in m
    assert m["not_measured"]["tracking_rms_settled_m"] == ("no joined sample after transient_s = 1 s and 0.5 s after "
                                                           "the latest reference edge")
