"""Every command the vehicle has, with NaN, ±Inf or an out-of-range value in each parameter it
reads, is answered with exactly one COMMAND_ACK of that command, not ACCEPTED (DENIED), and a
STATUSTEXT naming the parameter and the value; the vehicle then still answers: a valid command
gets its ACK and the heartbeat goes on. Driven over the vehicle's own dispatch table
(``CommandService.COMMANDS``) by a real pymavlink ground station on TCP, in COMMAND_LONG and
COMMAND_INT (whose x and y are int32: out of range as degE7 coordinates); then the cases of
issue 12 point 1e, which used to get no COMMAND_ACK at all; last, every command with NaN (and
INT32_MAX in COMMAND_INT's x and y) in every parameter it does not read: one COMMAND_ACK, and
no refusal that names such a parameter.

"Exactly one" is counted, not timed: after the ACK of the command under test, a second command
(REQUEST_AUTOPILOT_CAPABILITIES, which reads no parameter; GET_MESSAGE_INTERVAL after that
command itself) is sent and answered; the vehicle answers one link in order, so a second ACK
of the first command would have come before it. One vehicle (lockstep, uncapped) serves the
whole module: every bad command is refused, so none changes anything a later one depends on,
and the tests that may be accepted (a mode change on the ground) come last.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink.arguments import INT32_MAX, INT32_MIN, Coordinate, Flag, Ignored
from firmware_sim.mavlink.commands import CommandService, command_name
from tests.command_parameters import bad_values, shown_value
from tests.mavlink_client import VEHICLE_COMPONENT, VEHICLE_SYSTEM, Gcs, float32
from tests.support import Processes, VehicleProcess, start_vehicle

BOUND_S = 30.0
"""Wall-clock bound of any one wait: generous, reached only when something is broken."""
FOLLOW_UP = mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
FOLLOW_UP_2 = mavlink.MAV_CMD_GET_MESSAGE_INTERVAL
"""The follow-up command after REQUEST_AUTOPILOT_CAPABILITIES itself."""
ATTITUDE = float(mavlink.MAVLINK_MSG_ID_ATTITUDE)


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory: pytest.TempPathFactory) -> Iterator[VehicleProcess]:
    tracker = Processes()
    try:
        yield start_vehicle(tracker, tmp_path_factory.mktemp("commands") / "vehicle.parm")
    finally:
        tracker.stop_all()


@pytest.fixture(scope="module")
def gcs(vehicle: VehicleProcess) -> Iterator[Gcs]:
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MAVLINK20", "1")  # mavutil picks MAVLink 2 when the connection is made
        station = Gcs(vehicle, vehicle.tcp_url, bound_s=BOUND_S)
    yield station
    station.close()


def send_long(gcs: Gcs, command: int, params: list[float]) -> None:
    gcs.conn.mav.command_long_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, command, 0, *params)


def send_int(gcs: Gcs, command: int, params: list[float], x: int, y: int) -> None:
    frame = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    p1, p2, p3, p4, _, _, z = params
    gcs.conn.mav.command_int_send(
        VEHICLE_SYSTEM, VEHICLE_COMPONENT, frame, command, 0, 0, p1, p2, p3, p4, x, y, z
    )


def answered_once(gcs: Gcs, command: int, what: str, start: int) -> Any:
    """The one COMMAND_ACK of ``command`` since :meth:`Gcs.mark` ``start`` (asserted one),
    once a following command has been answered; then a HEARTBEAT must come."""
    ack = gcs.ack(command)
    follow_up, follow_params = (
        (FOLLOW_UP, (1.0,)) if command != FOLLOW_UP else (FOLLOW_UP_2, (ATTITUDE,))
    )
    send_long(gcs, follow_up, [*follow_params, *[0.0] * (7 - len(follow_params))])
    follow = gcs.ack(follow_up)
    assert follow.result == mavlink.MAV_RESULT_ACCEPTED, f"after {what}: {follow}"
    acks = [m for m in gcs.since(start, "COMMAND_ACK") if m.command == command]
    assert len(acks) == 1, f"{what}: {len(acks)} COMMAND_ACKs of {command_name(command)}: {acks}"
    after = gcs.mark()
    gcs.wait(f"a HEARTBEAT after {what}", "HEARTBEAT", since=after)
    return ack


def assert_refused(gcs: Gcs, command: int, what: str, named: str, start: int, texts: int) -> None:
    """One DENIED COMMAND_ACK of ``command`` since ``start``, and a STATUSTEXT from index
    ``texts`` on that contains ``named``."""
    ack = answered_once(gcs, command, what, start)
    assert ack.result == mavlink.MAV_RESULT_DENIED, (
        f"{what}: result {ack.result}, expected MAV_RESULT_DENIED; STATUSTEXT {gcs.texts[-3:]}"
    )
    gcs.text_containing(named, texts)


DECLARED = [
    (command, number)
    for command, entry in CommandService.COMMANDS.items()
    for number in range(1, 8)
    if not isinstance(entry.signature.kind(number), Ignored | Flag)  # a Flag refuses nothing
]
CASES = [
    pytest.param(form, command, number, id=f"{form}-{command_name(command)}-p{number}")
    for form in ("COMMAND_LONG", "COMMAND_INT")
    for command, number in DECLARED
    if not (form == "COMMAND_INT" and number in (5, 6))  # int32 x and y: below
]


@pytest.mark.parametrize(("form", "command", "number"), CASES)
def test_a_bad_value_in_a_parameter_a_command_reads_gets_one_denied_ack(
    gcs: Gcs, form: str, command: int, number: int
) -> None:
    kind = CommandService.COMMANDS[command].signature.kind(number)
    assert not isinstance(kind, Ignored)
    for value in bad_values(kind):
        params = [0.0] * 7  # 0 is valid in every parameter any command declares
        params[number - 1] = value
        what = f"{form} {command_name(command)} param{number} = {value}"
        texts, start = len(gcs.texts), gcs.mark()
        if form == "COMMAND_LONG":
            send_long(gcs, command, params)
        else:
            send_int(gcs, command, params, 0, 0)
        named = f"param{number} ({kind.name}) {shown_value(float32(value))}"
        assert_refused(gcs, command, what, named, start, texts)


COORDINATES = [
    (command, number)
    for command, number in DECLARED
    if number in (5, 6)
    and isinstance(CommandService.COMMANDS[command].signature.kind(number), Coordinate)
]


@pytest.mark.parametrize(("command", "number"), COORDINATES)
def test_command_int_coordinates_beyond_their_range_get_one_denied_ack(
    gcs: Gcs, command: int, number: int
) -> None:
    kind = CommandService.COMMANDS[command].signature.kind(number)
    assert isinstance(kind, Coordinate)
    for value in (round((kind.limit_deg + 1) * 1e7), INT32_MAX, INT32_MIN):
        x, y = (value, 0) if number == 5 else (0, value)
        what = f"COMMAND_INT {command_name(command)} x {x} y {y}"
        texts, start = len(gcs.texts), gcs.mark()
        send_int(gcs, command, [0.0] * 7, x, y)
        named = f"param{number} ({kind.name}) {shown_value(value / 1e7)}"
        assert_refused(gcs, command, what, named, start, texts)


ISSUE_CASES = [
    ("COMMAND_LONG", mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [math.inf, 1e5]),
    ("COMMAND_LONG", mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [ATTITUDE, math.inf]),
    ("COMMAND_LONG", mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, [-1.0]),
    ("COMMAND_LONG", mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, [70000.0]),
    ("COMMAND_LONG", mavlink.MAV_CMD_REQUEST_MESSAGE, [math.inf]),
    ("COMMAND_LONG", mavlink.MAV_CMD_DO_SET_MODE, [1.0, math.inf]),
    ("COMMAND_LONG", mavlink.MAV_CMD_INJECT_FAILURE, [math.nan, 1.0, 3.0]),
    ("COMMAND_LONG", mavlink.MAV_CMD_INJECT_FAILURE, [101.0, math.inf, 3.0]),
    ("COMMAND_LONG", mavlink.MAV_CMD_PREFLIGHT_STORAGE, [math.inf]),
    ("COMMAND_LONG", mavlink.MAV_CMD_MISSION_START, [math.nan]),
    ("COMMAND_LONG", mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, [math.nan]),
    ("COMMAND_INT", mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, [ATTITUDE, math.inf]),
    ("COMMAND_INT", mavlink.MAV_CMD_DO_SET_MODE, [1.0, math.inf]),
]


@pytest.mark.parametrize(
    ("form", "command", "given"),
    ISSUE_CASES,
    ids=[f"{f}-{command_name(c)}-{g}" for f, c, g in ISSUE_CASES],
)
def test_the_commands_that_got_no_ack_get_one(
    gcs: Gcs, form: str, command: int, given: list[float]
) -> None:
    params = [*given, *[0.0] * (7 - len(given))]
    what = f"{form} {command_name(command)} {given}"
    texts, start = len(gcs.texts), gcs.mark()
    if form == "COMMAND_LONG":
        send_long(gcs, command, params)
    else:
        send_int(gcs, command, params, 0, 0)
    assert_refused(gcs, command, what, command_name(command), start, texts)


# Last in the module: these may be accepted (NAV_LAND and RTL switch the mode of the vehicle
# on the ground), which none of the refusals above may have met.
UNREAD_CASES = [
    pytest.param(form, command, id=f"{form}-{command_name(command)}")
    for form in ("COMMAND_LONG", "COMMAND_INT")
    for command in CommandService.COMMANDS
]


@pytest.mark.parametrize(("form", "command"), UNREAD_CASES)
def test_nan_in_every_parameter_a_command_does_not_read_still_gets_one_ack(
    gcs: Gcs, form: str, command: int
) -> None:
    """NaN (and, as COMMAND_INT's x and y, INT32_MAX: the spec's "unset" values) wherever the
    command reads nothing, 0 where it reads: one COMMAND_ACK, whatever its result."""
    signature = CommandService.COMMANDS[command].signature
    params = [math.nan if isinstance(signature.kind(n), Ignored) else 0.0 for n in range(1, 8)]
    x, y = (0 if not isinstance(signature.kind(n), Ignored) else INT32_MAX for n in (5, 6))
    what = f"{form} {command_name(command)} with NaN in every unread parameter"
    texts, start = len(gcs.texts), gcs.mark()
    if form == "COMMAND_LONG":
        send_long(gcs, command, params)
    else:
        send_int(gcs, command, params, x, y)
    ack = answered_once(gcs, command, what, start)
    if ack.result != mavlink.MAV_RESULT_ACCEPTED:
        reasons = [t for t in gcs.texts[texts:] if f"{command_name(command)} param" in t]
        assert not reasons, f"{what}: refused for a parameter it does not read: {reasons}"
