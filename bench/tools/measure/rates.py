"""Which loop rates the bench sustains: judged against the bare sleep loop at the same rate.

Never an absolute timing judgement: a rate is sustained when the bench's overrun rate is within
RATIO of what the machine's own timer loop misses at that rate (so a machine that cannot hold a
rate at all does not make the bench look good there) and below ABSOLUTE.
"""

from __future__ import annotations

from dataclasses import dataclass

RATIO = 1.5  # the bench may miss at most 1.5x the deadlines the bare sleep loop misses
ABSOLUTE = 0.01  # and fewer than 1% of its periods, whatever the sleep loop does


@dataclass(frozen=True)
class Sustained:
    sustained: bool
    why: str


def sustained(bench_overrun_rate: float, bare_overrun_rate: float, bare_cycles: int, error: str = "") -> Sustained:
    """A rate is sustained only when the session ran without error, its overrun rate is within
    RATIO of the bare sleep loop's (at least one cycle of it, so a clean sleep loop is not a zero)
    and below ABSOLUTE."""
    if error:
        return Sustained(False, f"the session failed: {error}")
    floor = max(bare_overrun_rate, 1.0 / max(bare_cycles, 1))
    if bench_overrun_rate > RATIO * floor:
        return Sustained(False, f"overrun rate {bench_overrun_rate:.3%} > {RATIO:g}x the sleep loop's {floor:.3%}")
    if bench_overrun_rate >= ABSOLUTE:
        return Sustained(False, f"overrun rate {bench_overrun_rate:.3%} >= {ABSOLUTE:.0%}")
    return Sustained(True, f"overrun rate {bench_overrun_rate:.3%}: within {RATIO:g}x the sleep loop's {floor:.3%} "
                           f"and below {ABSOLUTE:.0%}")
