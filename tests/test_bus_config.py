"""Bus configuration follows python-can: command line > plan > python-can's own configuration
(~/.canrc and friends, CAN_* variables), with the bench's short names kept on top."""

from __future__ import annotations

import argparse
import json

import can
import pytest

from protocols.errors import TransportConfigError
from protocols.runtime import transport
from protocols.runtime.transport import config


def _cli(*argv: str) -> dict[str, object]:
    p = argparse.ArgumentParser()
    p.add_argument("--transport")
    config.add_bus_arguments(p)
    return config.cli_options(p.parse_args(argv))


def test_spec_strings_carry_python_can_options_and_round_trip():
    text = "socketcan:can1,bitrate=500000,data_bitrate=2000000,fd=true,receive_own_messages=false"
    spec = transport.parse(text)
    assert (spec.channel, spec.bitrate, spec.fd, spec.data_bitrate) == ("can1", 500000, True, 2000000)
    assert transport.parse(str(spec)) == spec
    assert transport.bus_kwargs(spec) == {"interface": "socketcan", "channel": "can1", "bitrate": 500000, "fd": True,
                                          "data_bitrate": 2000000, "receive_own_messages": False}
    with pytest.raises(TransportConfigError, match="expected ,KEY=VALUE"):
        transport.parse("virtual,fd")
    with pytest.raises(TransportConfigError, match="expected a positive integer"):
        transport.parse("virtual,bitrate=fast")


def test_python_can_config_file_and_environment_are_read(tmp_path, monkeypatch):
    (tmp_path / ".canrc").write_text("[default]\ninterface = socketcan\nchannel = can7\nbitrate = 250000\n")
    monkeypatch.setenv("HOME", str(tmp_path))
    spec, sources = config.resolve(None, {}, "auto")
    assert str(spec) == "socketcan:can7,bitrate=250000"
    assert sources == {"interface": "python-can config", "channel": "python-can config", "bitrate": "python-can config"}
    monkeypatch.setenv("CAN_BITRATE", "125000")  # python-can: the environment before the files
    monkeypatch.setenv("CAN_CONFIG", json.dumps({"fd": True}))
    spec, _ = config.resolve(None, {}, "auto")
    assert (spec.bitrate, spec.fd) == (125000, True)
    assert transport.resolve_auto(transport.parse("auto"))[0] == spec  # every `auto` goes the same way


def test_precedence_command_line_over_plan_over_python_can(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can3")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    pycan = config.python_can_config()
    spec, _ = config.resolve(None, {}, "socketcan:vcan0", pycan)  # the plan names the same interface
    assert str(spec) == "socketcan:vcan0,bitrate=250000"  # its channel wins; python-can's bitrate applies
    spec, src = config.resolve(None, _cli("-b", "1000000", "--fd", "--data-bitrate", "4000000"), "socketcan:vcan0", pycan)
    assert (spec.channel, spec.bitrate, spec.fd, spec.data_bitrate) == ("vcan0", 1000000, True, 4000000)
    assert src["bitrate"] == "command line" and src["channel"] == "plan"
    spec, _ = config.resolve(None, {}, "isolated", pycan)  # a bench short name is not python-can's socketcan
    assert (spec.kind, spec.bitrate) == ("isolated", None)
    spec, _ = config.resolve("virtual", {}, "socketcan:vcan0", pycan)
    assert spec.kind == "virtual"
    spec, _ = config.resolve(None, _cli("-i", "pcan", "-c", "PCAN_USBBUS1", "--bus-kwargs", "state=passive"), "isolated", pycan)
    assert str(spec) == "can:pcan:PCAN_USBBUS1,state=passive"
    with pytest.raises(TransportConfigError, match="name different buses"):
        config.resolve("virtual", _cli("-i", "socketcan"), None, pycan)


def test_nothing_named_leaves_the_bench_auto():
    spec, sources = config.resolve(None, {}, "auto", {})
    assert spec.kind == "auto" and sources == {"interface": "bench auto (nothing named an interface)"}
    spec, _ = config.resolve(None, _cli("-b", "500000"), "auto", {})
    assert (spec.kind, spec.bitrate) == ("auto", 500000) and transport.parse(str(spec)) == spec
    concrete, _ = transport.resolve_auto(spec)
    assert concrete.kind in ("socketcan", "isolated", "virtual") and concrete.bitrate == 500000


def test_the_options_reach_python_can():
    spec = transport.parse("virtual:cfg-test,bitrate=500000,fd=true,receive_own_messages=true")
    bus = transport.open_bus(spec)
    try:
        assert isinstance(bus, can.interfaces.virtual.VirtualBus) and bus.receive_own_messages is True
        bus.send(can.Message(arbitration_id=0x110, data=bytes(8), is_extended_id=False))
        assert bus.recv(1.0) is not None  # receive_own_messages reached can.Bus
    finally:
        bus.shutdown()


def test_the_developers_home_does_not_leak_in():
    """conftest points HOME at an empty folder and drops CAN_*: python-can sees no configuration."""
    assert config.python_can_config() == {}
