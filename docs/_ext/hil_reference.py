"""The site's reference tables, generated at build time from the bench's own declarations.

Directives (each takes no argument unless said):

- ``hil-plan-schema``: every key of a plan, from the plan's JSON Schema (`bench.plans.schema`);
- ``hil-metrics``: every declared metric (`bench.judging.metrics.METRICS`);
- ``hil-commands``: every `hil-bench` subcommand and its options, from the CLI's argparse parsers;
- ``hil-telemetry-columns``: the columns of the telemetry tables and of signals.csv.

Nothing here is written to disk: a page shows what the code declares at the moment of the build.
"""

from __future__ import annotations

import argparse
import importlib
import json
from collections.abc import Iterable, Sequence
from typing import Any, ClassVar

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.errors import ExtensionError
from sphinx.util.docutils import SphinxDirective

Cell = str | nodes.Node


# --- docutils helpers ---
def literal(text: str) -> nodes.literal:
    return nodes.literal(text, text)


def para(*parts: Cell) -> nodes.paragraph:
    p = nodes.paragraph()
    for part in parts:
        p += nodes.Text(part) if isinstance(part, str) else part
    return p


def table(headers: Sequence[str], rows: Iterable[Sequence[Cell]], classes: Sequence[str] = ()) -> nodes.table:
    """A docutils table; a cell is text or a node (a literal, a paragraph)."""
    t = nodes.table(classes=list(classes))
    group = nodes.tgroup(cols=len(headers))
    t += group
    group += [nodes.colspec(colwidth=1) for _ in headers]
    head = nodes.thead()
    group += head
    head += _row(headers)
    body = nodes.tbody()
    group += body
    for r in rows:
        if len(r) != len(headers):
            raise ExtensionError(f"table row has {len(r)} cells, expected {len(headers)}: {r!r}")
        body += _row(r)
    return t


def _row(cells: Sequence[Cell]) -> nodes.row:
    row = nodes.row()
    for c in cells:
        entry = nodes.entry()
        entry += c if isinstance(c, nodes.paragraph) else para(c)
        row += entry
    return row


def link(title: str) -> nodes.reference:
    """A link to the section `section` makes of this title on the same page, shown as code."""
    ref = nodes.reference("", "", internal=True, refid=nodes.make_id(title))
    ref += literal(title)
    return ref


def section(directive: SphinxDirective, title: str, *content: nodes.Node, code: bool = False) -> nodes.section:
    """A section (a heading in the page's table of contents) whose anchor is made from its title."""
    ident = nodes.make_id(title)
    sec = nodes.section(ids=[ident], names=[nodes.fully_normalize_name(title)])
    heading = nodes.title()
    heading += literal(title) if code else nodes.Text(title)
    sec += heading
    for c in content:
        sec += c
    directive.state.document.note_implicit_target(sec, sec)
    return sec


# --- the plan's schema ---
UNITS = (("_hz", "Hz"), ("_us", "us"), ("_s", "s"), ("_m", "m"), ("_m_s", "m/s"))


def unit_of(key: str, prop: dict[str, Any]) -> str:
    """The declared unit (`x-unit`), else the one the key's suffix says (`_s`, `_hz`, `_m` ...)."""
    if "x-unit" in prop:
        return str(prop["x-unit"])
    found = [u for suffix, u in UNITS if key.endswith(suffix)]
    return found[-1] if found else ""


def ref_name(ref: str) -> str:
    return ref.rsplit("/", 1)[-1]


def describe_type(prop: dict[str, Any], paths: dict[str, str]) -> str:
    if "$ref" in prop:
        return f"table, see {paths.get(ref_name(prop['$ref']), ref_name(prop['$ref']))}"
    if "enum" in prop:
        return "one of " + ", ".join(json.dumps(v) for v in prop["enum"])
    if "const" in prop:
        return json.dumps(prop["const"])
    arms_all = prop.get("anyOf", prop.get("oneOf"))
    if arms_all is not None:
        arms = [a for a in arms_all if a.get("type") != "null"]
        text = " or ".join(describe_type(a, paths) for a in arms)
        return text + (" or unset" if len(arms) < len(arms_all) else "")
    kind = prop.get("type", "any")
    if kind == "array":
        return "list of " + describe_type(prop.get("items", {}), paths)
    if kind == "object" and isinstance(prop.get("additionalProperties"), dict):
        return "table of name = " + describe_type(prop["additionalProperties"], paths)
    if kind == "object" and "properties" not in prop:
        return "table"
    return {"number": "float", "integer": "integer", "string": "string", "boolean": "boolean"}.get(kind, str(kind))


def describe_range(prop: dict[str, Any]) -> str:
    for arm in [prop, *prop.get("anyOf", [])]:
        bounds = [f"{op} {arm[k]:g}" for k, op in (("minimum", ">="), ("exclusiveMinimum", ">"), ("maximum", "<="),
                                                   ("exclusiveMaximum", "<")) if k in arm]
        if bounds:
            return ", ".join(bounds)
    return ""


def describe_default(key: str, prop: dict[str, Any], required: Sequence[str]) -> str:
    if key in required:
        return "required"
    return json.dumps(prop["default"]) if "default" in prop else ""


def refs_of(prop: dict[str, Any]) -> list[str]:
    """The struct names a property holds (itself, a list's items, or the arms of a union)."""
    arms = [prop, prop.get("items", {}), *prop.get("anyOf", []), *prop.get("oneOf", [])]
    return [ref_name(a["$ref"]) for a in arms if "$ref" in a]


def table_paths(schema: dict[str, Any]) -> list[tuple[str, str]]:
    """(definition, the path a plan writer sees) for every table, each followed by the tables it
    holds (a union's arms first), in the order of the keys."""
    defs = schema["$defs"]
    order: list[tuple[str, str]] = []
    seen: set[str] = set()

    def visit(name: str, path: str) -> None:
        seen.add(name)
        order.append((name, path))
        d = defs[name]
        for arm in refs_of({"oneOf": d.get("oneOf", [])}):
            if arm not in seen:
                visit(arm, path)
        for key, prop in d.get("properties", {}).items():
            for ref in refs_of(prop):
                if ref not in seen:
                    inner = f"{path.strip('[]')}.{key}" if path else key
                    visit(ref, f"[[{inner}]]" if prop.get("type") == "array" else f"[{inner}]")

    visit(ref_name(schema["$ref"]), "")
    return order


def arm_title(d: dict[str, Any], path: str) -> str:
    tags = [f'{k} = {json.dumps(v["const"])}' for k, v in d.get("properties", {}).items() if "const" in v]
    return f"{path} {', '.join(tags)}" if tags else path


def schema_sections(directive: SphinxDirective, schema: dict[str, Any]) -> list[nodes.section]:
    """One section per table of a plan, titled by its path (a union's arms by their tag)."""
    defs = schema["$defs"]
    order = table_paths(schema)
    paths = {name: path or "the top level" for name, path in order}
    out = []
    for name, path in order:
        d = defs[name]
        required = d.get("required", [])
        content: list[nodes.Node] = [para(d["description"])] if d.get("description") else []
        if d.get("properties"):
            rows = [(literal(key), describe_type(prop, paths), describe_default(key, prop, required),
                     describe_range(prop), unit_of(key, prop), prop.get("description", ""))
                    for key, prop in d["properties"].items()]
            content.append(table(("key", "type", "default", "range", "unit", "meaning"), rows, ("hil-plan-keys",)))
        for key, prop in d.get("properties", {}).items():
            if prop.get("x-preset-kinds"):
                content.append(para(literal(key), ": which kinds each preset has values for"))
                content.append(table((key, "kinds"), [(literal(k), ", ".join(v))
                                                      for k, v in prop["x-preset-kinds"].items()]))
        arms = refs_of({"oneOf": d.get("oneOf", [])})
        if arms:
            content.append(para("One of: ", ", ".join(arm_title(defs[a], path or "") for a in arms), "."))
        is_arm = any(name in refs_of({"oneOf": defs[o].get("oneOf", [])}) for o, _ in order)
        title = arm_title(d, path) if is_arm else (path or "top-level keys")
        out.append(section(directive, title, *content, code=bool(path)))
    return out


class PlanSchema(SphinxDirective):
    def run(self) -> list[nodes.Node]:
        from bench.plans.schema import json_schema

        return schema_sections(self, json_schema())


# --- metrics ---
def metric_catalog() -> list[dict[str, Any]]:
    """Every declared metric, as `bench.judging.metrics.catalog()` lists it (the fault classes declare theirs
    when the plan module loads them)."""
    importlib.import_module("bench.plans.plan")
    from bench.judging import metrics
    return metrics.catalog()


class Metrics(SphinxDirective):
    """``hil-metrics``: the metrics a criterion can judge; with ``:judgeable: no`` the others (tables
    of counts, flags, text)."""

    option_spec: ClassVar[dict[str, Any]] = {"judgeable": lambda arg: arg.strip() != "no"}

    def run(self) -> list[nodes.Node]:
        from bench.judging.stalls import OUTSIDE

        catalog = metric_catalog()
        names = {m["name"] for m in catalog}
        judgeable = self.options.get("judgeable", True)
        rows = []
        for m in catalog:
            if m["name"].endswith(OUTSIDE) or m["judgeable"] != judgeable:
                continue
            name: list[Cell] = [literal(m["name"])]
            if m["name"] + OUTSIDE in names:
                name += [" (also ", literal("…" + OUTSIDE), ")"]
            modes = "both modes" if len(m["modes"]) == 2 else f"{m['modes'][0]} only"
            produced = f"{modes}; needs {m['needs']}" if m["needs"] else modes
            rows.append((para(*name), m["units"] if judgeable else f"{m['units']} ({m['kind']})".lstrip(),
                         produced, m["description"], m["how"]))
        if not rows:
            raise ExtensionError("no metric to list: bench.judging.metrics declares none of this kind")
        return [table(("metric", "unit", "produced in", "what it measures", "how it is computed"), rows,
                      ("hil-metrics",))]


# --- commands ---
def cli_parser() -> tuple[argparse.ArgumentParser, dict[str, str]]:
    """hil-bench's parser as `bench.cli.main` builds it, and each subcommand's one-line help."""
    from bench import cli

    parser = argparse.ArgumentParser(prog="hil-bench", description="EHA hardware-in-the-loop bench")
    sub = parser.add_subparsers(dest="subcommand", required=True)
    for name in cli.SUBCOMMANDS:
        importlib.import_module(f"bench.cli.{name}").add_parser(sub)
    helps = {a.dest: a.help or "" for a in sub._choices_actions}
    return parser, helps


def argument_rows(parser: argparse.ArgumentParser) -> list[tuple[Cell, ...]]:
    fmt = parser._get_formatter()
    rows: list[tuple[Cell, ...]] = []
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue
        name = ", ".join(a.option_strings) or (a.metavar if isinstance(a.metavar, str) else a.dest)
        takes = "" if a.nargs == 0 else (a.metavar if isinstance(a.metavar, str) else a.dest.upper())
        if a.choices:
            takes = " | ".join(str(c) for c in a.choices)
        default = "" if a.default in (None, False, argparse.SUPPRESS, "") or not a.option_strings else str(a.default)
        rows.append((literal(name), literal(takes) if takes and a.option_strings else "", default,
                     fmt._expand_help(a) if a.help else ""))
    return rows


class Commands(SphinxDirective):
    def run(self) -> list[nodes.Node]:
        parser, helps = cli_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        out: list[nodes.Node] = [table(("command", "what it does"),
                                       [(para(link(f"hil-bench {n}")), helps[n]) for n in sub.choices])]
        for name, p in sub.choices.items():
            usage = p.format_usage().strip().removeprefix("usage: ")
            out.append(section(self, f"hil-bench {name}", para(helps[name]),
                               nodes.literal_block(usage, usage),
                               table(("argument", "value", "default", "meaning"), argument_rows(p)), code=True))
        return out


# --- telemetry columns ---
class TelemetryColumns(SphinxDirective):
    def run(self) -> list[nodes.Node]:
        from bench.rundata.rrd.layout import CTRL, PLANT, SERIES
        from protocols.telemetry import CONTROLLER_COLUMNS, PLANT_COLUMNS

        rows: list[tuple[Cell, ...]] = []
        for side, columns, prefix, npy in ((PLANT, PLANT_COLUMNS, "plant_", "telemetry_plant.npy"),
                                           (CTRL, CONTROLLER_COLUMNS, "ctrl_", "telemetry_controller.npy")):
            for i, c in enumerate(columns):
                if c == "k":
                    rows.append((npy, str(i), literal(c), literal("sample"), "the sample index (both tables)"))
                    continue
                if c not in SERIES[side]:
                    raise ExtensionError(f"telemetry column {side}.{c} has no label in bench/rundata/rrd/layout.py SERIES")
                rows.append((npy, str(i), literal(c), literal(prefix + c), SERIES[side][c]))
        return [table(("table", "index", "column", "signals.csv", "meaning [unit]"), rows, ("hil-columns",))]


def setup(app: Sphinx) -> dict[str, Any]:
    app.add_directive("hil-plan-schema", PlanSchema)
    app.add_directive("hil-metrics", Metrics)
    app.add_directive("hil-commands", Commands)
    app.add_directive("hil-telemetry-columns", TelemetryColumns)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
