"""The page's building blocks: escaping, tables, inline images, the frame around a report; and the
words for the columns and figures a reader cannot read without them (a table with such a column
says what it means under it, a known figure gets its caption), the same in every report."""

from __future__ import annotations

import base64
import io
from collections.abc import Iterable, Sequence
from html import escape
from typing import Any

from bench.core.outcomes import CriterionOutcome, RunOutcome

CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1100px;color:#222}
h1{margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0;font-size:.92em} td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left}
th{background:#f3f3f3} td.num{text-align:right;font-variant-numeric:tabular-nums}
.PASS{background:#d8f5d8} .MARGINAL{background:#fff1c2} .FAIL{background:#ffd5d5} .INVALID,.NOT_MEASURED{background:#e6d8ff}
.badge{display:inline-block;padding:.15em .7em;border-radius:.3em;font-weight:bold}
img{max-width:100%;border:1px solid #ddd;margin:.3em 0} pre{background:#f7f7f7;padding:.6em;overflow:auto;font-size:.85em}
p.note,figcaption{font-size:.85em;color:#444;margin:.2em 0 .8em} figure{margin:0}
"""

# a column heading -> what it means (printed under every table that has the column)
COLUMN_NOTES = {
    "marginal band": "a band beyond each limit, in the metric's unit, where the outcome is MARGINAL: it passes, "
                     "flagged",
    "margin": "how far the value is from the nearest limit, in the metric's unit: positive inside the limits, "
              "negative outside",
    "margin / limit": "the margin as a share of that limit: for a max, 1 - value / max. +40% is 40% of the limit to "
                      "spare; -366.8% is a value 4.668 times the max",
    "of_limit": "the run's key metric over its criterion's limit: value / max (or min / value for a lower limit), so "
                "below 1 is within it and above 1 beyond it, comparable across cases; the worst runs are ranked by it",
    "yield": "the share of the runs whose per-run criteria passed (PASS or MARGINAL)",
    "p50": "median over the runs", "p95": "95th percentile over the runs",
}
# a figure's alt text -> its caption
FIGURE_NOTES = {
    "Timing": "How to read these: compute time is each step's own work (the model, or the estimator and the law); "
              "short periodic spikes are steps that did extra work or were interrupted by the other processes on "
              "the cores, so read the p99 of the histograms below, not a single spike. Lateness means something "
              "in real time only: there each loop is due on a clock. In lockstep there is no clock to be late "
              "against: the plant steps as soon as the answer comes (its lateness is 0), and the controller's "
              "lateness against the nominal sample grid only says how far the run is behind wall time: a ramp "
              "(to seconds) when the run goes slower than real time, not a fault. The latency is the round trip "
              "from the plant's LVDT frame to the command that answers it.",
    "timing": "Histograms over the whole run, log counts; the red line is the p99. In lockstep the lateness "
              "histograms say how far behind wall time the run was (see the Timing figure), not how late a loop was.",
}


def criterion_outcome(text: Any) -> str:
    """A criterion's outcome as a CriterionOutcome name; anything unknown is INVALID (read tolerantly:
    summaries from before and after NOT_MEASURED was added)."""
    try:
        return CriterionOutcome(str(text)).value
    except ValueError:
        return RunOutcome.INVALID.value


def run_outcome(text: Any) -> str:
    try:
        return RunOutcome(str(text)).value
    except ValueError:
        return RunOutcome.INVALID.value


def fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def table(head: Sequence[str], rows: Iterable[Sequence[Any]], row_class: Sequence[str] | None = None) -> str:
    """A table; every cell escaped. Raises on no rows: an empty table in a report is a defect."""
    rows = list(rows)
    if not rows:
        raise ValueError(f"table {list(head)}: no rows")
    out = ["<table><tr>" + "".join(f'<th title="{escape(COLUMN_NOTES[h])}">{escape(h)}</th>' if h in COLUMN_NOTES
                                   else f"<th>{escape(h)}</th>" for h in head) + "</tr>"]
    for i, row in enumerate(rows):
        cls = f' class="{row_class[i]}"' if row_class else ""
        cells = "".join(f'<td class="num">{escape(fmt(c))}</td>' if isinstance(c, int | float) and not isinstance(c, bool)
                        else f"<td>{escape(fmt(c))}</td>" for c in row)
        out.append(f"<tr{cls}>{cells}</tr>")
    notes = [f"<b>{escape(h)}</b>: {escape(COLUMN_NOTES[h])}" for h in head if h in COLUMN_NOTES]
    return "\n".join(out) + "</table>" + (f'\n<p class="note">{"; ".join(notes)}.</p>' if notes else "")


def figure_img(fig: Any, alt: str, caption: str | None = None) -> str:
    """A matplotlib figure as an inline PNG, with its caption (given, else FIGURE_NOTES' for its alt text);
    the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    img = f'<img alt="{escape(alt)}" src="data:image/png;base64,{data}">'
    note = FIGURE_NOTES.get(alt, "") if caption is None else caption
    return f"<figure>{img}<figcaption>{escape(note)}</figcaption></figure>" if note else img


def badge(outcome: str) -> str:
    return f'<span class="badge {escape(outcome)}">{escape(outcome)}</span>'


def page(title: str, body: Iterable[str]) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>'
            f"<style>{CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def section(title: str, *parts: str) -> str:
    return f"<h2>{escape(title)}</h2>\n" + "\n".join(parts)


def pre(text: str) -> str:
    return f"<pre>{escape(text)}</pre>"
