"""Every example the nodes' and hil-bench's --help give is run through the code that takes it.

Each option whose help shows an example ("e.g.", "such as", "for example") has an entry below:
the examples it shows (which must stand in its help) and a check that feeds each to the real
parser, config loader or transport parser. A new example without an entry fails the test."""

from __future__ import annotations

import argparse
import importlib
import json
from collections.abc import Callable, Iterator

import pytest

MARKERS = ("e.g.", "such as", "for example")


def _parsers() -> dict[str, argparse.ArgumentParser]:
    """The four command lines (the bench and its three nodes) as their programs build them
    (each module's own add_parser/_add_* calls)."""
    from bench.cli import SUBCOMMANDS

    out = {}
    bench = argparse.ArgumentParser(prog="hil-bench")
    sub = bench.add_subparsers(dest="subcommand")
    for name in SUBCOMMANDS:
        importlib.import_module(f"bench.cli.{name}").add_parser(sub)
    out["hil-bench"] = bench
    for prog in ("plant_emulator", "controller_target", "bench.nodes.gateway"):
        module = importlib.import_module(f"{prog}.__main__")
        parser = argparse.ArgumentParser(prog=f"python -m {prog}")
        sub = parser.add_subparsers(dest="command")
        for attr in sorted(vars(module)):
            if attr.startswith("_add_"):
                getattr(module, attr)(sub)
        out[prog] = parser
    return out


def _helps(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> Iterator[tuple[str, str, str]]:
    """(command, option, help) of every option whose help, or whose parser's epilog, shows an example."""
    if parser.epilog and any(m in parser.epilog.lower() for m in MARKERS):
        yield " ".join(path), "(epilog)", parser.epilog
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _helps(child, (*path, name))
        elif action.help and any(m in action.help.lower() for m in MARKERS):
            yield " ".join(path), max(action.option_strings, key=len, default=action.dest), action.help


def _controller_set(example: str) -> None:
    from controller_target.__main__ import config_from_args, parse_run

    name, _, value = example.partition("=")
    cfg = config_from_args(parse_run(["--controller", "absc", "--set", example]))
    got = getattr(cfg.model, name.removeprefix("model.")) if name.startswith("model.") else getattr(cfg, name)
    assert got == float(value)


def _controller_reference(example: str) -> None:
    from controller_target.references import make_reference

    assert make_reference(json.loads(example.strip("'"))) is not None


def _plant_perturb(example: str) -> None:
    from plant_emulator.params import load_preset
    from protocols.runtime.assignments import parse_numbers

    base = load_preset("seed-table1")
    assert base.perturbed(parse_numbers([example], "--perturb")) != base


def _cpus(example: str) -> None:
    from protocols.runtime.realtime import parse_cpus

    assert parse_cpus(example)


def _replay_set(example: str) -> None:
    from controller_target.config import from_dict
    from protocols.runtime.assignments import parse_numbers

    (name, value), = parse_numbers([example], "--set").items()
    assert getattr(from_dict({"kind": "rbsc", name: value}), name) == value


def _transport_options(example: str) -> None:
    from protocols.runtime import transport
    spec = transport.parse(f"virtual{example}")
    assert (spec.bitrate, spec.fd) == (500000, True)


def _parsed_by_argparse(command: str, option: str) -> Callable[[str], None]:
    """Examples that are addresses for another program (a viewer, a Dask scheduler): the option takes them."""
    def check(example: str) -> None:
        *_, sub = command.split()
        args = _parsers()["hil-bench"].parse_args([sub, *( ["RUN"] if sub == "run" else ["CAMPAIGN"]), option, example])
        assert example in vars(args).values()
    return check


# (command, option) -> (the examples its help shows, the check each goes through)
EXAMPLES: dict[tuple[str, str], tuple[tuple[str, ...], Callable[[str], None] | None]] = {
    ("python -m controller_target run", "--set"): (("k1=45", "rate_hz=1000", "model.mass=12"), _controller_set),
    ("python -m controller_target run", "--reference"): (("'{\"kind\": \"square\"}'",), _controller_reference),
    ("python -m controller_target run", "--cpus"): (("1", "0-1"), _cpus),
    ("python -m plant_emulator run", "--cpus"): (("1", "0-1"), _cpus),
    ("python -m plant_emulator run", "--perturb"): (("fc=1.5",), _plant_perturb),
    ("hil-bench replay", "--set"): (("kr=35",), _replay_set),
    ("hil-bench run", "--transport"): ((",bitrate=500000,fd=true",), _transport_options),
    ("hil-bench run", "--live"): (("rerun+http://127.0.0.1:9876/proxy",), _parsed_by_argparse("hil-bench run", "--live")),
    ("hil-bench campaign", "--cluster"): (("tcp://127.0.0.1:8786",),
                                          _parsed_by_argparse("hil-bench campaign", "--cluster")),
    # prose, not a value to run: a sample number's magnitude
    ("hil-bench run", "--first-sample"): ((), None),
    # python-can's own options and help text (can.cli), not the bench's
    ("hil-bench run", "--channel"): ((), None),
    ("hil-bench run", "--timing"): ((), None),
    ("hil-bench run", "--bus-kwargs"): ((), None),
}


def _shown() -> dict[tuple[str, str], str]:
    return {(cmd, opt): text for prog, parser in _parsers().items() for cmd, opt, text in _helps(parser, (parser.prog,))}


def test_every_example_in_the_help_has_a_check_and_stands_in_the_help():
    shown = _shown()
    assert sorted(set(shown) - set(EXAMPLES)) == [], "an option's help shows an example: add it to EXAMPLES"
    assert sorted(set(EXAMPLES) - set(shown)) == [], "an example is gone from the help: drop it from EXAMPLES"
    missing = [(key, ex) for key, (examples, _) in EXAMPLES.items() for ex in examples
               if ex not in " ".join(shown[key].split())]
    assert missing == []


@pytest.mark.parametrize("key, example", [(k, ex) for k, (exs, _) in EXAMPLES.items() for ex in exs],
                         ids=lambda v: v if isinstance(v, str) else " ".join(v))
def test_each_example_runs(key: tuple[str, str], example: str):
    check = EXAMPLES[key][1]
    assert check is not None
    check(example)


def test_a_wrong_example_is_refused():
    """The checks are not vacuous: the example the help used to give (a field that does not exist) fails."""
    from controller_target.errors import ConfigError

    with pytest.raises(ConfigError, match=r"model\.mass_kg: unknown"):
        _controller_set("model.mass_kg=12")
