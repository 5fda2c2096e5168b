"""Device plans run only against a device on the bus: `pytest plans/` leaves them out unless
HIL_BENCH_DEVICE names the side that is there (controller or plant; docs/devices.md), e.g.

    HIL_BENCH_DEVICE=controller pytest plans/devices
"""

from __future__ import annotations

import os

_SIDE = os.environ.get("HIL_BENCH_DEVICE", "")
# a plan named for a side (controller-*, plant-*, guest-c-controller*) is collected only with that side
collect_ignore_glob = [f"*{side}*.toml" for side in ("controller", "plant") if side != _SIDE]
