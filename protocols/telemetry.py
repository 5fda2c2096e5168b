"""The telemetry schema: the columns of each node's telemetry rows, a contract shared on the wire.

A node sends its rows (DEBUG_FLOAT_ARRAY over MAVLink) in this column order; the bench reads
recordings by these names alone, so it imports nothing of the plant's or controller's code to
read a run (a real device shares no Python with the bench, only this contract).
"""

from __future__ import annotations

PLANT_COLUMNS = (
    "k", "x", "v", "p_a", "p_b", "friction", "z", "motor_speed", "motor_cmd", "lateness_us",
    "compute_us", "latency_us",
)  # fmt: skip
CONTROLLER_COLUMNS = (
    "k", "x_ref", "y_lvdt", "x_hat", "v_hat", "a_hat", "d_hat", "z1", "z2", "z3", "f_hat", "motor_cmd",
    "lateness_us", "compute_us",
)  # fmt: skip
# columns that hold wall-clock timing: they differ between two runs of the same plan and seed
PLANT_TIMING = ("lateness_us", "compute_us", "latency_us")
CONTROLLER_TIMING = ("lateness_us", "compute_us")

PLANT = {c: i for i, c in enumerate(PLANT_COLUMNS)}
CONTROLLER = {c: i for i, c in enumerate(CONTROLLER_COLUMNS)}


def deterministic(columns: tuple[str, ...], timing: tuple[str, ...]) -> list[int]:
    """Indices of the columns a lockstep rerun must reproduce bit for bit."""
    return [i for i, c in enumerate(columns) if c not in timing]
