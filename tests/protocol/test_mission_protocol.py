"""The MAVLink mission protocol of the running vehicle, driven by a real pymavlink ground
station (MAVLink 2): upload and download round trip, item 0 as home, the atomic upload (a
silent uploader is retried, then cancelled, and the old mission stays), a lost request
repeated, an out-of-sequence item re-requested, duplicated items and a lost MISSION_ACK, a
second uploader DENIED, NO_SPACE over the MIS_CAPACITY parameter, fence and rally
UNSUPPORTED, refused items (command, frame, NaN latitude, DO_JUMP target), every global frame
stored and reported plain (an ``_INT`` frame comes back as the plain one), the legacy
MISSION_ITEM / MISSION_REQUEST client, clear, set-current, and persistence across a restart.
Random loss, duplication and reordering together are in ``test_mission_loss.py``.

Each test has its own vehicle (firmware + plant in lockstep at 5x real time), because
starting one costs about a second and a mission left behind by one test must not be another's
starting point. The request timer of an upload runs on the wall clock by design (a ground
station answers on its own clock), so the retry tests measure wall time; everything else is
ordering.

Synchronisation is never a sleep: every wait reads messages until a condition holds, inside a
wall-clock bound that only a broken build reaches. Where the point is that something did
*not* change, a download follows: the vehicle handles messages in order, so the download
shows the mission after everything sent before it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from itertools import pairwise
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.mavlink_client import (
    GCS_COMPONENT,
    GCS_SYSTEM,
    MISSION,
    REQUESTS,
    VEHICLE_COMPONENT,
    VEHICLE_SYSTEM,
    Gcs,
    Item,
    assert_mission,
    home_item,
    item_position,
    offset,
    result_name,
    waypoint,
)
from tests.support import Processes, VehicleProcess, start_vehicle

pytestmark = pytest.mark.usefixtures("mavlink2_clients")

REQUEST_TIMEOUT_S = 1.0
"""The vehicle's wall-clock wait for a requested item before it asks again."""
REQUEST_RETRIES = 5
"""How many times it asks again before it cancels the upload."""
TIMER_SLACK_S = 0.1
"""Wall time a request may come early by our reading (we stamp on receipt, in 50 ms reads)."""
TIMER_LATE_S = 2.0
"""How late a timed request may come on a loaded host: a bound, not a speed assertion."""
PROMPT_S = 0.5
"""An answer to a message (not a timer) comes within this: half the request timeout."""

FENCE, RALLY = mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY


@pytest.fixture
def gcs(vehicle: VehicleProcess) -> Iterator[Gcs]:
    station = Gcs(vehicle, vehicle.tcp_url)
    yield station
    station.close()


@pytest.fixture
def home(gcs: Gcs) -> tuple[float, float]:
    return gcs.home()


def mission(home: tuple[float, float], legs: int) -> list[Item]:
    """Home, a take-off, ``legs`` waypoints around a square of side 20 m (the i-th at
    5 + i m, holding i mod 3 s), RTL: ``legs + 3`` items on the wire."""
    corners = [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0), (0.0, 0.0)]
    points = [
        waypoint(home, *corners[i % 4], alt_m=5.0 + i, hold_s=float(i % 3)) for i in range(legs)
    ]
    return [
        home_item(home),
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        *points,
        Item(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]


FIVE_ITEMS = 3
"""Waypoints in :func:`mission` that make a five-item mission after home (take-off, three
waypoints, RTL; six on the wire with item 0)."""


def test_upload_and_download_round_trip_five_items(gcs: Gcs, home: tuple[float, float]) -> None:
    items = [
        home_item(home),
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        waypoint(home, 12.3456, -7.6543, 6.5, hold_s=2.0),
        Item(mavlink.MAV_CMD_NAV_LOITER_TIME, *offset(home, -3.21, 4.56), 7.0, param1=3.0),
        Item(
            mavlink.MAV_CMD_DO_CHANGE_SPEED,
            param1=1,
            param2=4.0,
            param3=-1,
            frame=mavlink.MAV_FRAME_MISSION,
        ),
        Item(mavlink.MAV_CMD_NAV_LAND, *offset(home, 1.0, 1.0), 0.0),
    ]
    start = gcs.mark()
    texts = len(gcs.texts)
    gcs.accept(items)
    requests = gcs.since(start, REQUESTS)
    kinds = {m.get_type() for m in requests}
    assert kinds == {"MISSION_REQUEST_INT"}, f"a MAVLink 2 upload was asked with {kinds}"
    asked = [m.seq for m in requests]
    assert asked == list(range(len(items))), f"requests for seq {asked}, expected 0..5 in order"
    ack = gcs.mission_ack("the upload's MISSION_ACK", since=start)
    assert ack.mission_type == mavlink.MAV_MISSION_TYPE_MISSION
    gcs.text_containing(f"{len(items)} items accepted", texts)

    downloaded = gcs.download()
    assert_mission(downloaded, items, "download after upload")
    assert all(m.mission_type == mavlink.MAV_MISSION_TYPE_MISSION for m in downloaded)
    assert [m.target_system for m in downloaded] == [GCS_SYSTEM] * len(items), (
        "downloaded items not addressed to the requesting ground station"
    )


def test_item_0_of_a_download_is_the_vehicles_home(gcs: Gcs, home: tuple[float, float]) -> None:
    gcs.accept(mission(home, FIVE_ITEMS))
    start = gcs.mark()
    gcs.expect(
        mavlink.MAV_RESULT_ACCEPTED,
        mavlink.MAV_CMD_REQUEST_MESSAGE,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    )
    position = gcs.wait("HOME_POSITION", "HOME_POSITION", since=start)
    item = gcs.download()[0]
    lat, lon, alt = item_position(item)
    sent = (position.latitude, position.longitude, position.altitude / 1000)
    assert item.frame == mavlink.MAV_FRAME_GLOBAL, (
        f"item 0 in frame {item.frame}, expected GLOBAL (AMSL, the plain frame; ArduPilot's)"
    )
    assert (item.x, item.y) == sent[:2] and abs(alt - sent[2]) <= 0.01, (
        f"item 0 at {lat:.7f}, {lon:.7f}, {alt:.2f} m (frame {item.frame}), HOME_POSITION at "
        f"{sent[0] / 1e7:.7f}, {sent[1] / 1e7:.7f}, {sent[2]:.2f} m AMSL"
    )


GLOBAL_FRAMES_SENT = (
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)
GLOBAL_FRAMES_REPORTED = (0, 0, 3, 3, 10, 10)
"""What a download reports for each of GLOBAL_FRAMES_SENT: the plain frame (as ArduPilot)."""


@pytest.mark.parametrize("legacy_upload", [False, True], ids=["MISSION_ITEM_INT", "MISSION_ITEM"])
def test_every_global_frame_is_stored_and_reported_plain(
    gcs: Gcs, home: tuple[float, float], legacy_upload: bool
) -> None:
    """A waypoint in each global frame, plain and ``_INT`` (0, 5, 3, 6, 10, 11), uploaded as
    MISSION_ITEM_INT or as MISSION_ITEM: MISSION_ITEM_INT and MISSION_ITEM downloads both
    report 0, 0, 3, 3, 10, 10, and home (item 0) as 0."""
    sent = [
        home_item(home),
        *[
            Item(mavlink.MAV_CMD_NAV_WAYPOINT, *offset(home, 5.0 * k, 0.0), 4.0 + k, frame=frame)
            for k, frame in enumerate(GLOBAL_FRAMES_SENT, start=1)
        ],
    ]
    gcs.accept(sent, legacy=legacy_upload)
    expected = [mavlink.MAV_FRAME_GLOBAL, *GLOBAL_FRAMES_REPORTED]
    for legacy in (False, True):
        downloaded = gcs.download(legacy=legacy)
        frames = [m.frame for m in downloaded]
        assert frames == expected, (
            f"{downloaded[0].get_type()} frames {frames} of a mission sent in frames "
            f"{[item.frame for item in sent]}, expected {expected}"
        )
    assert_mission(gcs.download(), sent, "MISSION_ITEM_INT download", float_upload=legacy_upload)


# --- atomic upload, loss, ordering, contention ---------------------------------------------


def requests_for(gcs: Gcs, start: int, seq: int) -> list[tuple[float, Any]]:
    """(wall time, message) of every request for ``seq`` read since mark ``start``."""
    return [
        (gcs.received_at[i], m)
        for i, m in enumerate(gcs.history[start:], start)
        if m.get_type() in REQUESTS and m.seq == seq
    ]


def test_a_silent_uploader_is_retried_then_cancelled_and_the_old_mission_stays(
    gcs: Gcs, home: tuple[float, float]
) -> None:
    old = mission(home, 2)
    gcs.accept(old)
    new = mission(home, 6)
    start = gcs.mark()
    gcs.send_count(len(new))
    answered = 3
    for seq in range(answered):
        request = gcs.request(f"the request for item {seq} of the new mission", seq)
        assert request.get_type() == "MISSION_REQUEST_INT", f"got {request}"
        gcs.send_item(seq, new[seq])
    gcs.request(f"the request for item {answered}", answered)
    # Half-way: the pending items are not in force.
    assert_mission(gcs.download(), old, "download during the unfinished upload")
    texts = len(gcs.texts)
    ack = gcs.mission_ack("MISSION_ACK after we stopped answering")
    cancelled_at = gcs.received_at[-1]
    assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED, (
        f"silent uploader: MISSION_ACK {result_name(ack.type)}, expected OPERATION_CANCELLED"
    )
    assert (ack.target_system, ack.target_component) == (GCS_SYSTEM, GCS_COMPONENT)
    gcs.text_containing("old mission kept", texts)

    asked = requests_for(gcs, start, answered)
    times = [at for at, _ in asked] + [cancelled_at]
    gaps = [round(b - a, 3) for a, b in pairwise(times)]
    assert len(asked) == 1 + REQUEST_RETRIES, (
        f"item {answered} was requested {len(asked)} times before the cancel, expected "
        f"1 + {REQUEST_RETRIES} retries (gaps {gaps} s)"
    )
    # The retry timer runs on the wall clock. One request read late by this client (a busy
    # machine) makes its gap longer and the next one shorter by as much, so the span of all
    # of them is what shows the timer's period; no gap may be a burst.
    low, high = REQUEST_TIMEOUT_S - TIMER_SLACK_S, REQUEST_TIMEOUT_S + TIMER_LATE_S
    span = times[-1] - times[0]
    assert len(gaps) * low <= span <= len(gaps) * high, (
        f"{span:.3f} s from the first request for item {answered} to the cancel (gaps {gaps} "
        f"s), expected {len(gaps)} x {REQUEST_TIMEOUT_S} s (accepted {low}..{high} s each)"
    )
    assert min(gaps) >= REQUEST_TIMEOUT_S / 2, f"a retry came in a burst: gaps {gaps} s"
    others = {m.seq for m in gcs.since(start, REQUESTS)} - set(range(answered + 1))
    assert not others, f"requests for items {sorted(others)} we never got to"

    assert_mission(gcs.download(), old, "download after the cancelled upload")
    gcs.accept(new)  # the protocol is free again
    assert_mission(gcs.download(), new, "download after a fresh upload")


def test_a_lost_request_is_repeated_and_the_upload_completes(
    gcs: Gcs, home: tuple[float, float]
) -> None:
    items = mission(home, 3)
    gcs.send_count(len(items))
    lost = 2
    for seq in range(lost):
        gcs.request(f"request {seq}", seq)
        gcs.send_item(seq, items[seq])
    start = gcs.mark()
    first = gcs.request(f"the request for item {lost} (to be ignored)", lost)
    assert first.get_type() == "MISSION_REQUEST_INT"
    repeat = gcs.request(f"the repeated request for item {lost}", lost)
    assert repeat.get_type() == "MISSION_REQUEST_INT", f"instead of a repeat: {repeat}"
    (first_at, _), (repeat_at, _) = requests_for(gcs, start, lost)[:2]
    gap = repeat_at - first_at
    low, high = REQUEST_TIMEOUT_S - TIMER_SLACK_S, REQUEST_TIMEOUT_S + TIMER_LATE_S
    assert low <= gap <= high, (
        f"item {lost} re-requested {gap:.3f} wall s after the lost request, expected the "
        f"{REQUEST_TIMEOUT_S} s timeout (accepted {low}..{high} s)"
    )
    for seq in range(lost, len(items)):
        if seq > lost:
            gcs.request(f"request {seq}", seq)
        gcs.send_item(seq, items[seq])
    ack = gcs.mission_ack("MISSION_ACK after the repeated request")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED, f"MISSION_ACK {result_name(ack.type)}"
    assert_mission(gcs.download(), items, "download after the repeated request")


def test_an_out_of_sequence_item_is_requested_again(gcs: Gcs, home: tuple[float, float]) -> None:
    items = mission(home, 3)
    gcs.send_count(len(items))
    for seq in range(2):
        gcs.request(f"request {seq}", seq)
        gcs.send_item(seq, items[seq])
    gcs.request("request 2", 2)
    start = gcs.mark()
    gcs.send_item(3, items[3])  # the wrong one
    sent_at = time.monotonic()
    again = gcs.request("a request after item 3 was sent for item 2", since=start)
    assert again.get_type() != "MISSION_ACK", (
        f"an out-of-sequence item ended the upload: MISSION_ACK {result_name(again.type)}"
    )
    assert again.seq == 2, f"after item 3 in place of 2 the vehicle asked for {again.seq}, not 2"
    delay = gcs.received_at[gcs.history.index(again)] - sent_at
    assert delay <= PROMPT_S, (
        f"item 2 re-requested {delay:.3f} wall s after the out-of-sequence item, limit "
        f"{PROMPT_S} s: an answer to it, not the {REQUEST_TIMEOUT_S} s timeout"
    )
    for seq in range(2, len(items)):
        if seq > 2:
            gcs.request(f"request {seq}", seq)
        gcs.send_item(seq, items[seq])
    ack = gcs.mission_ack("MISSION_ACK after the out-of-sequence item")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED, f"MISSION_ACK {result_name(ack.type)}"
    assert_mission(gcs.download(), items, "download after the out-of-sequence item")


def test_duplicated_items_are_not_fatal_and_a_lost_ack_is_sent_again(
    gcs: Gcs, home: tuple[float, float]
) -> None:
    items = mission(home, 3)
    gcs.send_count(len(items))
    for seq in range(len(items)):
        gcs.request(f"request {seq}", seq)
        gcs.send_item(seq, items[seq])
        if seq < len(items) - 1:  # the last once, so that one ACK answers it
            gcs.send_item(seq, items[seq])  # the network's copy
    ack = gcs.mission_ack("MISSION_ACK of an upload with its items sent twice")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED, (
        f"items sent twice: MISSION_ACK {result_name(ack.type)}, expected ACCEPTED"
    )
    # A ground station that missed the ACK repeats the last item: the vehicle acks again.
    start = gcs.mark()
    last = len(items) - 1
    gcs.send_item(last, items[last])
    again = gcs.mission_ack("MISSION_ACK to the repeated last item", since=start)
    assert again.type == mavlink.MAV_MISSION_ACCEPTED, (
        f"last item repeated after the upload: MISSION_ACK {result_name(again.type)}"
    )
    assert_mission(gcs.download(), items, "download after duplicated items")


def test_a_second_uploader_is_denied_while_the_first_completes(
    vehicle: VehicleProcess, gcs: Gcs, home: tuple[float, float]
) -> None:
    other = Gcs(vehicle, vehicle.udp_url, component=191)
    try:
        first, second = mission(home, 3), mission(home, 1)
        gcs.send_count(len(first))
        gcs.request("request 0 of the first upload", 0)
        gcs.send_item(0, first[0])
        gcs.request("request 1 of the first upload", 1)

        start, texts = other.mark(), len(other.texts)
        other.send_count(len(second))
        ack = other.mission_ack("MISSION_ACK to the second uploader", since=start)
        assert ack.type == mavlink.MAV_MISSION_DENIED, (
            f"second uploader: MISSION_ACK {result_name(ack.type)}, expected DENIED"
        )
        assert (ack.target_system, ack.target_component) == (GCS_SYSTEM, 191)
        other.text_containing("already running", texts)
        asked = other.since(start, REQUESTS)
        assert not asked, f"the denied ground station was asked for items: {asked}"

        for seq in range(1, len(first)):
            if seq > 1:
                gcs.request(f"request {seq} of the first upload", seq)
            gcs.send_item(seq, first[seq])
        done = gcs.mission_ack("MISSION_ACK of the first upload")
        assert done.type == mavlink.MAV_MISSION_ACCEPTED, (
            f"first upload after the denial: MISSION_ACK {result_name(done.type)}"
        )
        assert_mission(other.download(), first, "the second station's download")
    finally:
        other.close()


def test_an_uploader_can_cancel_and_another_may_upload_at_once(
    vehicle: VehicleProcess, gcs: Gcs, home: tuple[float, float]
) -> None:
    other = Gcs(vehicle, vehicle.udp_url, component=191)
    try:
        gcs.send_count(4)
        gcs.request("request 0", 0)
        gcs.conn.mav.mission_ack_send(
            VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION
        )
        gcs.download()  # handled in order after the cancel, on the same link
        start = other.mark()
        other.send_count(3)
        answer = other.request("the second station's request 0 or MISSION_ACK", 0, since=start)
        assert answer.get_type() != "MISSION_ACK", (
            f"after the first uploader cancelled with MISSION_ACK OPERATION_CANCELLED, a "
            f"second station's MISSION_COUNT got MISSION_ACK {result_name(answer.type)}"
        )
    finally:
        other.close()


# --- refusals ------------------------------------------------------------------------------


def no_space(gcs: Gcs, count: int) -> None:
    """MISSION_COUNT ``count`` is answered NO_SPACE, and no item is requested."""
    start = gcs.mark()
    gcs.send_count(count)
    ack = gcs.mission_ack(f"MISSION_ACK of MISSION_COUNT {count}", since=start)
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE, (
        f"MISSION_COUNT {count}: MISSION_ACK {result_name(ack.type)}, expected NO_SPACE"
    )
    asked = gcs.since(start, REQUESTS)
    assert not asked, f"items of a refused {count}-item upload were requested: {asked}"


def test_a_count_over_mis_capacity_is_no_space_and_a_count_at_it_fits(
    gcs: Gcs, home: tuple[float, float]
) -> None:
    old = mission(home, 1)
    gcs.accept(old)
    default = gcs.value("MIS_CAPACITY")
    assert default == 1000.0, f"MIS_CAPACITY default {default}, expected 1000 items"
    no_space(gcs, 1001)
    assert_mission(gcs.download(), old, "download after NO_SPACE at the default capacity")

    capacity = 6
    echo = gcs.set_param("MIS_CAPACITY", capacity, mavlink.MAV_PARAM_TYPE_INT32)
    assert echo.param_type == mavlink.MAV_PARAM_TYPE_INT32, f"MIS_CAPACITY echo {echo}"
    texts = len(gcs.texts)
    no_space(gcs, capacity + 1)
    gcs.text_containing("MIS_CAPACITY", texts)
    assert_mission(gcs.download(), old, f"download after NO_SPACE at capacity {capacity}")
    fits = mission(home, capacity - 3)
    assert len(fits) == capacity
    gcs.accept(fits)
    assert_mission(gcs.download(), fits, f"download of a mission of exactly {capacity} items")


@pytest.mark.parametrize("mission_type", [FENCE, RALLY], ids=["fence", "rally"])
def test_fence_and_rally_are_unsupported(
    gcs: Gcs, home: tuple[float, float], mission_type: int
) -> None:
    old = mission(home, 1)
    gcs.accept(old)
    for what, send in (
        ("MISSION_COUNT", lambda: gcs.send_count(3, mission_type)),
        (
            "MISSION_REQUEST_LIST",
            lambda: gcs.conn.mav.mission_request_list_send(
                VEHICLE_SYSTEM, VEHICLE_COMPONENT, mission_type
            ),
        ),
        (
            "MISSION_CLEAR_ALL",
            lambda: gcs.conn.mav.mission_clear_all_send(
                VEHICLE_SYSTEM, VEHICLE_COMPONENT, mission_type
            ),
        ),
    ):
        start = gcs.mark()
        send()
        ack = gcs.mission_ack(f"MISSION_ACK of {what} type {mission_type}", since=start)
        assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED, (
            f"{what} mission_type {mission_type}: MISSION_ACK {result_name(ack.type)}, "
            "expected UNSUPPORTED"
        )
        assert ack.mission_type == mission_type, (
            f"{what}: MISSION_ACK mission_type {ack.mission_type}, expected {mission_type}"
        )
        assert not gcs.since(start, (*REQUESTS, "MISSION_COUNT")), f"{what} was served"
    assert_mission(gcs.download(), old, "the mission after fence and rally messages")


NAN_LATITUDE = Item(
    mavlink.MAV_CMD_NAV_WAYPOINT, math.nan, 8.5456, 5.0, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
)
"""MISSION_ITEM_INT cannot carry a NaN latitude (int32): a float MISSION_ITEM does."""


@pytest.mark.parametrize(
    ("bad", "legacy", "expected"),
    [
        pytest.param(
            Item(mavlink.MAV_CMD_DO_SET_SERVO, param1=5, param2=1500),
            False,
            mavlink.MAV_MISSION_UNSUPPORTED,
            id="unsupported command DO_SET_SERVO",
        ),
        pytest.param(
            Item(mavlink.MAV_CMD_NAV_WAYPOINT, 1.0, 2.0, -5.0, frame=mavlink.MAV_FRAME_BODY_NED),
            False,
            mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
            id="waypoint in MAV_FRAME_BODY_NED",
        ),
        pytest.param(NAN_LATITUDE, True, mavlink.MAV_MISSION_INVALID_PARAM5_X, id="NaN latitude"),
        pytest.param(
            Item(mavlink.MAV_CMD_DO_JUMP, param1=9, param2=1, frame=mavlink.MAV_FRAME_MISSION),
            False,
            mavlink.MAV_MISSION_INVALID_PARAM1,
            id="DO_JUMP to item 9 of 4",
        ),
    ],
)
def test_a_bad_item_refuses_the_upload_and_keeps_the_old_mission(
    gcs: Gcs, home: tuple[float, float], bad: Item, legacy: bool, expected: int
) -> None:
    case = f"{bad} ({'MISSION_ITEM' if legacy else 'MISSION_ITEM_INT'})"
    old = mission(home, 1)
    gcs.accept(old)
    items = [
        home_item(home),
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        bad,
        waypoint(home, 5.0, 0.0, 5.0),
    ]
    start, texts = gcs.mark(), len(gcs.texts)
    ack = gcs.upload(items, legacy=legacy)
    assert ack.type == expected, (
        f"{case} at seq 2: MISSION_ACK {result_name(ack.type)}, expected {result_name(expected)}"
    )
    asked = [m.seq for m in gcs.since(start, REQUESTS)]
    assert asked == [0, 1, 2], f"{case}: requests {asked}; the refusal must end the upload at 2"
    gcs.text_containing("item 2 refused", texts)
    assert_mission(gcs.download(), old, f"download after refusing {case}")


@pytest.mark.parametrize(
    "command",
    [mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_DELAY],
    ids=["RTL", "DELAY"],
)
def test_items_without_a_position_are_accepted_in_mav_frame_mission(
    gcs: Gcs, home: tuple[float, float], command: int
) -> None:
    items = [
        home_item(home),
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=5.0),
        Item(
            command,
            param1=1.0 if command == mavlink.MAV_CMD_NAV_DELAY else 0.0,
            frame=mavlink.MAV_FRAME_MISSION,
        ),
    ]
    ack = gcs.upload(items)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED, (
        f"command {command} in MAV_FRAME_MISSION: MISSION_ACK {result_name(ack.type)}, "
        "expected ACCEPTED"
    )


# --- legacy client, clear, current, persistence --------------------------------------------


def test_a_legacy_client_uploads_with_mission_item_and_downloads_with_mission_request(
    gcs: Gcs, home: tuple[float, float]
) -> None:
    items = [
        home_item(home),
        Item(mavlink.MAV_CMD_NAV_TAKEOFF, alt=5.0, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT),
        *[
            Item(
                mavlink.MAV_CMD_NAV_WAYPOINT,
                *offset(home, north, east),
                6.0,
                param1=1.0,
                frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            )
            for north, east in ((10.0, 0.0), (10.0, 10.0), (0.0, 10.0))
        ],
        Item(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT),
    ]
    start = gcs.mark()
    gcs.accept(items, legacy=True)
    kinds = [m.get_type() for m in gcs.since(start, REQUESTS)]
    # The vehicle cannot know a client is legacy before its first MISSION_ITEM; after it,
    # it must ask in kind.
    assert kinds[1:] == ["MISSION_REQUEST"] * (len(items) - 1), (
        f"requests after the first MISSION_ITEM: {kinds[1:]}, expected MISSION_REQUEST"
    )
    start = gcs.mark()
    downloaded = gcs.download(legacy=True)
    kinds = {m.get_type() for m in gcs.since(start, ("MISSION_ITEM", "MISSION_ITEM_INT"))}
    assert kinds == {"MISSION_ITEM"}, f"MISSION_REQUEST answered with {kinds}"
    assert_mission(downloaded, items, "legacy download")
    assert_mission(
        gcs.download(), items, "MISSION_ITEM_INT download of a legacy upload", float_upload=True
    )


def test_clear_all_is_accepted_and_leaves_no_items(gcs: Gcs, home: tuple[float, float]) -> None:
    gcs.accept(mission(home, FIVE_ITEMS))
    start = gcs.mark()
    gcs.conn.mav.mission_clear_all_send(
        VEHICLE_SYSTEM, VEHICLE_COMPONENT, mavlink.MAV_MISSION_TYPE_MISSION
    )
    ack = gcs.mission_ack("MISSION_ACK of MISSION_CLEAR_ALL", since=start)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED, (
        f"MISSION_CLEAR_ALL: MISSION_ACK {result_name(ack.type)}, expected ACCEPTED"
    )
    start = gcs.mark()
    items = gcs.download()
    count = gcs.wait("MISSION_COUNT", "MISSION_COUNT", since=start).count
    assert count == 0 and not items, f"after MISSION_CLEAR_ALL: MISSION_COUNT {count}"


def test_set_current_is_reported_in_mission_current(gcs: Gcs, home: tuple[float, float]) -> None:
    items = mission(home, FIVE_ITEMS)
    gcs.accept(items)
    start = gcs.mark()
    gcs.conn.mav.mission_set_current_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, 3)
    current = gcs.wait("MISSION_CURRENT 3", "MISSION_CURRENT", lambda m: m.seq == 3, since=start)
    assert current.total == len(items), (
        f"MISSION_CURRENT.total {current.total}, the mission has {len(items)} items"
    )
    flags = [m.current for m in gcs.download()]
    assert flags == [int(seq == 3) for seq in range(len(items))], (
        f"downloaded 'current' flags {flags} after MISSION_SET_CURRENT 3"
    )

    start = gcs.mark()
    gcs.expect(mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 2)
    gcs.wait("MISSION_CURRENT 2", "MISSION_CURRENT", lambda m: m.seq == 2, since=start)

    texts = len(gcs.texts)
    gcs.conn.mav.mission_set_current_send(VEHICLE_SYSTEM, VEHICLE_COMPONENT, 42)
    gcs.text_containing("42", texts)
    start = gcs.mark()
    beat = gcs.wait("MISSION_CURRENT after MISSION_SET_CURRENT 42", "MISSION_CURRENT")
    assert beat.seq == 2, f"MISSION_CURRENT {beat.seq} after a set-current to nonexistent item 42"
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, 42)
    assert ack.result == mavlink.MAV_RESULT_DENIED, (
        f"DO_SET_MISSION_CURRENT 42: result {ack.result}, expected DENIED"
    )


@pytest.mark.fresh_vehicle  # restarts the process on the test's own files
def test_the_mission_persists_across_a_restart(
    processes: Processes, tmp_path: Path, gcs: Gcs, home: tuple[float, float]
) -> None:
    items = mission(home, FIVE_ITEMS)
    gcs.accept(items)
    gcs.close()
    files = sorted(p.name for p in tmp_path.glob("mission-*.json"))
    assert files, (
        f"no mission file beside {tmp_path / 'vehicle.parm'}: {sorted(tmp_path.iterdir())}"
    )
    processes.stop_all()
    again = start_vehicle(processes, tmp_path / "vehicle.parm")
    station = Gcs(again, again.tcp_url)
    try:
        assert_mission(station.download(), items, f"download after a restart (file {files})")
        current = station.wait("MISSION_CURRENT", "MISSION_CURRENT")
        assert current.seq == 1 and current.total == len(items), (
            f"after the restart MISSION_CURRENT {current.seq} of {current.total}, expected 1 "
            f"of {len(items)}"
        )
    finally:
        station.close()
