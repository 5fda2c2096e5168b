"""The page's building blocks: escaping, tables, inline images, the frame around a report."""

from __future__ import annotations

import base64
import io
from collections.abc import Iterable, Sequence
from html import escape
from typing import Any

from bench.outcomes import CriterionOutcome, RunOutcome

CSS = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1100px;color:#222}
h1{margin-bottom:.2em} h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0;font-size:.92em} td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left}
th{background:#f3f3f3} td.num{text-align:right;font-variant-numeric:tabular-nums}
.PASS{background:#d8f5d8} .MARGINAL{background:#fff1c2} .FAIL{background:#ffd5d5} .INVALID,.NOT_MEASURED{background:#e6d8ff}
.badge{display:inline-block;padding:.15em .7em;border-radius:.3em;font-weight:bold}
img{max-width:100%;border:1px solid #ddd;margin:.3em 0} pre{background:#f7f7f7;padding:.6em;overflow:auto;font-size:.85em}
"""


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
    out = ["<table><tr>" + "".join(f"<th>{escape(h)}</th>" for h in head) + "</tr>"]
    for i, row in enumerate(rows):
        cls = f' class="{row_class[i]}"' if row_class else ""
        cells = "".join(f'<td class="num">{escape(fmt(c))}</td>' if isinstance(c, int | float) and not isinstance(c, bool)
                        else f"<td>{escape(fmt(c))}</td>" for c in row)
        out.append(f"<tr{cls}>{cells}</tr>")
    return "\n".join(out) + "</table>"


def figure_img(fig: Any, alt: str) -> str:
    """A matplotlib figure as an inline PNG; the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return f'<img alt="{escape(alt)}" src="data:image/png;base64,{data}">'


def badge(outcome: str) -> str:
    return f'<span class="badge {escape(outcome)}">{escape(outcome)}</span>'


def page(title: str, body: Iterable[str]) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{escape(title)}</title>'
            f"<style>{CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def section(title: str, *parts: str) -> str:
    return f"<h2>{escape(title)}</h2>\n" + "\n".join(parts)


def pre(text: str) -> str:
    return f"<pre>{escape(text)}</pre>"
