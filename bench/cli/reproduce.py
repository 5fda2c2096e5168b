"""hil-bench reproduce: the chapter's Tables 2 and 3 side by side with the bench's numbers.

Table 2 (simulation) and the square wave (compared with Table 3, the chapter's only square-
wave figures) run in-process at the seed-table2 preset: their 10 kHz jerk-level loop over a
bus would need 400,000 lockstep round trips per case. The realistic 1 kHz bench case runs
over the bus in lockstep, as a HIL session. Every case uses the chapter's full 40 s.
"""

from __future__ import annotations

import argparse
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from bench.plans import plan as plan_mod

CASES = (  # plan, chapter value (m), chapter table
    ("table2-bsc-nominal", 1.878e-3, 2), ("table2-bsc-perturbed", 2.209e-3, 2),
    ("table2-absc-nominal", 0.265e-3, 2), ("table2-absc-perturbed", 0.273e-3, 2),
    ("square-bsc", 0.395e-3, 3), ("square-absc", 0.114e-3, 3),
)  # fmt: skip
BUS_CASES = ("seed-sine", "tuned-sine-perturbed")
TABLE3_SINE = {"table2-bsc-nominal": 1.762e-3, "table2-absc-nominal": 0.309e-3}  # measured on the rig


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="reproduce the chapter's Tables 2 and 3 and print them side by side")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders are (default: runs/)")
    p.add_argument("--no-bus", action="store_true", help="skip the HIL sessions over the bus (in-process only)")


def _inprocess(name: str) -> tuple[dict[str, Any], Any]:
    from bench.nodes.inprocess import simulate  # numba: here, not when `hil-bench` builds its parser

    plan = plan_mod.load(name)
    cfg = plan.controller_config()
    res = simulate(plan.plant.params(), cfg, plan.reference, plan.duration_s, seed=plan.seed,
                   substeps=plan.plant.substeps)
    ref_kind = plan.reference.get("kind")
    if ref_kind == "square":  # Table 3: "at steady state": the settled part of each plateau
        from bench.judging.metrics import steady_state

        rms = steady_state(res.col("t"), res.col("x") - res.col("x_ref"), res.col("x_ref"))["steady_state_rms_m"]
    else:
        rms = res.tracking_rms()
    case = {"plan": name, "controller": cfg.kind, "reference": ref_kind,
            "perturbation": plan.plant.perturbation or None, "preset": plan.controller.get("preset"),
            "mode": "inprocess", "rate_hz": cfg.rate_hz, "rms_m": rms}
    return case, res


def run(args: argparse.Namespace) -> int:
    if not args.no_bus:
        from bench.cli._transport import enter

        enter("auto")  # the bus cases' plans use auto
    out = args.runs_dir / f"{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}-reproduce"
    out.mkdir(parents=True)
    cases, traces = [], {}
    for name, chapter, table in CASES:
        case, res = _inprocess(name)
        case.update(chapter_rms_m=chapter, chapter_table=table)
        if name in TABLE3_SINE:  # the rig's sine figures, beside the simulation they are not
            case["chapter_table3_rms_m"] = TABLE3_SINE[name]
        cases.append(case)
        traces[name] = res
    if not args.no_bus:
        from bench.session import Session

        for name in BUS_CASES:
            plan = plan_mod.load(name)
            rec = Session(plan, out / "sessions", progress=False).run()
            cfg = plan.controller_config()
            cases.append({"plan": name, "controller": cfg.kind, "reference": plan.reference.get("kind"),
                          "perturbation": plan.plant.perturbation or None, "preset": plan.controller.get("preset"),
                          "mode": f"lockstep over {rec.transport}", "rate_hz": cfg.rate_hz,
                          "rms_m": rec.metrics.get("tracking_rms_after_transient_m"), "run": str(rec.run_dir),
                          "verdict": rec.verdict})
    (out / "reproduce.json").write_text(json.dumps(cases, indent=2))
    table = format_table(cases)
    (out / "reproduce.md").write_text(table)
    print(table)
    _plot(traces, out / "tracking_errors.png")
    print(f"saved {out}/reproduce.json, reproduce.md, tracking_errors.png")
    return 0


def _change(cases: list[dict[str, Any]], ctrl: str, key: str) -> float | None:
    nom = next((c for c in cases if c["plan"] == f"table2-{ctrl}-nominal"), None)
    per = next((c for c in cases if c["plan"] == f"table2-{ctrl}-perturbed"), None)
    if nom is None or per is None:
        return None
    return 100.0 * (per[key] / nom[key] - 1.0)


def _length(v: float | None) -> str:
    if v is None:
        return "n/a"
    return f"{v * 1e6:.3f} um" if abs(v) < 1e-5 else f"{v * 1e3:.4f} mm"


def format_table(cases: list[dict[str, Any]]) -> str:
    lines = ["| case | controller | mode | bench RMS | chapter RMS | bench / chapter | Table 3 (rig) |",
             "|---|---|---|---|---|---|---|"]
    for c in cases:
        if "chapter_rms_m" in c:
            chap = f"{c['chapter_rms_m'] * 1e3:.3f} mm (Table {c['chapter_table']})"
            ratio = f"{c['rms_m'] / c['chapter_rms_m']:.3f}"
        else:
            chap, ratio = "-", "-"
        rig = f"{c['chapter_table3_rms_m'] * 1e3:.3f} mm" if "chapter_table3_rms_m" in c else "-"
        mode = f"{c['mode']} @ {c['rate_hz']:g} Hz"
        lines.append(f"| {c['plan']} | {c['controller'].upper()} | {mode} | {_length(c['rms_m'])} | {chap} | {ratio} | {rig} |")
    for ctrl, chap in (("bsc", 17.6), ("absc", 3.02)):
        ch = _change(cases, ctrl, "rms_m")
        if ch is not None:
            lines.append(f"\n{ctrl.upper()} change under +50% perturbation: bench {ch:+.1f}%, chapter +{chap}%")
    bsc = next((c for c in cases if c["plan"] == "table2-bsc-nominal"), None)
    absc = next((c for c in cases if c["plan"] == "table2-absc-nominal"), None)
    if bsc and absc:
        lines.append(f"BSC / ABSC (nominal): bench {bsc['rms_m'] / absc['rms_m']:.2f}x, chapter {1.878 / 0.265:.2f}x")
    return "\n".join(lines) + "\n"


def _plot(traces: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for ax, (title, names) in zip(axes, (
        ("Fig. 3: tracking error, nominal", ("table2-bsc-nominal", "table2-absc-nominal")),
        ("Fig. 5: tracking error, +50% perturbation", ("table2-bsc-perturbed", "table2-absc-perturbed")),
        ("Square wave (Table 3 right column)", ("square-bsc", "square-absc")),
    )):
        for n in names:
            r = traces[n]
            ax.plot(r.col("t"), (r.col("x") - r.col("x_ref")) * 1e3, lw=0.8, label=n.split("-")[1].upper())
        ax.set_title(title)
        ax.set_ylabel("error [mm]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
