"""Entering the chosen transport before any thread exists (shared by run, reproduce and bench)."""

from __future__ import annotations

from protocols.runtime import transport
from protocols.runtime.transport import TransportSpec, netns


def enter(text: str) -> tuple[TransportSpec, str]:
    """Resolve `text`; for `isolated`, re-execute this command inside a private namespace first."""
    spec, why = transport.resolve_auto(transport.parse(text))
    if spec.kind == "isolated":
        # outside: this process and its children move into a fresh namespace (does not return);
        # inside already: set up the loopback multicast route once and continue
        netns.reexec_in_private_namespace()
    return spec, why
