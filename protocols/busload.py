"""Bus load of a configuration: frames from the DBC, their rates, the bitrate, worst-case stuffing."""

from __future__ import annotations

from protocols.codec import Codec


def frame_bits(length: int, extended: bool = False) -> int:
    """Worst-case bits on the wire incl. stuffing and the 3-bit interframe space."""
    header = 54 if extended else 34  # SOF..CRC: the stuffable part, before the data bytes
    stuffable = header + 8 * length
    fixed_tail = 13  # CRC delimiter, ACK slot+delimiter, EOF (7), IFS (3)
    return stuffable + (stuffable - 1) // 4 + fixed_tail


def default_rates(io_hz: float = 1000.0, stream_demand: bool = False) -> dict[str, float]:
    """What the bench's nodes send: the plant and controller at io_hz, the rest at their defaults."""
    rates = {"EHA_LVDT": io_hz, "EHA_MotorSpeedCmd": io_hz, "EHA_MotorSpeed": 100.0, "EHA_Pressures": 100.0,
             "EHA_PlantStatus": 10.0, "EHA_ControllerStatus": 10.0}
    if stream_demand:
        rates["EHA_PositionDemand"] = io_hz
    return rates


def bus_load(rates: dict[str, float], bitrate: int) -> float:
    """Fraction of the bus (0..1) the frames at these rates occupy, worst case."""
    codec = Codec()
    bits = sum(frame_bits(codec.spec(name).length) * hz for name, hz in rates.items())
    return bits / bitrate


def main() -> None:
    for stream in (False, True):
        for br in (1_000_000, 500_000):
            load = bus_load(default_rates(1000.0, stream), br)
            print(f"1 kHz, {br // 1000} kbit/s, demand streamed={stream}: {100 * load:.1f}%")


if __name__ == "__main__":
    main()
