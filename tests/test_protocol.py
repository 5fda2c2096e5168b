"""The DBC, the E2E scheme and the receive-side checks."""

from __future__ import annotations

import can
import pytest

from protocols.codec import Codec, Receiver
from protocols.e2e import SequenceChecker, Verdict, crc8_j1850, frame_crc

SAMPLE_VALUES = {
    "EHA_BenchCommand": {"Command": 2, "Target": 1, "Sequence": 255},
    "EHA_MotorSpeedCmd": {"Enable": 1, "EchoSample": 4321, "SpeedCmd": -123.45678},
    "EHA_LVDT": {"SensorOK": 1, "Sample": 65535, "Position": -0.0987654},
    "EHA_PositionDemand": {"Sample": 7, "Demand": 0.01234567},
    "EHA_MotorSpeed": {"Sample": 12, "Speed": 177.9876},
    "EHA_Pressures": {"PressureA": 12345670.0, "PressureB": -99990.0},
    "EHA_PlantStatus": {"Mode": 2, "FaultFlags": 0b1010101, "WatchdogState": 2, "CmdRejected": 999, "Overruns": 200},
    "EHA_ControllerStatus": {"Mode": 1, "Armed": 1, "Saturated": 0, "EstimatorHealthy": 1, "EStop": 0,
                             "Reason": 4, "ControllerType": 3, "Rejected": 65535},
}


def test_crc_check_value():
    assert crc8_j1850(b"123456789") == 0x4B  # CRC-8 SAE J1850 catalogue check value


def test_every_frame_round_trips():
    codec = Codec()
    assert set(SAMPLE_VALUES) == set(codec.frames), "a frame of the DBC has no round-trip case"
    rx = Receiver(Codec())
    for name, values in SAMPLE_VALUES.items():
        msg = codec.encode(name, values)
        got = rx.receive(msg)
        assert got is not None, name
        got_name, decoded, verdict = got
        assert got_name == name and verdict is Verdict.OK
        for sig, v in values.items():
            scale = codec.scale(name, sig)
            assert decoded[sig] == pytest.approx(v, abs=scale / 2 + 1e-12), (name, sig)


def test_flipped_bit_is_rejected_by_crc():
    codec = Codec()
    rx = Receiver(Codec())
    msg = codec.encode("EHA_LVDT", SAMPLE_VALUES["EHA_LVDT"])
    for bit in range(8, 64):
        data = bytearray(msg.data)
        data[bit // 8] ^= 1 << (bit % 8)
        assert rx.receive(can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)) is None
    assert rx.stats["EHA_LVDT"].bad_crc == 56


def test_crc_covers_the_data_id():
    payload = bytes(8)
    assert frame_crc(0x110, payload) != frame_crc(0x100, payload)


def test_counter_detects_loss_duplicate_reorder():
    c = SequenceChecker(modulus=16)
    assert c.check(3) is Verdict.OK
    assert c.check(4) is Verdict.OK
    assert c.check(4) is Verdict.DUPLICATE
    assert c.check(7) is Verdict.LOST
    assert c.check(6) is Verdict.REORDERED
    assert c.check(8) is Verdict.OK
    assert (c.stats.lost, c.stats.duplicate, c.stats.reordered) == (2, 1, 1)


def test_sample_counter_tells_gaps_beyond_the_4_bit_wrap():
    codec, rx = Codec(), Receiver(Codec())
    rx.receive(codec.encode("EHA_LVDT", {"Sample": 100, "Position": 0.0}))
    rx.receive(codec.encode("EHA_LVDT", {"Sample": 140, "Position": 0.0}))  # a 40-sample stall
    assert rx.stats["EHA_LVDT"].lost == 39


def test_bad_input_is_counted_never_raised():
    codec, rx = Codec(), Receiver(Codec(), accept=frozenset({"EHA_LVDT"}))
    good = codec.encode("EHA_LVDT", {"Sample": 1, "Position": 0.0})
    assert rx.receive(can.Message(arbitration_id=0x7FF, data=b"\x00" * 8, is_extended_id=False)) is None
    assert rx.receive(can.Message(arbitration_id=0x110, data=b"\x00" * 5, is_extended_id=False)) is None
    assert rx.receive(can.Message(arbitration_id=0x100, data=good.data, is_extended_id=False)) is None
    assert rx.unknown_id == 1 and rx.stats["EHA_LVDT"].bad_length == 1 and rx.ignored == 1


def test_unknown_frame_name_error_names_expected_and_got():
    with pytest.raises(ValueError, match="expected one of .*got 'EHA_Nope'"):
        Codec().encode("EHA_Nope", {})


def test_bus_load_of_the_control_bus():
    from protocols.busload import bus_load, default_rates, frame_bits

    assert frame_bits(8) == 135  # the textbook worst case for an 8-byte standard frame
    assert bus_load(default_rates(1000.0), 1_000_000) <= 0.50
    assert bus_load(default_rates(1000.0, stream_demand=True), 1_000_000) <= 0.50


def test_protocol_doc_is_generated_from_the_current_dbc():
    from protocols import docgen

    assert docgen.DOC_PATH.read_text() == docgen.render(), "docs/protocol.md is stale: run python -m protocols.docgen"


def test_protocol_doc_worked_example_crc_matches_the_codec():
    from protocols import docgen

    text = docgen.render()
    msg = Codec().encode("EHA_LVDT", {"SensorOK": 1, "Sample": 42, "Position": 0.0123456}, counter=3)
    assert f"= 0x{msg.data[0]:02X}, stored in byte 0" in text
    assert all(f"`{name}`" in text for name in Codec().frames)


def test_slower_frames_with_a_sample_signal_are_sequenced_on_their_alive_counter():
    codec = Codec()
    rx = Receiver(Codec())
    for k in range(0, 1000, 10):  # EHA_MotorSpeed at 100 Hz carries the 1 kHz sample of its measurement
        assert rx.receive(codec.encode("EHA_MotorSpeed", {"Sample": k, "Speed": 1.0})) is not None
    st = rx.stats["EHA_MotorSpeed"]
    assert st.lost == 0 and st.accepted == 100
    assert codec.frames["EHA_LVDT"].sequence_signal == "Sample"


def test_a_far_jump_of_the_sample_counter_is_out_of_window_until_it_proves_itself():
    c = SequenceChecker(modulus=65536, max_gap=1024)
    assert c.check(100) is Verdict.OK
    assert c.check(30000) is Verdict.OUT_OF_WINDOW  # a forged or garbled frame that passed the CRC
    assert c.check(101) is Verdict.OK  # the real stream goes on untouched
    assert c.check(101 + 1000) is Verdict.LOST  # a real stall of 1 s: accepted, gap counted
    for k in (9000, 9001):
        assert c.check(k) is Verdict.OUT_OF_WINDOW
    assert c.check(9002) is Verdict.OK  # three in a row out there: a real jump, resynchronised
    assert c.stats.out_of_window == 3 and c.stats.resynced == 1 and c.last == 9002


def test_the_dbc_carries_the_standard_attributes_cantools_reads():
    """BusType, Baudrate, GenMsgSendType, GenMsgCycleTime, GenSigStartValue, E2EDataID(+Mode), as
    cantools itself reads them (Message.cycle_time, send_type, Signal.raw_initial)."""
    import cantools

    from protocols.codec import DBC_PATH

    db = cantools.database.load_file(str(DBC_PATH))
    assert db.dbc.attributes["BusType"].value == "CAN"
    assert db.dbc.attributes["Baudrate"].value == 1_000_000
    for m in db.messages:
        if m.name == "EHA_BenchCommand":  # the one event frame: sent when the bench commands, no cycle
            assert m.send_type == "Spontaneous" and not m.cycle_time, m.name
        else:
            assert m.send_type == "Cyclic" and m.cycle_time and m.cycle_time > 0, m.name
        assert m.dbc.attributes["E2EDataID"].value == m.frame_id, m.name
        assert m.dbc.attributes["E2EDataIDMode"].value == 0, m.name  # 0 = BOTH in the ENUM's order
        for sig in m.signals:
            assert sig.raw_initial is not None, (m.name, sig.name)
            lo, hi = sig.minimum, sig.maximum
            assert lo is None or hi is None or lo <= sig.raw_initial * sig.scale + sig.offset <= hi, (m.name, sig.name)
    assert db.get_message_by_name("EHA_ControllerStatus").get_signal_by_name("Reason").initial == "Disarmed"
    assert db.get_message_by_name("EHA_LVDT").cycle_time == 1
    command = db.get_message_by_name("EHA_BenchCommand")
    assert (command.frame_id, command.senders) == (0xA0, ["Bench"])
    assert dict(command.get_signal_by_name("Command").choices) == {0: "Disarm", 1: "Arm", 2: "EStop"}
    assert dict(command.get_signal_by_name("Target").choices) == {0: "All", 1: "Controller", 2: "Plant"}


def test_bus_load_reads_the_rates_from_the_dbc(tmp_path):
    from protocols.busload import bus_load, default_rates
    from protocols.codec import DBC_PATH

    assert default_rates(2000.0)["EHA_LVDT"] == 2000.0  # the I/O-period frames follow io_hz
    assert default_rates(2000.0)["EHA_MotorSpeed"] == 100.0  # GenMsgCycleTime 10 ms
    changed = tmp_path / "eha.dbc"
    changed.write_text(DBC_PATH.read_text().replace('BA_ "GenMsgCycleTime" BO_ 512 10;', 'BA_ "GenMsgCycleTime" BO_ 512 5;'))
    codec = Codec(changed)
    assert default_rates(1000.0, codec=codec)["EHA_MotorSpeed"] == 200.0
    assert bus_load(default_rates(1000.0, codec=codec), 1_000_000, codec) > bus_load(default_rates(1000.0), 1_000_000)
    assert "EHA_BenchCommand" not in default_rates(1000.0, True)  # event frame: no steady load
