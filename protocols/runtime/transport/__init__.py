"""Choosing and opening a CAN bus from one explicit spec string, the same everywhere.

    auto                          vcan0 if it exists, else isolated if a namespace can be
                                  made, else virtual (one process); says which and why
    socketcan[:CHANNEL]           SocketCAN, default vcan0
    isolated[:GROUP[:PORT]]       python-can udp_multicast inside a loopback-only namespace
    virtual[:CHANNEL]             python-can's in-process bus
    can:INTERFACE:CHANNEL[:BITRATE]   any other python-can interface (pcan, kvaser, ...)

Any of them may end in python-can bus options, `,bitrate=500000,fd=true,data_bitrate=2000000`
or any other keyword of `can.Bus` (`,receive_own_messages=false`), so one string carries the
whole resolved bus configuration to the node processes and into record.json. Where the
command line, the plan and python-can's own configuration meet, see `protocols.runtime.transport.config`.

One abstract base per backend (`Backend`), registered by kind, as python-can does for
interfaces; the base does the generic work (parsing errors, availability reasons).
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import ClassVar

import can

from protocols.errors import TransportConfigError, TransportUnavailable, UnsafeNetwork
from protocols.runtime.transport import netns
from protocols.runtime.transport.nodebus import NodeBus

DEFAULT_GROUP = "239.74.163.2"
DEFAULT_PORT = 43113


@dataclass(frozen=True)
class TransportSpec:
    kind: str
    channel: str = ""
    interface: str = ""
    bitrate: int | None = None
    group: str = DEFAULT_GROUP
    port: int = DEFAULT_PORT
    fd: bool = False
    data_bitrate: int | None = None
    options: tuple[tuple[str, object], ...] = ()  # further can.Bus keyword arguments, sorted by name

    def __str__(self) -> str:
        head = BACKENDS[self.kind].format(self) if self.kind in BACKENDS else self.kind
        return head + _format_options(self)

    def bus_options(self) -> dict[str, object]:
        """The python-can keywords every backend passes on: bitrate, CAN FD, data bitrate, extras."""
        out: dict[str, object] = dict(self.options)
        if self.bitrate:
            out["bitrate"] = self.bitrate
        if self.fd:
            out["fd"] = True
        if self.data_bitrate:
            out["data_bitrate"] = self.data_bitrate
        return out

    @property
    def in_process_only(self) -> bool:
        """Only threads of one process can share this bus (python-can's `virtual`)."""
        return self.kind == "virtual"

    def with_port(self, port: int) -> TransportSpec:
        return replace(self, port=port)

    def private(self, free_port: int, token: str) -> TransportSpec:
        """This bus made private to one session: its own port (isolated) or channel (virtual)."""
        if self.kind == "isolated" and self.port == DEFAULT_PORT:
            return self.with_port(free_port)
        if self.kind == "virtual":
            return replace(self, channel=f"eha-{token}")
        return self

    def sibling(self, free_port: int) -> TransportSpec:
        """A second bus next to this one, for a node in between (the gateway): vcan0 -> vcan1,
        another port (two multicast groups on one port leak into each other), another channel."""
        if self.kind == "isolated":
            return self.with_port(free_port)
        if self.kind == "virtual":
            return replace(self, channel=self.channel + "-controller")
        if self.kind == "socketcan":
            head = self.channel.rstrip("0123456789")
            return replace(self, channel=f"{head}{int(self.channel[len(head):] or 0) + 1}")
        raise TransportConfigError(f"transport: expected a bus with a sibling the bench can open (isolated, virtual, "
                                   f"socketcan:vcanN with vcanN+1), got {self}")

    def with_channel(self, channel: str) -> TransportSpec:
        return replace(self, channel=channel)


class Backend(ABC):
    kind: ClassVar[str]
    echoes_own_frames: ClassVar[bool] = False

    @abstractmethod
    def parse(self, parts: list[str], text: str) -> TransportSpec: ...

    @abstractmethod
    def format(self, spec: TransportSpec) -> str: ...

    def unavailable_reason(self, spec: TransportSpec) -> str | None:
        """None when the backend can be opened here, else why not."""
        return None

    @abstractmethod
    def bus_kwargs(self, spec: TransportSpec) -> dict[str, object]:
        """The python-can `can.Bus(**kwargs)` this spec means (also used by bare baselines)."""

    def check_safe(self, spec: TransportSpec, allow_lan: bool) -> None:
        """Raise UnsafeNetwork when opening here could send traffic off the machine (default: never)."""
        return None

    def open(self, spec: TransportSpec, allow_lan: bool = False) -> can.BusABC:
        reason = self.unavailable_reason(spec)
        if reason is not None:
            raise TransportUnavailable(f"transport {self.format(spec)}: {reason}")
        self.check_safe(spec, allow_lan)
        return can.Bus(**bus_kwargs(spec))


class ChannelBackend(Backend):
    """A backend named `kind[:CHANNEL]`, the channel `default_channel` when not given."""

    default_channel: ClassVar[str]

    def parse(self, parts: list[str], text: str) -> TransportSpec:
        if len(parts) > 2:
            raise TransportConfigError(f"transport: expected {self.kind}[:CHANNEL], got {text!r}")
        return TransportSpec(self.kind, channel=parts[1] if len(parts) == 2 and parts[1] else self.default_channel)

    def format(self, spec: TransportSpec) -> str:
        return f"{self.kind}:{spec.channel}"


class SocketCan(ChannelBackend):
    kind = "socketcan"
    default_channel = "vcan0"

    def unavailable_reason(self, spec: TransportSpec) -> str | None:
        if not os.path.exists(f"/sys/class/net/{spec.channel}") and spec.channel not in netns.interfaces():
            return (
                f"no interface {spec.channel!r} (on Linux: modprobe vcan; ip link add dev {spec.channel} "
                f"type vcan; ip link set up {spec.channel})"
            )
        return None

    def bus_kwargs(self, spec: TransportSpec) -> dict[str, object]:
        return {"interface": "socketcan", "channel": spec.channel}


class Isolated(Backend):
    kind = "isolated"
    echoes_own_frames = True  # python-can 4.6 udp_multicast: receive_own_messages=False does not filter

    def parse(self, parts: list[str], text: str) -> TransportSpec:
        if len(parts) > 3:
            raise TransportConfigError(f"transport: expected isolated[:GROUP[:PORT]], got {text!r}")
        group = parts[1] if len(parts) > 1 and parts[1] else DEFAULT_GROUP
        octets = group.split(".")
        if len(octets) != 4 or not all(o.isdigit() and 0 <= int(o) <= 255 for o in octets) or not (
            224 <= int(octets[0]) <= 239
        ):
            raise TransportConfigError(
                f"transport.group: expected an IPv4 multicast group 224.0.0.0-239.255.255.255 "
                f"(IPv6 groups are dropped on a loopback-only namespace), got {group!r}"
            )
        port = DEFAULT_PORT
        if len(parts) == 3:
            if not parts[2].isdigit() or not 1 <= int(parts[2]) <= 65535:
                raise TransportConfigError(f"transport.port: expected an integer 1-65535, got {parts[2]!r}")
            port = int(parts[2])
        return TransportSpec("isolated", group=group, port=port)

    def format(self, spec: TransportSpec) -> str:
        return f"isolated:{spec.group}:{spec.port}"

    def unavailable_reason(self, spec: TransportSpec) -> str | None:
        try:
            import msgpack  # noqa: F401 - udp_multicast refuses to open without it
        except ImportError:
            return "python-can's udp_multicast needs msgpack installed"
        return None

    def check_safe(self, spec: TransportSpec, allow_lan: bool) -> None:
        if not allow_lan and not netns.in_private_namespace():
            raise UnsafeNetwork(
                "transport isolated: refusing to send multicast outside a loopback-only network "
                "namespace (it would leave the machine). Run under `unshare -rn` (or let hil-bench "
                "start it), or pass --allow-lan if you really mean the LAN."
            )

    def bus_kwargs(self, spec: TransportSpec) -> dict[str, object]:
        return {"interface": "udp_multicast", "channel": spec.group, "port": spec.port, "hop_limit": 1}


class Virtual(ChannelBackend):
    kind = "virtual"
    default_channel = "eha"

    def bus_kwargs(self, spec: TransportSpec) -> dict[str, object]:
        return {"interface": "virtual", "channel": spec.channel, "receive_own_messages": False}


class AnyInterface(Backend):
    kind = "can"

    def parse(self, parts: list[str], text: str) -> TransportSpec:
        if len(parts) not in (3, 4) or not parts[1] or not parts[2]:
            raise TransportConfigError(f"transport: expected can:INTERFACE:CHANNEL[:BITRATE], got {text!r}")
        if parts[1] not in can.interfaces.VALID_INTERFACES:
            raise TransportConfigError(
                f"transport.interface: expected one of python-can's {sorted(can.interfaces.VALID_INTERFACES)}, "
                f"got {parts[1]!r}"
            )
        bitrate = None
        if len(parts) == 4:
            if not parts[3].isdigit():
                raise TransportConfigError(f"transport.bitrate: expected an integer in bit/s, got {parts[3]!r}")
            bitrate = int(parts[3])
        return TransportSpec("can", interface=parts[1], channel=parts[2], bitrate=bitrate)

    def format(self, spec: TransportSpec) -> str:
        tail = f":{spec.bitrate}" if spec.bitrate else ""
        return f"can:{spec.interface}:{spec.channel}{tail}"

    def check_safe(self, spec: TransportSpec, allow_lan: bool) -> None:
        """python-can's udp_multicast named directly sends the same multicast as `isolated`: the same guard."""
        if spec.interface == "udp_multicast" and not allow_lan and not netns.in_private_namespace():
            raise UnsafeNetwork(
                f"transport {self.format(spec)}: refusing to send multicast outside a loopback-only network "
                "namespace (it would leave the machine). Run the bench and the device in one namespace of "
                "your own (`unshare -rn`, lo up with a 224.0.0.0/4 route), or pass --allow-lan if you really mean the LAN."
            )

    def bus_kwargs(self, spec: TransportSpec) -> dict[str, object]:
        return {"interface": spec.interface, "channel": spec.channel}


BACKENDS: dict[str, Backend] = {b.kind: b for b in (SocketCan(), Isolated(), Virtual(), AnyInterface())}
KINDS = ("auto", *BACKENDS)


def _format_options(spec: TransportSpec) -> str:
    opts = {k: v for k, v in spec.bus_options().items() if not (spec.kind == "can" and k == "bitrate")}
    return "".join(f",{k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in sorted(opts.items()))


def with_options(spec: TransportSpec, options: dict[str, object]) -> TransportSpec:
    """`spec` with python-can bus options laid over its own (bitrate, fd, data_bitrate, extras)."""
    extra = dict(spec.options)
    fields: dict[str, object] = {}
    for key, value in options.items():
        if key in ("bitrate", "data_bitrate"):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value <= 0):
                raise TransportConfigError(f"transport.{key}: expected a positive integer in bit/s, got {value!r}")
            fields[key] = value
        elif key == "fd":
            if not isinstance(value, bool):
                raise TransportConfigError(f"transport.fd: expected true or false, got {value!r}")
            fields[key] = value
        elif key in ("interface", "channel", "bustype"):
            raise TransportConfigError(f"transport: {key} belongs in the spec itself, not in its options")
        else:
            extra[key] = value
    return replace(spec, **fields, options=tuple(sorted(extra.items())))  # type: ignore[arg-type]


def parse(text: str) -> TransportSpec:
    """Parse a transport spec; `auto` is resolved by `resolve_auto`, not here."""
    if not isinstance(text, str) or not text:
        raise TransportConfigError(f"transport: expected one of {list(KINDS)} (with options), got {text!r}")
    head, *opts = text.split(",")
    options: dict[str, object] = {}
    for opt in opts:
        key, sep, value = opt.partition("=")
        if not sep or not key:
            raise TransportConfigError(f"transport: expected ,KEY=VALUE bus options after the spec, got {opt!r} in {text!r}")
        options[key.strip()] = can.util.cast_from_string(value.strip())
    parts = head.split(":")
    kind = parts[0]
    if kind == "auto":
        if len(parts) > 1:
            raise TransportConfigError(f"transport: 'auto' takes no options, got {text!r}")
        return with_options(TransportSpec("auto"), options)
    backend = BACKENDS.get(kind)
    if backend is None:
        raise TransportConfigError(f"transport: expected one of {list(KINDS)}, got {kind!r} in {text!r}")
    return with_options(backend.parse(parts, head), options)


def resolve_auto(spec: TransportSpec) -> tuple[TransportSpec, str]:
    """(concrete spec, the reason it was chosen)."""
    if spec.kind != "auto":
        return spec, "given explicitly"
    from protocols.runtime.transport import config  # python-can's configuration decides before the bench's auto

    pycan = config.python_can_config()
    if pycan.get("interface"):
        named, _ = config.resolve(None, {}, str(spec), pycan)
        return named, f"python-can's configuration names interface {pycan['interface']!r}"
    keep = {"bitrate": spec.bitrate, "fd": spec.fd, "data_bitrate": spec.data_bitrate, "options": spec.options}
    vcan = TransportSpec("socketcan", channel="vcan0")
    if BACKENDS["socketcan"].unavailable_reason(vcan) is None:
        return replace(vcan, **keep), "vcan0 exists"  # type: ignore[arg-type]
    if netns.in_private_namespace() or netns.can_unshare():
        return (replace(TransportSpec("isolated"), **keep),  # type: ignore[arg-type]
                "no vcan0; a private network namespace can be made, so udp_multicast there")
    return (replace(TransportSpec("virtual"), **keep),  # type: ignore[arg-type]
            "no vcan0 and no network namespace: in-process virtual bus (functional only)")


def open_bus(spec: TransportSpec, allow_lan: bool = False) -> can.BusABC:
    if spec.kind == "auto":
        spec, _ = resolve_auto(spec)
    return BACKENDS[spec.kind].open(spec, allow_lan=allow_lan)


def bus_kwargs(spec: TransportSpec) -> dict[str, object]:
    """The can.Bus keywords: the backend's own, then the spec's options (interface and channel stay the backend's)."""
    return {**BACKENDS[spec.kind].bus_kwargs(spec), **spec.bus_options()}


def open_node_bus(spec: TransportSpec, own_ids: frozenset[int], listen_ids: frozenset[int] | None = None,
                  allow_lan: bool = False) -> NodeBus:
    """A node's bus: its own frames dropped (counted apart from foreign ones), others filtered and counted."""
    return NodeBus(open_bus(spec, allow_lan=allow_lan), own_ids, listen_ids, echoes_own=echoes_own_frames(spec))


def echoes_own_frames(spec: TransportSpec) -> bool:
    return spec.kind in BACKENDS and BACKENDS[spec.kind].echoes_own_frames
