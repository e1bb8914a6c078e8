"""Wire records: golden bytes of each kind, round trips, and every decode error.

The golden payloads are written out in hex, field by field, so that any change of layout fails
here and has to be made on purpose (with a version bump).
"""

import dataclasses
import struct

import numpy as np
import pytest

from firmware_sim.wire.convert import (
    PlantStateWriter,
    plant_state_payload,
    plant_vectors_from_payload,
)
from firmware_sim.wire.errors import WireFormatError
from firmware_sim.wire.records import (
    HEADER_SIZE,
    RECORD_TYPES,
    TOPIC_RECORDS,
    WIRE_MAJOR,
    WIRE_MINOR,
    FaultCommand,
    Header,
    MotorCommand,
    PlantInfo,
    PlantState,
    Record,
    ResetCommand,
    decode,
    decode_any,
    decode_header,
    decode_motor_command,
    decode_plant_state,
    encode,
    encode_motor_command,
    encode_plant_state,
)

pytestmark = pytest.mark.unit

KEY = "fcsim/v1/v1/plant/state"
MOTORS_KEY = "fcsim/v1/v1/fc/motors"


def motor_command() -> MotorCommand:
    return MotorCommand(np.array([100.0, 200.5, -1.0, 0.25]), armed=True)


def plant_state() -> PlantState:
    return PlantState(
        position=np.array([1.0, 2.0, 3.0]),
        velocity=np.array([0.5, -0.5, 0.0]),
        attitude=np.array([0.1, 0.2, 0.3]),
        attitude_rate=np.array([0.0, 0.0, 1.0]),
        motor_speed=np.array([400.0, 401.0, 402.0, 403.0]),
        controls=np.array([20.0, 0.5, -0.5, 0.125]),
        speed_loss=np.array([0.0, 0.5, 0.0, 0.0]),
        thrust_loss=np.array([0.25, 0.0, 0.0, 1.0]),
        supply_drop=0.75,
        on_ground=True,
        command_frame=1,
    )


def fault_command() -> FaultCommand:
    return FaultCommand(
        sequence=7,
        speed_loss=np.array([0.0, 0.5, 0.0, 0.0]),
        speed_loss_start_us=np.array([0, 20_000_000, 0, 0]),
        thrust_loss=np.array([0.25, 0.0, 0.0, 0.0]),
        thrust_loss_start_us=np.array([40_000_000, 0, 0, 0]),
        supply_drop=0.1,
        supply_drop_start_us=60_000_000,
        shapes=np.array([10.0] + [0.0] * 8 + [2.0] + [0.0] * 8 + [0.5] + [0.0] * 8),
    )


def plant_info() -> PlantInfo:
    return PlantInfo(
        sim_rate_hz=1000,
        loop_rate_hz=400,
        lockstep=True,
        plant_version="plant-0.1.0",
        position=np.array([0.0, 0.0, 0.05]),
        attitude=np.array([0.0, 0.0, 1.5]),
        world_vehicles=3,
    )


MOTOR_GOLDEN = bytes.fromhex(
    "4643534d 01 03 0100"  # magic FCSM, major 1, minor 3, kind 1
    "0100000000000000"  # frame 1
    "c409000000000000"  # time_us 2500
    "0000000000005940 0000000000106940 000000000000f0bf 000000000000d03f"  # motor_speed
    "01000000 00000000"  # flags (armed), reserved
)

STATE_GOLDEN = bytes.fromhex(
    "4643534d 01 03 0200"  # magic, major 1, minor 3, kind 2
    "0200000000000000"  # frame 2
    "8813000000000000"  # time_us 5000
    "000000000000f03f 0000000000000040 0000000000000840"  # position 1, 2, 3
    "000000000000e03f 000000000000e0bf 0000000000000000"  # velocity 0.5, -0.5, 0
    "9a9999999999b93f 9a9999999999c93f 333333333333d33f"  # attitude 0.1, 0.2, 0.3
    "0000000000000000 0000000000000000 000000000000f03f"  # attitude_rate 0, 0, 1
    "0000000000007940 0000000000107940 0000000000207940 0000000000307940"  # motor_speed 400..403
    "0000000000003440 000000000000e03f 000000000000e0bf 000000000000c03f"  # controls 20 .5 -.5 .125
    "0000000000000000 000000000000e03f 0000000000000000 0000000000000000"  # speed_loss
    "000000000000d03f 0000000000000000 0000000000000000 000000000000f03f"  # thrust_loss
    "000000000000e83f"  # supply_drop 0.75
    "03000000 01000000"  # flags (on_ground, command_frame set), command_frame 1
)

FAULT_GOLDEN = bytes.fromhex(
    "4643534d 01 03 0300"  # magic, major 1, minor 3, kind 3
    "0300000000000000"  # frame 3
    "002d310100000000"  # time_us 20 000 000
    "07000000 00000000"  # sequence 7, reserved
    "0000000000000000 000000000000e03f 0000000000000000 0000000000000000"  # speed_loss
    "0000000000000000 002d310100000000 0000000000000000 0000000000000000"  # its start, µs
    "000000000000d03f 0000000000000000 0000000000000000 0000000000000000"  # thrust_loss
    "005a620200000000 0000000000000000 0000000000000000 0000000000000000"  # its start, µs
    "9a9999999999b93f"  # supply_drop 0.1
    "0087930300000000"  # supply_drop_start_us 60 000 000
    "0000000000002440"
    + "0000000000000000" * 8  # ramps: motor 1's speed loss 10 s
    + "0000000000000040"
    + "0000000000000000" * 8  # periods: its 2 s
    + "000000000000e03f"
    + "0000000000000000" * 8  # on-times: its 0.5 s
)

INFO_GOLDEN = bytes.fromhex(
    "4643534d 01 03 0400"  # magic, major 1, minor 3, kind 4
    "0000000000000000"  # frame 0
    "0000000000000000"  # time_us 0
    "e8030000 90010000"  # sim_rate_hz 1000, loop_rate_hz 400
    "01000000 03000000"  # flags (lockstep), world_vehicles 3
    "706c616e742d302e312e300000000000"  # plant_version "plant-0.1.0", NUL padded to 16
    "0000000000000000 0000000000000000 9a9999999999a93f"  # position 0, 0, 0.05
    "0000000000000000 0000000000000000 000000000000f83f"  # attitude 0, 0, 1.5
)

RESET_GOLDEN = bytes.fromhex(
    "4643534d 01 03 0500"  # magic, major 1, minor 3, kind 5
    "0000000000000000"  # frame 0
    "0000000000000000"  # time_us 0
    "03000000 00000000"  # sequence 3, reserved
)

GOLDEN: list[tuple[Record, int, int, bytes]] = [
    (motor_command(), 1, 2500, MOTOR_GOLDEN),
    (plant_state(), 2, 5000, STATE_GOLDEN),
    (fault_command(), 3, 20_000_000, FAULT_GOLDEN),
    (plant_info(), 0, 0, INFO_GOLDEN),
    (ResetCommand(sequence=3), 0, 0, RESET_GOLDEN),
]
GOLDEN_IDS = [type(record).__name__ for record, *_ in GOLDEN]


def fields_equal(a: Record, b: Record) -> None:
    assert type(a) is type(b)
    for name, value in vars(a).items():
        other = getattr(b, name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(other, value, err_msg=name)
            assert other.dtype == value.dtype, name
        else:
            assert other == value, name


@pytest.mark.parametrize(("record", "frame", "time_us", "golden"), GOLDEN, ids=GOLDEN_IDS)
def test_encode_matches_golden_bytes(record: Record, frame: int, time_us: int, golden: bytes):
    assert len(golden) == record.SIZE
    assert encode(record, frame, time_us) == golden


@pytest.mark.parametrize(("record", "frame", "time_us", "golden"), GOLDEN, ids=GOLDEN_IDS)
def test_decode_golden_bytes_round_trips(record: Record, frame: int, time_us: int, golden: bytes):
    header, decoded = decode(KEY, golden, type(record))
    assert header == Header(WIRE_MAJOR, WIRE_MINOR, record.KIND, frame, time_us)
    fields_equal(decoded, record)
    assert encode(decoded, frame, time_us) == golden


def test_record_sizes_and_kinds_are_the_documented_ones():
    assert HEADER_SIZE == 24
    assert {kind: cls.SIZE for kind, cls in RECORD_TYPES.items()} == {
        1: 64,
        2: 264,
        3: 392,
        4: 104,
        5: 32,
    }
    assert set(TOPIC_RECORDS.values()) == set(RECORD_TYPES.values())


def test_decoded_arrays_are_read_only_and_do_not_alias_a_mutable_buffer():
    buffer = bytearray(STATE_GOLDEN)
    _, state = decode(KEY, memoryview(buffer), PlantState)
    buffer[24:32] = struct.pack("<d", 99.0)  # the caller reuses its buffer
    assert state.position[0] == 1.0
    assert not state.position.flags.writeable
    with pytest.raises(ValueError):
        state.position[0] = 5.0


def test_bool_flags_round_trip_false_and_ignore_unknown_bits():
    off = MotorCommand(np.zeros(4), armed=False)
    assert decode(MOTORS_KEY, encode(off, 0, 0), MotorCommand)[1].armed is False
    payload = bytearray(encode(off, 0, 0))
    payload[56:60] = struct.pack("<I", 0xFFFF_FFFE)  # bits a later minor may define
    assert decode(MOTORS_KEY, payload, MotorCommand)[1].armed is False


def test_constructor_coerces_lists_and_rejects_wrong_shapes_and_types():
    command = MotorCommand([1, 2, 3, 4], armed=1)  # type: ignore[arg-type]
    assert command.motor_speed.dtype == np.float64 and command.armed is True
    with pytest.raises(WireFormatError, match=r"MotorCommand.motor_speed must have shape \(4,\)"):
        MotorCommand(np.zeros(3), armed=True)
    with pytest.raises(WireFormatError, match="speed_loss_start_us must hold integers"):
        FaultCommand(1, np.zeros(4), np.full(4, 1.5), np.zeros(4), np.zeros(4, int), 0.0, 0)
    with pytest.raises(WireFormatError, match="plant_version must be printable ASCII"):
        PlantInfo(100, 100, False, "x" * 17, np.zeros(3), np.zeros(3))
    with pytest.raises(WireFormatError, match="plant_version"):
        PlantInfo(100, 100, False, "plänt", np.zeros(3), np.zeros(3))


@pytest.mark.parametrize(("frame", "time_us"), [(-1, 0), (0, -5), (2**64, 0), (0, 1.5)])
def test_encode_rejects_header_values_out_of_range(frame: int, time_us: int):
    with pytest.raises(WireFormatError, match=r"cannot encode MotorCommand frame="):
        encode(motor_command(), frame, time_us)


def test_decode_rejects_a_payload_shorter_than_the_header():
    with pytest.raises(WireFormatError) as info:
        decode(KEY, STATE_GOLDEN[:10], PlantState)
    message = str(info.value)
    assert message.startswith(f"{KEY}: ")
    assert "10 bytes" in message and "24-byte record header" in message, message


def test_decode_rejects_a_wrong_magic_naming_key_and_both_magics():
    payload = b"XXXX" + STATE_GOLDEN[4:]
    with pytest.raises(WireFormatError) as info:
        decode(KEY, payload, PlantState)
    message = str(info.value)
    assert message.startswith(f"{KEY}: ") and "b'XXXX'" in message and "b'FCSM'" in message


def with_version(payload: bytes, major: int, minor: int) -> bytes:
    return payload[:4] + bytes([major, minor]) + payload[6:]


def test_decode_rejects_another_major_naming_key_and_both_versions():
    with pytest.raises(WireFormatError) as info:
        decode(KEY, with_version(STATE_GOLDEN, 2, 0), PlantState)
    assert str(info.value) == f"{KEY}: wire version 2.0 received, this build speaks 1.3"


def test_major_is_checked_before_size_and_kind():
    # A major-2 record may have any size and kind: the version is what the reader must hear.
    payload = with_version(MOTOR_GOLDEN, 2, 3) + bytes(8)
    with pytest.raises(
        WireFormatError, match=r"wire version 2\.3 received, this build speaks 1\.3"
    ):
        decode(KEY, payload, PlantState)


def test_decode_rejects_another_kind_naming_key_and_both_kinds():
    with pytest.raises(WireFormatError) as info:
        decode(KEY, MOTOR_GOLDEN, PlantState)
    message = str(info.value)
    assert message.startswith(f"{KEY}: ")
    assert "kind 1 (MotorCommand) received" in message, message
    assert "expected kind 2 (PlantState)" in message, message


@pytest.mark.parametrize("size", [HEADER_SIZE, 263, 265, 300])
def test_decode_rejects_a_wrong_size_of_our_minor_naming_key_and_both_sizes(size: int):
    payload = (STATE_GOLDEN + bytes(64))[:size]
    with pytest.raises(WireFormatError) as info:
        decode(KEY, payload, PlantState)
    message = str(info.value)
    assert message.startswith(f"{KEY}: {size}-byte PlantState received (wire version 1.3)")
    assert "expects 264 bytes" in message, message


def test_a_higher_minor_with_a_longer_payload_decodes_its_known_prefix():
    payload = with_version(STATE_GOLDEN, 1, 4) + struct.pack("<dd", 42.0, 43.0)
    header, state = decode(KEY, payload, PlantState)
    assert (header.major, header.minor) == (1, 4)
    fields_equal(state, plant_state())


def test_a_higher_minor_with_a_shorter_payload_is_an_error_naming_both_sizes():
    payload = with_version(STATE_GOLDEN, 1, 4)[:-8]
    with pytest.raises(WireFormatError) as info:
        decode(KEY, payload, PlantState)
    message = str(info.value)
    assert message.startswith(f"{KEY}: 256-byte PlantState received (wire version 1.4)")
    assert "this build (wire version 1.3) expects 264 bytes or more" in message, message


def test_decode_any_and_decode_header_dispatch_on_kind():
    for record, frame, time_us, golden in GOLDEN:
        header, decoded = decode_any(KEY, golden)
        assert header == decode_header(KEY, golden)
        assert (header.frame, header.time_us) == (frame, time_us)
        fields_equal(decoded, record)
    unknown = MOTOR_GOLDEN[:6] + struct.pack("<H", 99) + MOTOR_GOLDEN[8:]
    with pytest.raises(WireFormatError, match=r"kind 99 \(unknown\) received"):
        decode_any(KEY, unknown)


def test_plant_info_rejects_a_non_ascii_version_on_the_wire():
    payload = bytearray(INFO_GOLDEN)
    payload[40] = 0xFF
    with pytest.raises(WireFormatError, match=rf"^{KEY}: PlantInfo.plant_version is not ASCII"):
        decode(KEY, payload, PlantInfo)


def test_plant_state_as_body_values_is_the_golden_record():
    header, values, on_ground, command_frame = decode_plant_state(KEY, STATE_GOLDEN)
    assert header == Header(WIRE_MAJOR, WIRE_MINOR, PlantState.KIND, 2, 5000)
    record = plant_state()
    assert on_ground is record.on_ground
    assert command_frame == record.command_frame == 1
    assert values[28] == record.supply_drop
    np.testing.assert_array_equal(values[0:3], record.position)
    np.testing.assert_array_equal(values[24:28], record.thrust_loss)
    assert encode_plant_state(values, on_ground, 2, 5000, command_frame) == STATE_GOLDEN
    with pytest.raises(WireFormatError, match=r"29 floats, got shape \(28,\)"):
        encode_plant_state(values[:28], on_ground, 2, 5000)
    with pytest.raises(WireFormatError, match="expected kind 2"):
        decode_plant_state(MOTORS_KEY, MOTOR_GOLDEN)


def test_plant_vectors_travel_as_the_plant_state_record_and_come_back_writable():
    state = np.arange(1.0, 13.0)
    output = np.array([400.0, 401.0, 402.0, 403.0, 9.5, 0.1, -0.2, 0.01, 1.0])
    active = np.array([0.0, 0.54, 0.0, 0.0, 0.0, 0.0, 0.25, 0.0, 0.1])
    payload = plant_state_payload(state, output, active, 7, 17500)
    _, record = decode(KEY, payload, PlantState)
    np.testing.assert_array_equal(record.attitude, state[6:9])
    np.testing.assert_array_equal(record.controls, output[4:8])
    np.testing.assert_array_equal(record.speed_loss, active[0:4])
    assert record.on_ground and record.supply_drop == 0.1
    header, state_back, output_back, active_back, command_back = plant_vectors_from_payload(
        KEY, payload
    )
    assert (header.frame, header.time_us, command_back) == (7, 17500, None)
    for sent, back in ((state, state_back), (output, output_back), (active, active_back)):
        np.testing.assert_array_equal(back, sent)
        back[0] = -1.0  # the firmware's own copy, not a view of the payload
    airborne = output.copy()
    airborne[8] = 0.0
    _, _, flag_back, _, command_back = plant_vectors_from_payload(
        KEY, plant_state_payload(state, airborne, active, 8, 20000, command_frame=7)
    )
    assert flag_back[8] == 0.0 and command_back == 7


def test_the_command_frame_is_unset_from_an_older_plant_and_wraps_at_32_bits():
    """A wire 1.1 plant wrote flags bit 1 and the word after the flags as zero: it names no
    command, which is not command 0. The word holds the frame modulo 2**32."""
    older = bytearray(with_version(STATE_GOLDEN, 1, 1))
    older[256:264] = struct.pack("<II", 1, 0)  # on_ground only, reserved zero
    _, record = decode(KEY, bytes(older), PlantState)
    assert record.on_ground and record.command_frame is None
    zero = dataclasses.replace(plant_state(), command_frame=0)
    assert decode(KEY, encode(zero, 1, 2500), PlantState)[1].command_frame == 0
    values = decode_plant_state(KEY, STATE_GOLDEN)[1]
    wrapped = encode_plant_state(values, True, 2**32 + 5, 0, command_frame=2**32 + 4)
    assert decode_plant_state(KEY, wrapped)[3] == 4
    for bad in (-1, 2**32, 1.5):
        with pytest.raises(WireFormatError, match=r"PlantState\.command_frame"):
            dataclasses.replace(plant_state(), command_frame=bad)


def test_a_reused_plant_state_writer_gives_each_tick_its_own_bytes():
    writer = PlantStateWriter()
    state = np.arange(1.0, 13.0)
    output = np.array([400.0, 401.0, 402.0, 403.0, 9.5, 0.1, -0.2, 0.01, 1.0])
    active = np.array([0.0, 0.54, 0.0, 0.0, 0.0, 0.0, 0.25, 0.0, 0.1])
    first = writer.payload(state, output, active, 7, 17500)
    airborne = output.copy()
    airborne[8] = 0.0
    second = writer.payload(state * 2.0, airborne, active, 8, 20000)
    # The bytes of the earlier tick are kept as they were sent, not rewritten by the later one.
    assert first == plant_state_payload(state, output, active, 7, 17500)
    assert second == plant_state_payload(state * 2.0, airborne, active, 8, 20000)
    with pytest.raises(WireFormatError, match="frame=-1"):
        writer.payload(state, output, active, -1, 0)


def test_motor_command_as_floats_is_the_golden_record():
    command = motor_command()
    assert encode_motor_command(command.motor_speed, True, 1, 2500) == MOTOR_GOLDEN
    header, speeds, armed = decode_motor_command(MOTORS_KEY, MOTOR_GOLDEN)
    assert header == Header(WIRE_MAJOR, WIRE_MINOR, MotorCommand.KIND, 1, 2500)
    assert speeds == (100.0, 200.5, -1.0, 0.25) and armed is True
    with pytest.raises(WireFormatError, match="must be 4 floats"):
        encode_motor_command(np.zeros(3), True, 1, 2500)
    with pytest.raises(WireFormatError, match="expected kind 1"):
        decode_motor_command(KEY, STATE_GOLDEN)


def test_a_fault_command_of_wire_1_0_is_refused_naming_its_version_and_size():
    """Wire 1.1 appended the fault shapes: a 1.0 producer's 176-byte schedule would fly its
    faults without them, so it is refused with both versions, not read as steps."""
    payload = with_version(FAULT_GOLDEN, 1, 0)[:176]
    with pytest.raises(WireFormatError) as info:
        decode(KEY, payload, FaultCommand)
    message = str(info.value)
    assert "176-byte FaultCommand received (wire version 1.0)" in message, message
    assert "this build (wire version 1.3) expects 392 bytes or more" in message, message


def test_the_world_size_is_unknown_from_an_older_plant_and_refused_when_not_an_integer():
    """A wire 1.2 plant wrote the PlantInfo word after the flags as zero: it did not say how
    many vehicles its world steps (the firmware then asks who answers)."""
    _, record = decode(KEY, with_version(INFO_GOLDEN, 1, 3), PlantInfo)
    assert record.world_vehicles == 3
    older = bytearray(with_version(INFO_GOLDEN, 1, 2))
    older[36:40] = bytes(4)
    _, record = decode(KEY, bytes(older), PlantInfo)
    assert record.world_vehicles == 0 and record.lockstep and record.loop_rate_hz == 400
    assert PlantInfo(100, 100, False, "x", np.zeros(3), np.zeros(3)).world_vehicles == 0
    with pytest.raises(WireFormatError, match=r"PlantInfo\.world_vehicles must be an integer"):
        dataclasses.replace(plant_info(), world_vehicles=1.5)
