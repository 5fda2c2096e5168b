"""The sustained-rate rule of `hil-bench bench` (bench/tools/measure/rates.py), on made-up figures."""

from __future__ import annotations

import pytest

from bench.tools.measure.rates import sustained


@pytest.mark.parametrize(("bench", "bare", "cycles", "error", "expected", "why"), [
    (0.004, 0.003, 10_000, "", True, "within 1.5x"),
    (0.005, 0.003, 10_000, "", False, "> 1.5x the sleep loop's"),  # 1.67x the sleep loop
    (0.012, 0.010, 10_000, "", False, ">= 1%"),  # within 1.5x, but 1.2% absolute
    (0.45, 0.40, 10_000, "", False, ">= 1%"),  # 5 kHz where the sleep loop itself misses 40%: not sustained
    (0.0001, 0.0, 10_000, "", True, "within 1.5x"),  # a clean sleep loop counts as one missed cycle
    (0.0002, 0.0, 10_000, "", False, "> 1.5x"),
    (0.0, 0.0, 10_000, "timeout", False, "the session failed: timeout"),
])  # fmt: skip
def test_a_rate_is_sustained_only_within_1_5x_of_the_sleep_loop_and_below_1_percent(bench, bare, cycles, error,
                                                                                  expected, why):
    got = sustained(bench, bare, cycles, error)
    assert got.sustained is expected and why in got.why, got
