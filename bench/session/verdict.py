"""The verdict: the run's data gathered once (`gather`: the tables, the bench's stalls, the device
checks' scan of the bus log), then its metrics assembled from that data and the nodes' reports,
judged by the plan's criteria and the faults' default ones, into one frozen `RunRecord`."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from bench.core.events import RunEvent
from bench.core.outcomes import RunOutcome, run_outcome
from bench.judging import device_checks
from bench.judging import metrics as metrics_mod
from bench.judging import reactions as faults
from bench.judging import stalls as bf
from bench.judging.criteria import Criterion, Judgement, judge_all
from bench.plans.plan import Plan
from bench.rundata import tables as telemetry_tables
from bench.rundata.recording import can_log_formats
from bench.rundata.run import RunData
from bench.rundata.stream import TelemetryStore
from bench.rundata.tables import Tables
from bench.session.ending import Ending
from bench.session.monitor import may_end_early
from protocols.telemetry import CONTROLLER_COLUMNS, PLANT, PLANT_COLUMNS

NCOLS = {"plant": len(PLANT_COLUMNS), "controller": len(CONTROLLER_COLUMNS)}
LATENESS = PLANT["lateness_us"]
# timing percentiles exact up to this many samples (4.4 min at 1 kHz; 2 MB a quantity), then to 0.05 us
# (bench/judging/metrics.py Distribution): two accumulators of five quantities each stay under 50 MB
EXACT_PERCENTILES = 2**18
CAN_LOG_LOST = "can_log_lost"  # the session's event: frames the recorder's socket had no room for


@dataclass(frozen=True)
class Evidence:
    """What the session gathered, handed to `judge` once every resource is closed."""

    plan: Plan
    run_dir: Path
    store: TelemetryStore
    exits: dict[str, tuple[int | None, str]]  # child -> (exit code, signal name)
    rss: dict[str, list[tuple[float, int]]]
    frames_recorded: dict[str, int]
    log_write_errors: int
    cpu_share: float
    supervisor_faults: tuple[bf.Fault, ...] = ()  # the monitor's: it fell behind (bench/judging/stalls.py)


def telemetry(ev: Evidence, events: list[RunEvent]) -> Tables:
    """The run's tables, sorted by sample, on disk: sorted from the stream file in bounded memory
    (a store without a stream file from memory); an external side rebuilt from the bus log, a
    chunk at a time (bench/rundata/external.py)."""
    plan = ev.plan
    if ev.store.stream is not None:
        stats = telemetry_tables.build(ev.store.stream, ev.run_dir, NCOLS)
        for name, n in stats.dropped_behind.items():
            if n:
                events.append(RunEvent(time.time(), "bench", "telemetry_rows_dropped",
                                       f"{n} {name} telemetry rows came after their part of the table was written "
                                       f"(a repeat of a written sample, or more than {telemetry_tables.LATE_SLACK} "
                                       "samples late): left out", fields={"stream": name, "rows": n}))
    else:
        telemetry_tables.write(ev.run_dir, {"plant": ev.store.table("plant"), "controller": ev.store.table("controller")})
    if plan.external:
        from bench.rundata import external
        external.replace_side(ev.run_dir, plan)
    if ev.store.stream is not None:  # the tables checked against the stream: the stream kept compact, else both
        kept = telemetry_tables.keep_tables(ev.store.stream, ev.run_dir, stats)
        events.append(RunEvent(time.time(), "bench", "telemetry_kept" if kept.compact else "telemetry_kept_both",
                               f"{ev.store.stream.name} compact beside the tables ({kept.bytes_before} -> "
                               f"{kept.bytes_after} bytes: arrival times, blocks and rows the tables lack)"
                               if kept.compact else f"the stream and the tables both kept: {kept.why}",
                               fields={"bytes_before": kept.bytes_before, "bytes_after": kept.bytes_after}))
    return Tables(ev.run_dir)


def gather(ev: Evidence, events: list[RunEvent]) -> RunData:
    """The run's data, built once: the only place the stream and the bus log are read for judging."""
    tables = telemetry(ev, events)
    found = bench_faults_found(ev, tables)
    wins = bf.windows(found, settle_samples(ev.plan), tables.last_joined())
    device, error = device_scan(ev, tables, wins)
    return RunData(tables, tuple(found), tuple(wins), device, error)


def settle_samples(plan: Plan) -> int:
    """How long after a bench fault the loop may still be settling, in samples (bench_faults.settle_s)."""
    return round(bf.Tolerance.from_dict(plan.bench_faults).settle_s * plan.plant.io_hz)


def device_scan(ev: Evidence, tables: Tables, wins: list[bf.Window]) -> tuple[dict[str, Any] | None, str]:
    """bench/judging/device_checks.py's counts over the bus log, the bench-fault windows left out
    ((None, "") with no bus log); (None, why) when the log cannot be read."""
    plan = ev.plan
    if not can_log_formats(ev.run_dir):  # no bus log (a run judged from telemetry alone): nothing to check
        return None, ""
    paced = "controller" if plan.external == "plant" else "plant"
    k_first = int(tables.read(paced, 0, 1)[0, 0]) if tables.rows(paced) else None
    rel = [(w.first - k_first, w.last - k_first) for w in wins] if k_first is not None else []
    try:
        return device_checks.scan(ev.run_dir, plan, k_first, rel), ""
    except Exception as exc:  # a log the checks cannot read: the device is not judged on it, said so
        return None, f"{type(exc).__name__}: {exc}"


def processes(ev: Evidence) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, (code, sig) in ev.exits.items():
        rep_path = ev.run_dir / f"{name}.report.json"
        rep = json.loads(rep_path.read_text()) if rep_path.is_file() else {}
        out[name] = {"exit_code": code, "exit_signal": sig, "report": rep}
    return out


def assemble(ev: Evidence, run: RunData, per_sample: dict[str, Any], procs: dict[str, Any],
             events: list[RunEvent]) -> dict[str, Any]:
    plan = ev.plan
    m = dict(per_sample)
    m["telemetry_batch_gaps"] = dict(ev.store.batch_gaps)
    m["rss_kib"] = {name: {"first": v[0][1], "last": v[-1][1], "max": max(x for _, x in v), "samples": len(v),
                           "span_s": v[-1][0] - v[0][0], "series": v} for name, v in ev.rss.items() if v}
    if plan.external:
        m["external"] = plan.external
        m["true_position_recorded"] = plan.external != "plant"  # a real rig shows only its LVDT
    # the supervisor's whole process: recorder, ground station, Rerun logging (and the children too on virtual)
    m["supervisor_cpu_share"] = ev.cpu_share
    m["can_frames_recorded"] = ev.frames_recorded
    m["can_log_write_errors"] = ev.log_write_errors
    m["frames"] = {name: p["report"].get("rx", {}).get("frames", {}) for name, p in procs.items()}
    demand = procs.get("controller", {}).get("report", {}).get("demand")
    if demand:
        m["demand_received"], m["demand_late"] = demand["received"], demand["late"]
    m["frames_sent"] = {name: p["report"].get("tx", {}) for name, p in procs.items()}
    if "gateway" in procs:
        m["gateway"] = procs["gateway"]["report"].get("sides", {})
    m.update(faults.reaction_metrics(plan, run, procs, events))
    m.update(wire_counts(procs))
    if "lvdt_never_sent" in m and "samples_missing" in m:
        lost = m.get("lvdt_lost_on_wire", 0) + 4 * sum(m["telemetry_batch_gaps"].values())  # a batch: <= 4 rows
        m["samples_unaccounted"] = max(0, m["samples_missing"] - m["lvdt_never_sent"] - lost)
    return m


def wire_counts(procs: dict[str, Any]) -> dict[str, int]:
    """What was never sent (periods a plant stall swallowed: no LVDT frame exists for them) apart
    from what was sent and lost on the wire (sequence gaps at the receiver, minus the former)."""
    plant = procs.get("plant", {}).get("report", {})
    out: dict[str, int] = {}
    if "periods_swallowed" in plant:
        out["lvdt_never_sent"] = int(plant["periods_swallowed"])
        ctrl_rx = procs.get("controller", {}).get("report", {}).get("rx", {}).get("frames", {})
        if "EHA_LVDT" in ctrl_rx:
            out["lvdt_lost_on_wire"] = max(0, int(ctrl_rx["EHA_LVDT"].get("lost", 0)) - out["lvdt_never_sent"])
    cmd_rx = plant.get("rx", {}).get("frames", {}).get("EHA_MotorSpeedCmd")
    if cmd_rx is not None:
        out["commands_lost_on_wire"] = int(cmd_rx.get("lost", 0))
    return out


def bench_sides(plan: Plan) -> tuple[str, ...]:
    """The tables the bench's own nodes fill (an external side's is rebuilt from the bus log: the device's)."""
    return tuple(name for name in ("plant", "controller") if plan.external != name)


def bench_faults_found(ev: Evidence, tables: Tables) -> list[bf.Fault]:
    """The bench's own faults: the monitor's; in real time those in the plant's rows, chunk by chunk;
    in lockstep every gap in the rows of the bench's own nodes (no sample can be skipped there: a
    gap is telemetry the supervisor lost)."""
    plan = ev.plan
    found = list(ev.supervisor_faults)
    if plan.mode == "lockstep":
        for name in bench_sides(plan):
            before: int | None = None
            for rows in tables.chunks(name):
                gaps = bf.telemetry_gaps(rows[:, 0], before)
                found += gaps if name == "plant" else [g for f in gaps for g in sent_in(tables, f)]
                before = int(rows[-1, 0])
    if plan.mode == "realtime" and plan.external != "plant":  # a real rig's timing is its own
        tol = bf.Tolerance.from_dict(plan.bench_faults)
        k_before: int | None = None
        for rows in tables.chunks("plant"):
            found += bf.faults_in(rows[:, 0], rows[:, LATENESS], 1.0 / plan.plant.io_hz, tol.late_periods, k_before)
            k_before = int(rows[-1, 0])
    return found


def sent_in(tables: Tables, gap: bf.Fault) -> list[bf.Fault]:
    """The part of a gap in the controller's rows that the plant's rows have: the controller answers
    only the samples the plant sent (an external plant may skip some, the device's doing), so only
    those are rows the bench lost."""
    k = tables.between("plant", gap.first, gap.first + gap.swallowed - 1)[:, 0].astype(np.int64)
    if k.size == 0:
        return []
    cut = np.flatnonzero(np.diff(k) != 1) + 1
    return [bf.Fault(int(run[0]), int(run[-1]) + 1, bf.TELEMETRY_LOST, int(run.size)) for run in np.split(k, cut)]


def sample_metrics(ev: Evidence, run: RunData) -> tuple[dict[str, Any], dict[str, Any], list[bf.Window]]:
    """(metrics on all samples, the bench-fault metrics with every per-sample metric again on the
    samples outside the windows (`<metric>_outside_bench_faults`), the windows): one pass over the
    joined tables, a chunk at a time, so a run of any length is judged in bounded memory."""
    plan = ev.plan
    period = 1.0 / plan.plant.io_hz
    tol = bf.Tolerance.from_dict(plan.bench_faults)
    tables = run.tables
    # windows not yet clipped at the last joined sample: the same mask on every joined sample
    reach = bf.windows(list(run.stalls), settle_samples(plan))
    args = (period, plan.transient_s, plan.mode, plan.controller_config().model.omega_max,
            (plan.demand or plan.reference).get("kind", "seed"))
    whole = metrics_mod.Accumulator(*args, exact_values=EXACT_PERCENTILES)
    outside: metrics_mod.Accumulator | None = None
    k_first, k_last, kept = 0, -1, 0
    for k, p, c in tables.joined():
        if outside is None:
            k_first = int(k[0])
            outside = metrics_mod.Accumulator(*args, k_start=k_first, exact_values=EXACT_PERCENTILES)
        whole.add(k, p, c)
        keep = ~bf.mask(k, reach)
        outside.add(k[keep], p[keep], c[keep])
        kept += int(np.count_nonzero(keep))
        k_last = int(k[-1])
    m = whole.result(tables.rows("plant"), tables.rows("controller"))
    joined_any = outside is not None
    wins = list(run.windows)
    span = k_last - k_first + 1
    excluded = bf.covered(k_first, k_last, wins) if joined_any else 0
    fraction = excluded / span if span > 0 else 0.0
    out: dict[str, Any] = {
        "bench_faults": {"windows": [w.as_dict() for w in wins], "excluded_samples": excluded, "samples": span,
                         "fraction": fraction, "max_fraction": tol.max_fraction,
                         "late_bound_us": tol.late_periods * period * 1e6, "settle_s": tol.settle_s},
        "bench_fault_fraction": fraction, "bench_fault_windows": len(wins)}
    if joined_any:
        out["bench_faults"]["telemetry_lost_samples"] = bf.telemetry_lost(list(run.stalls), k_first, k_last)
    mo = (outside or metrics_mod.Accumulator(*args)).result(0, 0)
    for name in metrics_mod.PER_SAMPLE:
        if name in mo:
            out[name + bf.OUTSIDE] = mo[name]
    if joined_any and "samples_missing" in mo:  # samples neither recorded nor inside a window
        out["samples_missing" + bf.OUTSIDE] = (span - excluded) - kept
    why = mo.get(metrics_mod.NOT_MEASURED_KEY, {})
    out[metrics_mod.NOT_MEASURED_KEY] = {(n if n == "*" else n + bf.OUTSIDE): r for n, r in why.items()}
    return m, out, wins


WINDOW_EVENTS = 50  # events for the first windows; the rest in one event (all of them in summary.json)


def window_events(wins: list[bf.Window]) -> list[RunEvent]:
    """An event per window: never a window excluded silently."""
    out = [RunEvent(time.time(), "bench", "bench_fault_window",
                    f"bench fault window at sample {w.first}: samples {w.first}-{w.last} "
                    f"({', '.join(w.as_dict()['kinds'])}) excluded from *{bf.OUTSIDE}", w.first, w.as_dict())
           for w in wins[:WINDOW_EVENTS]]
    if len(wins) > WINDOW_EVENTS:
        rest = wins[WINDOW_EVENTS:]
        out.append(RunEvent(time.time(), "bench", "bench_fault_windows_more",
                            f"{len(rest)} more bench fault windows from sample {rest[0].first}, "
                            f"{sum(w.last - w.first + 1 for w in rest)} samples: summary.json metrics.bench_faults",
                            rest[0].first, {"windows": len(rest)}))
    return out


def device_metrics(ev: Evidence, run: RunData, events: list[RunEvent]) -> dict[str, Any]:
    """The device checks' counts the run's data holds, a rig's overruns read as its own; the
    receiving nodes' own counts beside them (the cross-check)."""
    plan = ev.plan
    if run.device_error:
        events.append(RunEvent(time.time(), "bench", "device_checks_failed",
                               f"device checks: the bus log could not be read: {run.device_error}"))
        return {}
    if run.device is None:
        return {}
    m = dict(run.device)
    if plan.external == "plant" and m.get("plant_frames_sent", {}).get("EHA_PlantStatus") and "plant_overruns_reported" in m:
        m["plant_overrun_fraction"] = m["plant_overruns_reported"] / max(1, round(plan.duration_s * plan.plant.io_hz))
        m["plant_overrun_cycles"] = m["plant_overruns_reported"]  # the rig's own count, as its status frames said
    if plan.mode == "realtime" and m.get("plant_sample_jump"):  # periods a rig skipped and said so are its overruns
        m["plant_sample_jump"] = max(0, m["plant_sample_jump"] - m.get("plant_overruns_reported", 0))
    return m


def device_criteria(plan: Plan, m: dict[str, Any]) -> list[Criterion]:
    """The default device criteria (bench/judging/metrics.py DEVICE_LIMITS) of the judged sides, for the
    metrics this run produced."""
    sides = device_checks.judged_sides(plan)
    # a rig's overruns: the tolerance the bench grants its own plant's timing faults (bench_faults.max_fraction)
    own = {"plant_overrun_fraction": bf.Tolerance.from_dict(plan.bench_faults).max_fraction}
    return [Criterion(name, max=float(own.get(name, limit)), units=units, description=f"device: {what}")
            for name, (limit, units, what) in metrics_mod.DEVICE_LIMITS.items()
            if name.split("_")[0] in sides and name in m]


def judge(ev: Evidence, ending: Ending | None, events: list[RunEvent], run: RunData | None = None) -> tuple[Any, ...]:
    """(outcome, judgements as dicts, metrics, processes, error) of the finished run, from its data
    (gathered here when not given)."""
    plan = ev.plan
    run = run if run is not None else gather(ev, events)
    procs = processes(ev)
    for tag in procs.get("gateway", {}).get("report", {}).get("applied", []):
        events.append(RunEvent.from_statustext(time.time(), "gateway", tag))
    per_sample, outside, wins = sample_metrics(ev, run)
    m = assemble(ev, run, per_sample, procs, events)
    nm = {**outside.pop(metrics_mod.NOT_MEASURED_KEY), **m.get(metrics_mod.NOT_MEASURED_KEY, {})}
    m.update(outside)
    if nm:
        m[metrics_mod.NOT_MEASURED_KEY] = nm
    m.update(device_metrics(ev, run, events))
    m["device_receiver_counts"] = receiver_counts(plan, procs)
    events.extend(window_events(wins))
    expected = round(plan.duration_s * plan.plant.io_hz)
    # lockstep must record every sample; in real time the plant integrates the periods a stall
    # swallowed without a telemetry row (counted as overruns, judged by `samples_missing` criteria)
    floor = 0.0 if may_end_early(plan) else 0.99 if plan.mode == "lockstep" else 0.5
    if ending is None and m.get("joined_rows", 0) < expected * floor:
        ending = Ending.stalled(f"only {m.get('joined_rows', 0)} of {expected} samples recorded")
    dev = device_criteria(plan, m)
    judgements = [not_charged(j, m) for j in
                  judge_all(plan.criteria + faults.default_criteria(plan) + tuple(dev), m, plan.mode)]
    failed = [j.criterion.metric for j in judgements if j.outcome.value == "FAIL" and j.criterion in dev]
    blame = device_checks.cause(m, failed, plan)
    lost = sum(int(e.fields.get("frames", 0)) for e in events if e.code == CAN_LOG_LOST)
    if lost and failed:  # the bus log lacks frames the bench lost: its checks cannot blame the device
        why = (f"the CAN recorder lost {lost} frames (its socket overflowed): the bus log is incomplete, so its "
               f"device checks ({', '.join(failed)}) are not conclusive")
        blame = ""  # judgements shown as they came out; the run is INVALID unless the device ended it
        if ending is None or ending.bench_failed:
            ending = Ending.bench(f"{ending.reason}; {why}" if ending else why)
    # the device checks are listed among the criteria for an external device, else when they fail
    shown = tuple(j.as_dict() for j in judgements if plan.external or j.criterion not in dev or j.outcome.value != "PASS")
    if blame and (ending is None or not ending.bench_failed or ending.explicable):
        # the device's own frames, outside every bench-fault window: conclusive whatever else happened
        why = "; ".join(x for x in (blame, ending.reason if ending else "") if x)
        return RunOutcome.FAIL, shown, m, procs, why
    if blame and ending is not None:
        ending = Ending.bench(f"{ending.reason} (the bus also showed: {blame})")
    if ending is not None and not ending.bench_failed:
        outcome = RunOutcome.FAIL  # the device under test ended the run: that much is conclusive
    else:
        outcome = run_outcome((j.outcome for j in judgements), bench_failed=ending is not None)
    error = ending.reason if ending else ""
    invalid = bf.invalid_reason(m["bench_fault_fraction"], wins, bf.Tolerance.from_dict(plan.bench_faults))
    if invalid:  # the bench, not the device, shaped this run: never a FAIL of the device
        outcome, error = RunOutcome.INVALID, "; ".join(x for x in (error, invalid) if x)
    return outcome, shown, m, procs, error


def not_charged(j: Judgement, m: dict[str, Any]) -> Judgement:
    """`samples_missing` judged without the samples whose rows the bench's telemetry lost (inside
    bench-fault windows named telemetry_lost, judged by the `*_outside_bench_faults` metrics): a
    row the supervisor lost is never the device's missing sample. Any other judgement as it is."""
    lost = m.get("bench_faults", {}).get("telemetry_lost_samples", 0)
    if j.criterion.metric != "samples_missing" or not lost or j.value is None:
        return j
    again = j.criterion.judge({"samples_missing": max(0, int(j.value) - lost)})
    wins = [f"{w['first_sample']}-{w['last_sample']}" for w in m["bench_faults"]["windows"]
            if bf.TELEMETRY_LOST in w["kinds"]]
    return replace(again, reason=f"{int(j.value)} samples missing, {lost} of them rows the bench's telemetry lost "
                                 f"(bench-fault windows {', '.join(wins[:5])}{' ...' if len(wins) > 5 else ''}): "
                                 "not charged to the device")


def receiver_counts(plan: Plan, procs: dict[str, Any]) -> dict[str, Any]:
    """What the bench's receiving node counted of the other side's frames (the checks' cross-check)."""
    out: dict[str, Any] = {}
    plant = procs.get("plant", {}).get("report", {})
    if plant:
        out["plant_received_commands"] = {**plant.get("rx", {}).get("frames", {}).get("EHA_MotorSpeedCmd", {}),
                                          **plant.get("commands", {})}
    ctrl = procs.get("controller", {}).get("report", {})
    if ctrl:
        out["controller_received_lvdt"] = ctrl.get("rx", {}).get("frames", {}).get("EHA_LVDT", {})
    return out
