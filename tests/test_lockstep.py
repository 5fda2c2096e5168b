"""Lockstep is deterministic: under load and (with recoveries) when pacing frames are lost."""

from __future__ import annotations

import time

from bench import demand
from bench import plan as plan_mod
from bench.session import Session


def _streamed(first_sample: int = 0) -> plan_mod.Plan:
    return plan_mod.load("streamed-square").with_overrides(duration_s=3.0, transport_text="virtual",
                                                           first_sample=first_sample)


def test_a_streamed_demand_in_lockstep_is_never_late_and_the_run_repeats_with_a_starved_streamer(runs_dir,
                                                                                                  monkeypatch):
    """The controller waits for the demand of its sample as it waits for the LVDT (the plant waits
    for the controller): a streamer thread that falls behind its lead (what a busy core does to
    it, here on purpose: 0.3 s stalls) changes nothing, also with the counters crossing 2**32."""
    base = Session(_streamed(0), runs_dir, progress=False, run_id="steady").run()
    send = demand.DemandStreamer._send

    def starved(self: demand.DemandStreamer, k: int) -> None:
        if k % 500 == 0 and self.sent > demand.LEAD:
            time.sleep(0.3)
        send(self, k)

    monkeypatch.setattr(demand.DemandStreamer, "_send", starved)
    first = 2**32 - 1500
    stalled = Session(_streamed(first), runs_dir, progress=False, run_id="starved").run()
    for rec in (base, stalled):
        assert rec.error == "" and rec.verdict == "PASS", rec.error
        assert rec.metrics["demand_late"] == 0 and rec.metrics["demand_received"] >= 3000, rec.metrics
    for key in ("tracking_rms_m", "tracking_max_m", "steady_state_rms_m", "joined_rows"):
        assert base.metrics[key] == stalled.metrics[key], key
