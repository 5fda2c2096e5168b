"""Replay reads the CAN log a message at a time and compares each command once its sample is old:
the same result with any window, across the 16-bit counter's wraps, and from the candump .log
when the BLF is cut or unreadable (a killed supervisor's)."""

from __future__ import annotations

import numpy as np

from bench.plans import plan as plan_mod
from bench.rundata.recording import write_can_log
from bench.session import Session
from bench.tools import replay as replay_mod


def test_commands_are_paired_by_unwrapped_sample_over_laps_of_the_16_bit_counter():
    """Three laps of 65,536 samples: a dict keyed by the raw echo paired lap 1's command with lap 3's."""
    cmp = replay_mod._Comparison(lsb=0.01, recorded={}, replayed={})
    n, bad = 3 * 65536, 2 * 65536 + 17
    for k in range(n):
        cmp.replayed[k] = float(k % 65536)
        cmp.recorded.setdefault(k, float(k % 65536) + (1.0 if k == bad else 0.0))
        if k % 100 == 0:
            cmp.settle(k - 300)
        assert len(cmp.replayed) <= 400 and len(cmp.recorded) <= 400  # bounded, whatever the run's length
    cmp.settle(np.inf)
    assert cmp.compared == n and cmp.first_mismatch == bad and cmp.max_abs == 1.0


def test_replay_of_a_run_across_counter_wraps_is_the_same_with_any_window_and_from_the_candump_log(runs_dir,
                                                                                                   monkeypatch):
    plan = plan_mod.load("seed-sine").with_overrides(duration_s=3.0, transport_text="virtual",
                                                      first_sample=2**32 - 700)
    rec = Session(plan, runs_dir, progress=False).run()
    assert rec.error == "", rec.error
    res = replay_mod.replay(rec.run_dir)
    assert res.first_mismatch is None and res.commands_compared >= 2990 and res.max_abs_diff <= res.lsb, res
    monkeypatch.setattr(replay_mod, "WINDOW", 8)  # settled every 8 samples: nothing paired differently
    assert replay_mod.replay(rec.run_dir) == res
    blf = (rec.run_dir / "can.blf").read_bytes()
    (rec.run_dir / "can.blf").write_bytes(blf[:len(blf) // 2])  # cut, as a killed recorder leaves it
    cut = replay_mod.replay(rec.run_dir)  # read to its last whole container
    assert cut.first_mismatch is None and 0 < cut.commands_compared < res.commands_compared, cut
    (rec.run_dir / "can.blf").write_bytes(blf)
    write_can_log(rec.run_dir, "log")  # `hil-bench export RUN --format log`: the candump log of the whole run
    (rec.run_dir / "can.blf").write_bytes(blf[:len(blf) // 2])
    assert replay_mod.replay(rec.run_dir) == res  # the cut BLF gives way to the whole .log
    (rec.run_dir / "can.blf").write_bytes(b"LOGG torn")  # an unreadable BLF
    assert replay_mod.replay(rec.run_dir) == res
