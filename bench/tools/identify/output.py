"""What an identification leaves: a plant preset the emulator runs, and report.html.

The preset names its base (the datasheet's fixed parameters: area, displacement, volumes, limits)
and sets each fitted value that the data determine (`writes`); the stand-ins an LVDT-only log fits
for the oil compliance and the values the data leave free keep their base values; where it came from
(logs, date, figures, which values the data did not identify) is in its comments, since a preset's
keys are parameters.
"""

from __future__ import annotations

import datetime as dt
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from bench.report import html
from bench.report.plots import _plt
from bench.tools.identify.fit import EXCITES, Estimate, IdResult

PHYSICS = (
    "The motor is a speed source, so the position is nearly the integral of the motor speed: an "
    "LVDT-only log identifies the motor lag, the command delay and the LVDT offset (given the start "
    "position). Friction reaches the LVDT only through the oil's compliance (a few um), and the "
    "hydraulic mode (about 1.2 kHz) lies above the LVDT's 500 Hz Nyquist rate, so friction, bulk "
    "modulus and leakage need the chamber pressures; they appear in an LVDT-only log only as the "
    "ratio friction/bulk modulus."
)


def preset_text(res: IdResult, base: str, written: dt.datetime | None = None) -> str:
    """The preset's TOML: base, identified values, provenance in comments."""
    when = (written or dt.datetime.now(dt.UTC)).strftime("%Y-%m-%dT%H:%M:%SZ")
    lines = ["# A plant preset identified by `hil-bench identify` from CAN logs.", f"# written {when}"]
    lines += [f"# source log: {s}" for s in res.sources]
    lines += [f"# held-out fit: {v.source}: {v.fit_pct:.3f} % NRMS fit, residual RMS {v.rms_um:.3f} um "
              f"over {v.samples} samples" for v in res.validation]
    lines += [f"# WARNING: {w}" for w in res.warnings]
    lines += [f"# command delay {res.delay} samples; fit-window LVDT residual RMS {res.fit_rms_um:.3f} um",
              "# parameter: estimate [95% interval] (identified or not)"]
    for e in res.estimates:
        state = "identified" if e.identified else "NOT identified; would need " + EXCITES[e.name]
        if e.proxy:
            state = "a stand-in for the oil compliance (no pressures in the logs): the base value stays"
        elif not writes(e):
            state += "; the base value stays"
        lines.append(f"#   {e.name} = {e.value:.6g} [{e.low:.6g}, {e.high:.6g}] {state}")
    lines += [f'base = "{base}"']
    sensors = []
    for e in res.estimates:  # every fitted value: the model the held-out figures were measured on
        if not writes(e):
            continue  # a stand-in for the compliance, or a value the data leave free: the base value stays
        note = "" if e.identified else "  # not identified by these logs"
        if e.name == "lvdt_offset":
            sensors.append(f"lvdt_offset_m = {float(e.value)!r}{note}")
        else:
            lines.append(f"{e.name} = {float(e.value)!r}{note}")
    if sensors:
        lines += ["", "[sensors]", *sensors]
    return "\n".join(lines) + "\n"


def writes(e: Estimate) -> bool:
    """Whether the preset takes the fitted value: identified, or determined within a factor of
    LOOSE_FACTOR as part of a correlated group (the curve fc + fs exp(-(v/vs)^2) is better
    fitted than its three parameters); never a stand-in fitted without the signal it needs."""
    return e.identified or (not e.proxy and e.high / e.value < LOOSE_FACTOR)


LOOSE_FACTOR = 10.0


def write_atomic(path: Path, text: str) -> None:
    """Whole or not at all: a failed identification leaves no half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def summary_lines(res: IdResult) -> list[str]:
    """The CLI's report: one line per parameter, the held-out fit, what the data cannot tell."""
    out = [f"{'parameter':12s} {'estimate':>12s} {'95% interval':>27s}  identified"]
    for e in res.estimates:
        note = "yes" if e.identified else f"no: needs {EXCITES[e.name]}"
        if e.proxy:
            note = "no: without pressures only a stand-in for the oil compliance's deflection (base value kept)"
        if e.correlated_with:
            note += f" (correlated with {', '.join(e.correlated_with)})"
        out.append(f"{e.name:12s} {e.value:12.5g} [{e.low:12.5g}, {e.high:12.5g}]  {note}")
    out += [f"held-out {v.source}: fit {v.fit_pct:.3f} %, residual RMS {v.rms_um:.3f} um ({v.samples} samples)"
            for v in res.validation]
    out += [f"command delay {res.delay} samples, {res.simulations} simulations, {res.seconds:.1f} s", PHYSICS]
    out += [f"WARNING: {w}" for w in res.warnings]
    return out


def _figure(tr: dict[str, object]) -> object:
    plt = _plt()
    has_p = tr["pa"] is not None
    fig, axes = plt.subplots(4 if has_p else 2, 1, figsize=(10, 9 if has_p else 5), sharex=True)
    y, yf = np.asarray(tr["y"]), np.asarray(tr["y_fit"])
    t = np.arange(y.size) * float(tr["period"])  # type: ignore[arg-type]
    axes[0].plot(t, y * 1e3, lw=0.8, label="measured LVDT")
    axes[0].plot(t, yf * 1e3, lw=0.8, ls="--", label="fitted model")
    axes[0].set_ylabel("position, mm")
    axes[1].plot(t, (y - yf) * 1e6, lw=0.5, color="C3")
    axes[1].set_ylabel("residual, um")
    if has_p:
        pa, pb = np.asarray(tr["pa"]), np.asarray(tr["pb"])
        m = ~np.isnan(pa)
        pl, plf = (pa - pb)[m], (np.asarray(tr["pa_fit"]) - np.asarray(tr["pb_fit"]))[m]
        axes[2].plot(t[m], pl / 1e5, lw=0.8, label="measured P_A - P_B")
        axes[2].plot(t[m], plf / 1e5, lw=0.8, ls="--", label="fitted")
        axes[2].set_ylabel("load pressure, bar")
        axes[3].plot(t[m], (pl - plf) / 1e3, lw=0.5, color="C3")
        axes[3].set_ylabel("residual, kPa")
    held = int(tr["held_out_from"])  # type: ignore[call-overload]
    for ax in axes:
        if 0 < held < y.size:
            ax.axvspan(t[held], t[-1], color="0.9", zorder=-1)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time, s (grey: held out of the fit)")
    fig.suptitle(str(tr["source"]))
    fig.tight_layout()
    return fig


def report_html(res: IdResult) -> str:
    rows = [(e.name, e.start, e.value, e.low, e.high, "yes" if e.identified else "no",
             ", ".join(e.correlated_with) or "-", "-" if e.identified else EXCITES[e.name]) for e in res.estimates]
    names = [e.name for e in res.estimates]
    corr = [(n, *(round(float(c), 3) for c in res.correlation[i])) for i, n in enumerate(names)]
    val = [(v.source, "tail" if v.held_out else "--validate", v.samples, v.fit_pct, v.rms_um) for v in res.validation]
    chans = [(c, d["sd"], d["tau"]) for c, d in res.channels.items()]
    figs = [html.figure_img(_figure(tr), f"measured and fitted: {tr['source']}") for tr in res.traces]
    return html.page("Plant identification", [
        "<h1>Plant identification</h1>", html.pre(PHYSICS), *(html.pre(f"WARNING: {w}") for w in res.warnings),
        html.section("Estimates", html.table(
            ("parameter", "start", "estimate", "95% low", "95% high", "identified", "correlated (|r| > 0.95)",
             "excitation that would identify it"), rows)),
        html.section("Held-out fit", html.table(("log", "data", "samples", "NRMS fit %", "residual RMS um"), val)),
        html.section("Residual channels", html.table(("channel", "residual sd", "autocorrelation time"), chans)),
        html.section("Correlation of the estimates", html.table(("", *names), corr)),
        html.section("Measured and fitted", *figs),
        html.pre(f"command delay {res.delay} samples; {res.simulations} simulations in {res.seconds:.1f} s; "
                 f"logs: {', '.join(res.sources)}"),
    ])


def interval_contains(low: float, high: float, value: float) -> bool:
    return bool(low <= value <= high) and math.isfinite(low) and math.isfinite(high)
