"""The declared metrics: name, unit, what each measures, how it is computed, which runs produce it.

A plan may judge only a declared number (checked at load); `hil-bench metrics` and the docs site's
metrics page are generated from these declarations. A bus fault's metrics are derived here from
its class's data (`protocols/faults.py`: counter, detected_by, counted_by, reports_count), so every
fault registered before this module is imported has its metrics; the computing code is
bench/judging/metrics.py, the reactions' bench/judging/reactions.py.

Windows, as the `how` texts name them: "the whole run" is every sample both sides recorded;
"after the transient" is the samples at t >= transient_s (the plan's key, t from the run's first
sample); "settled" also skips EDGE_SETTLE_S after every reference edge (a reference that starts to
move after resting more than PLATEAU_MIN samples).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from bench.judging.stalls import OUTSIDE
from protocols import faults as fault_registry

BOTH = ("lockstep", "realtime")
NOT_MEASURED_KEY = "not_measured"  # metrics[NOT_MEASURED_KEY]: {metric: why the run did not produce it}
PLATEAU_MIN = 20  # a plateau (a reference at rest) is a run of more than this many settled samples
SETTLED = 1e-9  # |change of the reference| below this, m per sample: the reference is at rest
EDGE_SETTLE_S = 0.5  # the *_settled metrics skip this long after every reference edge (the prefilter's step
# reaches 99% in 0.5 s at its default tau of 0.05 s, the shipped controllers settle with it)
Kind = Literal["number", "flag", "text", "dict"]


@dataclass(frozen=True)
class Metric:
    name: str
    units: str  # "" = unitless
    description: str  # what it measures
    modes: tuple[str, ...] = BOTH  # the run modes that produce it
    needs: str = ""  # the condition besides the mode, e.g. "a square reference"
    how: str = ""  # how it is computed: the window and the formula
    kind: Kind = "number"  # "dict": a table per source, frame or process; only numbers can be judged

    @property
    def judgeable(self) -> bool:
        return self.kind == "number"

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "modes": list(self.modes), "judgeable": self.judgeable}


METRICS: dict[str, Metric] = {}


def declare(name: str, units: str, description: str, modes: tuple[str, ...] = BOTH, needs: str = "", *,
            how: str = "", kind: Kind = "number") -> Metric:
    """Register a metric; a name is declared once."""
    m = Metric(name, units, description, tuple(modes), needs, how, kind)
    if name in METRICS and METRICS[name] != m:
        raise ValueError(f"metric {name!r} declared twice, differently")
    METRICS[name] = m
    return m


def not_measured_reason(name: str, metrics: dict[str, Any], mode: str) -> str:
    """Why a declared metric is missing from this run's metrics."""
    said = metrics.get(NOT_MEASURED_KEY, {}).get(name) or metrics.get(NOT_MEASURED_KEY, {}).get("*")
    if said:
        return said
    m = METRICS.get(name)
    if m is None:
        return f"{name} is not a declared metric"
    if mode not in m.modes:
        return f"{name} is produced by {' and '.join(m.modes)} runs only; this run was {mode}"
    if m.needs:
        return f"{name} needs {m.needs}; this run had none"
    return f"{name} was not produced by this run"


_E = "e = x - x_ref, the plant's true position minus the controller's reference, per sample"
for _name, _units, _desc, _how in (
    ("plant_rows", "rows", "telemetry rows the plant sent", "count of the plant's telemetry rows"),
    ("controller_rows", "rows", "telemetry rows the controller sent", "count of the controller's telemetry rows"),
    ("joined_rows", "rows", "samples both sides recorded", "count of the samples in both sides' telemetry"),
    ("duration_recorded_s", "s", "span of the joined samples", "(last joined sample - first sample + 1) * period"),
    ("tracking_rms_m", "m", "RMS tracking error over the whole run", f"sqrt(mean(e^2)) over the whole run; {_E}"),
    ("tracking_max_m", "m", "largest tracking error over the whole run", f"max |e| over the whole run; {_E}"),
    ("tracking_rms_after_transient_m", "m", "RMS tracking error after the start's transient",
     f"sqrt(mean(e^2)) over the samples at t >= transient_s; {_E}. A square wave's edges stay in: "
     "see tracking_rms_settled_m"),
    ("tracking_max_after_transient_m", "m", "largest tracking error after the start's transient",
     "max |e| over the samples at t >= transient_s"),
    ("tracking_rms_settled_m", "m", "RMS tracking error with the response to every reference edge left out",
     f"sqrt(mean(e^2)) over the samples at t >= transient_s that are at least {EDGE_SETTLE_S:g} s after the latest "
     "reference edge (where a reference that rested more than 20 samples starts to move: a square's or step's "
     "edge, a trapezoid's ramp); for a sine or the seed reference it equals tracking_rms_after_transient_m"),
    ("tracking_max_settled_m", "m", "largest tracking error with the response to every reference edge left out",
     "max |e| over the samples of tracking_rms_settled_m"),
    ("tracking_rms_lvdt_m", "m", "RMS of the LVDT reading minus the reference after the transient",
     "sqrt(mean((y_lvdt - x_ref)^2)) over the samples at t >= transient_s: what the controller saw"),
    ("control_effort_rms_rad_s", "rad/s", "RMS motor speed command", "sqrt(mean(u^2)) over the whole run, u the "
     "controller's motor speed command"),
    ("control_effort_max_rad_s", "rad/s", "peak motor speed command", "max |u| over the whole run, u the "
     "controller's motor speed command (the plant clips it at its omega_max)"),
    ("saturation_time_s", "s", "time the command sat at the motor's speed limit",
     "count of samples with |u| >= omega_max (within 1e-6 relative) * period, over the whole run"),
    ("samples_missing", "samples", "samples between the first and last joined one that no side recorded",
     "last joined sample - first joined sample + 1 - joined_rows"),
    ("supervisor_cpu_share", "cores", "CPU time of the supervisor process over wall time, first sample to the stop",
     "the supervisor's user+system CPU seconds / the wall seconds from the first sample to the stop (1 = one core "
     "busy); bring-up and the work after the stop are the supervisor_cpu event's"),
    ("can_log_write_errors", "frames", "frames the CAN log writer could not store", "count over the run"),
):
    declare(_name, _units, _desc, how=_how)
for _name, _units, _desc in (
    ("telemetry_batch_gaps", "batches", "telemetry batches lost, per source"),
    ("rss_kib", "KiB", "resident memory per process over the run"),
    ("can_frames_recorded", "frames", "recorded CAN frames per frame name"),
    ("frames", "", "each node's receive statistics per frame (received, CRC and counter errors, ...)"),
    ("frames_sent", "frames", "each node's transmit counts per frame"),
):
    declare(_name, _units, _desc, how="a table, one entry per source; not judgeable as a whole", kind="dict")
_PLATEAU = ("the last 25% of each plateau of the reference (a run of more than 20 samples whose |np.gradient(x_ref)| "
            "< 1e-9 m); a plateau still open at the end counts too")
declare("steady_state_rms_m", "m", "steady-state error of a square wave: RMS over the settled end of each plateau",
        needs="a square reference", how=f"sqrt(mean(e^2)) over {_PLATEAU}")
declare("steady_state_max_m", "m", "steady-state error of a square wave: the largest over the settled end of each "
        "plateau", needs="a square reference", how=f"max |e| over {_PLATEAU}")
declare("plant_overrun_cycles", "cycles", "plant periods late by more than half a period", modes=("realtime",),
        how="count of samples whose plant lateness > period / 2, over the whole run")
for _prefix, _what, _modes, _how in (
        ("plant_lateness", "plant loop lateness", ("realtime",), "the plant's wake-up minus its due time, per period"),
        ("controller_lateness", "controller loop lateness", ("realtime",), "an LVDT frame's arrival at the "
         "controller minus the earliest arrival seen so far on the sample grid (arrival jitter), per sample"),
        ("latency", "LVDT-to-command round trip", ("realtime",), "from the plant's LVDT send to the plant's "
         "seeing the command that echoes it, per sample that has one"),
        ("plant_compute", "plant compute time per period", BOTH, "the plant's CPU time for one step"),
        ("controller_compute", "controller compute time per period", BOTH, "the controller's time for one step")):
    for _q in ("p50", "p99", "max"):
        declare(f"{_prefix}_{_q}_us", "us", f"{_q} of the {_what}", modes=_modes,
                how=f"{_q} over the whole run of {_how} (exact to 2**18 samples, then to 0.05 us)")
declare("demand_received", "frames", "position demands the controller received", needs="a streamed demand",
        how="count of EHA_PositionDemand frames the controller took")
declare("demand_late", "frames", "position demands that came after their sample", needs="a streamed demand",
        how="count of samples whose demand had not come when the controller stepped (it held the last one)")
declare("external", "", "the side that is a real device", needs="an external device", kind="text",
        how="the plan's external key")
declare("true_position_recorded", "", "false when x is the LVDT of a real rig", needs="an external device",
        kind="flag", how="true when the plant is the emulator")
declare("gateway", "", "the gateway's per-direction counts", needs="the gateway in the path", kind="dict",
        how="a table of frames forwarded, dropped, delayed, corrupted per direction")
declare("samples_unaccounted", "samples", "samples no side recorded that were neither never sent (a plant stall "
        "swallowed them) nor lost on the wire or the telemetry path (0 is the target)", modes=("realtime",),
        how="samples_missing - lvdt_never_sent - frames lost on the wire - rows of lost telemetry batches "
        "(bench/session/verdict.py)")
declare("lvdt_never_sent", "frames", "LVDT frames the plant never sent: periods a plant stall swallowed",
        modes=("realtime",), how="the plant's count of periods it skipped")
declare("lvdt_lost_on_wire", "frames", "LVDT frames sent and not received by the controller (0 outside planned "
        "faults)", modes=("realtime",), how="the plant's sent count - the controller's received count")
declare("commands_lost_on_wire", "frames", "command frames sent and not received by the plant (0 outside planned "
        "faults)", modes=("realtime",), how="the controller's sent count - the plant's received count")
declare("bench_faults", "", "the bench's own timing faults: windows of samples, kinds, fraction", kind="dict",
        how="bench/judging/stalls.py: windows where the plant was late, stalled, telemetry was lost or the "
        "supervisor fell behind, each extended to let the loop settle")
declare("bench_fault_fraction", "", "share of the run's samples inside bench-fault windows",
        how="samples in bench-fault windows / the run's samples")
declare("bench_fault_windows", "windows", "bench-fault windows found (plant late, stalls, telemetry lost, "
        "supervisor behind)", how="count of the windows of bench_faults")

declare("events_planned", "events", "scheduled events in the plan", needs="scheduled events")
declare("events_confirmed", "events", "scheduled events their target confirmed", needs="scheduled events")
declare("silent_side_reported", "", "1 when the plant reported the controller silent in lockstep", ("lockstep",),
        "a silencing fault")
declare("watchdog_detection_s", "s", "from a silencing fault to the plant's zeroed motor", ("realtime",),
        "a silencing fault and a watchdog trip")
declare("sensor_fault_reaction_s", "s", "from a failed LVDT to the controller's zero command", needs="an lvdt_fail fault")


def declare_bus_fault(cls: type[fault_registry.BusFault]) -> None:
    """A bus fault's metrics, from its class's data: detected over injected for a fault its receivers'
    E2E check must see (`detected_by`), counted over sent for one sending junk frames (`counted_by`),
    the gateway's count of its own for one that `reports_count`."""
    name, counter = cls.name, cls.counter
    if cls.detected_by:
        declare(f"bus_{name}_injected", "frames", f"frames the gateway {counter}", needs=f"a bus {name} fault")
        declare(f"bus_{name}_detected", "detected / injected", f"{cls.detected_by} counts at the receiver over "
                f"frames {counter}", needs=f"a bus {name} fault that injected a frame")
    if cls.counted_by:
        declare(f"bus_{name}_injected", "frames", cls.junk_texts[0], needs=f"a bus {name} fault")
        declare(f"bus_{name}_counted", "counted / sent", cls.junk_texts[1],
                needs=f"a bus {name} fault that sent a frame")
        if cls.checks_acted_on:
            declare(f"bus_{name}_acted_on", "frames", "frames a node accepted beyond what its peer sent",
                    needs=f"a bus {name} fault")
    if cls.reports_count:
        declare(f"bus_{counter}", "frames", f"frames the gateway {counter}", needs=f"a bus {name} fault")


for _cls in fault_registry.bus_faults():
    declare_bus_fault(_cls)

# every metric bench.judging.metrics.compute produces, judged again on the samples outside the bench-fault windows
# (bench/judging/stalls.py): a plan picks that form by the name, e.g. tracking_rms_m_outside_bench_faults
PER_SAMPLE = ("joined_rows", "duration_recorded_s", "tracking_rms_m", "tracking_max_m", "tracking_rms_after_transient_m",
              "tracking_max_after_transient_m", "tracking_rms_settled_m", "tracking_max_settled_m",
              "tracking_rms_lvdt_m", "control_effort_rms_rad_s", "control_effort_max_rad_s", "saturation_time_s",
              "samples_missing", "steady_state_rms_m", "steady_state_max_m", "plant_overrun_cycles",
              *(n for n in METRICS if n.endswith(("_p50_us", "_p99_us", "_max_us"))))
for _name in PER_SAMPLE:
    _m = METRICS[_name]
    declare(_name + OUTSIDE, _m.units, f"{_m.description}, on the samples outside bench-fault windows", _m.modes,
            _m.needs, how=f"as {_name}, on the samples outside the bench-fault windows (bench_faults)")
