"""Who the running vehicle says it is, and the telemetry it streams, seen by a real pymavlink
ground station on its TCP and UDP endpoints (a firmware + plant in lockstep at 5x real time).

HEARTBEAT identity, AUTOPILOT_VERSION on request, the default streams and their contents, and
the three ways a ground station changes stream rates (MAV_CMD_SET_MESSAGE_INTERVAL,
REQUEST_DATA_STREAM, MAV_CMD_GET_MESSAGE_INTERVAL to read one back). Rates are counted per
*vehicle* second from ``time_boot_ms``, which follows simulated time, so they do not depend
on how fast the host runs the lockstep.

Synchronisation is never a sleep: every wait reads messages until a condition holds, inside
a wall-clock bound that only a broken build reaches.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim import __version__
from tests.mavlink_client import VEHICLE_COMPONENT, VEHICLE_SYSTEM, Gcs
from tests.support import VehicleProcess

pytestmark = pytest.mark.usefixtures("mavlink2_clients")

BOUND_S = 30.0
"""Wall-clock bound of any one wait: generous, reached only when something is broken."""

MODE_LOITER = 5
REQUIRED_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)
SIMULATED_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
)
DEFAULT_STREAMS = (
    "SYS_STATUS",
    "ATTITUDE",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "GPS_RAW_INT",
    "VFR_HUD",
    "SERVO_OUTPUT_RAW",
    "HOME_POSITION",
    "EXTENDED_SYS_STATE",
    "BATTERY_STATUS",
)
ATTITUDE_DEFAULT_HZ = 10.0
RATE_TOLERANCE = 0.05
"""Relative tolerance of a measured stream rate (the scheduler runs on whole 2.5 ms ticks)."""


# --- a ground station -----------------------------------------------------------------------


@pytest.fixture
def gcs_factory(vehicle: VehicleProcess) -> Iterator[Callable[[str], Gcs]]:
    made: list[Gcs] = []

    def make(transport: str) -> Gcs:
        url = vehicle.tcp_url if transport == "tcp" else vehicle.udp_url
        made.append(Gcs(vehicle, url, bound_s=BOUND_S, standby=False))
        return made[-1]

    yield make
    for gcs in made:
        gcs.close()


def rate_hz(messages: list[Any]) -> float:
    """Messages per vehicle second, from the first to the last ``time_boot_ms``."""
    assert len(messages) >= 3, f"only {len(messages)} messages to measure a rate from"
    span_ms = messages[-1].time_boot_ms - messages[0].time_boot_ms
    assert span_ms > 0, f"{len(messages)} messages all stamped {messages[0].time_boot_ms} ms"
    return (len(messages) - 1) * 1000.0 / span_ms


def assert_rate(messages: list[Any], expected_hz: float, what: str) -> None:
    measured = rate_hz(messages)
    assert abs(measured - expected_hz) <= RATE_TOLERANCE * expected_hz, (
        f"{what}: {measured:.2f} Hz per vehicle second over {len(messages)} messages, "
        f"expected {expected_hz:g} Hz ± {RATE_TOLERANCE:.0%}"
    )


# --- HEARTBEAT and AUTOPILOT_VERSION --------------------------------------------------------


@pytest.mark.parametrize("transport", ["tcp", "udp"])
def test_heartbeat_is_an_arducopter_quadrotor_standby_then_armed(
    gcs_factory: Callable[[str], Gcs], transport: str
) -> None:
    gcs = gcs_factory(transport)
    # The first heartbeats may predate the plant (BOOT); wait for the settled identity.
    beat = gcs.wait(
        "a STANDBY heartbeat",
        "HEARTBEAT",
        lambda m: (
            m.get_srcComponent() == VEHICLE_COMPONENT
            and m.system_status == mavlink.MAV_STATE_STANDBY
        ),
    )
    assert beat.type == mavlink.MAV_TYPE_QUADROTOR, f"type {beat.type}, expected QUADROTOR (2)"
    assert beat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, (
        f"autopilot {beat.autopilot}, expected ARDUPILOTMEGA (3)"
    )
    assert beat.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (
        f"base_mode {beat.base_mode:#x} lacks CUSTOM_MODE_ENABLED (0x01)"
    )
    assert not beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, (
        f"base_mode {beat.base_mode:#x} has the armed bit (0x80) before arming"
    )
    assert beat.custom_mode == MODE_LOITER, f"boot mode {beat.custom_mode}, expected LOITER (5)"
    assert beat.mavlink_version == 3, f"mavlink_version {beat.mavlink_version}, expected 3"

    ack = gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"arm on the ground: result {ack.result}"
    armed = gcs.wait(
        "a heartbeat with the armed bit",
        "HEARTBEAT",
        lambda m: bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
    )
    assert armed.system_status == mavlink.MAV_STATE_ACTIVE, (
        f"armed system_status {armed.system_status}, expected ACTIVE (4)"
    )
    assert armed.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    ack = gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"disarm on the ground: result {ack.result}"
    gcs.wait(
        "a heartbeat without the armed bit after disarming",
        "HEARTBEAT",
        lambda m: (
            not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            and m.system_status == mavlink.MAV_STATE_STANDBY
        ),
    )


def expected_version_word() -> int:
    major, minor, patch = (int(part) for part in __version__.split(".")[:3])
    return (major << 24) | (minor << 16) | (patch << 8) | 255


@pytest.mark.parametrize(
    ("command", "params"),
    [
        (mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
        (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,)),
    ],
    ids=["REQUEST_MESSAGE_148", "REQUEST_AUTOPILOT_CAPABILITIES"],
)
def test_autopilot_version_on_request_announces_capabilities(
    gcs_factory: Callable[[str], Gcs], command: int, params: tuple[float, ...]
) -> None:
    gcs = gcs_factory("tcp")
    start = gcs.mark()
    ack = gcs.command(command, *params)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"command {command}: result {ack.result}"
    version = gcs.wait("AUTOPILOT_VERSION", "AUTOPILOT_VERSION", since=start)
    missing = REQUIRED_CAPABILITIES & ~version.capabilities
    assert not missing, (
        f"capabilities {version.capabilities:#x} lack {missing:#x} of the required "
        f"{REQUIRED_CAPABILITIES:#x} (MAVLINK2 | MISSION_INT | COMMAND_INT | PARAM_FLOAT | "
        "PARAM_ENCODE_C_CAST)"
    )
    assert version.flight_sw_version == expected_version_word(), (
        f"flight_sw_version {version.flight_sw_version:#x}, expected "
        f"{expected_version_word():#x} for {__version__} official"
    )


# --- default streams ------------------------------------------------------------------------


def test_default_streams_arrive_with_a_vehicle_at_home_on_the_ground(
    gcs_factory: Callable[[str], Gcs],
) -> None:
    gcs = gcs_factory("udp")
    home_lat, home_lon, home_alt = (gcs.value(n) for n in ("HOME_LAT", "HOME_LON", "HOME_ALT"))
    gcs.wait("a STANDBY heartbeat", "HEARTBEAT", lambda m: m.system_status == 3)
    newest: dict[str, Any] = {}
    deadline = time.monotonic() + BOUND_S
    while set(DEFAULT_STREAMS) - set(newest):
        assert time.monotonic() < deadline, (
            f"never seen within {BOUND_S} s: {sorted(set(DEFAULT_STREAMS) - set(newest))}"
        )
        message = gcs.receive()
        if message is not None and message.get_type() in DEFAULT_STREAMS:
            newest[message.get_type()] = message
    status = newest["SYS_STATUS"]
    present = status.onboard_control_sensors_present
    assert present & SIMULATED_SENSORS == SIMULATED_SENSORS, (
        f"sensors present {present:#x} lack {SIMULATED_SENSORS & ~present:#x} "
        "(gyro, accel, mag, pressure, GPS)"
    )
    assert status.onboard_control_sensors_enabled & present == present, (
        f"present {present:#x} but enabled {status.onboard_control_sensors_enabled:#x}"
    )
    assert status.onboard_control_sensors_health & present == present, (
        f"present {present:#x} but healthy {status.onboard_control_sensors_health:#x}"
    )
    attitude = newest["ATTITUDE"]
    assert max(abs(attitude.roll), abs(attitude.pitch)) < 0.05, (
        f"on the ground roll {attitude.roll:.3f} rad, pitch {attitude.pitch:.3f} rad; limit 0.05"
    )
    local = newest["LOCAL_POSITION_NED"]
    assert math.dist((local.x, local.y, local.z), (0, 0, 0)) < 0.1, (
        f"LOCAL_POSITION_NED ({local.x:.3f}, {local.y:.3f}, {local.z:.3f}) m, home is the origin"
    )
    position = newest["GLOBAL_POSITION_INT"]
    # HOME_LAT/LON are float32 parameters: about 4e-6 deg of resolution; 1e-5 deg is 1.1 m.
    assert abs(position.lat / 1e7 - home_lat) < 1e-5, (
        f"latitude {position.lat / 1e7:.7f} deg, HOME_LAT {home_lat:.7f}; limit 1e-5 deg"
    )
    assert abs(position.lon / 1e7 - home_lon) < 1e-5, (
        f"longitude {position.lon / 1e7:.7f} deg, HOME_LON {home_lon:.7f}; limit 1e-5 deg"
    )
    assert abs(position.alt / 1000 - home_alt) < 0.1, (
        f"altitude {position.alt / 1000:.3f} m AMSL, HOME_ALT {home_alt:g} m; limit 0.1 m"
    )
    assert abs(position.relative_alt) < 100, f"relative_alt {position.relative_alt} mm on ground"
    gps = newest["GPS_RAW_INT"]
    assert gps.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX, f"GPS fix_type {gps.fix_type}, expected 3"
    assert abs(gps.lat / 1e7 - home_lat) < 1e-5 and abs(gps.lon / 1e7 - home_lon) < 1e-5, (
        f"GPS at {gps.lat / 1e7:.7f}, {gps.lon / 1e7:.7f}; home {home_lat:.7f}, {home_lon:.7f}"
    )
    hud = newest["VFR_HUD"]
    assert hud.groundspeed < 0.1 and abs(hud.climb) < 0.1, (
        f"VFR_HUD groundspeed {hud.groundspeed:.3f} m/s, climb {hud.climb:.3f} m/s on the ground"
    )
    assert abs(hud.alt - home_alt) < 0.1, f"VFR_HUD alt {hud.alt:.2f} m, home {home_alt:g} m"
    servo = newest["SERVO_OUTPUT_RAW"]
    outputs = [servo.servo1_raw, servo.servo2_raw, servo.servo3_raw, servo.servo4_raw]
    assert outputs == [1000] * 4, f"disarmed motor outputs {outputs} µs, expected 1000 each"
    home = newest["HOME_POSITION"]
    assert (
        abs(home.latitude / 1e7 - home_lat) < 1e-6 and abs(home.longitude / 1e7 - home_lon) < 1e-6
    ), (
        f"HOME_POSITION {home.latitude / 1e7:.7f}, {home.longitude / 1e7:.7f}; "
        f"parameters {home_lat:.7f}, {home_lon:.7f}"
    )
    landed = newest["EXTENDED_SYS_STATE"].landed_state
    assert landed == mavlink.MAV_LANDED_STATE_ON_GROUND, f"landed_state {landed}, expected 1"
    battery = newest["BATTERY_STATUS"]
    volts = sum(v for v in battery.voltages if v != 65535) / 1000
    assert 11.0 < volts < 13.0, f"battery {volts:.2f} V over its cells, the Pelican's 12 V pack"
    assert battery.battery_remaining == 100, f"battery_remaining {battery.battery_remaining} %"


# --- stream rates ---------------------------------------------------------------------------


def message_interval(gcs: Gcs, message_id: int) -> int:
    """MESSAGE_INTERVAL.interval_us of ``message_id`` from MAV_CMD_GET_MESSAGE_INTERVAL."""
    start = gcs.mark()
    gcs.conn.mav.command_long_send(
        VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
        message_id, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    ack = gcs.ack(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL)
    reply = gcs.wait(
        f"MESSAGE_INTERVAL of {message_id}",
        "MESSAGE_INTERVAL",
        lambda m: m.message_id == message_id,
        since=start,
    )
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"GET_MESSAGE_INTERVAL result {ack.result}"
    return int(reply.interval_us)


def test_set_message_interval_changes_the_attitude_rate_in_vehicle_time(
    gcs_factory: Callable[[str], Gcs],
) -> None:
    gcs = gcs_factory("tcp")
    attitude = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert_rate(gcs.collect(2.0, ("ATTITUDE",)), ATTITUDE_DEFAULT_HZ, "default ATTITUDE")
    interval = message_interval(gcs, attitude)
    assert interval == 100_000, f"default ATTITUDE interval {interval} µs, expected 100000"

    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 20_000)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"SET_MESSAGE_INTERVAL result {ack.result}"
    assert_rate(gcs.collect(2.0, ("ATTITUDE",)), 50.0, "ATTITUDE after interval 20000 µs")
    interval = message_interval(gcs, attitude)
    assert interval == 20_000, f"GET_MESSAGE_INTERVAL reports {interval} µs after setting 20000"

    # The same command as COMMAND_INT (MAVLink lets every command go either way).
    gcs.conn.mav.command_int_send(
        VEHICLE_SYSTEM, VEHICLE_COMPONENT, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0,
        attitude, 250_000, 0, 0, 0, 0, 0,
    )  # fmt: skip
    ack = gcs.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"as COMMAND_INT: result {ack.result}"
    assert_rate(gcs.collect(3.0, ("ATTITUDE",)), 4.0, "ATTITUDE after interval 250000 µs")

    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, -1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"interval -1 (stop): result {ack.result}"
    stopped = gcs.collect(2.0, ("ATTITUDE",))
    assert not stopped, f"{len(stopped)} ATTITUDE in 2 vehicle s after interval -1 (disable)"
    interval = message_interval(gcs, attitude)
    assert interval == -1, f"GET_MESSAGE_INTERVAL of a disabled stream: {interval}, expected -1"

    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"interval 0 (default): result {ack.result}"
    assert_rate(gcs.collect(2.0, ("ATTITUDE",)), ATTITUDE_DEFAULT_HZ, "ATTITUDE back at default")


def is_internal(message: Any) -> bool:
    """NAMED_VALUE_FLOAT, or the controller's "SMC" (array_id 1) or the estimator's "FTC"
    (array_id 3) DEBUG_FLOAT_ARRAY; not the "FAULTS" array (array_id 2), which is a default
    stream of its own."""
    if message.get_type() == "NAMED_VALUE_FLOAT":
        return True
    return message.get_type() == "DEBUG_FLOAT_ARRAY" and str(message.name) in ("SMC", "FTC")


def test_controller_internals_stream_only_when_requested(
    gcs_factory: Callable[[str], Gcs],
) -> None:
    gcs = gcs_factory("tcp")  # counted: TCP loses nothing while the test reads slowly
    internals = ("NAMED_VALUE_FLOAT", "DEBUG_FLOAT_ARRAY")
    unrequested = [m for m in gcs.collect(3.0, internals) if is_internal(m)]
    assert not unrequested, (
        f"{len(unrequested)} {sorted({m.get_type() for m in unrequested})} (controller "
        "internals) in 3 vehicle s before anyone asked for them"
    )
    for message_id in (
        mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
        mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY,
    ):
        ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 100_000)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"interval of {message_id}: {ack.result}"
    requested = gcs.collect(2.0, internals)
    names = {str(m.name) for m in requested if m.get_type() == "NAMED_VALUE_FLOAT"}
    expected = {"S_Z", "S_RLL", "S_PIT", "S_YAW", "JITTER_US", "OVERRUNS"}
    expected |= {"FTC_E1", "FTC_E2", "FTC_E3", "FTC_E4", "FTC_DET", "FTC_MOT"}  # the estimator
    assert names == expected, (
        f"NAMED_VALUE_FLOAT names {sorted(names)}, expected {sorted(expected)}"
    )
    arrays = [m for m in requested if is_internal(m) and m.get_type() == "DEBUG_FLOAT_ARRAY"]
    by_id = {array_id: [m for m in arrays if m.array_id == array_id] for array_id in (1, 3)}
    assert {m.array_id for m in arrays} == {1, 3}, (
        f"DEBUG_FLOAT_ARRAY array ids {sorted({m.array_id for m in arrays})}, expected 1 (SMC) "
        "and 3 (FTC)"
    )
    for array_id, name in ((1, "SMC"), (3, "FTC")):
        # 10 Hz for 2 vehicle seconds: 20, give or take the window's ends.
        count = len(by_id[array_id])
        assert 18 <= count <= 22, f"{count} DEBUG_FLOAT_ARRAY {name!r} in 2 vehicle s at 10 Hz"
        assert {str(m.name) for m in by_id[array_id]} == {name}, by_id[array_id][0]


def test_request_data_stream_changes_and_stops_rates(gcs_factory: Callable[[str], Gcs]) -> None:
    gcs = gcs_factory("tcp")

    def request(stream: int, rate_hz: int, start: int) -> None:
        gcs.conn.mav.request_data_stream_send(
            VEHICLE_SYSTEM, VEHICLE_COMPONENT, stream, rate_hz, start
        )

    request(mavlink.MAV_DATA_STREAM_EXTRA1, 2, 1)  # ATTITUDE
    request(mavlink.MAV_DATA_STREAM_POSITION, 20, 1)  # LOCAL_POSITION_NED, GLOBAL_POSITION_INT
    # REQUEST_DATA_STREAM has no acknowledgement: a round trip tells when it was handled.
    gcs.value("SYSID_THISMAV")
    seen = gcs.collect(4.0, ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"))
    for name, expected in (
        ("ATTITUDE", 2.0),
        ("LOCAL_POSITION_NED", 20.0),
        ("GLOBAL_POSITION_INT", 20.0),
    ):
        assert_rate([m for m in seen if m.get_type() == name], expected, f"{name} after request")

    request(mavlink.MAV_DATA_STREAM_EXTRA1, 0, 0)
    gcs.value("SYSID_THISMAV")
    seen = gcs.collect(3.0, ("ATTITUDE", "LOCAL_POSITION_NED"))
    attitudes = [m for m in seen if m.get_type() == "ATTITUDE"]
    assert not attitudes, f"{len(attitudes)} ATTITUDE in 3 vehicle s after stopping EXTRA1"
    positions = [m for m in seen if m.get_type() == "LOCAL_POSITION_NED"]
    assert_rate(positions, 20.0, "LOCAL_POSITION_NED while EXTRA1 is stopped")


def test_get_message_interval_of_a_message_it_cannot_send_says_not_available(
    gcs_factory: Callable[[str], Gcs],
) -> None:
    gcs = gcs_factory("tcp")
    interval = message_interval(gcs, mavlink.MAVLINK_MSG_ID_RC_CHANNELS)
    assert interval == 0, (
        f"MESSAGE_INTERVAL of RC_CHANNELS (never sent): {interval} µs, expected 0 "
        "(not available); -1 means a stream that exists and is disabled"
    )


def test_set_message_interval_applies_only_to_the_requesting_link(
    gcs_factory: Callable[[str], Gcs],
) -> None:
    requester, other = gcs_factory("tcp"), gcs_factory("udp")
    ack = requester.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20_000)  # ATTITUDE
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED, f"SET_MESSAGE_INTERVAL result {ack.result}"
    assert_rate(requester.collect(2.0, ("ATTITUDE",)), 50.0, "ATTITUDE on the requesting link")
    other.value("SYSID_THISMAV")  # a round trip: what follows was sent after the change
    assert_rate(other.collect(2.0, ("ATTITUDE",)), ATTITUDE_DEFAULT_HZ, "ATTITUDE on the UDP link")


def test_request_data_stream_applies_only_to_the_requesting_link(
    gcs_factory: Callable[[str], Gcs],
) -> None:
    requester, other = gcs_factory("udp"), gcs_factory("tcp")
    requester.conn.mav.request_data_stream_send(
        VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_DATA_STREAM_EXTRA1, 0, 0
    )
    requester.value("SYSID_THISMAV")  # a round trip: the request has been handled
    stopped = requester.collect(2.0, ("ATTITUDE",))
    assert not stopped, f"{len(stopped)} ATTITUDE in 2 vehicle s on the link that stopped EXTRA1"
    assert_rate(other.collect(2.0, ("ATTITUDE",)), ATTITUDE_DEFAULT_HZ, "ATTITUDE on the TCP link")
