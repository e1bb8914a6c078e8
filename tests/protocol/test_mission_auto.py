"""AUTO: the running vehicle flies an uploaded mission, watched by a real pymavlink ground
station (MAVLink 2): NAV_TAKEOFF, NAV_WAYPOINT with a hold, NAV_LOITER_TIME, DO_CHANGE_SPEED,
DO_JUMP, NAV_DELAY, DO_SET_PARAMETER, NAV_RETURN_TO_LAUNCH and NAV_LAND at a point, started by
MAV_CMD_MISSION_START and by DO_SET_MODE AUTO; MISSION_ITEM_REACHED and MISSION_CURRENT as the
items go by; AUTO refused without a mission; a dense circle of waypoints flown without
stop-and-go; and the current item set by a ground station.

The two long flights run once per module (``mission_flight``, ``mode_flight``) and the tests
read their record. Positions, heights and speeds are the vehicle's own reports
(LOCAL_POSITION_NED, streamed at :data:`POSITION_RATE_HZ`, and GLOBAL_POSITION_INT); durations
are *vehicle* time from ``time_boot_ms``. A message without a time stamp (MISSION_ITEM_REACHED)
is placed in vehicle time by the time-stamped messages around it, which is exact to one
LOCAL_POSITION_NED period and one control tick (:data:`STAMP_SLACK_MS`).

Synchronisation is never a sleep: every wait reads messages until a condition holds, inside a
wall-clock bound that only a broken build reaches.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from firmware_sim.mavlink import frames
from tests.mavlink_client import ARMED, Gcs, Item, home_item, offset, waypoint
from tests.support import Processes, VehicleProcess, start_vehicle

pytestmark = pytest.mark.usefixtures("mavlink2_clients")

GUIDED, AUTO = 4, 3
POSITION_RATE_HZ = 50.0
STAMP_SLACK_MS = 25
"""One LOCAL_POSITION_NED period (20 ms at 50 Hz) and one control tick (2.5 ms at 400 Hz)."""
FLIGHT_BOUND_S = 120.0
"""Wall-clock bound of a whole flight (about 85 vehicle s, 17 wall s at 5x): a broken build."""

ALTITUDE_M = 5.0
ALTITUDE_BAND_M = 0.3
ARRIVAL_M = 0.5
"""WPNAV_RADIUS by default: where a hold or a loiter counts."""
HOME_M = 1.0
HOLD_S, LOITER_S, DELAY_S = 2.0, 3.0, 2.0
MISSION_SPEED_M_S = 4.0
RTL_ALT_M = 9.0
"""Set by the mission's DO_SET_PARAMETER; the default RTL_ALT is 15 m."""
LAND_POINT = (8.0, -6.0)
"""NED north, east of the NAV_LAND item of ``mode_flight``."""

A = (10.0, 0.0)
"""The waypoint with a hold: 10 m north of home."""
C = (15.0, 0.0)
"""The loiter, 5 m further north."""
B = (15.0, 20.0)
"""The fast waypoint, 20 m east of the loiter."""

TAKEOFF, WP_A, LOITER_C, SPEED, WP_B, JUMP, DELAY, SET_PARAM, RTL = range(1, 10)
FLOWN = [TAKEOFF, WP_A, LOITER_C, SPEED, WP_B, JUMP, WP_A, LOITER_C, SPEED, WP_B, JUMP,
         DELAY, SET_PARAM, RTL]  # fmt: skip
"""MISSION_ITEM_REACHED of ``mission_flight``: DO_JUMP repeats items 2..6 once."""


@pytest.fixture
def gcs(vehicle: VehicleProcess) -> Iterator[Gcs]:
    station = Gcs(vehicle, vehicle.tcp_url)
    yield station
    station.close()


# --- a flight's record ----------------------------------------------------------------------


@dataclass
class Flight:
    """What the ground station read from the start command until the vehicle disarmed."""

    messages: list[Any]
    texts: list[str]
    """STATUSTEXT of the flight, reassembled."""
    params: dict[str, Any]
    """PARAM_VALUE read before the flight (by name) and ``after:NAME`` after it."""
    written_from: tuple[float, float]
    """HOME_POSITION (lat, lon) the mission was written from."""

    def of(self, *types: str) -> list[tuple[int, Any]]:
        """(index, message) of every message of ``types``."""
        return [(i, m) for i, m in enumerate(self.messages) if m.get_type() in types]

    def reached(self) -> list[tuple[int, int]]:
        """(index, seq) of every MISSION_ITEM_REACHED."""
        return [(i, int(m.seq)) for i, m in self.of("MISSION_ITEM_REACHED")]

    def reached_at(self, seq: int, occurrence: int = 0) -> int:
        """Index of the ``occurrence``-th MISSION_ITEM_REACHED of ``seq``."""
        found = [i for i, s in self.reached() if s == seq]
        assert len(found) > occurrence, (
            f"MISSION_ITEM_REACHED {seq} seen {len(found)} times, wanted occurrence "
            f"{occurrence + 1}; reached: {[s for _, s in self.reached()]}"
        )
        return found[occurrence]

    def ms_after(self, index: int) -> int:
        """Vehicle ms of the first time-stamped message after ``index``."""
        for message in self.messages[index + 1 :]:
            if hasattr(message, "time_boot_ms"):
                return int(message.time_boot_ms)
        raise AssertionError(f"no time-stamped message after message {index}")

    def positions(self, start: int = 0, end: int | None = None) -> list[Any]:
        """LOCAL_POSITION_NED from index ``start`` to ``end``."""
        return [m for i, m in self.of("LOCAL_POSITION_NED") if start <= i < self._upto(end)]

    def heights(self, start: int = 0, end: int | None = None) -> list[Any]:
        """GLOBAL_POSITION_INT from index ``start`` to ``end``."""
        return [m for i, m in self.of("GLOBAL_POSITION_INT") if start <= i < self._upto(end)]

    def as_held(self, point: tuple[float, float]) -> tuple[float, float]:
        """``point`` (m north, east of home) as the vehicle holds it: written from
        :attr:`written_from` (whole 1e-7°), carried in whole 1e-7°, and flown from the
        vehicle's own home (HOME_LAT, HOME_LON: float32) by its own conversion. Up to 1 cm
        from ``point``, which at the 0.45 m/s the vehicle comes in at is 20 ms of a hold's
        start."""
        home = frames.Home(
            self.params["HOME_LAT"].param_value, self.params["HOME_LON"].param_value, 0.0
        )
        lat, lon = (frames.deg_from_e7(frames.deg_e7(v)) for v in offset(self.written_from, *point))
        north, east, _down = frames.ned_from_global(home, lat, lon, 0.0)
        return float(north), float(east)

    def _upto(self, end: int | None) -> int:
        return len(self.messages) if end is None else end


def fly(
    tmp_path: Path,
    mission: Callable[[tuple[float, float], dict[str, Any]], list[Item]],
    start: Callable[[Gcs], None],
) -> Flight:
    """A vehicle of its own: LOCAL_POSITION_NED at :data:`POSITION_RATE_HZ`, the mission
    ``mission(home, params)`` uploaded, GUIDED, armed, ``start``ed; read until it disarms."""
    tracker = Processes()
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MAVLINK20", "1")
        try:
            vehicle = start_vehicle(tracker, tmp_path / "vehicle.parm")
            gcs = Gcs(vehicle, vehicle.tcp_url)
            try:
                gcs.stream(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, POSITION_RATE_HZ)
                names = ("RTL_ALT", "WPNAV_SPEED", "HOME_LAT", "HOME_LON")
                params = {name: gcs.read_param(name) for name in names}
                home = gcs.home()
                gcs.accept(mission(home, params))
                gcs.set_mode(GUIDED)
                gcs.arm()
                begin, texts = gcs.mark(), len(gcs.texts)
                start(gcs)
                gcs.wait("a disarmed heartbeat: the end of the flight", "HEARTBEAT",
                         lambda m: not m.base_mode & ARMED, bound_s=FLIGHT_BOUND_S)  # fmt: skip
                flight = Flight(gcs.history[begin:], gcs.texts[texts:], params, home)
                params["after:RTL_ALT"] = gcs.read_param("RTL_ALT")
                return flight
            finally:
                gcs.close()
        finally:
            tracker.stop_all()


def mission_start(gcs: Gcs) -> None:
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_MISSION_START, 0, 0)


def mode_auto(gcs: Gcs) -> None:
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_DO_SET_MODE,
               mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO)  # fmt: skip


def every_item(home: tuple[float, float], params: dict[str, Any]) -> list[Item]:
    """The mission of ``mission_flight``: item numbers as in :data:`FLOWN`."""
    frame = mavlink.MAV_FRAME_MISSION
    return [
        home_item(home),
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=ALTITUDE_M),
        waypoint(home, *A, ALTITUDE_M, hold_s=HOLD_S),
        Item(mavlink.MAV_CMD_NAV_LOITER_TIME, *offset(home, *C), ALTITUDE_M, param1=LOITER_S),
        Item(mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1, param2=MISSION_SPEED_M_S, param3=-1,
             frame=frame),
        waypoint(home, *B, ALTITUDE_M),
        Item(mavlink.MAV_CMD_DO_JUMP, param1=WP_A, param2=1, frame=frame),
        Item(mavlink.MAV_CMD_NAV_DELAY, param1=DELAY_S, param2=-1, param3=-1, param4=-1),
        Item(mavlink.MAV_CMD_DO_SET_PARAMETER, param1=params["RTL_ALT"].param_index,
             param2=RTL_ALT_M, frame=frame),
        Item(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]  # fmt: skip


@pytest.fixture(scope="module")
def mission_flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    """GUIDED, arm, MAV_CMD_MISSION_START: :func:`every_item`, until the vehicle disarmed."""
    return fly(tmp_path_factory.mktemp("mission_start"), every_item, mission_start)


def land_at_a_point(home: tuple[float, float], params: dict[str, Any]) -> list[Item]:
    return [
        home_item(home),
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=ALTITUDE_M),
        Item(mavlink.MAV_CMD_NAV_LAND, *offset(home, *LAND_POINT), 0.0),
    ]


@pytest.fixture(scope="module")
def mode_flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    """GUIDED, arm, DO_SET_MODE AUTO: take off, NAV_LAND at :data:`LAND_POINT`."""
    return fly(tmp_path_factory.mktemp("mode_auto"), land_at_a_point, mode_auto)


def speed(message: Any) -> float:
    """Horizontal speed of a LOCAL_POSITION_NED, m/s."""
    return math.hypot(message.vx, message.vy)


def north_east(message: Any) -> tuple[float, float]:
    return (message.x, message.y)


def height_m(message: Any) -> float:
    return float(message.relative_alt) / 1000.0


def assert_order(flight: Flight, expected: list[int], what: str) -> None:
    """MISSION_ITEM_REACHED in ``expected`` order, each after a MISSION_CURRENT of the same
    item and before the next one (MISSION_CURRENT repeats at 1 Hz: changes count)."""
    reached = [s for _, s in flight.reached()]
    assert reached == expected, f"{what}: MISSION_ITEM_REACHED {reached}, expected {expected}"
    events: list[tuple[str, int]] = []
    for _, message in flight.of("MISSION_CURRENT", "MISSION_ITEM_REACHED"):
        kind = "reached" if message.get_type() == "MISSION_ITEM_REACHED" else "current"
        current = [e for e in events if e[0] == "current"]
        if kind == "current" and current and current[-1][1] == message.seq:
            continue
        events.append((kind, int(message.seq)))
    wanted = [(kind, seq) for seq in expected for kind in ("current", "reached")]
    assert events == wanted, (
        f"{what}: MISSION_CURRENT changes and MISSION_ITEM_REACHED interleave as {events}, "
        f"expected {wanted}"
    )


# --- MAV_CMD_MISSION_START: every item ------------------------------------------------------


def test_mission_start_flies_every_item_in_order(mission_flight: Flight) -> None:
    assert_order(mission_flight, FLOWN, "MISSION_START flight")
    beats = [m for _, m in mission_flight.of("HEARTBEAT") if m.get_srcComponent() == 1]
    flying = beats[: next(i for i, m in enumerate(beats) if not m.base_mode & ARMED)]
    modes = {m.custom_mode for m in flying[1:]}
    assert modes == {AUTO}, f"armed heartbeats after MISSION_START in modes {modes}, not AUTO"


def test_takeoff_climbs_to_five_metres(mission_flight: Flight) -> None:
    took_off = mission_flight.reached_at(TAKEOFF)
    climb = mission_flight.heights(0, took_off)
    top = max(height_m(m) for m in climb)
    assert top <= ALTITUDE_M + ALTITUDE_BAND_M, (
        f"take-off overshot to {top:.3f} m, limit {ALTITUDE_M + ALTITUDE_BAND_M} m"
    )
    cruise = mission_flight.heights(took_off, mission_flight.reached_at(WP_A))
    worst = max(abs(height_m(m) - ALTITUDE_M) for m in cruise)
    assert worst <= ALTITUDE_BAND_M, (
        f"from NAV_TAKEOFF reached to the first waypoint's hold: relative_alt "
        f"{min(height_m(m) for m in cruise):.3f}..{max(height_m(m) for m in cruise):.3f} m, "
        f"{worst:.3f} m off {ALTITUDE_M} m, limit {ALTITUDE_BAND_M} m ({len(cruise)} samples)"
    )


def assert_held(
    flight: Flight, seq: int, occurrence: int, point: tuple[float, float], hold_s: float
) -> None:
    """Before MISSION_ITEM_REACHED ``seq`` the vehicle stayed within :data:`ARRIVAL_M` of
    ``point`` (at :data:`ALTITUDE_M`) for ``hold_s`` vehicle seconds."""
    done = flight.reached_at(seq, occurrence)
    before = [i for i, _ in flight.reached() if i < done]
    begin = before[-1] if before else 0
    target = (*flight.as_held(point), -ALTITUDE_M)
    samples = flight.positions(begin)
    away = [math.dist((m.x, m.y, m.z), target) for m in samples]
    first = next((k for k, d in enumerate(away) if d <= ARRIVAL_M), None)
    what = f"item {seq} (visit {occurrence + 1}) at NED {target}"
    assert first is not None, f"{what}: never within {ARRIVAL_M} m, closest {min(away):.3f} m"
    entered_ms = samples[first].time_boot_ms
    left = next((k for k in range(first, len(away)) if away[k] > ARRIVAL_M), len(away))
    stay_ms = samples[left - 1].time_boot_ms - entered_ms
    assert stay_ms >= hold_s * 1000, (
        f"{what}: within {ARRIVAL_M} m for {stay_ms} vehicle ms without a break, expected "
        f"at least {hold_s * 1000:.0f} ms (then {away[left] if left < len(away) else 0:.3f} m)"
    )
    held_ms = flight.ms_after(done) - entered_ms
    assert held_ms >= hold_s * 1000 - STAMP_SLACK_MS, (
        f"{what}: MISSION_ITEM_REACHED {held_ms} vehicle ms after the vehicle came within "
        f"{ARRIVAL_M} m, expected {hold_s * 1000:.0f} ms (less {STAMP_SLACK_MS} ms sampling)"
    )
    assert samples[left - 1].time_boot_ms >= flight.ms_after(done) - STAMP_SLACK_MS, (
        f"{what}: the vehicle left the {ARRIVAL_M} m radius before MISSION_ITEM_REACHED"
    )


@pytest.mark.parametrize("visit", [0, 1], ids=["first", "after DO_JUMP"])
def test_waypoint_hold_keeps_the_vehicle_there_for_two_seconds(
    mission_flight: Flight, visit: int
) -> None:
    assert_held(mission_flight, WP_A, visit, A, HOLD_S)


@pytest.mark.parametrize("visit", [0, 1], ids=["first", "after DO_JUMP"])
def test_loiter_time_holds_three_seconds(mission_flight: Flight, visit: int) -> None:
    assert_held(mission_flight, LOITER_C, visit, C, LOITER_S)


def test_change_speed_is_flown(mission_flight: Flight) -> None:
    default = float(mission_flight.params["WPNAV_SPEED"].param_value)
    first_leg = mission_flight.positions(
        mission_flight.reached_at(TAKEOFF), mission_flight.reached_at(WP_A)
    )
    slow = max(speed(m) for m in first_leg)
    assert slow <= default * 1.1, (
        f"before DO_CHANGE_SPEED the vehicle flew {slow:.3f} m/s, WPNAV_SPEED {default} m/s "
        f"(limit {default * 1.1:.2f})"
    )
    fast_leg = mission_flight.positions(
        mission_flight.reached_at(SPEED), mission_flight.reached_at(WP_B)
    )
    fast = max(speed(m) for m in fast_leg)
    assert fast > default, (
        f"after DO_CHANGE_SPEED {MISSION_SPEED_M_S} m/s the 20 m leg peaked at {fast:.3f} m/s, "
        f"not above the default WPNAV_SPEED {default} m/s"
    )


def test_nav_delay_waits_its_seconds(mission_flight: Flight) -> None:
    jumped = mission_flight.ms_after(mission_flight.reached_at(JUMP, 1))
    waited = mission_flight.ms_after(mission_flight.reached_at(DELAY)) - jumped
    assert abs(waited - DELAY_S * 1000) <= STAMP_SLACK_MS, (
        f"NAV_DELAY {DELAY_S} s: reached {waited} vehicle ms after it began, limit "
        f"±{STAMP_SLACK_MS} ms"
    )


def test_do_set_parameter_sets_rtl_alt_and_rtl_uses_it(mission_flight: Flight) -> None:
    index = mission_flight.params["RTL_ALT"].param_index
    delay_done = mission_flight.reached_at(DELAY)
    broadcast = [
        (i, m)
        for i, m in mission_flight.of("PARAM_VALUE")
        if m.param_id == "RTL_ALT" and i > delay_done
    ]
    assert broadcast, "no PARAM_VALUE RTL_ALT after the DO_SET_PARAMETER item"
    value = broadcast[0][1]
    assert (value.param_value, value.param_index) == (RTL_ALT_M, index), (
        f"PARAM_VALUE after DO_SET_PARAMETER: RTL_ALT {value.param_value} at index "
        f"{value.param_index}, expected {RTL_ALT_M} at {index}"
    )
    after = mission_flight.params["after:RTL_ALT"].param_value
    assert after == RTL_ALT_M, f"RTL_ALT read after the flight: {after}"
    rtl = mission_flight.heights(mission_flight.reached_at(SET_PARAM))
    top = max(height_m(m) for m in rtl)
    assert abs(top - RTL_ALT_M) <= ALTITUDE_BAND_M, (
        f"RTL climbed to {top:.3f} m, RTL_ALT set to {RTL_ALT_M} m by the mission "
        f"(default 15 m), limit ±{ALTITUDE_BAND_M} m"
    )


def test_return_to_launch_ends_on_the_ground_at_home_disarmed(mission_flight: Flight) -> None:
    last = mission_flight.positions()[-1]
    away = math.hypot(last.x, last.y)
    assert away <= HOME_M, f"RTL ended {away:.3f} m from home, limit {HOME_M} m"
    assert -last.z < 0.1, f"RTL ended {-last.z:.3f} m above home, not on the ground"
    beat = mission_flight.messages[-1]
    assert beat.get_type() == "HEARTBEAT" and not beat.base_mode & ARMED
    assert mission_flight.reached_at(RTL) < len(mission_flight.messages) - 1
    assert any("Mission complete" in t for t in mission_flight.texts), mission_flight.texts


# --- DO_SET_MODE AUTO, NAV_LAND at a point --------------------------------------------------


def test_mode_auto_flies_the_mission(mode_flight: Flight) -> None:
    assert_order(mode_flight, [1, 2], "DO_SET_MODE AUTO flight")
    beats = [m for _, m in mode_flight.of("HEARTBEAT") if m.get_srcComponent() == 1]
    assert beats[1].custom_mode == AUTO, f"heartbeat after DO_SET_MODE AUTO: {beats[1]}"
    top = max(height_m(m) for m in mode_flight.heights())
    assert abs(top - ALTITUDE_M) <= ALTITUDE_BAND_M, (
        f"AUTO take-off peaked at {top:.3f} m, NAV_TAKEOFF {ALTITUDE_M} m ±{ALTITUDE_BAND_M} m"
    )
    last = mode_flight.positions()[-1]
    assert -last.z < 0.1, f"NAV_LAND ended {-last.z:.3f} m above home"
    assert not mode_flight.messages[-1].base_mode & ARMED


def test_nav_land_touches_down_at_its_point(mode_flight: Flight) -> None:
    last = mode_flight.positions()[-1]
    miss = math.dist(north_east(last), LAND_POINT)
    assert miss <= HOME_M, (
        f"NAV_LAND at NED {LAND_POINT}: touched down at ({last.x:.2f}, {last.y:.2f}), "
        f"{miss:.2f} m away, limit {HOME_M} m"
    )


# --- refusals and the current item ----------------------------------------------------------


def test_auto_without_a_mission_is_denied_with_a_reason(gcs: Gcs) -> None:
    for what, command, params in (
        ("DO_SET_MODE AUTO", mavlink.MAV_CMD_DO_SET_MODE,
         (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO)),
        ("MISSION_START", mavlink.MAV_CMD_MISSION_START, (0, 0)),
    ):  # fmt: skip
        texts = len(gcs.texts)
        ack = gcs.command(command, *params)
        assert ack.result == mavlink.MAV_RESULT_DENIED, (
            f"{what} without a mission: COMMAND_ACK {ack.result}, expected DENIED (2)"
        )
        reason = gcs.text_containing("mission", texts)
        assert "AUTO" in reason, f"{what}: STATUSTEXT {reason!r} does not name AUTO"
    beat = gcs.wait("a heartbeat after the refusals", "HEARTBEAT",
                    lambda m: m.get_srcComponent() == 1)  # fmt: skip
    assert beat.custom_mode != AUTO, "the vehicle entered AUTO without a mission"


def small_mission(gcs: Gcs) -> list[Item]:
    """Take off, 30 m north, 10 m east of home (hold 1 s): a slow leg to interrupt."""
    home = gcs.home()
    return [
        home_item(home),
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=ALTITUDE_M),
        waypoint(home, 30.0, 0.0, ALTITUDE_M),
        waypoint(home, 0.0, 10.0, ALTITUDE_M, hold_s=1.0),
    ]


def test_mode_auto_starts_at_the_item_set_current(gcs: Gcs) -> None:
    gcs.accept(small_mission(gcs))
    start = gcs.mark()
    gcs.conn.mav.mission_set_current_send(1, 1, 3)
    gcs.wait("MISSION_CURRENT 3", "MISSION_CURRENT", lambda m: m.seq == 3, since=start)
    gcs.set_mode(GUIDED)
    gcs.arm()
    start, texts = gcs.mark(), len(gcs.texts)
    mode_auto(gcs)
    said = gcs.text_containing("Mode AUTO", texts)
    current = gcs.wait("MISSION_CURRENT after AUTO", "MISSION_CURRENT", since=start)
    assert current.seq == 3, (
        f"after MISSION_SET_CURRENT 3 and DO_SET_MODE AUTO: MISSION_CURRENT {current.seq}, "
        f"STATUSTEXT {said!r}; expected the mission to go on from item 3"
    )


def test_set_current_in_auto_flies_to_that_item(gcs: Gcs) -> None:
    gcs.accept(small_mission(gcs))
    gcs.set_mode(GUIDED)
    gcs.arm()
    mission_start(gcs)
    gcs.wait("MISSION_ITEM_REACHED 1", "MISSION_ITEM_REACHED", lambda m: m.seq == 1)
    start = gcs.mark()
    gcs.conn.mav.mission_set_current_send(1, 1, 3)
    gcs.wait("MISSION_CURRENT 3", "MISSION_CURRENT", lambda m: m.seq == 3, since=start)
    reached = gcs.wait("the next MISSION_ITEM_REACHED", "MISSION_ITEM_REACHED", since=start)
    track = [
        tuple(round(v, 2) for v in north_east(m)) for m in gcs.since(start, "LOCAL_POSITION_NED")
    ]
    assert reached.seq == 3, (
        f"MISSION_SET_CURRENT 3 during the leg to item 2: next MISSION_ITEM_REACHED "
        f"{reached.seq}, expected 3; the vehicle went from NED {track[0]} to {track[-1]} "
        "(item 2 is 30 m north, item 3 10 m east)"
    )


# --- a dense mission ------------------------------------------------------------------------

CIRCLE_POINTS, CIRCLE_RADIUS_M = 80, 10.0


def test_dense_waypoints_are_flown_without_stop_and_go(gcs: Gcs) -> None:
    home = gcs.home()
    circle = [
        waypoint(
            home,
            CIRCLE_RADIUS_M * math.cos(2 * math.pi * k / CIRCLE_POINTS),
            CIRCLE_RADIUS_M * math.sin(2 * math.pi * k / CIRCLE_POINTS),
            ALTITUDE_M,
        )
        for k in range(CIRCLE_POINTS)
    ]
    items = [home_item(home), Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=ALTITUDE_M), *circle]
    commanded = float(gcs.read_param("WPNAV_SPEED").param_value)
    gcs.stream(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, POSITION_RATE_HZ)
    gcs.accept(items)
    gcs.set_mode(GUIDED)
    gcs.arm()
    start = gcs.mark()
    mission_start(gcs)
    last = len(items) - 1
    gcs.wait(f"MISSION_ITEM_REACHED {last}", "MISSION_ITEM_REACHED", lambda m: m.seq == last,
             bound_s=FLIGHT_BOUND_S)  # fmt: skip
    flight = Flight(gcs.history[start:], [], {}, home)
    assert_order(flight, list(range(1, len(items))), "dense circle")
    # From the first waypoint of the circle to the second-to-last: then the reference point
    # is on the last leg and the vehicle rightly slows for the final stop.
    path = flight.positions(flight.reached_at(2), flight.reached_at(last - 1))
    slowest = min(path, key=speed)
    assert speed(slowest) >= commanded / 2, (
        f"{CIRCLE_POINTS} waypoints on a {CIRCLE_RADIUS_M} m circle: horizontal speed fell to "
        f"{speed(slowest):.3f} m/s at {slowest.time_boot_ms} ms, limit {commanded / 2} m/s "
        f"(half of WPNAV_SPEED {commanded} m/s; {len(path)} samples)"
    )
