"""The bench as a CAN node: streams the plan's reference as EHA_PositionDemand frames.

Demands run LEAD samples ahead: `prime` sends samples 0..LEAD-1 before the plant starts, and
each LVDT frame k is answered with the demand for k + LEAD, stamped with that sample. The
controller buffers them and uses the one for its sample, so it has it before it needs it in
lockstep and in real time alike; it counts any that come late instead of guessing (with a lead
of one sample the streaming thread loses the race often: docs/measurements/).
"""

from __future__ import annotations

import threading
from typing import Any

from controller_target.references import reference_table
from protocols.codec import Codec, Receiver
from protocols.e2e import SampleClock, Verdict
from protocols.runtime import transport
from protocols.runtime.transport import TransportSpec

LEAD = 20


class DemandStreamer:
    def __init__(self, spec: TransportSpec, demand: dict[str, Any], n_samples: int, period: float,
                 first_sample: int = 0) -> None:
        self.codec = Codec()
        self.table = reference_table(demand, n_samples + LEAD + 1, period)[:, 0]
        lvdt = self.codec.spec("EHA_LVDT").frame_id
        self.bus = transport.open_node_bus(spec, self.codec.ids_sent_by("Bench"), frozenset({lvdt}))
        self.rx = Receiver(self.codec, accept=frozenset({"EHA_LVDT"}))
        self.sent = 0
        self._clock = SampleClock(origin=first_sample)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="demand", daemon=True)

    def _send(self, k: int) -> None:
        value = float(self.table[min(k - self._clock.origin, self.table.size - 1)])
        self.bus.send(self.codec.encode("EHA_PositionDemand", {"Sample": k & 0xFFFF, "Demand": value}))
        self.sent += 1

    def start(self) -> None:
        """Prime the controller's buffer, then answer the plant's samples (call before the plant starts)."""
        for k in range(self._clock.origin, self._clock.origin + LEAD):
            self._send(k)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is None:
                continue
            got = self.rx.receive(msg)
            if got is None or got[2] is Verdict.REPEAT:  # a lockstep re-send: its demand went already
                continue
            self._send(self._clock.update(int(got[1]["Sample"])) + LEAD)

    def stop(self) -> None:
        """Safe whether or not `start` ran (the session closes what it opened on any failure)."""
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout=2.0)
        self.bus.shutdown()
