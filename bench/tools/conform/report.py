"""The conformance result for people (a table with the evidence) and for CI (junit.xml, JSON)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from bench.tools.conform.clauses import Outcome, Result


def table(side: str, device: str, results: Sequence[Result]) -> str:
    width = max(len(r.clause.id) for r in results)
    lines = [f"conformance of the {side} on {device}:", f"  {'clause':<{width}}  result  {'limit':<26}  evidence"]
    for r in results:
        lines.append(f"  {r.clause.id:<{width}}  {r.outcome.value:<6}  {r.clause.wants():<26}  {r.evidence}")
    n_fail = sum(r.outcome is Outcome.FAIL for r in results)
    lines.append(f"{len(results)} clauses: {len(results) - n_fail - skipped(results)} PASS, {n_fail} FAIL, "
                 f"{skipped(results)} SKIP")
    return "\n".join(lines)


def skipped(results: Sequence[Result]) -> int:
    return sum(r.outcome is Outcome.SKIP for r in results)


def junit(side: str, device: str, results: Sequence[Result], elapsed_s: float) -> str:
    """One testcase per clause; a FAIL is a <failure> with the evidence, a SKIP <skipped>."""
    fails = sum(r.outcome is Outcome.FAIL for r in results)
    suites = ET.Element("testsuites", name="hil-bench conform", tests=str(len(results)), failures=str(fails),
                        errors="0", skipped=str(skipped(results)), time=f"{elapsed_s:.3f}")
    suite = ET.SubElement(suites, "testsuite", name=f"conform.{side}", tests=str(len(results)), failures=str(fails),
                          errors="0", skipped=str(skipped(results)), time=f"{elapsed_s:.3f}", hostname=device)
    for r in results:
        case = ET.SubElement(suite, "testcase", classname=f"conform.{side}", name=r.clause.id, time="0")
        text = f"{r.clause.title}; limit {r.clause.wants()}; measured {r.measured}; {r.evidence}"
        if r.outcome is Outcome.FAIL:
            ET.SubElement(case, "failure", message=r.evidence, type="ClauseFailed").text = text
        elif r.outcome is Outcome.SKIP:
            ET.SubElement(case, "skipped", message=r.evidence)
        ET.SubElement(case, "system-out").text = text
    ET.indent(suites)
    return ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n"


def write(out: Path | None, junit_path: Path | None, side: str, device: str, results: Sequence[Result],
          elapsed_s: float) -> list[Path]:
    """conform.json and junit.xml into `out`, and junit.xml where `junit_path` says; the files written."""
    written = []
    xml = junit(side, device, results, elapsed_s)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "conform.json").write_text(json.dumps({"side": side, "device": device, "elapsed_s": elapsed_s,
                                                      "results": [r.as_dict() for r in results]}, indent=2) + "\n")
        (out / "junit.xml").write_text(xml)
        written += [out / "conform.json", out / "junit.xml"]
    if junit_path is not None:
        junit_path.parent.mkdir(parents=True, exist_ok=True)
        junit_path.write_text(xml)
        written.append(junit_path)
    return written
