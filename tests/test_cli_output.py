"""What the commands print tells the truth: a session names one port (its own, as bus.json has it)."""

from __future__ import annotations

from bench.cli.run import shown
from protocols import transport
from protocols.transport import DEFAULT_PORT


def test_a_bus_the_session_makes_private_is_not_named_with_a_port_it_will_not_use():
    for text, own in (("isolated", "a port"), ("virtual", "a channel")):
        said = shown(transport.parse(text))
        assert said == f"{text} ({own} of its own for this run)" and str(DEFAULT_PORT) not in said
    assert shown(transport.parse("isolated:239.74.163.2:40000")) == "isolated:239.74.163.2:40000"  # given: used
    assert shown(transport.parse("socketcan:vcan0")) == "socketcan:vcan0"
