"""Bus load of a configuration: frames and their cycle times from the DBC, the bitrate, worst-case stuffing."""

from __future__ import annotations

from protocols.codec import Codec


def frame_bits(length: int, extended: bool = False) -> int:
    """Worst-case bits on the wire incl. stuffing and the 3-bit interframe space."""
    header = 54 if extended else 34  # SOF..CRC: the stuffable part, before the data bytes
    stuffable = header + 8 * length
    fixed_tail = 13  # CRC delimiter, ACK slot+delimiter, EOF (7), IFS (3)
    return stuffable + (stuffable - 1) // 4 + fixed_tail


NOMINAL_IO_HZ = 1000.0  # the loop rate the DBC's GenMsgCycleTime values are stated for


def default_rates(io_hz: float = NOMINAL_IO_HZ, stream_demand: bool = False, codec: Codec | None = None) -> dict[str, float]:
    """What the bench's nodes send, read from the DBC's GenMsgCycleTime: frames cycling at the
    nominal I/O period (1 ms) follow the plan's io_hz, the others keep their own rate.
    EHA_PositionDemand only counts when the bench streams it."""
    codec = codec or Codec()
    io_cycle_ms = 1000.0 / NOMINAL_IO_HZ
    rates = {}
    for name, spec in codec.frames.items():
        if not spec.cycle_ms or (name == "EHA_PositionDemand" and not stream_demand):
            continue
        rates[name] = io_hz if spec.cycle_ms == io_cycle_ms else 1000.0 / spec.cycle_ms
    return rates


def bus_load(rates: dict[str, float], bitrate: int, codec: Codec | None = None) -> float:
    """Fraction of the bus (0..1) the frames at these rates occupy, worst case."""
    codec = codec or Codec()
    bits = sum(frame_bits(codec.spec(name).length) * hz for name, hz in rates.items())
    return bits / bitrate


def main() -> None:
    for stream in (False, True):
        for br in (1_000_000, 500_000):
            load = bus_load(default_rates(1000.0, stream), br)
            print(f"1 kHz, {br // 1000} kbit/s, demand streamed={stream}: {100 * load:.1f}%")


if __name__ == "__main__":
    main()
