"""Command parameters are checked once, against what each command declares, before any handler
runs (``firmware_sim.mavlink.arguments``), and every command gets exactly one COMMAND_ACK
(``firmware_sim.mavlink.commands``).

The validator's kinds one by one (rounding, ranges, NaN and ±Inf, COMMAND_INT's degE7 x and y);
then the command service itself, without sockets, over its whole dispatch table: for every
command and every parameter it declares, each bad value is answered with one DENIED
COMMAND_ACK of that command and a STATUSTEXT naming the parameter and the value, and the
vehicle is never asked; NaN or ±Inf in a parameter a command does not read changes nothing;
and a handler that raises is answered FAILED, once.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.arguments import (
    INT32_MAX,
    INT32_MIN,
    LATITUDE,
    LONGITUDE,
    Arguments,
    Choice,
    CommandParameterError,
    Coordinate,
    Flag,
    Ignored,
    Integer,
    Real,
    Signature,
    UndeclaredParameterError,
    parse_arguments,
)
from firmware_sim.mavlink.commands import CommandService, command_name
from firmware_sim.mavlink.interface import Outcome, VehicleView
from firmware_sim.mavlink.link import Peer
from firmware_sim.mavlink.telemetry import LinkStreams
from tests.command_parameters import NON_FINITE, bad_values, shown_value

GCS_SYSTEM, GCS_COMPONENT = 255, 190


# --- the kinds ------------------------------------------------------------------------------


def test_an_integer_is_rounded_and_kept_in_its_range() -> None:
    kind = Integer("message id", 0, 65535)
    assert kind.convert(30.0) == 30
    assert kind.convert(29.6) == 30, "a fraction is rounded to the nearest integer"
    assert kind.convert(65535.0) == 65535 and kind.convert(0.0) == 0, "the range is inclusive"
    assert kind.convert(65536.0) == "out of range 0..65535"
    assert kind.convert(-1.0) == "out of range 0..65535"
    for value in NON_FINITE:
        assert kind.convert(value) == "not a finite number", value
    wide = Integer("force")
    assert (wide.low, wide.high) == (INT32_MIN, INT32_MAX), "an integer is an int32 by default"
    assert wide.convert(2.0**31) == f"out of range {INT32_MIN}..{INT32_MAX}"


def test_a_choice_is_one_of_its_values_exactly() -> None:
    kind = Choice("arm", (0, 1))
    assert kind.convert(1.0) == 1 and kind.convert(0.0) == 0
    for value in (0.5, 2.0, -1.0):
        assert kind.convert(value) == "not one of 0, 1", value
    for value in NON_FINITE:
        assert kind.convert(value) == "not a finite number", value


def test_reals_and_coordinates_must_be_finite_and_coordinates_in_range() -> None:
    assert Real("altitude").convert(-3.5) == -3.5
    assert LATITUDE.convert(-90.0) == -90.0 and LONGITUDE.convert(180.0) == 180.0
    assert LATITUDE.convert(90.5) == "outside -90..90 degrees"
    assert LONGITUDE.convert(-180.5) == "outside -180..180 degrees"
    for kind in (Real("altitude"), LATITUDE, LONGITUDE):
        for value in NON_FINITE:
            assert kind.convert(value) == "not a finite number", (kind, value)


REPOSITION_LIKE = Signature({1: Integer("speed", 0, 10), 5: LATITUDE, 6: LONGITUDE,
                             7: Real("altitude")})  # fmt: skip


def test_the_reason_names_the_command_the_parameter_and_the_value() -> None:
    params = [3.0, 0.0, 0.0, 0.0, 47.0, 8.0, math.inf]
    with pytest.raises(CommandParameterError) as caught:
        parse_arguments("DO_REPOSITION", REPOSITION_LIKE, params)
    assert str(caught.value) == "DO_REPOSITION param7 (altitude) inf: not a finite number"
    assert caught.value.number == 7 and caught.value.value == math.inf
    params = [70000.0, *[0.0] * 6]
    with pytest.raises(CommandParameterError, match=r"^X param1 \(speed\) 70000: out of range"):
        parse_arguments("X", REPOSITION_LIKE, params)


def test_ignored_parameters_may_hold_anything() -> None:
    params = [2.0, math.nan, math.inf, -math.inf, 47.5, 8.25, 10.0]
    arguments = parse_arguments("DO_REPOSITION", REPOSITION_LIKE, params)
    assert (arguments.integer(1), arguments.real(5), arguments.real(6)) == (2, 47.5, 8.25)
    assert arguments.real(7) == 10.0
    assert isinstance(Signature().kind(3), Ignored)


def test_command_int_x_and_y_are_dege7_for_coordinates_and_plain_integers_otherwise() -> None:
    params = [2.0, 0.0, 0.0, 0.0, 475_000_000, -82_500_000, 10.0]
    arguments = parse_arguments("DO_REPOSITION", REPOSITION_LIKE, params, int_xy=True)
    assert (arguments.real(5), arguments.real(6)) == (47.5, -8.25)
    with pytest.raises(CommandParameterError, match=r"param5 \(latitude\) 91: outside"):
        parse_arguments("DO_REPOSITION", REPOSITION_LIKE,
                        [2.0, 0.0, 0.0, 0.0, 910_000_000, 0, 10.0], int_xy=True)  # fmt: skip
    counted = Signature({5: Integer("count", 0, 100)})
    as_int = parse_arguments("X", counted, [0.0, 0.0, 0.0, 0.0, 42, 0, 0.0], int_xy=True)
    assert as_int.integer(5) == 42, "a non-coordinate x is the integer itself, not degE7"


def test_reading_an_undeclared_parameter_or_as_another_kind_is_an_error() -> None:
    arguments = Arguments("X", {1: 3, 7: 2.5})
    with pytest.raises(UndeclaredParameterError, match="param2 read as an integer"):
        arguments.integer(2)
    with pytest.raises(UndeclaredParameterError, match="param1 read as a float"):
        arguments.real(1)
    with pytest.raises(UndeclaredParameterError, match="param7 read as an integer"):
        arguments.integer(7)


def test_a_signature_has_params_1_to_7_only() -> None:
    with pytest.raises(ValueError, match="not 8"):
        Signature({8: Real("x")})


# --- the command service over its whole dispatch table ---------------------------------------


@dataclass
class RecordingVehicle:
    """A ``VehicleControl`` that accepts everything and records what it was asked."""

    calls: list[str] = field(default_factory=list)
    raises: Exception | None = None
    reboot_requested: bool = False

    def _called(self, name: str) -> Outcome:
        self.calls.append(name)
        if self.raises is not None:
            raise self.raises
        return Outcome(mavlink.MAV_RESULT_ACCEPTED)

    def arm(self, force: bool) -> Outcome:
        return self._called("arm")

    def disarm(self, force: bool) -> Outcome:
        return self._called("disarm")

    def set_mode(self, mode: int) -> Outcome:
        return self._called("set_mode")

    def takeoff(self, altitude_m: float) -> Outcome:
        return self._called("takeoff")

    def goto(self, position: Any, yaw: float | None) -> Outcome:
        return self._called("goto")

    def reset_parameters(self) -> Outcome:
        return self._called("reset_parameters")

    def start_mission(self, first: int) -> Outcome:
        return self._called("start_mission")

    def inject_failure(self, unit: int, kind: int, instance: int) -> Outcome:
        return self._called("inject_failure")

    def reboot(self, force: bool) -> Outcome:
        return self._called("reboot")


@dataclass
class Bench:
    """A command service on a recording vehicle, and everything it sent."""

    vehicle: RecordingVehicle
    service: CommandService
    sent: list[Any]
    texts: list[str]

    def acks(self) -> list[Any]:
        return [m for m in self.sent if m.get_type() == "COMMAND_ACK"]


@pytest.fixture
def bench() -> Iterator[Bench]:
    vehicle = RecordingVehicle()
    sent: list[Any] = []
    texts: list[str] = []
    service = CommandService(
        vehicle,
        LinkStreams(),
        lambda: 1,
        lambda message, peer: sent.append(message),
        lambda severity, text, peer: texts.append(text),
        "test",
        lambda: 1,
        lambda seq: Outcome(mavlink.MAV_RESULT_ACCEPTED),
    )
    yield Bench(vehicle, service, sent, texts)


PEER = cast(Peer, object())
ENCODER = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)


def received(message: Any) -> Any:
    """``message`` as the vehicle receives it: packed by a ground station, parsed again."""
    return mavlink.MAVLink(None).decode(bytearray(message.pack(ENCODER)))


def command_long(command: int, params: list[float]) -> Any:
    return received(mavlink.MAVLink_command_long_message(1, 1, command, 0, *params))


def command_int(command: int, params: list[float], x: int, y: int) -> Any:
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    p1, p2, p3, p4, _, _, z = params
    return received(
        mavlink.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
    )


def valid_value(kind: Any) -> float:
    """A value of ``kind`` that passes: the handlers then run as far as the vehicle."""
    if isinstance(kind, Integer):
        return float(min(max(1, kind.low), kind.high))
    if isinstance(kind, Choice):
        return float(kind.values[-1])
    if isinstance(kind, Coordinate):
        return 45.0
    return 10.0


def valid_params(command: int) -> list[float]:
    signature = CommandService.COMMANDS[command].signature
    return [valid_value(signature.kind(n)) for n in range(1, 8)]


DECLARED = [
    (command, number)
    for command, entry in CommandService.COMMANDS.items()
    for number in range(1, 8)
    if not isinstance(entry.signature.kind(number), Ignored | Flag)  # a Flag refuses nothing
]


@pytest.mark.parametrize(
    ("command", "number"), DECLARED, ids=[f"{command_name(c)}-p{n}" for c, n in DECLARED]
)
def test_every_bad_declared_parameter_gets_one_denied_ack_and_never_reaches_the_vehicle(
    bench: Bench, command: int, number: int
) -> None:
    kind = CommandService.COMMANDS[command].signature.kind(number)
    for value in bad_values(kind):
        bench.sent.clear()
        bench.texts.clear()
        params = valid_params(command)
        params[number - 1] = value
        bench.service.handle_command_long(PEER, command_long(command, params))
        acks = bench.acks()
        assert len(acks) == 1, f"{command_name(command)} param{number} {value}: {len(acks)} ACKs"
        (ack,) = acks
        assert (ack.command, ack.result) == (command, mavlink.MAV_RESULT_DENIED), (
            f"{command_name(command)} param{number} = {value}: ACK {ack}"
        )
        assert (ack.target_system, ack.target_component) == (GCS_SYSTEM, GCS_COMPONENT)
        shown = shown_value(float(np.float32(value)))
        assert any(f"param{number} ({kind.name}) {shown}" in text for text in bench.texts), (
            f"no STATUSTEXT names param{number} and {shown}: {bench.texts}"
        )
    assert bench.vehicle.calls == [], f"the vehicle was asked: {bench.vehicle.calls}"


def is_coordinate(command: int, number: int) -> bool:
    return isinstance(CommandService.COMMANDS[command].signature.kind(number), Coordinate)


COORDINATES = [(c, n) for c, n in DECLARED if n in (5, 6) and is_coordinate(c, n)]


@pytest.mark.parametrize(("command", "number"), COORDINATES)
def test_command_int_coordinates_out_of_range_are_denied(
    bench: Bench, command: int, number: int
) -> None:
    kind = CommandService.COMMANDS[command].signature.kind(number)
    assert isinstance(kind, Coordinate)
    for value in (round((kind.limit_deg + 1) * 1e7), INT32_MAX, INT32_MIN):
        bench.sent.clear()
        x, y = (value, 80_000_000) if number == 5 else (450_000_000, value)
        bench.service.handle_command_int(PEER, command_int(command, valid_params(command), x, y))
        (ack,) = bench.acks()
        assert ack.result == mavlink.MAV_RESULT_DENIED, f"x {x}, y {y}: {ack}"
    assert bench.vehicle.calls == []


@pytest.mark.parametrize("command", list(CommandService.COMMANDS), ids=command_name)
def test_non_finite_values_in_parameters_a_command_does_not_read_change_nothing(
    bench: Bench, command: int
) -> None:
    signature = CommandService.COMMANDS[command].signature
    bench.service.handle_command_long(PEER, command_long(command, valid_params(command)))
    (baseline,) = bench.acks()
    for value in NON_FINITE:
        params = [
            value if isinstance(signature.kind(n), Ignored) else p
            for n, p in enumerate(valid_params(command), start=1)
        ]
        bench.sent.clear()
        bench.service.handle_command_long(PEER, command_long(command, params))
        (ack,) = bench.acks()
        assert ack.result == baseline.result, (
            f"{command_name(command)} with {value} in every unread param: result {ack.result}, "
            f"with zeros there {baseline.result}"
        )
        # COMMAND_INT: INT32_MAX is the spec's "unset" for its integer x and y.
        x, y = (
            round(p * 1e7) if isinstance(signature.kind(n), Coordinate) else INT32_MAX
            for n, p in ((5, params[4]), (6, params[5]))
        )
        bench.sent.clear()
        bench.service.handle_command_int(PEER, command_int(command, params, x, y))
        (ack,) = bench.acks()
        assert ack.result == baseline.result, (
            f"COMMAND_INT {command_name(command)}, {value} and INT32_MAX unread: {ack.result}"
        )


def test_mavsdks_nan_yaw_in_land_and_reposition_is_accepted(bench: Bench) -> None:
    """What MAVSDK 4.1 sends (captured): NaN yaw in NAV_LAND's param4 and, as COMMAND_INT,
    in DO_REPOSITION's."""
    land = [0.0, 0.0, 0.0, math.nan, 0.0, 0.0, 0.0]
    bench.service.handle_command_long(PEER, command_long(mavlink.MAV_CMD_NAV_LAND, land))
    bench.service.view = VehicleView(
        0, np.zeros(12), np.zeros(10), np.zeros(31), np.zeros(9), True, 4, 4, False, True,
        (47.0, 8.0, 500.0), np.zeros(3),
    )  # fmt: skip
    reposition = [0.0, 1.0, 0.0, math.nan, 0.0, 0.0, 10.0]
    message = command_int(mavlink.MAV_CMD_DO_REPOSITION, reposition, 470_000_100, 80_000_000)
    bench.service.handle_command_int(PEER, message)
    results = [(ack.command, ack.result) for ack in bench.acks()]
    assert results == [
        (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_RESULT_ACCEPTED),
        (mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_RESULT_ACCEPTED),
    ], results
    assert bench.vehicle.calls == ["set_mode", "goto"]


@pytest.mark.parametrize(
    ("command", "call"),
    [
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "arm"),
        (mavlink.MAV_CMD_DO_SET_MODE, "set_mode"),
        (mavlink.MAV_CMD_INJECT_FAILURE, "inject_failure"),
    ],
    ids=command_name,
)
def test_a_handler_that_raises_is_answered_failed_once(
    bench: Bench, command: int, call: str
) -> None:
    bench.vehicle.raises = OverflowError("cannot convert float infinity to integer")
    bench.service.handle_command_long(PEER, command_long(command, valid_params(command)))
    assert bench.vehicle.calls == [call]
    (ack,) = bench.acks()
    assert (ack.command, ack.result) == (command, mavlink.MAV_RESULT_FAILED), ack
    assert any("cannot convert float infinity" in text for text in bench.texts), bench.texts


def test_a_handler_reading_an_undeclared_parameter_is_answered_failed(
    bench: Bench, monkeypatch: pytest.MonkeyPatch
) -> None:
    command = mavlink.MAV_CMD_NAV_LAND
    entry = CommandService.COMMANDS[command]

    def reads_param1(service: CommandService, peer: Peer, a: Arguments, frame: int | None) -> Any:
        a.integer(1)  # NAV_LAND declares no parameter
        return Outcome(mavlink.MAV_RESULT_ACCEPTED)

    reading: Callable[..., Any] = reads_param1
    monkeypatch.setitem(CommandService.COMMANDS, command, type(entry)(reading, entry.signature))
    bench.service.handle_command_long(PEER, command_long(command, [0.0] * 7))
    (ack,) = bench.acks()
    assert ack.result == mavlink.MAV_RESULT_FAILED, ack
    assert any("param1 read as an integer" in text for text in bench.texts), bench.texts


def test_set_mission_current_minus_1_keeps_the_current_item() -> None:
    asked: list[int] = []

    def set_current(seq: int) -> Outcome:
        asked.append(seq)
        return Outcome(mavlink.MAV_RESULT_ACCEPTED)

    sent: list[Any] = []
    service = CommandService(
        RecordingVehicle(), LinkStreams(), lambda: 1, lambda m, p: sent.append(m),
        lambda severity, text, peer: None, "test", lambda: 7, set_current,
    )  # fmt: skip
    for seq in (-1.0, 3.0):
        params = [seq, *[0.0] * 6]
        service.handle_command_long(
            PEER, command_long(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, params)
        )
    assert asked == [7, 3], f"-1 is the current item (7), then item 3: {asked}"
    assert [m.result for m in sent] == [mavlink.MAV_RESULT_ACCEPTED] * 2


def test_an_unknown_command_is_unsupported_once(bench: Bench) -> None:
    bench.service.handle_command_long(PEER, command_long(31999, [math.nan] * 7))
    (ack,) = bench.acks()
    assert (ack.command, ack.result) == (31999, mavlink.MAV_RESULT_UNSUPPORTED), ack


def test_a_flag_is_on_only_for_its_magic_number_and_refuses_nothing() -> None:
    force = Flag("force", 20190226)
    assert force.convert(20190226.0) == 1
    for value in (0.0, 1.0, 20190225.0, math.nan, math.inf, -math.inf):
        assert force.convert(value) == 0, value
    arguments = parse_arguments("REBOOT", Signature({6: force}), [1, 0, 0, 0, 0, math.nan, 0])
    assert arguments.integer(6) == 0
