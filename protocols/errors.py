"""The protocols package's exception tree."""


class ProtocolError(Exception):
    """Base of every error the protocols package raises on purpose."""


class FrameError(ProtocolError, ValueError):
    """A frame name, signal or payload is not what the DBC defines."""


class TransportConfigError(ProtocolError, ValueError):
    """A transport spec is malformed; the message names the field, expected and got."""


class TransportUnavailable(ProtocolError):
    """The transport exists in principle but cannot be opened here (no vcan0, no netns...)."""


class UnsafeNetwork(ProtocolError):
    """udp_multicast would leave the machine: not inside a loopback-only namespace."""


class MavlinkError(ProtocolError):
    """The MAVLink control plane did not answer as expected."""
