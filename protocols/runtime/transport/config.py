"""Where the bus configuration comes from: command line > plan > python-can's own configuration.

python-can's configuration is what `can.util.load_config` reads, in its order: `can.rc`, the
environment (`CAN_INTERFACE`, `CAN_CHANNEL`, `CAN_BITRATE`, `CAN_CONFIG` as JSON), then the
files of `can.util.CONFIG_FILES` (on Linux `~/can.conf`, `/etc/can.conf`, `~/.can`, `~/.canrc`;
on Windows `can.ini`), section `[default]`. The bench's short names (`auto`, `isolated`,
`virtual`, `socketcan[:CH]`, `can:...`) stay on top of it: a layer that names an interface
decides the backend, and a lower layer's fields only apply when it names the same interface
or none. `auto` names none, so with nothing else given python-can's configuration decides, and
without that the bench's own `auto` (vcan0, else isolated, else virtual).

The result is one spec string (see protocols.runtime.transport), frozen into the plan of record.json.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Any

import can
import can.cli

from protocols.errors import TransportConfigError
from protocols.runtime.transport import DEFAULT_PORT, TransportSpec, parse, with_options

_INTERFACE_OF_KIND = {"socketcan": "socketcan", "isolated": "udp_multicast", "virtual": "virtual"}
_CLI_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "bus_kwargs")


@dataclass
class Layer:
    """One source's say: an interface (or none), a channel, and bus options."""

    source: str
    interface: str | None = None
    channel: str | None = None
    spec: TransportSpec | None = None  # set when the source gave a bench spec string
    options: dict[str, Any] = field(default_factory=dict)


def python_can_config() -> dict[str, Any]:
    """python-can's own configuration, merged in load_config's order (first source wins), without
    its requirement that an interface be named."""
    merged: dict[str, Any] = {}
    sources = (dict(can.rc), can.util.load_environment_config(), can.util.load_file_config())
    for cfg in sources:
        cfg = dict(cfg)
        if "bustype" in cfg:
            cfg.setdefault("interface", cfg.pop("bustype"))
        for key, val in cfg.items():
            if key not in merged and val not in (None, ""):
                merged[key] = can.util.cast_from_string(val) if isinstance(val, str) else val
    return merged


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """python-can's own bus options (-i, -c, -b, --fd, --data-bitrate, --bus-kwargs)."""
    can.cli.add_bus_arguments(parser, group_title="bus (python-can options; override the plan and python-can's config)")


def cli_options(args: argparse.Namespace) -> dict[str, Any]:
    """The python-can bus options given on a command line built with `add_bus_arguments`."""
    if getattr(args, "timing", None) is not None:
        raise TransportConfigError("--timing: the bench carries bitrate/data bitrate only; "
                                   "give --bitrate/--data-bitrate, or the interface's own keys with --bus-kwargs")
    return {k: getattr(args, k) for k in _CLI_KEYS if hasattr(args, k)}


def _layer_from_spec(source: str, text: str | None) -> Layer:
    if not text:
        return Layer(source)
    spec = parse(text)
    options = spec.bus_options()
    if spec.kind == "auto":
        return Layer(source, options=options)
    interface = spec.interface if spec.kind == "can" else _INTERFACE_OF_KIND[spec.kind]
    return Layer(source, interface=interface, spec=spec, options=options)


def _layer_from_dict(source: str, cfg: dict[str, Any]) -> Layer:
    cfg = dict(cfg)
    extra = cfg.pop("bus_kwargs", None) or {}
    interface, channel = cfg.pop("interface", None), cfg.pop("channel", None)
    cfg.pop("timing", None)  # a BitTiming object: not a spec option (use a `can:` bus's own config)
    options = {k: v for k, v in {**cfg, **extra}.items() if v is not None and not (k == "fd" and v is False)}
    if interface is not None and interface not in can.interfaces.VALID_INTERFACES:
        raise TransportConfigError(f"{source}: interface: expected one of python-can's "
                                   f"{sorted(can.interfaces.VALID_INTERFACES)}, got {interface!r}")
    return Layer(source, interface=interface, channel=None if channel is None else str(channel), options=options)


def _spec_for(interface: str, channel: str | None, source: str) -> TransportSpec:
    if interface == "socketcan":
        return parse(f"socketcan:{channel}" if channel else "socketcan")
    if interface == "udp_multicast":
        return parse(f"isolated:{channel}" if channel else "isolated")
    if interface == "virtual":
        return parse(f"virtual:{channel}" if channel else "virtual")
    if not channel:
        raise TransportConfigError(f"{source}: interface {interface!r}: expected a channel too, got none")
    return parse(f"can:{interface}:{channel}")


def resolve(cli_text: str | None, cli: dict[str, Any], plan_text: str | None,
            pycan: dict[str, Any] | None = None) -> tuple[TransportSpec, dict[str, str]]:
    """(the spec, where each of its settings came from). `pycan` defaults to python_can_config()."""
    pycan = python_can_config() if pycan is None else pycan
    cli_spec, cli_opts = _layer_from_spec("command line", cli_text), _layer_from_dict("command line", cli)
    if cli_spec.interface and cli_opts.interface and cli_spec.interface != cli_opts.interface:
        raise TransportConfigError(f"command line: --transport {cli_text!r} and --interface {cli_opts.interface!r} "
                                   "name different buses: give one")
    layers = [cli_opts, cli_spec, _layer_from_spec("plan", plan_text), _layer_from_dict("python-can config", pycan)]
    base = next((layer for layer in layers if layer.interface), None)
    interface = base.interface if base else None
    applies = [layer for layer in layers if layer.interface in (None, interface)]
    sources: dict[str, str] = {}
    if base is None:
        spec, sources["interface"] = TransportSpec("auto"), "bench auto (nothing named an interface)"
    else:
        channel_layer = next((layer for layer in applies if layer.channel or layer.spec), None)
        if channel_layer is not None and channel_layer.spec is not None:
            spec = channel_layer.spec
        else:
            spec = _spec_for(str(interface), channel_layer.channel if channel_layer else None, base.source)
        spec = TransportSpec(spec.kind, channel=spec.channel, interface=spec.interface, group=spec.group,
                             port=spec.port)  # options are laid on again below, by precedence
        sources["interface"] = base.source
        sources["channel"] = channel_layer.source if channel_layer else "backend default"
    merged: dict[str, Any] = {}
    for layer in reversed(applies):  # lowest precedence first, so higher ones overwrite
        for key, value in layer.options.items():
            merged[key] = value
            sources[key] = layer.source
    if spec.kind == "isolated" and "port" in merged:
        port = merged.pop("port")
        if not isinstance(port, int) or not 1 <= port <= 65535:
            raise TransportConfigError(f"{sources['port']}: port: expected an integer 1-65535, got {port!r}")
        spec = TransportSpec(spec.kind, group=spec.group, port=port)
    elif spec.kind == "isolated":
        spec = TransportSpec(spec.kind, group=spec.group, port=spec.port or DEFAULT_PORT)
    return with_options(spec, merged), sources
